"""export: a run's episode bags as a Minari dataset, step for step; what is left out and why; bad input."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from synthetic import record, synthetic_episode_messages

from sea_common.provenance import config_hash
from sea_data.bags import EPISODE_TOPIC, EVENT_ABORT, EVENT_END, EpisodeBagWriter, read_messages
from sea_data.export import check_dataset_id, default_dataset_id, main, read_run

RUN_ID = "run-7"
DATASET_ID = f"sea/{RUN_ID}-v0"
LIMIT_A = 0.75
# Not the paper's 1e6: a reward computed with the default divisor, not the run's, fails the test.
DIVISOR = 4e6
AGENT = {"trainer": {"ros__parameters": {
    "formulation.control_rate_hz": 100.0, "formulation.episode_seconds": 0.3, "formulation.force_amplitude_n": 50.0,
    "formulation.reward_divisor": DIVISOR, "formulation.current_limit_a": LIMIT_A, "formulation.seed": 0,
    "ppo.preset": "paper"}}}
SATURATED_TICKS = range(5, 10)  # episode 0: sea_safety clipped the agent's command on these ticks
BOUNDARY_TICK = 12  # episode 0: the restoring current replaced it
LOST_COMMAND_TICK = 20  # episode 0: its /agent/current_cmd never reached the recorder
DEFAULT_KEPT = ["episode_00000", "episode_00001", "episode_00002_1", "episode_00004"]
ALL_BAGS = ["episode_00000", "episode_00001", "episode_00002", "episode_00002_1", "episode_00003", "episode_00004",
            "episode_00005"]
Messages = list[tuple[str, int, Any]]


def with_end(messages: Messages, **fields: Any) -> Messages:
    """The episode with its END event changed (an e-stop, an ABORT)."""
    topic, stamp, end = messages[-1]
    assert topic == EPISODE_TOPIC and end.event == EVENT_END
    return [*messages[:-1], (topic, stamp, dataclasses.replace(end, **fields))]


def with_safety_acting(messages: Messages) -> Messages:
    """Episode 0 with sea_safety saturating, then replacing, the command on some ticks; one command lost."""
    out: Messages = []
    tick = {"/current_cmd": -1, "/agent/current_cmd": -1}
    for topic, stamp, msg in messages:
        if topic in tick:
            tick[topic] += 1
            k = tick[topic]
            if topic == "/agent/current_cmd" and k == LOST_COMMAND_TICK:
                continue
            if topic == "/current_cmd" and k in SATURATED_TICKS:
                msg = dataclasses.replace(msg, limit=1, current_a=float(np.clip(msg.current_a, -0.05, 0.05)))
            elif topic == "/current_cmd" and k == BOUNDARY_TICK:
                msg = dataclasses.replace(msg, limit=2, current_a=0.3)
        out.append((topic, stamp, msg))
    return out


def episode(index: int, slot: int, seconds: float = 0.3) -> Messages:
    """The messages of episode `index`, the slot-th of the run (10 s apart)."""
    return synthetic_episode_messages(index, seconds=seconds, run_id=RUN_ID, start_ns=10**12 + slot * 10**10,
                                      seed=slot, policy_version=slot)


def killed_episode() -> Messages:
    """What the killed recorder had written of episode 5: everything but the END."""
    return episode(5, 6)[:-1]


def write_config(run: Path) -> None:
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.yaml").write_text(yaml.safe_dump(
        {"agent": AGENT, "parameters": {}, "options": {}, "git_revision": "0123abcd",
         "started_utc": "2026-12-24T10:00:00+00:00"}, sort_keys=False))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A trainer run: a normal episode with safety acting, an e-stop, a shutoff ABORT and its retry, an
    episode cut without END, a normal one, and a bag the recorder never closed."""
    run = tmp_path_factory.mktemp("export") / RUN_ID
    write_config(run)
    streams = [
        with_safety_acting(episode(0, 0, seconds=0.4)),
        with_end(episode(1, 1), end_reason="terminated: ESTOP: |F| > 1700 N"),
        with_end(episode(2, 2), event=EVENT_ABORT, end_reason="aborted: SHUTOFF: remote shutoff",
                 used_for_learning=False),
        episode(2, 3),  # the aborted episode again, under its index
        episode(3, 4)[:-1],  # no END: closed when the next episode starts
        episode(4, 5),
    ]
    record(run / "bags", streams)
    # The recorder was killed while recording episode 5: whole chunks on disk, no summary.
    killed = EpisodeBagWriter(run / "bags" / "episode_00005", custom_data={
        "kind": "episode", "run_id": RUN_ID, "episode": "5", "trajectory": "sine 0.10 Hz", "complete": "false"})
    killed.open()
    for topic, stamp, msg in killed_episode():
        killed.write(topic, stamp, msg)
    killed.flush()
    killed.abort()
    return run


