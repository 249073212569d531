"""Learning: a short PPO run on the in-process plant improves force tracking against the untrained policy.

The run uses the trainer's code path (FastPolicy per step, the supervisor's decisions, EpisodeBuffer,
Learner.update after each complete episode, weights swapped at the episode boundary) on the plant of
config/sim.yaml behind the safety layer of config/safety.yaml, with the paper preset's algorithm
(clip 0.3, adaptive KL, GAE lambda 1, minibatch 128, RLlib value clipping). Changed for a budget of
under a minute of CPU: 10 s episodes of a fixed 0.2 Hz, 50 N sine (two periods), 15 epochs per update
instead of 30, a constant lr of 3e-4 instead of the 2,048-episode schedule, and an initial
exploration std of e^-1 current limits.

Margin: the policy's tracking MAE, measured as it acts (sampled actions) on three evaluation
episodes with fixed plant and sampling seeds, is at least 20 % lower after 50 episodes than the
untrained policy's on the same episodes, and the mean MAE of the last five training episodes at
least 25 % lower than that of the first five. Seen on seeds 0-4 (48-54 s of CPU each): 0.62, 0.40,
0.37, 0.50, 0.42 and 0.59, 0.41, 0.35, 0.54, 0.52 of the untrained values (with 30 epochs, seeds
0-2: 0.63, 0.66, 0.55 at 150 s; with 10 epochs seed 3 missed the second margin). A bug in the
learning code (a sign, the advantages, the ratio, the mask, the weight swap) leaves the ratio near
1 or above it.
"""

import numpy as np
import pytest
import torch

from sea_agent.config import AgentConfig
from sea_agent.sim.inprocess import InProcessTrainer
from sea_task.trajectory import SineTrajectory

EPISODES = 50
EVAL_SEEDS = (101, 102, 103)


@pytest.fixture
def one_torch_thread():
    """As the trainer runs its learner: one thread; two on 2 shared cores oversubscribe them."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.timeout(1200)  # ~1 min of CPU; the shared 2-core machine can stretch the wall time
def test_short_ppo_run_improves_tracking_mae(one_torch_thread):
    cfg = AgentConfig().replace(
        formulation={"episode_seconds": 10.0, "trajectory": "sine", "sine_frequency_hz": 0.2, "seed": 0},
        ppo={"lr_start": 3e-4, "lr_mid": 3e-4, "lr_end": 3e-4, "init_log_std": -1.0, "num_epochs": 15})
    task = SineTrajectory(0.2, 50.0)
    with InProcessTrainer(cfg) as trainer:

        def tracking_mae() -> float:
            return float(np.mean([trainer.evaluate(task, seed=s, deterministic=False).metrics.mae_n
                                  for s in EVAL_SEEDS]))

        untrained = tracking_mae()
        untrained_mean_action = trainer.evaluate(task, seed=EVAL_SEEDS[0]).metrics.mae_n
        records = trainer.train(EPISODES)
        assert len(trainer.updates) == EPISODES and trainer.policy.version == EPISODES
        trained = tracking_mae()
        trained_mean_action = trainer.evaluate(task, seed=EVAL_SEEDS[0]).metrics.mae_n
    first = np.mean([r.metrics.mae_n for r in records[:5]])
    last = np.mean([r.metrics.mae_n for r in records[-5:]])
    report = (f"evaluation MAE untrained {untrained:.1f} N, trained {trained:.1f} N; training episodes first 5 "
              f"{first:.1f} N, last 5 {last:.1f} N; mean action {untrained_mean_action:.1f} -> "
              f"{trained_mean_action:.1f} N")
    print(report)
    assert trained <= 0.8 * untrained, report
    assert last <= 0.75 * first, report
