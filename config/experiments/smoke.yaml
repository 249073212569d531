# The cheapest study: the whole `experiment` path (stacked runs, CSVs, checkpoints, evaluation,
# summary, plots) in seconds. Used by the test suite.
study: smoke
description: 2 seeds x 3 episodes of 10 s on the paper preset
seeds: 2
episodes: 3
episode_seconds: 10.0
progress_every: 1
checkpoint_every: 1
base:
  ppo.preset: paper
variants:
  paper: {}
plots: [episode_reward, kl, entropy]
