# Written by `ros2 run sea_lab tune-pid --plant config/stands/soft-beam.yaml --trials 40 --frequencies 2 --plant-seeds 1000 --out docs/results/transfer/soft-beam/pid_stand.yaml`.
# ROS parameters of the `pid` node; the commented `tuning:` block is provenance.
# tuning:
#   method: 'optuna TPESampler (multivariate, constraints: no e-stop, no oscillation
#     at Kp x 1.5)'
#   sampler_seed: 0
#   trials: 40
#   feasible_trials: 18
#   plant_seeds: [1000]
#   training_frequencies_hz: [0.05, 0.35]
#   episode_seconds: 60.0
#   plant_file: config/stands/soft-beam.yaml
#   mean_mae_n: 23.379
#   mae_by_frequency_n: {sine 0.05 Hz: 14.619, sine 0.35 Hz: 32.139}
#   gain_margin: 2.5
#   margin_failed_at: 3.0
#   margin_failure: HF error 36 N RMS at sine 0.35 Hz
#   oscillation_limit_n: 25.0
#   search_space:
#     kp_a_per_n: [0.001, 0.05, log]
#     ki_a_per_n_s: [1.0e-05, 0.02, log]
#     kd_a_s_per_n: [1.0e-06, 0.002, log]
#     error_filter_hz: [0.3, 10.0, log]
#   wall_s: 465.6
pid:
  ros__parameters: {pid.kp_a_per_n: 0.0014015846782982318, pid.ki_a_per_n_s: 0.0019805396755996512,
    pid.kd_a_s_per_n: 3.586501970439412e-06, pid.error_filter_hz: 3.2573664998138523}
