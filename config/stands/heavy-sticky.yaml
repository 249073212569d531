# Held-out stand for `ros2 run sea_lab transfer`: nobody trains or tunes on it. Layout of config/sim.yaml
# (plant.* under sea_sim: ros__parameters:); the keys not given keep config/sim.yaml's values.
# A heavier pendulum on a longer lever, a worn nut with 50 % more friction and stiction, a weaker motor.
sea_sim:
  ros__parameters:
    plant:
      pendulum_mass_kg: 30.0           # 22.6 nominal: +33 %
      lever_arm_m: 0.22                # 0.18 nominal: +22 % (more force per rad of q)
      friction_coulomb_n: 60.0         # 40 nominal
      friction_stiction_n: 120.0       # 80 nominal
      torque_constant_nm_per_a: 0.09   # 0.11 nominal: -18 %
