# Held-out stand for `ros2 run sea_lab transfer`: nobody trains or tunes on it. Layout of config/sim.yaml
# (plant.* under sea_sim: ros__parameters:); the keys not given keep config/sim.yaml's values.
# Worn transmission and a noisier sensor: 3x the backlash everywhere, a stiffer beam, 2x the force noise.
sea_sim:
  ros__parameters:
    plant:
      belt_backlash_rad: 0.09          # 0.03 nominal
      nut_backlash_m: 1.5e-5           # 5 um nominal
      joint_backlash_m: 3.0e-5         # 10 um nominal
      beam_stiffness_n_per_m: 6.0e+6   # 4.0e6 nominal: +50 %
      force_noise_std_n: 3.0           # 1.5 nominal
      torque_constant_nm_per_a: 0.125  # 0.11 nominal: +14 %
