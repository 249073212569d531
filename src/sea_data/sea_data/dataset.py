"""Episode bags -> per-tick numpy arrays (RecordedEpisode) and TensorDicts for offline re-evaluation."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sea_common import topics
from sea_data.bags import (
    EPISODE_TOPIC,
    EVENT_ABORT,
    EVENT_END,
    EVENT_START,
    BagError,
    BagInfo,
    bag_info,
    find_bag_dirs,
    read_messages,
)
from sea_task.reward import REWARD_DIVISOR, step_reward

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore
    from tensordict import TensorDict

# Observation layout (spec: q, q_dot, q_ddot, F measured, F_d desired).
OBS_KEYS = ("q_rad", "q_dot_rad_s", "q_ddot_rad_s2", "force_n", "desired_force_n")
SOURCE_NAMES = {0: "AGENT", 1: "PID", 2: "SAFETY", 3: "DRIVER", 4: "SCRIPT"}
TICK_TOPICS = (topics.JOINT_STATES.name, topics.FORCE.name, topics.JOINT_DERIVATIVES.name, topics.DESIRED_FORCE.name,
               topics.AGENT_COMMAND.name, topics.MOTOR_COMMAND.name)
EVENT_FIELDS = (
    "run_id", "episode", "event", "end_reason", "trajectory", "frequency_hz", "seed", "policy_version",
    "used_for_learning", "steps", "episode_reward", "mae_n", "max_overshoot_pct", "entropy", "approx_kl",
    "clip_fraction", "explained_variance", "lr", "loss_policy", "loss_value", "kl_coeff", "safety_events",
    "overridden_steps", "wall_time_s", "sim_time_s",
)


class DatasetError(BagError):
    """Bags cannot be turned into a dataset; the message says which and why."""


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class RecordedEpisode:
    """One bag's data as arrays, one row per control tick (the driver's force samples).

    ticks: stamp_ns, llc_seq and OBS_KEYS from the sensor topics, then action_a (the
    agent's or PID's command for that tick), applied_a and limit (what sea_safety let
    through), source (CurrentCommand.SOURCE_* of /agent/current_cmd). Missing parts are
    NaN (floats) or -1 (integers). safety: stamp_ns, state of each /safety/status.
    """

    path: Path
    info: BagInfo
    events: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    ticks: dict[str, np.ndarray] = field(default_factory=dict)
    safety: dict[str, np.ndarray] = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def start(self) -> dict[str, Any] | None:
        """Fields of the START event, if the bag has one."""
        return next((e for _, e in self.events if e["event"] == EVENT_START), None)

    @property
    def end(self) -> dict[str, Any] | None:
        """Fields of the END (or ABORT) event: the episode's summary."""
        return next((e for _, e in reversed(self.events) if e["event"] in (EVENT_END, EVENT_ABORT)), None)

    @property
    def episode(self) -> int | None:
        """Episode index (from the events, else from the metadata)."""
        first = self.start or self.end
        return int(first["episode"]) if first else self.info.episode

    @property
    def trajectory(self) -> str:
        """EpisodeEvent.trajectory, e.g. "sine 0.10 Hz" ("" if unknown)."""
        first = self.start or self.end
        return str(first["trajectory"]) if first else self.info.custom_data.get("trajectory", "")

    @property
    def frequency_hz(self) -> float:
        """Trajectory frequency [Hz] (start frequency of a chirp); NaN if unknown."""
        first = self.start or self.end
        if first:
            return float(first["frequency_hz"])
        return float(self.info.custom_data.get("frequency_hz", "nan"))

    @property
    def source(self) -> str:
        """Who commanded this episode: "AGENT", "PID", ... (most frequent /agent/current_cmd source)."""
        src = self.ticks.get("source")
        if src is None or not np.any(src >= 0):
            return ""
        values, counts = np.unique(src[src >= 0], return_counts=True)
        return SOURCE_NAMES.get(int(values[np.argmax(counts)]), str(values[np.argmax(counts)]))

    @property
    def n_ticks(self) -> int:
        """Control ticks in the bag."""
        return len(self.ticks.get("stamp_ns", ()))

    def t_s(self) -> np.ndarray:
        """Time of each tick since the first [s]."""
        stamps = self.ticks["stamp_ns"]
        return (stamps - stamps[0]) / 1e9 if len(stamps) else np.zeros(0)

    def reward(self) -> np.ndarray:
        """Per-tick reward -(F_d - F)^2 / D (NaN where a part is missing)."""
        return step_reward(self.ticks["desired_force_n"], self.ticks["force_n"], REWARD_DIVISOR)


