"""Fine-tuning: a learner starts from a pretrained study run instead of from scratch (plain Python, no ROS).

- ``FineTune(run_dir, lr=None, obs_stats="keep", critic_warmup_updates=1)``: where from and how.
- ``is_pretrained_run(path)``; ``read_run(run_dir) -> PretrainedRun``: a study run's latest checkpoint
  (``DIR/<variant>-s<seed>/``, ``checkpoints/state.pt``) with the run's agent config; ``FineTuneError``
  names what is wrong.
- ``fine_tune_config(cfg, run, ft) -> AgentConfig``: the run's own config (networks, formulation, PPO)
  with this run's seed and episode length, and ``ft.lr`` as a constant learning rate when given.
- ``fine_tune_state(learner_state, ft)`` / ``prepare_state(run, ft)``: the learner state a fine-tuning run
  starts from (what the graph's trainer sends its learner process).
- ``init_learner(learner, run, ft)``: the run's policy and critic weights and observation statistics;
  ``obs_stats="restart"`` keeps the statistics' mean and spread but lets them weigh as at most
  ``obs_weight_steps`` steps (one 60 s episode), so the new plant's first episodes move them quickly
  and without a jump; the first ``critic_warmup_updates`` updates train the critic only
  (``Learner.critic_warmup_left``).
  The optimiser, KL coefficient and schedule start fresh.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sea_agent.config import AgentConfig, from_ros_parameters
from sea_agent.ppo.learner import Learner, LearnerError

OBS_STATS = ("keep", "restart")


class FineTuneError(ValueError):
    """An unusable pretrained run or fine-tuning option; the message names it."""


@dataclass(frozen=True)
class FineTune:
    """How to start from a pretrained run (see the module docstring)."""

    run_dir: Path
    lr: float | None = None  # constant learning rate of the fine-tuning; None: the run's own schedule
    obs_stats: str = "keep"
    critic_warmup_updates: int = 1
    obs_weight_steps: int = 6000  # obs_stats="restart": the statistics weigh as this many steps at most

    def __post_init__(self) -> None:
        if self.obs_stats not in OBS_STATS:
            raise FineTuneError(f"obs_stats: {self.obs_stats!r} is not one of {', '.join(OBS_STATS)}")
        if self.lr is not None and not (0.0 < self.lr < 1.0):
            raise FineTuneError(f"lr: must be in (0, 1), got {self.lr}")
        if not 0 <= self.critic_warmup_updates <= 1000:
            raise FineTuneError(f"critic_warmup_updates: must be in [0, 1000], got {self.critic_warmup_updates}")
        if self.obs_weight_steps < 2:
            raise FineTuneError(f"obs_weight_steps: must be >= 2, got {self.obs_weight_steps}")


@dataclass(frozen=True)
class PretrainedRun:
    """A study run's latest learner state and the config it trained with."""

    run_dir: Path
    cfg: AgentConfig
    learner: dict[str, Any]  # Learner.state_dict()
    obs_norm: dict[str, torch.Tensor]
    episodes_done: int


def is_pretrained_run(path: Path) -> bool:
    """A study run folder (DIR/<variant>-s<seed>/ of ``sea_lab experiment``), not a trainer run or a file."""
    return (path / "checkpoints" / "state.pt").is_file() and (path.parent / "study.yaml").is_file()


def read_run(run_dir: Path) -> PretrainedRun:
    """The latest checkpoint of a study run folder; FineTuneError naming the folder and the problem."""
    import yaml

    from sea_agent.moved import torch_load

    state_path = run_dir / "checkpoints" / "state.pt"
    config_path = run_dir / "config.yaml"
    if not state_path.is_file() or not config_path.is_file():
        raise FineTuneError(f"{run_dir}: not a study run with a checkpoint (needs config.yaml and "
                            "checkpoints/state.pt: a run folder of `ros2 run sea_lab experiment`)")
    try:
        record = yaml.safe_load(config_path.read_text())
        (node,) = record["agent"].values()  # {trainer: {ros__parameters: {...}}}, as the experiment writes it
        cfg = from_ros_parameters(node["ros__parameters"])
        state = torch_load(state_path)
        run = state["run"]
        return PretrainedRun(run_dir, cfg, run["learner"], run["obs_norm"], int(state["episodes_done"]))
    except (OSError, KeyError, TypeError, ValueError, RuntimeError, EOFError) as exc:
        raise FineTuneError(f"{run_dir}: unreadable pretrained run ({type(exc).__name__}: {exc})") from exc


def fine_tune_config(cfg: AgentConfig, run: PretrainedRun, ft: FineTune) -> AgentConfig:
    """The pretrained run's config with ``cfg``'s seed and episode length, and the fine-tuning lr."""
    f = cfg.formulation
    out = run.cfg.replace(formulation={"seed": f.seed, "episode_seconds": f.episode_seconds})
    if ft.lr is not None:
        out = out.replace(ppo={"lr_start": ft.lr, "lr_mid": ft.lr, "lr_end": ft.lr, "lr_decay_start_episode": 0})
    return out


def fine_tune_state(learner_state: dict[str, Any], ft: FineTune) -> dict[str, Any]:
    """A learner state (``Learner.state_dict()``: a study run's or a trainer checkpoint's) made the start of
    a fine-tuning run, for ``Learner.load_state_dict(..., weights_only=True)``: its networks and observation
    statistics (their counts restarted with ``obs_stats="restart"``) and ``critic_warmup_left``. The graph's
    trainer sends it to its learner process as it is."""
    state = dict(learner_state)
    if ft.obs_stats == "restart":
        for net in ("policy", "value"):
            weights = dict(state[net])
            count = float(weights["obs_norm.count"])
            if count > ft.obs_weight_steps:  # the same mean and variance, fewer steps behind them
                keep = ft.obs_weight_steps / count
                weights["obs_norm.count"] = torch.full_like(weights["obs_norm.count"], ft.obs_weight_steps)
                weights["obs_norm.m2"] = weights["obs_norm.m2"] * keep
            state[net] = weights
    state["critic_warmup_left"] = ft.critic_warmup_updates
    return state


def prepare_state(run: PretrainedRun, ft: FineTune) -> dict[str, Any]:
    """``fine_tune_state`` of a pretrained study run's learner."""
    return fine_tune_state(run.learner, ft)


def init_learner(learner: Learner, run: PretrainedRun, ft: FineTune) -> None:
    """Load the pretrained weights and statistics into a fresh learner (see the module docstring)."""
    try:
        learner.load_state_dict(prepare_state(run, ft), weights_only=True)
    except (LearnerError, RuntimeError) as exc:
        raise FineTuneError(f"{run.run_dir}: its networks do not fit this config ({exc})") from exc