def export(run: Path, out: Path, *extra: str) -> None:
    assert main([str(run), "--format", "minari", "--out", str(out), *extra]) == 0


def load(out: Path, monkeypatch: pytest.MonkeyPatch, dataset_id: str = DATASET_ID) -> Any:
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    return minari.load_dataset(dataset_id)


@pytest.fixture(scope="module")
def default_export(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("datasets")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        export(run_dir, out)
    return out, stdout.getvalue()


def expected(messages: Iterable[tuple[str, int, Any]]) -> dict[str, np.ndarray]:
    """An episode's ticks from its messages, joined by llc_seq (and stamp for /joint_states)."""
    by_topic: dict[str, list[Any]] = {}
    for topic, _, msg in messages:
        by_topic.setdefault(topic, []).append(msg)

    def stamp(msg: Any) -> int:
        return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    def by_seq(topic: str) -> dict[int, Any]:
        return {m.llc_seq: m for m in by_topic.get(topic, [])}

    force = sorted(by_topic["/sea/force"], key=stamp)
    joints = {stamp(m): m for m in by_topic["/joint_states"]}
    deriv, desired = by_seq("/sea/joint_derivatives"), by_seq("/agent/desired_force")
    agent, motor = by_seq("/agent/current_cmd"), by_seq("/current_cmd")
    nan = float("nan")
    rows = []
    for f in force:
        a, m = agent.get(f.llc_seq), motor.get(f.llc_seq)
        rows.append({
            "obs": [joints[stamp(f)].position[0], deriv[f.llc_seq].q_dot_rad_s, deriv[f.llc_seq].q_ddot_rad_s2,
                    f.force_n, desired[f.llc_seq].force_n],
            "stamp_ns": stamp(f), "llc_seq": f.llc_seq, "action_a": a.current_a if a else nan,
            "applied_current_a": m.current_a if m else nan, "limit": m.limit if m else -1,
            "policy_version": a.policy_version if a else -1,
            "overridden": bool(m and (m.limit != 0 or (a is not None and abs(m.current_a - a.current_a) > 1e-9))),
        })
    obs = np.array([r["obs"] for r in rows])
    action_a = np.array([r["action_a"] for r in rows])
    out = {key: np.array([r[key] for r in rows]) for key in rows[0] if key != "obs"}
    out.update(obs=obs, valid=~(np.isnan(obs).any(axis=1) | np.isnan(action_a)),
               reward=-((obs[1:, 4] - obs[1:, 3]) ** 2) / DIVISOR,
               action=(action_a[:-1] / LIMIT_A).astype(np.float32)[:, None])
    return out


def check_episodes(dataset: Any, run: Path, bags: list[str], partial: dict[str, Messages] | None = None) -> None:
    """Every episode of the dataset equals its bag (read back with the plain reader; a partial bag, which
    that reader cannot open, by what was written into it), step for step, info for info."""
    meta = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    assert [m["bag"] for m in meta] == bags
    assert dataset.total_episodes == len(bags)
    total = 0
    for episode, m in zip(dataset.iterate_episodes(), meta, strict=True):
        written = (partial or {}).get(m["bag"])
        want = expected(written if written is not None else read_messages(run / "bags" / m["bag"]))
        n = len(want["stamp_ns"])
        assert n > 2 and len(episode) == n - 1 == m["total_steps"]
        total += n - 1
        np.testing.assert_array_equal(episode.observations, want["obs"])
        np.testing.assert_array_equal(episode.actions, want["action"])
        assert episode.actions.dtype == np.float32
        np.testing.assert_array_equal(episode.rewards, want["reward"])
        terminated = str(m.get("end_reason", "")).startswith("terminated")
        last = np.arange(n - 1) == n - 2
        np.testing.assert_array_equal(episode.terminations, last & terminated)
        np.testing.assert_array_equal(episode.truncations, last & (not terminated))
        assert sorted(episode.infos) == sorted(["stamp_ns", "llc_seq", "desired_force_n", "action_a",
                                                "applied_current_a", "limit", "overridden", "valid",
                                                "policy_version"])
        np.testing.assert_array_equal(episode.infos["desired_force_n"], want["obs"][:, 4])
        for key in ("stamp_ns", "llc_seq", "action_a", "applied_current_a", "limit", "overridden", "valid",
                    "policy_version"):
            np.testing.assert_array_equal(episode.infos[key], want[key], err_msg=f"{m['bag']}: {key}")
    assert dataset.total_steps == total


def test_the_whole_learned_episodes_step_for_step(run_dir: Path, default_export: tuple[Path, str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from gymnasium import spaces

    out, stdout = default_export
    dataset = load(out, monkeypatch)
    check_episodes(dataset, run_dir, DEFAULT_KEPT)

    # Safety's work is in the infos where it acted, and nowhere else; the lost command is not valid.
    first = dataset[0]
    acted = np.zeros(len(first.infos["limit"]), dtype=bool)
    acted[list(SATURATED_TICKS)] = acted[BOUNDARY_TICK] = True
    np.testing.assert_array_equal(first.infos["overridden"], acted)
    assert first.infos["limit"][BOUNDARY_TICK] == 2 and first.infos["applied_current_a"][BOUNDARY_TICK] == 0.3
    assert np.flatnonzero(~first.infos["valid"]).tolist() == [LOST_COMMAND_TICK]
    assert np.isnan(first.actions[LOST_COMMAND_TICK, 0])
    assert dataset[1].terminations[-1] and not dataset[1].truncations.any()  # the e-stop

    assert dataset.observation_space == spaces.Box(np.array([-np.inf] * 4 + [-50.0]),
                                                   np.array([np.inf] * 4 + [50.0]), dtype=np.float64)
    assert dataset.action_space == spaces.Box(-1.0, 1.0, (1,), np.float32)
    meta = dataset.storage.metadata
    assert meta["dataset_id"] == DATASET_ID == default_dataset_id(read_run(run_dir))
    assert meta["run_id"] == RUN_ID and meta["git_revision"] == "0123abcd"
    assert meta["config_hash"] == config_hash(AGENT)
    assert meta["started_utc"] == "2026-12-24T10:00:00+00:00" and meta["plant"] == "sea_sim"
    assert meta["formulation"]["reward_divisor"] == DIVISOR and meta["formulation"]["current_limit_a"] == LIMIT_A
    assert meta["include_partial"] is False and len(meta["left_out"]) == 3

    episodes = list(dataset.storage.get_episode_metadata(range(4)))
    assert [e["run_episode"] for e in episodes] == [0, 1, 2, 4]
    assert [e["end_reason"] for e in episodes] == ["truncated", "terminated: ESTOP: |F| > 1700 N", "truncated",
                                                   "truncated"]
    assert all(e["source"] == "AGENT" and e["config_hash"] == "h" and not e["partial"] for e in episodes)

    lines = stdout.strip().splitlines()
    assert lines[:3] == [
        "export: left out episode_00002: aborted episode: SHUTOFF: remote shutoff (--include-partial keeps it)",
        "export: left out episode_00003: incomplete episode: closed without its END (next episode started) "
        "(--include-partial keeps it)",
        "export: left out episode_00005: partial bag: never closed (the recorder was killed or the disk filled) "
        "(--include-partial keeps it)",
    ]
    assert lines[3] == f"export: 4 episodes, {dataset.total_steps} steps -> {out / DATASET_ID}"
    assert len(lines) == 4


def test_include_partial_keeps_the_cut_and_aborted_episodes(run_dir: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    before = {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")}
    export(run_dir, tmp_path, "--include-partial", "--dataset-id", "sea/all/run-7-v3")
    assert {p: p.stat().st_mtime_ns for p in run_dir.rglob("*")} == before  # the run folder is only read
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("export: 7 episodes, ")
    dataset = load(tmp_path, monkeypatch, "sea/all/run-7-v3")
    check_episodes(dataset, run_dir, ALL_BAGS, partial={"episode_00005": killed_episode()})
    meta = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
    assert [bool(m["partial"]) for m in meta] == [b == "episode_00005" for b in ALL_BAGS]
    assert dataset.storage.metadata["left_out"] == [] and dataset.storage.metadata["include_partial"] is True
    # Aborted and cut episodes end truncated (not terminal); the partial one holds every tick written.
    for i in (2, 4, 6):
        assert dataset[i].truncations[-1] and not dataset[i].terminations.any()
    assert len(dataset[6]) == 29
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sea"]  # no staging folder left behind


def test_the_default_dataset_id_is_a_minari_id_of_the_run_name(tmp_path: Path) -> None:
    run = tmp_path / "2026-12-24 run.2"
    write_config(run)
    (run / "bags").mkdir()
    assert default_dataset_id(read_run(run)) == "sea/2026-12-24_run_2-v0"
    check_dataset_id(default_dataset_id(read_run(run)))


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize(("case", "message"), [
    ("missing", "does not exist"),
    ("no config", "is not a trainer run folder: it has no config.yaml"),
    ("no bags folder", "has no bags/ folder"),
    ("empty bags", "no bags in"),
    ("format", "argument --format: invalid choice: 'parquet'"),
    ("dataset id", "--dataset-id 'sea/no-version' is not a Minari dataset id"),
    ("no run dir", "the following arguments are required: RUN_DIR"),
])
def test_bad_input_is_one_line_and_exit_2(case: str, message: str, run_dir: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    args = [str(run), "--out", str(tmp_path / "out")]
    if case == "no config":
        (run / "bags").mkdir(parents=True)
    elif case in ("no bags folder", "empty bags"):
        write_config(run)
        if case == "empty bags":
            (run / "bags").mkdir()
    elif case == "format":
        args = [str(run_dir), "--format", "parquet"]
    elif case == "dataset id":
        args = [str(run_dir), "--dataset-id", "sea/no-version", "--out", str(tmp_path / "out")]
    elif case == "no run dir":
        args = ["--out", str(tmp_path)]
    assert main(args) == 2
    assert message in one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def test_an_existing_dataset_is_replaced_only_with_force(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run, out = tmp_path / RUN_ID, tmp_path / "out"
    write_config(run)
    record(run / "bags", [episode(0, 0), with_end(episode(1, 1), event=EVENT_ABORT, end_reason="aborted: x")])
    export(run, out, "--include-partial")
    assert main([str(run), "--out", str(out)]) == 2
    assert f"{out / DATASET_ID} holds a Minari dataset already: --force replaces it" in one_error_line(capsys)
    assert load(out, monkeypatch).total_episodes == 2  # untouched
    export(run, out, "--force")
    assert load(out, monkeypatch).total_episodes == 1
    # Something else at that place is never removed, --force or not.
    other = out / "sea" / "notes-v0"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main([str(run), "--out", str(out), "--dataset-id", "sea/notes-v0", "--force"]) == 2
    assert "exists and is no Minari dataset: not replaced" in one_error_line(capsys)
    assert (other / "notes.txt").read_text() == "mine"


def test_a_run_whose_episodes_are_all_left_out_is_refused(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    write_config(run)
    record(run / "bags", [with_end(episode(0, 0), event=EVENT_ABORT, end_reason="aborted: STALE: no sensor data",
                                   used_for_learning=False)])
    assert main([str(run), "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ("export: left out episode_00000: aborted episode: STALE: no sensor data "
                            "(--include-partial keeps it)\n")
    assert captured.err == f"export: no episode of {run} to export: all 1 left out\n"
    assert not (tmp_path / "out").exists()
