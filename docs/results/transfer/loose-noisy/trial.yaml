stand: config/stands/loose-noisy.yaml
stand_sha256: 5e671b7daed02513
base_gains_sha256: 14a7aeee048ff05e
stand_episodes: 30
episode_seconds: 60.0
eval_seconds: 60.0
