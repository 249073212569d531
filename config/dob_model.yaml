# Written by `ros2 run sea_lab identify`: nominal current -> force ARX model at 100 Hz
model:
  a: [-0.19045392239185888, -0.08163509447706863, -0.7074777395429178]
  b: [80.07946587371528, -74.58606315266402]
  dt_s: 0.01
fit:
  na: 3
  nb: 2
  validation_fit_pct: 23.26
  validation_sim_rmse_n: 32.601
  validation_one_step_rmse_n: 12.176
  train_ticks: 16788
  validation_ticks: 7200
  dc_gain_n_per_a: 268.846
  poles: [(0.99187+0j), (-0.40071+0.74344j), (-0.40071-0.74344j)]
  minimum_phase: true
bags: [/work/wt/baselines/runs/excitation/excitation_000, /work/wt/baselines/runs/excitation/excitation_001,
  /work/wt/baselines/runs/excitation/excitation_002, /work/wt/baselines/runs/excitation/excitation_003]
candidates:
- na: 1
  nb: 1
  validation_fit_pct: 0.14
  validation_sim_rmse_n: 42.425
  validation_one_step_rmse_n: 20.157
  train_ticks: 16796
  validation_ticks: 7200
  dc_gain_n_per_a: 82.044
  poles: [(0.87281+0j)]
  minimum_phase: true
- na: 2
  nb: 1
  validation_fit_pct: 4.01
  validation_sim_rmse_n: 40.781
  validation_one_step_rmse_n: 18.261
  train_ticks: 16792
  validation_ticks: 7200
  dc_gain_n_per_a: 117.201
  poles: [(0.94765+0j), (-0.45337+0j)]
  minimum_phase: true
- na: 2
  nb: 2
  validation_fit_pct: 1.96
  validation_sim_rmse_n: 41.65
  validation_one_step_rmse_n: 17.745
  train_ticks: 16792
  validation_ticks: 7200
  dc_gain_n_per_a: 71.487
  poles: [(0.95497+0j), (-0.45792+0j)]
  minimum_phase: true
- na: 2
  nb: 3
  validation_fit_pct: -5.16
  validation_sim_rmse_n: 44.674
  validation_one_step_rmse_n: 17.445
  train_ticks: 16788
  validation_ticks: 7200
  dc_gain_n_per_a: 25.351
  poles: [(0.95818+0j), (-0.49921+0j)]
  minimum_phase: true
- na: 3
  nb: 2
  validation_fit_pct: 23.26
  validation_sim_rmse_n: 32.601
  validation_one_step_rmse_n: 12.176
  train_ticks: 16788
  validation_ticks: 7200
  dc_gain_n_per_a: 268.846
  poles: [(0.99187+0j), (-0.40071+0.74344j), (-0.40071-0.74344j)]
  minimum_phase: true
- na: 3
  nb: 3
  validation_fit_pct: 3.13
  validation_sim_rmse_n: 41.154
  validation_one_step_rmse_n: 11.04
  train_ticks: 16788
  validation_ticks: 7200
  dc_gain_n_per_a: 58.387
  poles: [(0.99501+0j), (-0.44069+0.74813j), (-0.44069-0.74813j)]
  minimum_phase: false
- na: 4
  nb: 2
  validation_fit_pct: 23.92
  validation_sim_rmse_n: 32.321
  validation_one_step_rmse_n: 12.166
  train_ticks: 16784
  validation_ticks: 7200
  dc_gain_n_per_a: 280.605
  poles: [(0.9922+0j), (-0.39154+0.74291j), (-0.39154-0.74291j), (-0.03708+0j)]
  minimum_phase: true
- na: 4
  nb: 3
  validation_fit_pct: 7.45
  validation_sim_rmse_n: 39.319
  validation_one_step_rmse_n: 10.893
  train_ticks: 16784
  validation_ticks: 7200
  dc_gain_n_per_a: 130.85
  poles: [(0.99634+0j), (-0.39308+0.74702j), (-0.39308-0.74702j), (-0.20929+0j)]
  minimum_phase: false
