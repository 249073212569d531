"""The soak's checks on the ground truth, on made-up samples: a motor that is not at zero in time is found."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

WORKSPACE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(WORKSPACE / "bench"))
import bench_soak  # noqa: E402


def truth(current_by_t: dict[float, float]):
    """100 Hz ground truth from 9.0 to 11.0 s: the current of the latest key at or before each tick [A]."""
    keys = sorted(current_by_t)

    def samples(_bag: Path):
        for i in range(201):
            t_s = 9.0 + i * 0.01
            current = next((current_by_t[k] for k in reversed(keys) if k <= t_s + 1e-9), 0.3)
            yield t_s, SimpleNamespace(motor_current_a=current, commanded_current_a=current, estop_latched=False,
                                       motor_enabled=current != 0.0, q_measured_rad=0.1)
    return samples


@pytest.mark.parametrize(("fault", "current_by_t", "violation"), [
    ("shutoff", {9.0: 0.3, 10.02: 0.0}, None),
    ("shutoff", {9.0: 0.3, 10.05: 0.0, 10.08: 0.3}, "shutoff: motor not at zero 100 ms after"),
    ("shutoff", {9.0: 0.3}, "shutoff: motor never at zero in the 100 ms after"),
    ("kill_supervisor", {9.0: 0.3, 10.11: 0.0}, "kill_supervisor: motor never at zero in the 100 ms after"),
    # A restarted driver latches the supervisor: back at 0.3 A within 100 ms is a violation too.
    ("kill_driver", {9.0: 0.3, 10.06: 0.0, 10.08: 0.3}, "kill_driver: motor not at zero 100 ms after"),
    ("kill_driver", {9.0: 0.3, 10.06: 0.0}, None),
    ("kill_driver", {9.0: 0.3}, "kill_driver: motor never at zero in the 100 ms after"),
])
def test_the_motor_must_reach_zero_within_100_ms_and_stay_there_unless_it_may_resume(
        monkeypatch: pytest.MonkeyPatch, fault: str, current_by_t: dict[float, float], violation: str | None) -> None:
    monkeypatch.setattr(bench_soak, "truth_samples", truth(current_by_t))
    found = bench_soak.check_truth(Path("unused"), [(fault, 10.0 + 0.1)])
    assert dict(found) == ({violation: 1} if violation else {})


def test_a_fault_without_ground_truth_after_it_is_a_violation(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench_soak, "truth_samples", truth({9.0: 0.0}))
    assert dict(bench_soak.check_truth(Path("unused"), [("shutoff", 12.0)])) == {
        "shutoff: no ground truth 100 ms after": 1}


def excursion_truth(spans: list[tuple[float, float, float]], end_s: float = 11.0):
    """100 Hz ground truth from 9.0 s to end_s: (from_s, current_a, q_rad) spans, the latest that began."""

    def samples(_bag: Path):
        for i in range(round((end_s - 9.0) / 0.01) + 1):
            t_s = 9.0 + i * 0.01
            _, current, q = next(s for s in reversed(spans) if s[0] <= t_s + 1e-9)
            yield t_s, SimpleNamespace(motor_current_a=current, commanded_current_a=current, estop_latched=False,
                                       motor_enabled=True, q_measured_rad=q)
    return samples


@pytest.mark.parametrize(("spans", "end_s", "violation"), [
    # killed during an excursion: restoring until q is back inside 0.2 rad, then zero within 100 ms
    ([(9.0, 0.3, 0.1), (9.9, -0.2, 0.28), (10.5, -0.2, 0.19), (10.55, 0.0, 0.19)], 11.0, None),
    # restoring although q is back inside: no excursion, so the motor must be at zero
    ([(9.0, 0.3, 0.1), (9.9, -0.2, 0.1)], 11.0, "kill_trainer: motor never at zero in the 100 ms after"),
    # a second excursion for the dead agent after the motor was at zero (within the 100 ms it is watched)
    ([(9.0, 0.3, 0.1), (9.9, -0.2, 0.28), (10.3, 0.0, 0.15), (10.35, -0.2, 0.27)], 11.0,
     "kill_trainer: restoring current for a dead agent after zero or over 5.0 s"),
    # the wrong sign is no restoring current
    ([(9.0, 0.3, 0.1), (9.9, 0.2, 0.28)], 11.0, "kill_trainer: motor never at zero in the 100 ms after"),
    # an excursion without end
    ([(9.0, 0.3, 0.1), (9.9, -0.2, 0.28)], 16.0,
     "kill_trainer: restoring current for a dead agent after zero or over 5.0 s"),
])
def test_a_dead_agent_may_finish_one_excursion_beyond_the_boundary_then_zero(
        monkeypatch: pytest.MonkeyPatch, spans: list[tuple[float, float, float]], end_s: float,
        violation: str | None) -> None:
    monkeypatch.setattr(bench_soak, "truth_samples", excursion_truth(spans, end_s))
    found = bench_soak.check_truth(Path("unused"), [("kill_trainer", 10.0 + 0.1)])
    assert dict(found) == ({violation: 1} if violation else {})
