# One run of the paper's chosen schedule (lr_alpha, Table I) for the paper's length: about 1,250
# episodes of 60 s (paper Sec. V: the runs behind Fig. 4 and 5).
study: paper-long
description: lr_alpha, one seed, 1,250 episodes
seeds: 1
episodes: 1250
episode_seconds: 60.0
progress_every: 10
checkpoint_every: 10
base:
  ppo.preset: paper
variants:
  lr_alpha: {}
plots: [episode_reward, kl, entropy, mae_n, lr]
