# Held-out stand for `ros2 run sea_lab transfer`: nobody trains or tunes on it. Layout of config/sim.yaml
# (plant.* under sea_sim: ros__parameters:); the keys not given keep config/sim.yaml's values.
# A softer spring (a thinner cantilever beam), a lighter pendulum on a shorter lever, a slower current loop.
sea_sim:
  ros__parameters:
    plant:
      beam_stiffness_n_per_m: 2.5e+6   # 4.0e6 nominal: -38 % (the series spring)
      pendulum_mass_kg: 17.0           # 22.6 nominal: -25 %
      lever_arm_m: 0.15                # 0.18 nominal: -17 %
      current_time_constant_s: 0.0015  # 0.5 ms nominal: x3
