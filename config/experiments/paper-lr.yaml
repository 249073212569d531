# The paper's learning-rate schedules (Sec. V, Fig. 4), paper preset, 60 s episodes.
#   constant: 5e-5 throughout (the RLlib default the paper found brittle)
#   lr_alpha: 5e-5 -> 5e-6 linear over 1,280 episodes, -> 1e-7 by 2,048 (Table I, the chosen one)
#   lr_beta:  lr_alpha's decay delayed until episode 500 (5e-5 held until 500)
study: paper-lr
description: constant 5e-5 vs lr_alpha vs lr_beta (paper Fig. 4)
seeds: 4
episodes: 300
episode_seconds: 60.0
progress_every: 10
checkpoint_every: 10
base:
  ppo.preset: paper
variants:
  constant:
    ppo.lr_mid: 5.0e-05
    ppo.lr_end: 5.0e-05
  lr_alpha: {}
  lr_beta:
    ppo.lr_decay_start_episode: 500
plots: [episode_reward, kl, entropy, mae_n, lr]
