# The paper preset as RLlib ran it (observation_filter NoFilter, RLlib's default) against the same
# with the running mean/std filter config/agent.yaml uses (RLlib's MeanStdFilter semantics).
study: obs-filter
description: no observation filter (RLlib NoFilter, the paper) vs running mean/std filter (ours)
seeds: 4
episodes: 300
episode_seconds: 60.0
progress_every: 10
checkpoint_every: 10
base:
  ppo.preset: paper
variants:
  no_filter:
    ppo.obs_norm: none
  running_filter:
    ppo.obs_norm: running
plots: [episode_reward, kl, entropy, mae_n]