def _event_dict(msg: Any) -> dict[str, Any]:
    out = {name: getattr(msg, name) for name in EVENT_FIELDS}
    out["stamp_ns"] = _stamp_ns(msg.header)
    return out


def _align(base: np.ndarray, keys: np.ndarray, values: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """values at the positions where keys equal base (exact match; the last of duplicates wins)."""
    out = np.full(len(base), fill, dtype=np.float64)
    if len(keys) == 0 or len(base) == 0:
        return out
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    # The last of equal keys: search right and step back one.
    idx = np.searchsorted(sorted_keys, base, side="right") - 1
    ok = (idx >= 0) & (sorted_keys[np.clip(idx, 0, None)] == base)
    out[ok] = values[order[idx[ok]]]
    return out


def _align_latest(base: np.ndarray, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """values of the newest key at or before each base key (NaN before the first)."""
    out = np.full(len(base), np.nan)
    if len(keys) == 0:
        return out
    order = np.argsort(keys, kind="stable")
    idx = np.searchsorted(keys[order], base, side="right") - 1
    ok = idx >= 0
    out[ok] = values[order[idx[ok]]]
    return out


def _key_of(seqs: np.ndarray, stamps: np.ndarray) -> tuple[str, np.ndarray]:
    # llc_seq identifies a tick (architecture: every message of tick k carries llc_seq = k);
    # messages not from the LLC carry 0, and are matched by stamp instead.
    if len(seqs) and np.all(seqs > 0):
        return "seq", seqs
    return "stamp", stamps


def load_episode(path: Path | str, typestore: Typestore | None = None) -> RecordedEpisode:
    """Read one bag into an RecordedEpisode.

    Raises:
        BagError: the bag is incomplete or unreadable.
    """
    path = Path(path)
    info = bag_info(path)
    if not info.complete:
        raise BagError(f"{path}: {info.problem}")
    cols, events = _read_columns(path, typestore)
    data = RecordedEpisode(path=path, info=info, events=events)
    ticks = _TickAligner(cols[topics.FORCE.name]).ticks(cols)
    data.ticks = ticks
    data.safety = _safety_arrays(cols[topics.SAFETY_STATUS.name])
    truth = cols[topics.GROUND_TRUTH.name]
    if truth:
        data.truth = _truth_arrays(truth, ticks["stamp_ns"])
    return data


def _read_columns(path: Path, typestore: Typestore | None) -> tuple[dict[str, list[Any]], list[tuple[int, dict]]]:
    """The bag's messages per topic (the tick topics, safety status, ground truth) and its episode events."""
    cols: dict[str, list[Any]] = {t: [] for t in (*TICK_TOPICS, topics.SAFETY_STATUS.name, topics.GROUND_TRUTH.name)}
    events: list[tuple[int, dict[str, Any]]] = []
    for topic, stamp, msg in read_messages(path, [*cols, EPISODE_TOPIC], typestore):
        if topic == EPISODE_TOPIC:
            events.append((stamp, _event_dict(msg)))
        else:
            cols[topic].append(msg)
    return cols, events


class _TickAligner:
    """The control ticks (the driver's force samples, by stamp) and how other topics' messages map onto them."""

    def __init__(self, force: Sequence[Any]) -> None:
        stamps = np.array([_stamp_ns(m.header) for m in force], dtype=np.int64)
        seqs = np.array([m.llc_seq for m in force], dtype=np.int64)
        self.order = np.argsort(stamps, kind="stable")
        self.stamps, self.seqs = stamps[self.order], seqs[self.order]
        self.force_n = np.array([m.force_n for m in force], dtype=np.float64)[self.order]
        self.base_kind, _ = _key_of(self.seqs, self.stamps)

    def align(self, msgs: Sequence[Any], getter: Any, latest_ok: bool = False) -> np.ndarray:
        """getter(message) per tick: matched by llc_seq where both sides have one, else by stamp (NaN: none)."""
        stamps = self.stamps
        if not msgs:
            return np.full(len(stamps), np.nan)
        m_stamps = np.array([_stamp_ns(m.header) for m in msgs], dtype=np.int64)
        m_seqs = np.array([getattr(m, "llc_seq", 0) for m in msgs], dtype=np.int64)
        values = np.array([getter(m) for m in msgs], dtype=np.float64)
        kind, keys = _key_of(m_seqs, m_stamps)
        if kind == self.base_kind == "seq":
            out = _align(self.seqs, keys, values)
        else:
            out = _align(stamps, m_stamps, values)
        if latest_ok and np.mean(np.isnan(out)) > 0.5:
            # A producer that stamps with its own clock: take its newest value at each tick.
            out = _align_latest(stamps, m_stamps, values)
        return out

    def ticks(self, cols: dict[str, list[Any]]) -> dict[str, np.ndarray]:
        """RecordedEpisode.ticks: the sensor columns, the commands, and what sea_safety let through."""
        stamps, align = self.stamps, self.align
        ticks: dict[str, np.ndarray] = {"stamp_ns": stamps, "llc_seq": self.seqs, "force_n": self.force_n}
        joints = cols[topics.JOINT_STATES.name]
        j_stamps = np.array([_stamp_ns(m.header) for m in joints], dtype=np.int64)
        q = np.array([m.position[0] if len(m.position) else np.nan for m in joints], dtype=np.float64)
        ticks["q_rad"] = _align(stamps, j_stamps, q)
        ticks["q_dot_rad_s"] = align(cols[topics.JOINT_DERIVATIVES.name], lambda m: m.q_dot_rad_s)
        ticks["q_ddot_rad_s2"] = align(cols[topics.JOINT_DERIVATIVES.name], lambda m: m.q_ddot_rad_s2)
        ticks["desired_force_n"] = align(cols[topics.DESIRED_FORCE.name], lambda m: m.force_n, latest_ok=True)
        agent = cols[topics.AGENT_COMMAND.name]
        ticks["action_a"] = align(agent, lambda m: m.current_a)
        ticks["source"] = np.nan_to_num(align(agent, lambda m: m.source), nan=-1).astype(np.int64)
        applied = cols[topics.MOTOR_COMMAND.name]
        ticks["applied_a"] = align(applied, lambda m: m.current_a)
        ticks["limit"] = np.nan_to_num(align(applied, lambda m: m.limit), nan=-1).astype(np.int64)
        policy = align(agent, lambda m: m.policy_version)
        ticks["policy_version"] = np.nan_to_num(policy, nan=-1).astype(np.int64)
        return ticks


def _safety_arrays(status: Sequence[Any]) -> dict[str, np.ndarray]:
    """RecordedEpisode.safety: one row per /safety/status message."""
    safety = {
        "stamp_ns": np.array([_stamp_ns(m.header) for m in status], dtype=np.int64),
        "state": np.array([m.state for m in status], dtype=np.int64),
        "mechanism": np.array([m.mechanism for m in status], dtype=np.int64),
    }
    safety["reason"] = np.array([m.reason for m in status], dtype=object)
    return safety


def _truth_arrays(truth: Sequence[Any], stamps: np.ndarray) -> dict[str, np.ndarray]:
    """RecordedEpisode.truth: the simulator's ground truth at each tick (matched by stamp)."""
    t_stamps = np.array([_stamp_ns(m.header) for m in truth], dtype=np.int64)
    return {
        "force_true_n": _align(stamps, t_stamps, np.array([m.force_true_n for m in truth])),
        "encoder_offset_rad": _align(stamps, t_stamps, np.array([m.encoder_offset_rad for m in truth])),
        "motor_current_a": _align(stamps, t_stamps, np.array([m.motor_current_a for m in truth])),
    }


def summary_of(info: BagInfo) -> dict[str, Any]:
    """The END summary the recorder stored in the bag's metadata ({} if none)."""
    try:
        return dict(json.loads(info.custom_data.get("summary", "{}")))
    except json.JSONDecodeError:
        return {}


def episode_bags(paths: Sequence[Path | str], *, include_incomplete_episodes: bool = True) -> list[BagInfo]:
    """Closed episode bags under paths (run folders, bag folders), in episode order.

    Args:
        paths: run folders, bags folders or bag folders.
        include_incomplete_episodes: keep bags closed without an END (recorder stopped, next START).
    """
    infos = [bag_info(p) for p in find_bag_dirs(paths)]
    out = [i for i in infos if i.complete and i.kind in ("episode", "")]
    if not include_incomplete_episodes:
        out = [i for i in out if i.custom_data.get("complete", "true") == "true"]
    return out


def episode_to_tensordict(ep: RecordedEpisode) -> TensorDict:
    """One episode as a TensorDict with batch size [ticks] (TorchRL's layout of a rollout).

    Keys: "observation" [T, 5] (OBS_KEYS), "action" [T, 1] (commanded current [A]),
    "applied_current_a" [T, 1], "reward" [T, 1] (-(F_d - F)^2 / D of the tick's own
    observation; sums to the episode reward), ("next", "observation"|"reward"|"done"|
    "terminated"|"truncated"), "valid" [T] (every part present), "episode", "llc_seq",
    "stamp_ns", "policy_version", "source", "limit" [T] (int64).
    """
    import torch
    from tensordict import TensorDict

    n = ep.n_ticks
    obs = np.stack([ep.ticks[k] for k in OBS_KEYS], axis=-1) if n else np.zeros((0, len(OBS_KEYS)))
    action = ep.ticks["action_a"][:, None] if n else np.zeros((0, 1))
    reward = ep.reward()[:, None] if n else np.zeros((0, 1))
    valid = ~(np.isnan(obs).any(axis=-1) | np.isnan(action[:, 0]))
    end = ep.end or {}
    done = np.zeros((n, 1), dtype=bool)
    if n:
        done[-1] = True
    terminated = done & (end.get("end_reason") == "terminated")
    next_obs = np.concatenate([obs[1:], obs[-1:]]) if n else obs
    next_reward = np.concatenate([reward[1:], reward[-1:]]) if n else reward
    episode = ep.episode if ep.episode is not None else -1

    def f32(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32)

    def i64(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.int64)

    return TensorDict(
        {
            "observation": f32(obs),
            "action": f32(action),
            "applied_current_a": f32(ep.ticks["applied_a"][:, None] if n else np.zeros((0, 1))),
            "reward": f32(reward),
            "valid": torch.as_tensor(valid),
            "episode": i64(np.full(n, episode)),
            "llc_seq": i64(ep.ticks["llc_seq"]),
            "stamp_ns": i64(ep.ticks["stamp_ns"]),
            "policy_version": i64(ep.ticks["policy_version"]),
            "source": i64(ep.ticks["source"]),
            "limit": i64(ep.ticks["limit"]),
            "next": {
                "observation": f32(next_obs),
                "reward": f32(next_reward),
                "done": torch.as_tensor(done),
                "terminated": torch.as_tensor(terminated),
                "truncated": torch.as_tensor(done & ~terminated),
            },
        },
        batch_size=[n],
    )


def load_tensordict(paths: Sequence[Path | str] | Path | str, *, episodes: Iterable[int] | None = None,
                    typestore: Typestore | None = None) -> TensorDict:
    """Episode bags (a run folder, bags folders, bag folders) -> one TensorDict of all their ticks.

    Episodes are concatenated in episode order along the batch dimension; the "episode" key
    tells them apart and ("next", "done") marks each one's last tick.

    Args:
        paths: where the bags are.
        episodes: only these episode indices (default: all closed episode bags).
        typestore: fallback types for bags without embedded definitions.

    Raises:
        DatasetError: no episode bag found.
    """
    import torch

    if isinstance(paths, str | Path):
        paths = [paths]
    wanted = set(episodes) if episodes is not None else None
    parts = []
    for info in episode_bags(paths):
        if wanted is not None and info.episode not in wanted:
            continue
        parts.append(episode_to_tensordict(load_episode(info.path, typestore)))
    if not parts:
        raise DatasetError(f"no episode bags in {', '.join(str(p) for p in paths)}"
                           + (f" for episodes {sorted(wanted)}" if wanted is not None else ""))
    return torch.cat(parts, dim=0)
