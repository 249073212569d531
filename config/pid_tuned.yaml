# Written by `ros2 run sea_lab tune-pid --trials 150 --timeout-min 40 --seed 0 --plant-seeds 1000,1001 --frequencies 4`.
# ROS parameters of the `pid` node; the commented `tuning:` block is provenance.
# tuning:
#   method: 'optuna TPESampler (multivariate, constraints: no e-stop, no oscillation
#     at Kp x 1.5)'
#   sampler_seed: 0
#   trials: 43
#   feasible_trials: 18
#   plant_seeds: [1000, 1001]
#   training_frequencies_hz: [0.05, 0.15, 0.25, 0.35]
#   episode_seconds: 60.0
#   mean_mae_n: 10.426
#   mae_by_frequency_n: {sine 0.05 Hz: 6.629, sine 0.15 Hz: 8.15, sine 0.25 Hz: 12.326,
#     sine 0.35 Hz: 14.598}
#   gain_margin: 2.0
#   margin_failed_at: 2.5
#   margin_failure: HF error 28 N RMS at sine 0.35 Hz
#   oscillation_limit_n: 25.0
#   search_space:
#     kp_a_per_n: [0.001, 0.05, log]
#     ki_a_per_n_s: [1.0e-05, 0.02, log]
#     kd_a_s_per_n: [1.0e-06, 0.002, log]
#     error_filter_hz: [0.3, 10.0, log]
#   wall_s: 2494.6
pid:
  ros__parameters: {pid.kp_a_per_n: 0.011427484225477486, pid.ki_a_per_n_s: 3.275467388885574e-05,
    pid.kd_a_s_per_n: 2.722804104563447e-06, pid.error_filter_hz: 0.7582679411404337}
