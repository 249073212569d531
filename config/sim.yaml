# sea_sim: the simulated stand (plant + Low-Level Controller) behind the LLC's UDP protocol.
# Every value here is also the parameter's default, declared once as a config dataclass field: LlcConfig
# (llc.py), SimParams (sim_node.py) and, for plant.*, PlantParams (plant.py); test_sim_config.py checks
# that they agree.
# Where each plant value comes from: docs/sea_sim.md (derivations) and the one-liners below.
# Paper = reference/paper.tex.txt; "class" = a datasheet class of part, not one catalogue number.
sea_sim:
  ros__parameters:
    # ---- network (defaults match config/driver.yaml: llc_port / local_port) -------------------
    host: "127.0.0.1"          # command datagrams are received here
    port: 47200
    driver_host: "127.0.0.1"   # state datagrams go here (sea_driver)
    driver_port: 47201
    # ---- clock (docs/architecture.md "Clock modes"); bring-up passes lockstep for training ------
    clock_mode: "realtime"     # realtime | lockstep | scaled
    speed_factor: 1.0          # scaled: simulated seconds per wall second
    lockstep_timeout_s: 0.25   # wall time a tick waits for its answer, then time goes on (command lost)
    # SCHED_FIFO of the simulated LLC (0: normal scheduling). Tried at 41 under --realtime (above the
    # PC's nodes, as hardware would be): tick gaps at the driver fell (max 66 vs 170 ms) but the
    # trainer's answers came 15-70 ms late at episode boundaries (39 STALE in 10 min): not the default.
    realtime_priority: 0
    # ---- the LLC (paper: EtherCAT LLC at 400 Hz; safety mechanisms 1 and 3) ---------------------
    cycle_s: 0.0025            # 400 Hz
    estop_q_rad: 0.35          # paper: e-stop joint limit, on the measured (encoder) angle
    estop_force_n: 1700.0      # paper: e-stop force limit, on the measured force
    watchdog_s: 0.05           # issue 3: no valid command for 50 ms -> motor off
    # ---- transport between PC and LLC (paper: "minimal packet loss") -----------------------------
    command_latency_s: 0.001   # UDP->EtherCAT bridge + one bus frame, applied at the next LLC cycle
    command_loss_prob: 0.001   # 1 in 1000 datagrams, each direction
    state_loss_prob: 0.001
    seed: 0                    # plant noise/events and packet loss; same seed + commands = same run
    initial_q_rad: 0.0
    encoder_offset_rad: 0.0    # [rad] joint-encoder offset from the start (compare's "offset 0.1 rad" condition)
    diagnostics_period_s: 1.0
    # ---- the plant (sea_sim/plant.py PlantParams) ------------------------------------------------
    plant:
      # Pendulum (paper: 0.3 m arm, 22.6 kg at its end).
      pendulum_mass_kg: 22.6
      pendulum_length_m: 0.3
      pendulum_arm_mass_kg: 1.5          # aluminium bar 0.3 m + clamp (not in the paper)
      lever_arm_m: 0.18                  # rod-end on the arm (not in the paper): 50 N needs 0.13 rad
                                         # static, ~0.15 rad at 0.35 Hz, inside the 0.25 rad boundary
      pivot_damping_nm_s_per_rad: 0.2    # ball-bearing pivot: free swing decays ~5 %/period (zeta 0.008)
      gravity_m_s2: 9.81
      # Motor and current loop (paper: Maxon EC motor, DC supply with a 1.5 A current monitor).
      torque_constant_nm_per_a: 0.11     # 48 V winding of a 45 mm brushless flat motor (EC 45 flat class)
      rotor_inertia_kgm2: 1.5e-5         # that class's rotor (120-180 g cm^2) + motor pulley
      rotor_damping_nm_s_per_rad: 2.0e-6 # motor bearings and iron losses (catalogue no-load current)
      current_time_constant_s: 0.0005    # servo drive's current loop (~300 Hz bandwidth) as a lag
      supply_current_limit_a: 1.5        # paper: current monitor (safety mechanism 3)
      supply_voltage_v: 60.0             # bench DC supply: 545 rad/s no-load speed with k_t above
      winding_resistance_ohm: 3.0        # terminal resistance of that winding class (2-6 ohm)
      # Belt and gear transmission (paper: belt drive through a gear housing; belt backlash, gear slip).
      belt_ratio: 2.0                    # 2:1 reduction motor -> screw
      belt_stiffness_n_per_m: 2.0e+7      # rotor-to-nut train, nut-equivalent: belt span, screw torsion,
                                         # nut/bearing contacts in series; this mode sits near 110 Hz
      belt_damping_n_s_per_m: 5000.0     # rubber belt: zeta ~0.1 for that mode
      belt_backlash_rad: 0.03            # 0.2 mm tooth clearance on a ~7 mm pitch-radius pulley
      motor_pulley_teeth: 20.0           # a skipped tooth moves the screw 1/20 motor turn
      gear_slip_force_n: 1100.0          # above the ~1000 N that 1.5 A can push quasi-statically:
                                         # only violent events skip teeth
      gear_slip_rate_hz: 20.0            # while overloaded, a skip every ~50 ms
      # Ball screw and nut (paper: THK ball screw; stiction, viscous friction, nut backlash).
      screw_lead_m: 0.002                # THK miniature precision screw class (2 mm lead)
      screw_inertia_kgm2: 4.0e-6         # 8-12 mm screw (~1e-6) + the large belt pulley (~3e-6)
      nut_mass_kg: 0.4                   # nut, push rod, half of the force sensor
      screw_efficiency: 0.9              # THK forward efficiency 0.9-0.95: load-proportional friction
      friction_coulomb_n: 40.0           # nut preload drag ~0.013 N m on the screw + seals and bearings
      friction_stiction_n: 80.0          # breakaway twice the running friction: the start-stop motion
      friction_stribeck_velocity_m_s: 0.002
      friction_viscous_n_s_per_m: 800.0  # grease and seals (8e-5 N m s/rad at the screw)
      stick_velocity_m_s: 2.0e-5         # Karnopp window (numerical, far below any real motion)
      nut_backlash_m: 5.0e-6             # precision grade, light preload: <= 5 um axial play
      # Compliance and joint connection (paper: cantilevered elastic beam; joint backlash).
      joint_backlash_m: 1.0e-5           # rod-end / clevis clearance
      chain_stiffness_n_per_m: 3.0e+7     # 2 kN load cell (~1e8), push rod (~1e8), clevis (~1e8) in series
      chain_damping_n_s_per_m: 4000.0    # impact loss: restitution ~0.5 housing side vs arm
      housing_mass_kg: 3.0               # SEA body on the beam: motor, gear housing, screw, frame
      beam_stiffness_n_per_m: 4.0e+6      # steel cantilever 40 x 20 mm, 160 mm free: 3EI/L^3 = 3.9e6
      beam_damping_n_s_per_m: 300.0      # bolted steel structure (zeta ~0.01-0.02); sets the PID's gain
                                         # margin: 1.5x the paper's Kp already oscillates
      # Sensors (paper: inline force sensor, motor quadrature encoder, absolute joint encoder).
      force_noise_std_n: 1.5             # 2 kN load cell + amplifier, ~0.05 % of full scale
      vibration_gain_n_per_rad_s: 0.02   # motor vibration on the force signal: ~10 N at full speed
      vibration_order: 8.0               # one cycle per electrical turn (8 pole pairs)
      current_noise_std_a: 0.005         # drive's current measurement
      joint_encoder_counts: 16384.0      # 14-bit absolute magnetic encoder
      motor_encoder_counts: 4096.0       # 1024-line quadrature, x4
      encoder_slip_rate_hz: 2.0e-4       # paper: slips "often", up to 0.1 rad over a 21 h run: ~1 per 80 min
      encoder_slip_max_step_rad: 0.03
      encoder_slip_max_offset_rad: 0.1   # paper: up to 0.1 rad observed
      # Integration: 20 kHz resolves the ~500 Hz housing/chain mode; 50 steps per LLC cycle.
      integration_step_s: 5.0e-5
      # One switch per nonlinearity (tests switch them off one at a time).
      stiction_enabled: true
      coulomb_friction_enabled: true
      viscous_friction_enabled: true
      nut_backlash_enabled: true
      joint_backlash_enabled: true
      belt_backlash_enabled: true
      gear_slip_enabled: true
      force_noise_enabled: true
      motor_vibration_enabled: true
      current_noise_enabled: true
      encoder_quantization_enabled: true
      encoder_slip_enabled: true
      back_emf_limit_enabled: true
