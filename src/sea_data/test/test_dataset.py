"""Bags -> per-tick arrays and TensorDicts: alignment by llc_seq/stamp, rewards, episode boundaries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from synthetic import synthetic_episode_messages

from sea_data.bags import EPISODE_TOPIC, EpisodeBagWriter
from sea_data.dataset import (
    OBS_KEYS,
    DatasetError,
    _align,
    episode_bags,
    episode_to_tensordict,
    load_episode,
    load_tensordict,
)


def write_bag(path: Path, messages: list[tuple[str, int, object]], **custom: str) -> Path:
    with EpisodeBagWriter(path, custom_data={"kind": "episode", **custom}) as writer:
        for topic, stamp, msg in messages:
            writer.write(topic, stamp, msg)
    return path


def column(messages: list[tuple[str, int, object]], topic: str, getter: object) -> np.ndarray:
    return np.array([getter(m) for t, _, m in messages if t == topic])  # type: ignore[operator]


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, int, object]]]:
    msgs = synthetic_episode_messages(3, trajectory="sine 0.20 Hz", seconds=2.0, seed=5, source="pid",
                                      safety_states=[(0.0, 1), (1.0, 2), (1.2, 1)])
    return write_bag(tmp_path_factory.mktemp("ds") / "episode_00003", msgs), msgs


def test_ticks_are_the_published_values(episode: tuple[Path, list[tuple[str, int, object]]]) -> None:
    path, msgs = episode
    ep = load_episode(path)
    assert ep.n_ticks == 200 and ep.episode == 3 and ep.source == "PID"
    assert ep.trajectory == "sine 0.20 Hz" and ep.frequency_hz == pytest.approx(0.2)
    assert np.array_equal(ep.ticks["force_n"], column(msgs, "/sea/force", lambda m: m.force_n))
    assert np.array_equal(ep.ticks["q_rad"], column(msgs, "/joint_states", lambda m: m.position[0]))
    assert np.array_equal(ep.ticks["q_ddot_rad_s2"],
                          column(msgs, "/sea/joint_derivatives", lambda m: m.q_ddot_rad_s2))
    assert np.array_equal(ep.ticks["desired_force_n"],
                          column(msgs, "/agent/desired_force", lambda m: m.force_n))
    assert np.array_equal(ep.ticks["action_a"], column(msgs, "/agent/current_cmd", lambda m: m.current_a))
    assert np.array_equal(ep.ticks["applied_a"], column(msgs, "/current_cmd", lambda m: m.current_a))
    assert np.all(np.diff(ep.ticks["stamp_ns"]) == 10_000_000)
    assert list(ep.safety["state"]) == [1, 2, 1]
    assert ep.end is not None and ep.end["episode_reward"] == pytest.approx(float(np.sum(ep.reward())))
    assert "force_true_n" in ep.truth


def test_missing_messages_leave_gaps_not_shifts(tmp_path: Path) -> None:
    msgs = synthetic_episode_messages(0, seconds=1.0)
    derivs = [i for i, (t, _, _) in enumerate(msgs) if t == "/sea/joint_derivatives"]
    dropped = set(derivs[10:13])  # three ticks of derivatives lost
    ep = load_episode(write_bag(tmp_path / "b", [m for i, m in enumerate(msgs) if i not in dropped]))
    gaps = np.flatnonzero(np.isnan(ep.ticks["q_dot_rad_s"]))
    assert list(gaps) == [10, 11, 12]
    expected = column(msgs, "/sea/joint_derivatives", lambda m: m.q_dot_rad_s)
    ok = ~np.isnan(ep.ticks["q_dot_rad_s"])
    assert np.array_equal(ep.ticks["q_dot_rad_s"][ok], np.delete(expected, [10, 11, 12]))
    td = episode_to_tensordict(ep)
    assert td["valid"].sum().item() == 97 and not td["valid"][10:13].any()


def test_desired_force_on_another_clock_takes_the_latest_value(tmp_path: Path) -> None:
    msgs = synthetic_episode_messages(0, seconds=0.5)
    shifted = []
    for topic, stamp, msg in msgs:
        if topic == "/agent/desired_force":
            msg.llc_seq = 0  # not tied to an LLC sample
            ns = stamp + 3_000_000  # stamped 3 ms after the tick
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        shifted.append((topic, stamp, msg))
    ep = load_episode(write_bag(tmp_path / "b", shifted))
    expected = column(msgs, "/agent/desired_force", lambda m: m.force_n)
    assert np.isnan(ep.ticks["desired_force_n"][0])  # nothing yet at the first tick
    assert np.array_equal(ep.ticks["desired_force_n"][1:], expected[:-1])


def test_tensordict_layout(episode: tuple[Path, list[tuple[str, int, object]]]) -> None:
    path, msgs = episode
    td = episode_to_tensordict(load_episode(path))
    assert td.batch_size == torch.Size([200])
    assert td["observation"].shape == (200, len(OBS_KEYS)) and td["observation"].dtype == torch.float32
    assert td["action"].shape == (200, 1)
    forces = torch.tensor(column(msgs, "/sea/force", lambda m: m.force_n), dtype=torch.float32)
    assert torch.equal(td["observation"][:, OBS_KEYS.index("force_n")], forces)
    assert torch.equal(td["next", "observation"][:-1], td["observation"][1:])
    assert td["next", "done"].sum().item() == 1 and td["next", "done"][-1].item()
    assert td["next", "truncated"][-1].item() and not td["next", "terminated"].any()
    end = next(m for t, _, m in msgs if t == EPISODE_TOPIC and m.event == 1)
    assert td["reward"].sum().item() == pytest.approx(end.episode_reward, rel=1e-5)
    assert (td["source"] == 1).all() and (td["episode"] == 3).all()


def test_load_tensordict_of_a_run(tmp_path: Path) -> None:
    bags = tmp_path / "run" / "bags"
    for k, seconds in enumerate((0.5, 0.3, 0.2)):
        write_bag(bags / f"episode_{k:05d}", synthetic_episode_messages(
            k, seconds=seconds, start_ns=(k + 1) * 10**12), episode=str(k))
    # An unclosed bag (recorder killed) is left out, not an error.
    broken = EpisodeBagWriter(bags / "episode_00003")
    broken.open()
    td = load_tensordict(tmp_path / "run")
    assert td.batch_size == torch.Size([100])
    assert torch.bincount(td["episode"]).tolist() == [50, 30, 20]
    assert td["next", "done"].sum().item() == 3
    only = load_tensordict([bags], episodes=[1])
    assert only.batch_size == torch.Size([30]) and (only["episode"] == 1).all()
    assert [i.episode for i in episode_bags([tmp_path / "run"])] == [0, 1, 2]
    with pytest.raises(DatasetError, match="episodes \\[7\\]"):
        load_tensordict(tmp_path / "run", episodes=[7])
    broken.abort()


def test_no_bags_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no episode bags"):
        load_tensordict(tmp_path)


@given(base=st.lists(st.integers(0, 50), max_size=30),
       pairs=st.lists(st.tuples(st.integers(0, 50), st.floats(-1e3, 1e3)), max_size=30))
def test_align_matches_a_dict_lookup(base: list[int], pairs: list[tuple[int, float]]) -> None:
    keys = np.array([k for k, _ in pairs], dtype=np.int64)
    values = np.array([v for _, v in pairs], dtype=np.float64)
    got = _align(np.array(base, dtype=np.int64), keys, values)
    lookup = dict(pairs)  # the last of duplicate keys wins
    expected = np.array([lookup.get(b, np.nan) for b in base])
    assert np.array_equal(got, expected, equal_nan=True)
