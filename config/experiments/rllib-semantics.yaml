# Where the paper's RLlib set-up differs from ours at the 60 s limit and in the minibatches:
#   ours:            time limit -> truncated (bootstrap from V), minibatches reshuffled every epoch
#   terminate:       RLlib ExternalEnv: every episode ends as terminated (no bootstrap at 60 s)
#   fixed_slices:    RLlib: fixed, unshuffled minibatch slices
#   rllib:           both, as the paper ran it
study: rllib-semantics
description: timeout bootstrapping and minibatch shuffling, ours vs RLlib's
seeds: 4
episodes: 300
episode_seconds: 60.0
progress_every: 10
checkpoint_every: 10
base:
  ppo.preset: paper
variants:
  ours: {}
  terminate:
    ppo.bootstrap_timeout: false
  fixed_slices:
    ppo.shuffle_minibatches: false
  rllib:
    ppo.bootstrap_timeout: false
    ppo.shuffle_minibatches: false
plots: [episode_reward, kl, entropy, mae_n]
