"""Learning: a short PPO run on the in-process plant improves force tracking against the untrained policy.

The run uses the trainer's code path (FastPolicy per step, the supervisor's decisions, EpisodeBuffer,
Learner.update after each complete episode, weights swapped at the episode boundary) on the plant of
config/sim.yaml behind the safety layer of config/safety.yaml, with the paper preset's algorithm
(clip 0.3, adaptive KL, GAE lambda 1, 30 epochs x 128, RLlib value clipping). Changed for a budget of
about 2.5 minutes of CPU: 10 s episodes of a fixed 0.2 Hz, 50 N sine (two periods), a constant lr of
3e-4 instead of the 2,048-episode schedule, and an initial exploration std of e^-1 current limits.

Margin: the policy's tracking MAE, measured as it acts (sampled actions) on three evaluation
episodes with fixed plant and sampling seeds, is at least 20 % lower after 50 episodes than the
untrained policy's on the same episodes, and the mean MAE of the last five training episodes at
least 25 % lower than that of the first five. Seen on seeds 0, 1, 2: 0.63, 0.66, 0.55 and 0.57,
0.58, 0.51 of the untrained values. A bug in the learning code (a sign, the advantages, the ratio,
the mask, the weight swap) leaves the ratio near 1 or above it.
"""

import numpy as np
import pytest

from sea_agent.config import AgentConfig
from sea_agent.inprocess import InProcessTrainer
from sea_agent.trajectory import SineTrajectory

EPISODES = 50
EVAL_SEEDS = (101, 102, 103)


@pytest.mark.timeout(1800)  # ~2.5 min of CPU; the shared 2-core machine can stretch the wall time
def test_short_ppo_run_improves_tracking_mae():
    cfg = AgentConfig().replace(
        formulation={"episode_seconds": 10.0, "trajectory": "sine", "sine_frequency_hz": 0.2, "seed": 0},
        ppo={"lr_start": 3e-4, "lr_mid": 3e-4, "lr_end": 3e-4, "init_log_std": -1.0})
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
