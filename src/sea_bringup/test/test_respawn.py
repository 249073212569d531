"""The respawn budget, backoff, restart argv and the night's record (no processes)."""

from __future__ import annotations

import json
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from sea_bringup.respawn import HOUR_S, RespawnPolicy, RestartLedger, restart_argv, run_folder_of


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@given(st.lists(st.floats(0.0, 2 * HOUR_S), max_size=40), st.integers(0, 8))
def test_never_more_than_n_restarts_in_any_hour(gaps_s: list[float], n: int) -> None:
    clock = FakeClock()
    ledger = RestartLedger(RespawnPolicy(max_per_hour=n), clock=clock)
    done: list[float] = []
    for gap in gaps_s:
        clock.now_s += gap
        if ledger.allowed("trainer"):
            delay = ledger.backoff_s("trainer")
            assert 0.0 < delay <= ledger.policy.max_backoff_s
            ledger.record("trainer", -9, delay, aborted_episode=True)
            done.append(clock.now_s)
        assert sum(1 for t in done if clock.now_s - t < HOUR_S) <= n
    assert ledger.restarts.get("trainer", 0) == len(done) == ledger.aborted_episodes


def test_backoff_doubles_within_the_hour_and_the_record_is_written(tmp_path: Path) -> None:
    clock = FakeClock()
    ledger = RestartLedger(RespawnPolicy(max_per_hour=3, first_backoff_s=1.0), tmp_path, clock)
    delays = []
    for _ in range(3):
        delays.append(ledger.backoff_s("recorder"))
        ledger.record("recorder", -9, delays[-1], aborted_episode=False)
    assert delays == [1.0, 2.0, 4.0] and not ledger.allowed("recorder")
    clock.now_s += HOUR_S
    assert ledger.allowed("recorder") and ledger.backoff_s("recorder") == 1.0
    ledger.note_fault("sea_driver", 1, "died: the run stops")
    summary = ledger.summary(1, "died")
    rows = [json.loads(line) for line in (tmp_path / "restarts.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and rows[0]["node"] == "recorder" and rows[-1]["what"] == "died: the run stops"
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert summary["restarts"] == {"recorder": 3} and summary["faults"] == 4


def test_trainer_restart_resumes_once_there_is_a_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    argv = ["trainer", "--episodes", "5", "--run-dir", str(run), "--init-from", "x.pt", "--ros-args", "-p", "a:=1"]
    assert restart_argv(argv, resume_dir=run) == argv  # no checkpoint yet: the same run afresh
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_000003.pt").write_bytes(b"")
    assert restart_argv(argv, resume_dir=run) == ["trainer", "--episodes", "5", "--resume", str(run),
                                                  "--ros-args", "-p", "a:=1"]


def test_supervisor_restart_args_come_last_so_the_params_file_cannot_undo_them() -> None:
    argv = ["supervisor", "--ros-args", "--params-file", "s.yaml", "-p", "use_sim_time:=true"]
    assert restart_argv(argv, restart_args=("-p", "restarted:=true")) == [*argv, "-p", "restarted:=true"]


def test_run_folder_of_a_checkpoint_or_a_folder(tmp_path: Path) -> None:
    assert run_folder_of(tmp_path / "run" / "checkpoints" / "ckpt_000001.pt") == tmp_path / "run"
    assert run_folder_of(tmp_path / "run") == tmp_path / "run"
