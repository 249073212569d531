"""analyze on synthetic runs: the metrics table, the PNGs, and plots skipped (not crashing) when data is missing."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image
from synthetic import record, synthetic_episode_messages

from sea_data.analyze import (
    AnalyzeError,
    _strip_ros_args,
    analyze,
    chirp_frequency_hz,
    main,
    scan_run,
)
from sea_data.bags import (
    EPISODE_TOPIC,
    EVENT_PAUSE,
    EVENT_RESUME,
    EVENT_UPDATE,
    EpisodeBagWriter,
    default_typestore,
)

TS = default_typestore()
PLOTS = ("learning_curve.png", "tracking_sine.png", "chirp_ppo_vs_pid.png", "error_vs_frequency.png",
         "safety_timeline.png")


def with_pause(messages: list[tuple[str, int, object]], at: int) -> list[tuple[str, int, object]]:
    """The stream with a PAUSE and a RESUME event inserted after message `at`."""
    start = messages[0][2]
    out = list(messages)
    for offset, kind in ((0, EVENT_PAUSE), (1, EVENT_RESUME)):
        event = TS.types["sea_msgs/msg/EpisodeEvent"](**{k: v for k, v in vars(start).items()
                                                         if k != "__msgtype__"})
        event.event = kind
        out.insert(at + offset, (EPISODE_TOPIC, 0, event))
    return out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Eight training episodes that improve, 0.1 Hz every third one, then chirps by PPO and PID."""
    run = tmp_path_factory.mktemp("analyze") / "run"
    streams = []
    t_ns = 10**12
    for k in range(8):
        quality = k / 7
        frequency = 0.1 if k % 3 == 0 else 0.05 + 0.04 * k
        messages = synthetic_episode_messages(
            k, trajectory=f"sine {frequency:.2f} Hz", seconds=3.0, start_ns=t_ns, lag_s=0.5 - 0.4 * quality,
            gain=2.0 - quality, seed=k, policy_version=k,
            learning={"entropy": 1.4 - 0.4 * quality, "approx_kl": 0.01 + 0.02 * (k == 2), "lr": 5e-5 - 5e-6 * k},
            safety_states=[(0.0, 1)] + ([(1.0, 2), (1.1, 1)] if k == 4 else []))
        streams.append(with_pause(messages, 100) if k == 4 else messages)
        t_ns += 5 * 10**9
    for episode, source, lag in ((100, "agent", 0.05), (101, "pid", 0.3)):
        streams.append(synthetic_episode_messages(episode, trajectory="chirp 0.05-0.35 Hz", seconds=6.0,
                                                  start_ns=t_ns, lag_s=lag, source=source,
                                                  used_for_learning=False))
        t_ns += 10 * 10**9
    # As the trainer does: episode k's EVENT_UPDATE comes during episode k+1, after its START.
    for k in range(7):
        update = streams[k].pop()
        assert update[0] == EPISODE_TOPIC and update[2].event == EVENT_UPDATE
        streams[k + 1].insert(1, update)
    record(run / "bags", streams)
    # A bag the recorder never closed (SIGKILL): reported and left out.
    killed = EpisodeBagWriter(run / "bags" / "episode_00200")
    killed.open()
    killed.write(*synthetic_episode_messages(200, seconds=0.05)[1])
    return run


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_report_of_a_run(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(run_dir)]) == 0
    out = capsys.readouterr().out
    report = run_dir / "report"
    rows = read_csv(report / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [*range(8), 100, 101]
    assert [r["kind"] for r in rows] == ["train"] * 8 + ["eval"] * 2
    assert [r["source"] for r in rows] == ["AGENT"] * 9 + ["PID"]
    assert rows[4]["safety_transitions"] == "1" and rows[4]["safety_events"] == "1"
    # Learner metrics come from the EVENT_UPDATEs (in the next episode's bag, the last in a between bag).
    assert rows[2]["approx_kl"] == "0.03" and rows[0]["lr"] == "5e-05"
    assert float(rows[7]["lr"]) == pytest.approx(1.5e-05)
    assert all(r["end"] == "END" and r["steps"] == str(300 if i < 8 else 600) for i, r in enumerate(rows))
    rewards = [float(r["reward"]) for r in rows[:8]]
    assert rewards[-1] > rewards[0]  # the synthetic agent improves
    md = (report / "metrics.md").read_text()
    assert md.count("\n") == 2 + len(rows) and "| 101 | eval | chirp 0.05-0.35 Hz | PID |" in md
    for name in PLOTS:
        pixels = image.imread(report / name)
        assert pixels.shape[0] > 200 and pixels.shape[1] > 400, name
        assert pixels[..., :3].std() > 0.05, f"{name} is blank"
    text = (report / "report.md").read_text()
    assert all(f"]({name})" in text for name in PLOTS)
    assert "episode_00200: skipped: not closed" in text and "episode_00200" in out
    assert "wrote" in out and "report.md" in out


def test_recomputed_metrics_match_the_summaries(run_dir: Path, tmp_path: Path) -> None:
    summary = analyze([run_dir], tmp_path / "a", log=lambda _: None).rows
    recomputed = analyze([run_dir], tmp_path / "b", recompute=True, log=lambda _: None).rows
    assert all(r.recomputed for r in recomputed) and not any(r.recomputed for r in summary)
    for a, b in zip(summary, recomputed, strict=True):
        assert (a.episode, a.steps) == (b.episode, b.steps)
        assert b.reward == pytest.approx(a.reward, rel=1e-9)
        assert b.mae_n == pytest.approx(a.mae_n, rel=1e-9)
        assert b.overshoot_pct == pytest.approx(a.overshoot_pct, rel=1e-9, abs=1e-9)


def test_tracking_picks_the_0p1_hz_episodes_spread_over_training(run_dir: Path) -> None:
    scan = scan_run([run_dir], log=lambda _: None)
    sine = [r.episode for r in scan.rows if abs(r.frequency_hz - 0.1) < 0.01]
    assert sine == [0, 3, 6]
    assert [r.start_min for r in scan.rows][:2] == [0.0, pytest.approx(5 / 60)]
    assert sum(1 for _, state, _ in scan.safety if state == 2) == 1
    assert {e for _, e, _ in scan.events} >= {EVENT_PAUSE, EVENT_RESUME}


def test_missing_kinds_of_data_skip_their_plots(tmp_path: Path) -> None:
    # Only 0.25 Hz sine episodes, no safety status, no summaries' learning values.
    streams = [synthetic_episode_messages(k, trajectory="sine 0.25 Hz", seconds=1.0, start_ns=(k + 1) * 10**12)
               for k in range(2)]
    streams = [[m for m in s if m[0] != "/safety/status"] for s in streams]
    record(tmp_path / "run" / "bags", streams)
    notes: list[str] = []
    report = analyze([tmp_path / "run"], tmp_path / "out", log=notes.append)
    written = {p.name for p in report.files}
    assert {"metrics.csv", "metrics.md", "report.md", "learning_curve.png", "error_vs_frequency.png"} <= written
    assert not written & {"tracking_sine.png", "chirp_ppo_vs_pid.png", "safety_timeline.png"}
    assert any("sine tracking skipped" in n and "0.1" in n for n in notes)
    assert any("chirp plot skipped" in n for n in notes)
    assert any("safety timeline skipped" in n for n in notes)
    assert "chirp plot skipped" in (tmp_path / "out" / "report.md").read_text()


def test_only_a_pid_chirp_is_plotted_with_a_note(tmp_path: Path) -> None:
    record(tmp_path / "bags", [synthetic_episode_messages(0, trajectory="chirp 0.05-0.35 Hz", seconds=2.0,
                                                          source="pid", used_for_learning=False)])
    notes: list[str] = []
    report = analyze([tmp_path / "bags"], tmp_path / "out", log=notes.append)
    assert "chirp_ppo_vs_pid.png" in {p.name for p in report.files}
    assert any("no PPO chirp bag" in n for n in notes)
    assert any("learning curve skipped" in n for n in notes)  # evaluation only: nothing learned


def test_bags_without_episode_events(tmp_path: Path) -> None:
    # A plain bag (say, recorded by `ros2 bag record` of the sensor topics): analysed from its ticks.
    messages = [m for m in synthetic_episode_messages(0, seconds=1.0) if m[0] != EPISODE_TOPIC]
    with EpisodeBagWriter(tmp_path / "plain", custom_data={"episode": "0"}) as writer:
        for topic, stamp, msg in messages:
            writer.write(topic, stamp, msg)
    report = analyze([tmp_path / "plain"], tmp_path / "out", log=lambda _: None)
    (row,) = report.rows
    assert row.recomputed and row.steps == 100 and row.mae_n > 0 and row.end == "no END"


def test_no_bags_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path)]) == 2
    assert "no readable episode bags" in capsys.readouterr().err
    assert main([str(tmp_path / "missing")]) == 2
    with pytest.raises(AnalyzeError):
        scan_run([tmp_path])


def test_default_out_dir_and_ros_args(run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([str(run_dir / "bags" / "episode_00001"), "--ros-args", "-p", "x:=1", "--",
                 "--tracking-count", "1"]) == 0
    assert (tmp_path / "report" / "metrics.csv").is_file()  # not a run folder: ./report
    assert _strip_ros_args(["a", "--ros-args", "-r", "x:=y"]) == ["a"]


def test_chirp_frequency_is_linear() -> None:
    f = chirp_frequency_hz("chirp 0.05-0.35 Hz", np.array([0.0, 30.0, 60.0]), 60.0)
    assert np.allclose(f, [0.05, 0.2, 0.35])
