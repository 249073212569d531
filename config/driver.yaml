# sea_driver: the LLC's UDP protocol <-> the 100 Hz sensor topics and /current_cmd.
# Every value here is also the parameter's default (declared once, with type, unit and range, as the
# fields of DriverConfig in src/sea_driver/sea_driver/driver_core.py and DriverParams in
# driver_node.py), except realtime_priority (0 by default, for tests and ad-hoc runs on a shared
# machine; the stand's 40 here); test_driver_config.py checks that.
sea_driver:
  ros__parameters:
    # Where the LLC (a real stand's networking device, or sea_sim) listens for command datagrams.
    llc_host: "127.0.0.1"
    llc_port: 47200
    # Where this driver receives the LLC's state datagrams (400 Hz).
    local_host: "127.0.0.1"
    local_port: 47201
    joint_name: "sea_joint"
    # Watchdog [s, LLC time]: zero current, motor disabled, when the newest /current_cmd answers a
    # state older than this (issue 4: default 50 ms = 5 ticks). Above sea_safety's agent_timeout_s
    # (30 ms), so the supervisor acts first; equal to the LLC's own 50 ms watchdog.
    cmd_timeout_s: 0.05
    # Defensive clamp on what goes out [A]: the supply's limit (sea_safety already clamps).
    max_current_a: 1.5
    # Forward Euler restarts from zero after a gap longer than this [s, LLC time] (10 lost ticks).
    derivative_max_gap_s: 0.1
    # A re-arm request is repeated on the commands until the LLC acknowledges one that carried it,
    # at most this long [s, LLC time], so one lost datagram cannot swallow it.
    rearm_retry_s: 0.1
    # auto: the LLC clock when use_sim_time is true (sea_sim's /clock is that clock), else ROS time at arrival.
    stamp_source: "auto"
    diagnostics_period_s: 1.0
    # Steady clock [s]: no state datagram for this long reports the link as down on /diagnostics.
    link_timeout_s: 0.5
    # SCHED_FIFO priority of every thread of the node (0: normal scheduling). Needs root or
    # CAP_SYS_NICE, else a warning and normal scheduling. 40: below PREEMPT_RT's IRQ threads (50).
    # Measured (bench/bench_graph.py, 2 cores, beside a torch learner): driver p99 2.3 ms with it,
    # 10 ms without.
    realtime_priority: 40
