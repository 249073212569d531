"""Per-episode training records: grouped log keys, TorchRL loggers, a progress line, the pruning heuristic.

API:

- ``episode_log_items(metrics, update=None, **extra) -> dict``: flat scalars under ``train/*``
  (reward, mae_n, max_overshoot_pct, steps, ...), ``losses/*`` (policy, value, kl, entropy) and
  ``time/*``; ``update`` is a ``learner.UpdateMetrics``; ``extra`` e.g. safety_events=3 -> train/.
- ``make_logger(kind, run_dir, exp_name="metrics")``: TorchRL's ``CSVLogger`` ("csv", default) or
  ``TensorboardLogger`` ("tensorboard", needs the tensorboard package), or None for "none".
- ``log_items(logger, items, step)``: ``log_scalar`` for each finite value.
- ``progress_line(episode, metrics, update=None, extra="")``: one line per episode for the console.
- ``PruningMonitor(prune_cfg)``: the paper's heuristic (Sec. IV-A): within the first
  ``window_minutes`` of training, ``kl_max_spikes`` updates with KL > ``kl_threshold``, or an entropy
  that rises steadily, predict a run that will not converge. ``observe(training_minutes, kl,
  entropy) -> PruneVerdict`` (the verdict whatever ``prune.enabled`` says: the caller stops the run
  only when it is enabled); ``state_dict``/``load_state_dict`` for checkpoints.

"Entropy rises steadily" is made precise here: its 5-update moving average went up at each of the
last ``entropy_rise_episodes`` updates.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sea_agent.config import PruneConfig
from sea_task.reward import EpisodeMetrics

_MA_WINDOW = 5


def episode_log_items(metrics: EpisodeMetrics, update: Any | None = None, **extra: float) -> dict[str, float]:
    """Scalars of one episode (and its update), grouped as ``train/*``, ``losses/*``, ``time/*``."""
    items: dict[str, float] = {
        "train/reward": metrics.reward_sum,
        "train/mae_n": metrics.mae_n,
        "train/rmse_n": metrics.rmse_n,
        "train/max_overshoot_pct": metrics.max_overshoot_pct,
        "train/steps": float(metrics.steps),
    }
    if update is not None:
        items.update({
            "train/entropy": update.entropy,
            "train/approx_kl": update.approx_kl,
            "train/kl": update.kl,
            "train/clip_fraction": update.clip_fraction,
            "train/explained_variance": update.explained_variance,
            "train/lr": update.lr,
            "train/kl_coeff": update.kl_coeff,
            "train/policy_version": float(update.policy_version),
            "train/policy_lag": float(update.policy_lag),
            "losses/policy": update.loss_policy,
            "losses/value": update.loss_value,
            "losses/kl": update.loss_kl,
            "losses/entropy": update.loss_entropy,
            "time/update_s": update.update_time_s,
        })
    for key, value in extra.items():
        name = key if "/" in key else (f"time/{key}" if key.endswith("_s") else f"train/{key}")
        items[name] = float(value)
    return items


def make_logger(kind: str, run_dir: str | Path, exp_name: str = "metrics") -> Any | None:
    """A TorchRL logger writing under ``run_dir`` ("csv", "tensorboard" or "none")."""
    if kind in ("none", ""):
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name=exp_name, log_dir=str(run_dir))
    if kind == "tensorboard":
        try:
            from torchrl.record.loggers.tensorboard import TensorboardLogger

            return TensorboardLogger(exp_name=exp_name, log_dir=str(run_dir))
        except ImportError as exc:
            raise RuntimeError("logger 'tensorboard' needs the tensorboard package; use 'csv'") from exc
    raise ValueError(f"unknown logger {kind!r}: csv, tensorboard or none")


def log_items(logger: Any | None, items: Mapping[str, float], step: int) -> None:
    """Log every finite scalar (a NaN, e.g. no update yet, is left out rather than written)."""
    if logger is None:
        return
    for name, value in items.items():
        if value is not None and math.isfinite(value):
            logger.log_scalar(name, float(value), step=step)


def progress_line(episode: int, metrics: EpisodeMetrics, update: Any | None = None, extra: str = "") -> str:
    """``ep 12 | R -3.41 | MAE 18.2 N | overshoot 64 % | kl 0.0061 | H 1.41 | lr 4.98e-05 | ...``."""
    parts = [f"ep {episode}", f"R {metrics.reward_sum:.2f}", f"MAE {metrics.mae_n:.1f} N",
             f"overshoot {metrics.max_overshoot_pct:.0f} %"]
    if update is not None:
        parts += [f"kl {update.kl:.4f}", f"H {update.entropy:.2f}", f"EV {update.explained_variance:.2f}",
                  f"lr {update.lr:.2e}", f"v{update.policy_version}", f"upd {update.update_time_s:.1f} s"]
    if extra:
        parts.append(extra)
    return " | ".join(parts)


@dataclass(frozen=True)
class PruneVerdict:
    """Whether the heuristic says the run will not converge, and why.

    ``prune`` is the heuristic's verdict whatever ``prune.enabled`` says; the caller stops the run
    only when ``prune.enabled`` is true (else it warns). ``first`` is True on the one update where
    the verdict first became True (warn once).
    """

    prune: bool
    reason: str = ""
    first: bool = False


class PruningMonitor:
    """The paper's early pruning heuristic (see the module docstring)."""

    def __init__(self, cfg: PruneConfig) -> None:
        self.cfg = cfg
        self.kl_spikes = 0
        self.rises = 0
        self.tripped = False
        self._recent: deque[float] = deque(maxlen=_MA_WINDOW)
        self._last_ma: float | None = None

    def observe(self, training_minutes: float, kl: float, entropy: float) -> PruneVerdict:
        """Feed one update's KL and entropy at ``training_minutes`` of training so far."""
        if training_minutes > self.cfg.window_minutes:
            return PruneVerdict(False)  # judged in the first minutes only; later spikes are the paper's plateau
        if math.isfinite(kl) and kl > self.cfg.kl_threshold:
            self.kl_spikes += 1
        if math.isfinite(entropy):
            self._recent.append(entropy)
            if len(self._recent) == _MA_WINDOW:
                ma = sum(self._recent) / _MA_WINDOW
                if self._last_ma is not None:
                    self.rises = self.rises + 1 if ma > self._last_ma else 0
                self._last_ma = ma
        reason = ""
        if self.kl_spikes >= self.cfg.kl_max_spikes:
            reason = (f"KL above {self.cfg.kl_threshold} in {self.kl_spikes} updates within the first "
                      f"{self.cfg.window_minutes:g} min")
        elif self.rises >= self.cfg.entropy_rise_episodes:
            reason = (f"entropy rose for {self.rises} updates in a row within the first "
                      f"{self.cfg.window_minutes:g} min")
        if not reason:
            return PruneVerdict(False)
        first = not self.tripped
        self.tripped = True
        return PruneVerdict(True, reason, first)

    def state_dict(self) -> dict[str, Any]:
        return {"kl_spikes": self.kl_spikes, "rises": self.rises, "recent": list(self._recent),
                "last_ma": self._last_ma, "tripped": self.tripped}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.kl_spikes = int(state["kl_spikes"])
        self.rises = int(state["rises"])
        self._recent = deque(state["recent"], maxlen=_MA_WINDOW)
        self._last_ma = state["last_ma"]
        self.tripped = bool(state.get("tripped", False))
