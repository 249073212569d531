"""sea_agent.ppo.metrics: grouped log keys, the CSV logger, the progress line and the paper's pruning heuristic."""

import math

from sea_agent.config import PruneConfig
from sea_agent.ppo.learner import UpdateMetrics
from sea_agent.ppo.metrics import PruningMonitor, episode_log_items, log_items, make_logger, progress_line
from sea_task.reward import EpisodeMetrics

EP = EpisodeMetrics(6000, -3.5, 18.2, 22.0, 64.0, 82.0)
UP = UpdateMetrics(policy_version=4, episodes_seen=4, steps=6000, learn_steps=5990, lr=5e-5, kl_coeff=0.1,
                   kl_coeff_used=0.2, loss_policy=-0.01, loss_value=0.2, loss_kl=0.001, loss_entropy=0.0,
                   entropy=1.41, kl=0.006, approx_kl=0.005, clip_fraction=0.02, explained_variance=0.3,
                   grad_steps=1410, update_time_s=6.0, policy_lag=1, mean_reward=-0.001)


def test_log_items_are_grouped():
    items = episode_log_items(EP, UP, safety_events=2, wall_s=61.0)
    assert items["train/reward"] == -3.5 and items["train/mae_n"] == 18.2
    assert items["train/approx_kl"] == 0.005 and items["train/kl"] == 0.006
    assert items["train/explained_variance"] == 0.3 and items["train/lr"] == 5e-5
    assert items["losses/policy"] == -0.01 and items["losses/value"] == 0.2
    assert items["train/safety_events"] == 2.0 and items["time/wall_s"] == 61.0
    assert "train/entropy" not in episode_log_items(EP)


def test_csv_logger_writes_finite_scalars(tmp_path):
    logger = make_logger("csv", tmp_path)
    log_items(logger, {"train/reward": -1.0, "train/kl": math.nan}, step=3)
    files = list(tmp_path.rglob("*.csv"))
    names = sorted(p.stem for p in files)
    assert names == ["reward"], names
    assert "-1.0" in files[0].read_text()
    assert make_logger("none", tmp_path) is None


def test_progress_line():
    line = progress_line(12, EP, UP)
    assert line.startswith("ep 12 | R -3.50 | MAE 18.2 N | overshoot 64 %") and "kl 0.0060" in line


def test_kl_spikes_in_the_window_prune():
    mon = PruningMonitor(PruneConfig(enabled=True, kl_max_spikes=3))
    verdicts = [mon.observe(t, kl, 1.4) for t, kl in [(1, 0.03), (2, 0.001), (3, 0.05), (4, 0.021)]]
    assert [v.prune for v in verdicts] == [False, False, False, True]
    assert "KL above 0.02 in 3 updates" in verdicts[-1].reason


def test_spikes_after_the_window_do_not_count():
    mon = PruningMonitor(PruneConfig(enabled=True, kl_max_spikes=2, window_minutes=90))
    assert not mon.observe(10, 0.05, 1.0).prune
    assert not mon.observe(95, 0.05, 1.0).prune
    assert mon.kl_spikes == 1


def test_steadily_rising_entropy_prunes_and_a_dip_resets():
    cfg = PruneConfig(enabled=True, entropy_rise_episodes=5)
    mon = PruningMonitor(cfg)
    out = [mon.observe(i, 0.0, 1.0 + 0.01 * i) for i in range(10)]  # 5 to fill the average, 5 rises
    assert not any(v.prune for v in out[:-1]) and out[-1].prune and "entropy rose" in out[-1].reason
    mon2 = PruningMonitor(cfg)
    values = [1.0 + 0.01 * i for i in range(8)] + [0.5] + [1.1 + 0.01 * i for i in range(4)]
    assert not any(mon2.observe(i, 0.0, h).prune for i, h in enumerate(values))


def test_verdict_is_given_whatever_enabled_says_first_only_once_and_state_round_trips():
    mon = PruningMonitor(PruneConfig(enabled=False, kl_max_spikes=2))
    assert not mon.observe(1, 0.5, 1.0).prune and mon.kl_spikes == 1
    other = PruningMonitor(PruneConfig(enabled=True, kl_max_spikes=2))
    other.load_state_dict(mon.state_dict())
    v = other.observe(2, 0.5, 1.0)
    assert v.prune and v.first
    again = other.observe(3, 0.001, 1.0)
    assert again.prune and not again.first
    assert mon.observe(2, 0.5, 1.0).prune, "disabled: the caller warns instead of stopping"
