# Pretraining for the stand trial (`ros2 run sea_lab transfer --pretrained DIR`): PPO from scratch and as a
# residual on the tuned PID, each on a randomised simulator: every episode draws its own stand from
# sea_sim.randomise.STAND_RANGES (pendulum mass and lever arm, stiffnesses, friction and stiction, backlash,
# torque constant and current lag, command latency, sensor noise, encoder offset).
study: pretrain-stand
description: scratch vs residual PPO on a randomised simulator (STAND_RANGES), for transfer --pretrained
seeds: 4
episodes: 150
episode_seconds: 60.0
progress_every: 10
checkpoint_every: 10
env:
  randomise: stand
base:
  ppo.preset: paper
variants:
  scratch: {}
  residual:
    formulation.residual_base: tuned-pid
    ppo.init_log_std: -1.6
plots: [episode_reward, mae_n, kl, entropy]
