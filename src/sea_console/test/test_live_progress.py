"""The trainer's progress and ETA (its /diagnostics entry, sea_common.eta) reach the console's training card."""

from __future__ import annotations

from sea_common.eta import STAND_TIME, WALL, EtaEstimator, progress_status
from sea_console.live import LiveModel
from sea_console.node import diagnostics_to_dicts


def trainer_diagnostics(run_id: str, done: int, total: int, intervals_s: list[float], clock: str) -> list[dict]:
    """The trainer's /diagnostics entry after ``intervals_s`` between counted episodes, as the console reads it."""
    from diagnostic_msgs.msg import DiagnosticArray

    eta = EtaEstimator(total)
    t_s, first = 0.0, done - len(intervals_s)
    eta.episode_done(first, t_s)
    for k, interval_s in enumerate(intervals_s, 1):
        t_s += interval_s
        eta.episode_done(first + k, t_s)
    return diagnostics_to_dicts(DiagnosticArray(status=[progress_status("trainer: progress", run_id, done, eta,
                                                                        clock)]))


def test_the_trainers_eta_reaches_the_training_card_once_per_change() -> None:
    m = LiveModel()
    m.on_episode_event({"event": "START", "episode": 12, "run_id": "run-a", "trajectory": "sine 0.10 Hz"})
    m.frame()
    m.on_diagnostics(trainer_diagnostics("run-a", 12, 2048, [58.7] * 10, STAND_TIME))
    training = m.frame()["training"]
    assert training["run_id"] == "run-a" and training["episode"] == 12  # the episode's card is kept
    assert training["progress"] | {"eta_s": 0} == {"run_id": "run-a", "done": 12, "total": 2048, "eta": "1 d 09 h",
                                                   "eta_s": 0, "clock": STAND_TIME}
    m.on_diagnostics(trainer_diagnostics("run-a", 12, 2048, [58.7] * 10, STAND_TIME))
    assert "training" not in m.frame()  # the same progress again: nothing new for the page
    assert m.snapshot()["training"]["progress"]["eta"] == "1 d 09 h"


def test_progress_before_any_episode_opens_the_run_and_says_no_eta_yet() -> None:
    m = LiveModel()
    m.on_diagnostics(trainer_diagnostics("run-b", 0, 50, [], WALL))
    training = m.frame()["training"]
    assert training["run_id"] == "run-b"
    assert (training["progress"]["eta"], training["progress"]["eta_s"]) == ("--", None)
    m.on_diagnostics(trainer_diagnostics("run-c", 3, 50, [20.0, 20.0], WALL))  # another run: a new card
    training = m.snapshot()["training"]
    assert training["run_id"] == "run-c" and training["progress"]["eta"] == "15 min 40 s"


def test_diagnostics_of_other_nodes_leave_the_training_card_alone() -> None:
    m = LiveModel()
    m.on_diagnostics([{"name": "sea_driver: link", "level": 0, "message": "ok", "values": {"loss": "0.0"}}])
    assert "training" not in m.frame() and m.snapshot()["training"] == {}
