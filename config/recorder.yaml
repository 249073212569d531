# The recorder node (sea_data recorder): one rosbag2 bag (MCAP) per episode, written with rosbags.
# See docs/recording.md. Every parameter is declared (type, unit, range) in sea_data/recorder_node.py.
recorder:
  ros__parameters:
    # Run folder; bags go to <run_dir>/bags/. Empty: <runs_root>/<run_id of the first EpisodeEvent>/bags/.
    run_dir: ""
    runs_root: "runs"
    # docs/architecture.md's topics. Add "/clock" or "/diagnostics" to record them too; a topic not
    # in that table is subscribed once a publisher shows its type.
    topics:
      - /joint_states
      - /sea/force
      - /sea/joint_derivatives
      - /agent/desired_force
      - /agent/current_cmd
      - /current_cmd
      - /safety/status
      - /agent/episode
      - /sea_sim/ground_truth
      - /sea/llc_estop_switch
    # Messages outside episodes (settling, the PPO update) go to between_<NNNNN> bags.
    record_between: true
    between_split_s: 300.0        # [s] wall time; a between bag is closed and a new one begun
    boundary_grace_s: 1.0         # [s] wall time the previous bag stays open after START/END, for
                                  # messages stamped before the event that arrive after it (0.3 s lost
                                  # an episode's first tick on a loaded 2-core machine)
    stamp_source: "header"        # header: the tick's stamp (arrival time if unset); receive: arrival time
    compression: "zstd"           # MCAP chunk compression: zstd or none
    queue_size: 200000            # messages buffered between the callbacks and the writer thread
    subscription_depth: 1000      # DDS history of the recording subscriptions
    min_free_mb: 200.0            # [MB] below this free space: close the bag, stop recording, report
    config_hash: ""               # empty: SHA-256 (16 hex) of the installed config/*.yaml
    git_revision: ""              # empty: git rev-parse HEAD of the sources ("-dirty" if modified)
    diagnostics_period_s: 0.5     # [s]; the trainer takes it for the recorder's heartbeat (recorder_silence_s)
    discovery_period_s: 2.0       # [s]
