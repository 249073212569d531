# Written by `ros2 run sea_lab tune-pid --plant config/stands/loose-noisy.yaml --trials 40 --frequencies 2 --plant-seeds 1000 --out docs/results/transfer/loose-noisy/pid_stand.yaml`.
# ROS parameters of the `pid` node; the commented `tuning:` block is provenance.
# tuning:
#   method: 'optuna TPESampler (multivariate, constraints: no e-stop, no oscillation
#     at Kp x 1.5)'
#   sampler_seed: 0
#   trials: 40
#   feasible_trials: 11
#   plant_seeds: [1000]
#   training_frequencies_hz: [0.05, 0.35]
#   episode_seconds: 60.0
#   plant_file: config/stands/loose-noisy.yaml
#   mean_mae_n: 12.616
#   mae_by_frequency_n: {sine 0.05 Hz: 6.913, sine 0.35 Hz: 18.318}
#   gain_margin: 1.75
#   margin_failed_at: 2.0
#   margin_failure: HF error 28 N RMS at sine 0.35 Hz
#   oscillation_limit_n: 25.0
#   search_space:
#     kp_a_per_n: [0.001, 0.05, log]
#     ki_a_per_n_s: [1.0e-05, 0.02, log]
#     kd_a_s_per_n: [1.0e-06, 0.002, log]
#     error_filter_hz: [0.3, 10.0, log]
#   wall_s: 567.0
pid:
  ros__parameters: {pid.kp_a_per_n: 0.010642659744711734, pid.ki_a_per_n_s: 0.0006330827339505637,
    pid.kd_a_s_per_n: 1.0696502960101085e-06, pid.error_filter_hz: 0.9773182739704895}
