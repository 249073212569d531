"""The plain cores: frames and their decimation, a slow client's outbox, the run folder, the token guard."""

from __future__ import annotations

import math

import pytest

from sea_console.live import MAX_ROWS, LiveModel, Outbox, read_episode_budget, read_episodes_csv
from sea_console.main import UsageError, check_args, console_url, parse_args
from sea_console.security import (
    LOCKOUT_S,
    MAX_FAILURES,
    Guard,
    TokenError,
    check_token_strength,
    generate_token,
)


def test_a_frame_takes_the_newest_values_and_the_strongest_limit_since_the_last() -> None:
    m = LiveModel()
    for k in range(5):  # five ticks between two frames: one row, from the newest
        m.on_force(1.0 + 0.01 * k, 10.0 + k)
        m.on_command(0.9, 0.75, 1 if k == 2 else 0)
    m.on_joint(0.1)
    frame = m.frame()
    assert frame["rows"] == [[1.04, 14.0, None, 0.1, 0.9, 0.75, 1]]
    assert "rows" not in m.frame()  # stand time did not move: no new row
    m.on_force(1.05, 15.0)
    assert m.frame()["rows"][0][6] == 0  # the limit mark was for the previous frame only


def test_non_finite_values_go_out_as_null_and_the_history_is_bounded() -> None:
    m = LiveModel()
    for k in range(MAX_ROWS + 10):
        m.on_force(float(k), math.nan)
        m.frame()
    rows = m.snapshot()["rows"]
    assert len(rows) == MAX_ROWS and rows[-1][0] == MAX_ROWS + 9 and rows[-1][1] is None


def test_status_and_diagnostics_are_sent_once_per_change() -> None:
    m = LiveModel()
    m.on_status({"state_name": "ARMED"})
    m.on_diagnostics([{"name": "sea_driver", "level": 0, "message": "ok", "values": {}}])
    first = m.frame()
    assert first["status"]["state_name"] == "ARMED" and first["diagnostics"][0]["name"] == "sea_driver"
    second = m.frame()
    assert "status" not in second and "diagnostics" not in second


def test_the_services_go_out_in_the_frame_after_they_change_not_only_in_the_snapshot() -> None:
    m = LiveModel()
    assert m.snapshot()["services"] == {}  # a page connected before the first discovery ...
    m.on_services({"shutoff": True, "estop_switch": True})
    assert m.frame()["services"] == {"shutoff": True, "estop_switch": True}  # ... learns of them here
    m.on_services({"shutoff": True, "estop_switch": True})
    assert "services" not in m.frame()
    assert m.snapshot()["services"]["estop_switch"]


def test_outbox_of_a_slow_client_merges_and_stays_bounded() -> None:
    box = Outbox()
    for k in range(3 * MAX_ROWS):
        box.put({"type": "frame", "rows": [[k]], "status": {"n": k}})
    frame = box.take()
    assert frame["status"] == {"n": 3 * MAX_ROWS - 1}
    assert len(frame["rows"]) == MAX_ROWS and frame["rows"][-1] == [3 * MAX_ROWS - 1]
    assert box.take() is None and box.merged == 3 * MAX_ROWS - 1


def test_episode_events_and_the_run_folder(tmp_path) -> None:
    run = tmp_path / "runs" / "20261215-101010"
    run.mkdir(parents=True)
    (run / "episodes.csv").write_text(
        "episode,used_for_learning,end_reason,episode_reward,mae_n,wall_time_s,sim_time_s\n"
        "0,True,truncated,-5.0,40.0,20.0,60.0\n"
        "1,True,truncated,-4.0,35.5,20.0,60.0\n"
        "oops,True,,x,,,\n")
    (run / "config.yaml").write_text("options:\n  episodes: 10\nparameters:\n  episodes: 2048\n")
    assert [r["episode"] for r in read_episodes_csv(run / "episodes.csv")] == [0, 1]
    assert read_episode_budget(run) == 10
    m = LiveModel(run_root=tmp_path / "runs")
    m.on_episode_event({"event": "START", "episode": 2, "run_id": run.name, "trajectory": "sine 0.10 Hz"})
    m.on_episode_event({"event": "END", "episode": 2, "run_id": run.name, "used_for_learning": True,
                        "episode_reward": -3.0, "mae_n": 30.0, "wall_time_s": 20.0, "approx_kl": 0.0})
    assert "approx_kl" not in m.snapshot()["episodes"][2]  # an END's learner fields are not the update's
    m.on_episode_event({"event": "UPDATE", "episode": 2, "run_id": run.name, "approx_kl": 0.01, "entropy": 1.2})
    snap = m.snapshot()
    assert [e["episode"] for e in snap["episodes"]] == [0, 1, 2]
    assert snap["episodes"][2]["approx_kl"] == 0.01 and snap["episodes"][2]["mae_n"] == 30.0
    assert snap["training"]["budget"] == 10 and snap["training"]["done"] == 3
    assert snap["training"]["episode"] == 2 and snap["training"]["trajectory"] == "sine 0.10 Hz"


def test_generated_tokens_are_long_and_distinct() -> None:
    tokens = {generate_token() for _ in range(50)}
    assert len(tokens) == 50
    assert all(len(t) >= 32 for t in tokens)  # 24 random bytes: 32 URL-safe characters, 192 bits


@pytest.mark.parametrize("token", ["short", "with a space in it ok", "ünïcode-token-long-enough"])
def test_weak_operator_tokens_are_refused(token: str) -> None:
    with pytest.raises(TokenError):
        check_token_strength(token)


def test_guard_locks_out_after_repeated_wrong_tokens_and_forgives_later() -> None:
    now = [0.0]
    guard = Guard("right-token-0123456789", clock=lambda: now[0])
    assert guard.check("10.0.0.2", "right-token-0123456789")
    assert not guard.check("10.0.0.2", None) and guard.locked_out("10.0.0.2") == 0.0  # no token: not a guess
    for _ in range(MAX_FAILURES):
        assert not guard.check("10.0.0.2", "guess")
    assert guard.locked_out("10.0.0.2") == pytest.approx(LOCKOUT_S)
    assert guard.locked_out("10.0.0.3") == 0.0  # another client is not affected
    now[0] += LOCKOUT_S + 0.1
    assert guard.locked_out("10.0.0.2") == 0.0


@pytest.mark.parametrize(("argv", "message"), [
    (["--port", "0"], "--port 0"),
    (["--host", "localhost:80"], "--host"),
    (["--certfile", "/nonexistent.pem"], "go together"),
    (["--certfile", "/nonexistent.pem", "--keyfile", "/nonexistent.key"], "no such file"),
])
def test_bad_options_name_the_option(argv: list[str], message: str) -> None:
    with pytest.raises(UsageError, match=message):
        check_args(parse_args(argv))


def test_the_url_carries_the_token_in_the_fragment() -> None:
    assert console_url("0.0.0.0", 8600, False, "abc") == "http://127.0.0.1:8600/#token=abc"
    assert console_url("192.168.1.5", 8443, True, None) == "https://192.168.1.5:8443/"
