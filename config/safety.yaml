# sea_safety: the supervisor, the only publisher of /current_cmd (docs/safety.md).
# Every value here is also the parameter's default (declared once, with type, unit and range, as the
# fields of SafetyConfig in src/sea_safety/sea_safety/supervisor.py and SupervisorParams in
# supervisor_node.py), except realtime_priority (0 by default, for tests and ad-hoc runs on a
# shared machine; the stand's 40 here); test_safety_config.py checks that.
# Numbered as the paper and the README: 1 e-stop limits, 2 learning boundary, 3 current monitor,
# 4 e-stop switch (sea_sim), 5 remote monitoring (/safety/status), 6 remote shutoff; the agent's
# saturation and the stale-input zero are ours, beside them. Each has its own switch here; switching
# one off is logged as a warning at start.
sea_safety:
  ros__parameters:
    joint_name: "sea_joint"
    # Agent saturation [A] (paper: +-0.75 A).
    saturation_enabled: true
    agent_limit_a: 0.75
    # 2. Learning boundary [rad] (paper: 0.25 rad): beyond it a constant restoring current of sign -q
    #    replaces the agent's request; the agent gets control back below boundary - hysteresis, so the
    #    pendulum's overshoot back through the boundary does not chatter between the two.
    boundary_enabled: true
    boundary_rad: 0.25
    boundary_hysteresis_rad: 0.05
    restoring_current_a: 0.2
    # 1. E-stop limits, the software mirror of the LLC's (paper: 0.35 rad, 1700 N); latched until re-armed.
    estop_enabled: true
    estop_q_rad: 0.35
    estop_force_n: 1700.0
    # 3. Current monitor: hard clamp on every output [A] (the supply's 1.5 A).
    current_monitor_enabled: true
    current_limit_a: 1.5
    # Stale or non-finite inputs -> zero current. Sensors: ROS clock since the last tick arrived
    #    (4 ticks). Agent: LLC time from the tick its newest command answers (3 ticks; below the
    #    driver's 50 ms watchdog so the supervisor acts first).
    stale_enabled: true
    sensor_timeout_s: 0.04
    agent_timeout_s: 0.03
    # 6. Remote shutoff: /remote_shutoff latches SHUTOFF and disables the motor at the LLC.
    shutoff_enabled: true
    # SCHED_FIFO priority of every thread of the node (0: normal scheduling); as in driver.yaml.
    realtime_priority: 40
    # Timers on the ROS clock [s]: staleness check; /safety/status liveness (5. remote monitoring; also
    # sent on every change).
    check_period_s: 0.02
    status_period_s: 0.1
    # /diagnostics [s, steady clock]: the agent's answer latency as heard here (tick stamp to arrival).
    diagnostics_period_s: 1.0
    # Start-up (docs/safety.md "One commander per topic", "Restarts"): the bring-up sets restarted on a
    # respawn and marker_dir to the run folder; another supervisor on the domain is a start-up error.
    restarted: false
    marker_dir: ""
    discovery_wait_s: 1.0
