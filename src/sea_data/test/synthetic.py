"""Synthetic episodes for tests and benchmarks: the messages of one episode as the graph publishes them."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from sea_data.format import (
    EPISODE_TOPIC,
    EVENT_COUNT_FIELDS,
    EVENT_END,
    EVENT_START,
    EVENT_UPDATE,
    KNOWN_TOPICS,
    SUMMARY_FIELDS,
)
from sea_data.recorder import EpisodeRecorder, RecorderConfig
from sea_data.typestore import default_typestore
from sea_task.reward import step_reward
from sea_task.trajectory import trajectory_from_label

CONTROL_PERIOD_NS = 10_000_000  # 100 Hz


def synthetic_episode_messages(
    episode: int, *, trajectory: str = "sine 0.10 Hz", seconds: float = 2.0, run_id: str = "synthetic",
    start_ns: int = 1_000_000_000_000, lag_s: float = 0.2, gain: float = 1.0, noise_n: float = 1.0,
    source: str = "agent", policy_version: int = 0, seed: int = 0, learning: dict[str, float] | None = None,
    safety_states: Sequence[tuple[float, int]] = (), ground_truth: bool = True,
    used_for_learning: bool = True, learning_event: bool = True, typestore: Typestore | None = None,
) -> list[tuple[str, int, Any]]:
    """Messages of one episode as the graph publishes them: (topic, stamp_ns, rosbags message).

    The "plant" is a first-order lag (lag_s) with a gain and Gaussian noise on the force, so
    tracking error is controlled by the arguments. START and END events bracket the ticks;
    the END summary carries the reward and MAE computed from the ticks. The `learning` entries
    (entropy, approx_kl, lr, ...) come, as from the trainer, in an EVENT_UPDATE after END
    (learning_event), or in the END summary itself.

    Args:
        episode: episode index.
        trajectory: "sine F Hz" or "chirp F0-F1 Hz".
        seconds: episode length [s] (100 ticks per second).
        run_id: EpisodeEvent.run_id.
        start_ns: stamp of the first tick [ns].
        lag_s: time constant of the force response [s].
        gain: steady-state force gain.
        noise_n: standard deviation of the force noise [N].
        source: "agent" or "pid": CurrentCommand.source of /agent/current_cmd.
        policy_version: policy version stamped on commands and events.
        seed: seed of the noise, stored in the events.
        learning: extra END summary fields (entropy, approx_kl, lr, clip_fraction, ...).
        safety_states: (time [s], SafetyStatus.STATE_*) transitions to publish on /safety/status.
        ground_truth: include /sea_sim/ground_truth.
        used_for_learning: EpisodeEvent.used_for_learning.
        learning_event: put `learning` into a trailing EVENT_UPDATE instead of the END summary.
        typestore: default: default_typestore().
    """
    store = typestore or default_typestore()
    types = store.types
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    Force, Deriv = types["sea_msgs/msg/ForceStamped"], types["sea_msgs/msg/JointDerivatives"]
    Cmd, Event = types["sea_msgs/msg/CurrentCommand"], types["sea_msgs/msg/EpisodeEvent"]
    Status, Truth = types["sea_msgs/msg/SafetyStatus"], types["sea_msgs/msg/PlantTruth"]
    JointState = types["sensor_msgs/msg/JointState"]

    def header(ns: int) -> Any:
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="sea")

    rng = np.random.default_rng(seed)
    steps = max(2, round(seconds * 100))
    t_s = np.arange(steps) * 0.01
    f_d = trajectory_from_label(trajectory, seconds).force_n(t_s)
    alpha = 0.01 / max(lag_s, 0.01)
    force = np.empty(steps)
    level = 0.0
    for k in range(steps):  # first-order lag of the desired force
        level += alpha * (gain * f_d[k] - level)
        force[k] = level
    force += rng.normal(0.0, noise_n, steps)
    q = force / 2e4  # about 2.5 mrad at 50 N: a stiff spring on a pendulum
    q_dot = np.gradient(q, 0.01)
    q_ddot = np.gradient(q_dot, 0.01)
    current = np.clip(0.02 * (f_d - force), -0.75, 0.75)
    f0_hz = trajectory_from_label(trajectory, seconds).start_frequency_hz
    src = {"agent": 0, "pid": 1}[source]
    stamps = start_ns + np.arange(steps, dtype=np.int64) * CONTROL_PERIOD_NS
    base_seq = 4 * (start_ns // CONTROL_PERIOD_NS % 1_000_000)

    def event(ns: int, kind_: int, **summary: Any) -> Any:
        fields: dict[str, Any] = {name: 0 for name in EVENT_COUNT_FIELDS}
        fields.update({name: 0.0 for name in SUMMARY_FIELDS if name not in EVENT_COUNT_FIELDS})
        # Like the trainer: a START does not know yet whether the episode will be learned from.
        fields.update(end_reason="", policy_version=policy_version,
                      used_for_learning=used_for_learning and kind_ != EVENT_START)
        fields.update(summary)
        return Event(header=header(ns), run_id=run_id, episode=episode, event=kind_, trajectory=trajectory,
                     frequency_hz=f0_hz, seed=seed, **fields)

    first_ns = int(stamps[0]) - 1
    out: list[tuple[str, int, Any]] = [(EPISODE_TOPIC, first_ns, event(first_ns, EVENT_START))]
    status_at = sorted(safety_states)
    for k in range(steps):
        ns, seq = int(stamps[k]), int(base_seq + 4 * k)
        while status_at and status_at[0][0] <= t_s[k]:
            _, state = status_at.pop(0)
            out.append(("/safety/status", ns, Status(
                header=header(ns), state=state, state_name=str(state), mechanism=0, reason="synthetic",
                last_change=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), transitions=0,
                estop_count=0, shutoff_count=0, boundary_count=0, stale_count=0, saturation_count=0,
                clamp_count=0, rearm_count=0, rearm_refused_count=0, motor_enabled=state in (1, 2),
                q_rad=float(q[k]), force_n=float(force[k]))))
        out.append(("/joint_states", ns, JointState(header=header(ns), name=["sea_joint"],
                                                    position=np.array([q[k]]), velocity=np.array([q_dot[k]]),
                                                    effort=np.array([], dtype=np.float64))))
        out.append(("/sea/force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(force[k]))))
        out.append(("/sea/joint_derivatives", ns, Deriv(header=header(ns), llc_seq=seq,
                                                        q_dot_rad_s=float(q_dot[k]),
                                                        q_ddot_rad_s2=float(q_ddot[k]))))
        out.append(("/agent/desired_force", ns, Force(header=header(ns), llc_seq=seq, force_n=float(f_d[k]))))
        cmd = dict(llc_seq=seq, current_a=float(current[k]), requested_a=float(current[k]), limit=0,
                   motor_enable=True, llc_rearm=False, policy_version=policy_version if src == 0 else 0)
        out.append(("/agent/current_cmd", ns, Cmd(header=header(ns), source=src, **cmd)))
        out.append(("/current_cmd", ns, Cmd(header=header(ns), source=2, **cmd)))
        if ground_truth:
            out.append(("/sea_sim/ground_truth", ns, Truth(
                header=header(ns), q_true_rad=float(q[k]), q_dot_true_rad_s=float(q_dot[k]),
                q_measured_rad=float(q[k]), encoder_offset_rad=0.0, force_true_n=float(force[k]),
                motor_pos_rad=0.0, motor_current_a=float(current[k]), commanded_current_a=float(current[k]),
                motor_enabled=True, estop_latched=False, power_switch_on=True, status_flags=0)))
    error = f_d - force
    amplitude = float(np.max(np.abs(f_d)))
    end_ns = int(stamps[-1]) + 1
    summary = {"steps": steps, "episode_reward": float(np.sum(step_reward(f_d, force))),
               "mae_n": float(np.mean(np.abs(error))),
               "max_overshoot_pct": float(max(0.0, (np.max(np.abs(force)) - amplitude) / amplitude * 100)),
               "end_reason": "truncated", "sim_time_s": steps * 0.01, "wall_time_s": steps * 0.01,
               "safety_events": sum(1 for _, s in safety_states if s not in (0, 1)),
               **({} if learning_event else learning or {})}
    out.append((EPISODE_TOPIC, end_ns, event(end_ns, EVENT_END, **summary)))
    if learning_event and learning:
        out.append((EPISODE_TOPIC, end_ns + 1, event(end_ns + 1, EVENT_UPDATE, **learning)))
    return out


def record(bags: Path, episodes: list[list[tuple[str, int, Any]]]) -> None:
    """Feed message streams through the recorder's bag logic, as the node would."""
    store = default_typestore()
    recorder = EpisodeRecorder(RecorderConfig(bags_dir=bags, topics=dict(KNOWN_TOPICS), min_free_mb=0.0,
                                              base_metadata={"config_hash": "h", "git_revision": "r"}))
    recorder.start()
    for messages in episodes:
        for topic, _, msg in messages:
            recorder.put(topic, bytes(store.serialize_cdr(msg, msg.__msgtype__)), 0)
    recorder.stop(60)
