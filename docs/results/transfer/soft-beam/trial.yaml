stand: config/stands/soft-beam.yaml
stand_sha256: c4410a46737ab049
base_gains_sha256: 14a7aeee048ff05e
stand_episodes: 30
episode_seconds: 60.0
eval_seconds: 60.0
