# Written by `ros2 run sea_lab tune-pid --controller dob --model config/dob_model.yaml --trials 100 --timeout-min 35 --seed 0 --plant-seeds 1000,1001 --frequencies 4`.
# ROS parameters of the `pid` node; the commented `tuning:` block is provenance.
# tuning:
#   method: 'optuna TPESampler (multivariate, constraints: no e-stop, no oscillation
#     at Kp x 1.5)'
#   sampler_seed: 0
#   trials: 27
#   feasible_trials: 13
#   plant_seeds: [1000, 1001]
#   training_frequencies_hz: [0.05, 0.15, 0.25, 0.35]
#   episode_seconds: 60.0
#   mean_mae_n: 13.769
#   mae_by_frequency_n: {sine 0.05 Hz: 11.095, sine 0.15 Hz: 12.527, sine 0.25 Hz: 15.141,
#     sine 0.35 Hz: 16.311}
#   gain_margin: 1.5
#   margin_failed_at: 1.75
#   margin_failure: HF error 27 N RMS at sine 0.35 Hz
#   oscillation_limit_n: 25.0
#   search_space:
#     q_cutoff_hz: [0.2, 20.0, log]
#     kp_a_per_n: [0.001, 0.05, log]
#     ki_a_per_n_s: [1.0e-05, 0.02, log]
#     error_filter_hz: [0.3, 10.0, log]
#   wall_s: 2154.6
#   model_file: config/dob_model.yaml
#   model_fit:
#     na: 3
#     nb: 2
#     validation_fit_pct: 23.26
#     validation_sim_rmse_n: 32.601
#     validation_one_step_rmse_n: 12.176
#     train_ticks: 16788
#     validation_ticks: 7200
#     dc_gain_n_per_a: 268.846
#     poles: [(0.99187+0j), (-0.40071+0.74344j), (-0.40071-0.74344j)]
#     minimum_phase: true
pid:
  ros__parameters:
    pid.kp_a_per_n: 0.03210213205254164
    pid.ki_a_per_n_s: 0.0006822152096225831
    pid.kd_a_s_per_n: 0.0
    pid.error_filter_hz: 0.5371239610990258
    dob.q_cutoff_hz: 10.530562531595862
    dob.q_order: 2
    dob.model_a: [-0.19045392239185888, -0.08163509447706863, -0.7074777395429178]
    dob.model_b: [80.07946587371528, -74.58606315266402]
