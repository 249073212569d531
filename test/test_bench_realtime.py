"""The real-time bench's analysis on a made-up run: every unanswered tick counted, each STALE traced to its ticks."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

WORKSPACE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(WORKSPACE / "bench"))
from bench_realtime_training import CpuSampler, Observed, StealTrace, analyse  # noqa: E402

DISARMED, ARMED, STALE = 0, 1, 5


def made_up_run(unanswered: range) -> Observed:
    """100 Hz ticks from t = 1000 s, each answered 2 ms after its stamp except those in `unanswered`; the
    supervisor goes STALE 35 ms into the hole and back once answers come again."""
    seen = Observed()
    t0 = 1000.0
    for seq in range(600):
        stamp_s = t0 + seq * 0.01
        seen.force[seq] = (round(stamp_s * 1e9), stamp_s + 0.0005)
        if seq not in unanswered:
            seen.agent[seq] = (stamp_s + 0.003, round((stamp_s + 0.002) * 1e9))
    hole_s = t0 + unanswered.start * 0.01
    seen.states += [(t0 - 1.0, ARMED, "agent commands pass"), (hole_s + 0.035, STALE, "agent has not answered"),
                    (t0 + unanswered.stop * 0.01 + 0.001, ARMED, "agent commands pass")]
    seen.stale_counts += [(t0 - 1.0, 3), (hole_s + 0.035, 4), (t0 + unanswered.stop * 0.01 + 0.001, 4)]
    return seen


def test_every_unanswered_tick_is_missed_and_the_stale_is_traced_to_them(tmp_path: Path) -> None:
    seen = made_up_run(range(300, 305))
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)
    # Missed: the unanswered ticks of ARMED time (300..303; 304 came while STALE).
    assert r["missed_ticks"] == 4
    assert r["stale_counter"] == 1
    assert len(r["stale"]) == 1 and r["stale"][0]["cause"] == "other" and r["agent_stale"] == 1
    entry = r["stale"][0]
    # The 0.1 s before the STALE: ticks 294..303, of which 300..303 went unanswered.
    assert entry["unanswered_before"] == 4 and entry["ticks_before"] == 10
    assert abs(entry["worst_own_latency_ms"] - 2.0) < 1e-3
    assert abs(entry["widest_tick_gap_ms"] - 10.0) < 1e-3
    assert abs(r["agent_latency_at_agent_ms"]["p99"] - 2.0) < 1e-3
    assert abs(r["agent_latency_ms"]["max"] - 3.0) < 1e-3


def test_a_run_without_a_hole_has_nothing_to_report(tmp_path: Path) -> None:
    seen = made_up_run(range(0))
    seen.states = [(999.0, ARMED, "agent commands pass")]
    seen.stale_counts = [(999.0, 2)]
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)
    assert r["missed_ticks"] == 0 and r["stale"] == [] and r["stale_counter"] == 0


def test_the_stale_of_the_runs_stop_is_apart_and_its_ticks_are_not_missed(tmp_path: Path) -> None:
    # The bench's Ctrl-C at 1004.0: the trainer stops answering from tick 400 on, the supervisor goes STALE.
    seen = made_up_run(range(400, 600))
    r = analyse(seen, 999.0, 1004.0, tmp_path, idle_update_s=7.5)
    assert [s["cause"] for s in r["stale"]] == ["the run's stop"]
    assert r["agent_stale"] == 0 and r["missed_ticks"] == 0 and r["stale_counter"] == 0
    assert r["stale_by_cause"]["the run's stop"] == 1 and not r["signed_off_at_stop"]


def test_a_sign_off_after_the_stop_is_reported_and_no_stale_is_counted(tmp_path: Path) -> None:
    seen = made_up_run(range(400, 600))
    seen.states[1:] = [(1004.005, DISARMED, "the agent signed off after tick 399: waiting for an agent command")]
    r = analyse(seen, 999.0, 1004.0, tmp_path, idle_update_s=7.5)
    assert r["signed_off_at_stop"] and r["stale"] == [] and r["missed_ticks"] == 0
    # A sign-off before the stop is not the stop's (a trainer that finished on its own is no Ctrl-C).
    assert not analyse(seen, 999.0, 1004.01, tmp_path, idle_update_s=7.5)["signed_off_at_stop"]


def test_each_stale_carries_the_steal_and_the_busiest_processes_of_its_second(tmp_path: Path) -> None:
    seen = made_up_run(range(300, 305))
    cpu = [{"t_s": 1002.0, "steal_pct": 1.0, "cpu_pct": {"trainer": 20.0}},
           {"t_s": 1003.0, "steal_pct": 3.0, "cpu_pct": {"trainer": 20.0}},
           {"t_s": 1004.0, "steal_pct": 35.0, "cpu_pct": {"trainer": 30.0, "sim": 5.0, "driver": 25.0,
                                                           "recorder": 12.0, "console": 3.0}}]
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5, cpu=cpu)
    entry = r["stale"][0]  # at 1003.035: the second that ends at 1004.0
    assert entry["steal_pct"] == 35.0
    assert list(entry["top_cpu_pct"]) == ["trainer", "driver", "recorder", "sim"]
    assert r["steal_pct"] == {"median": 3.0, "max": 35.0}
    # The ticks of the stolen second (1003.0-1004.0] are apart, and the STALE in it is counted as in it.
    assert r["stolen_seconds"] == 1 and r["agent_stale_in_stolen_seconds"] == 1
    # Ticks 300..399 arrive in it: 300..304 went unanswered, 305..310 came in the 50 ms after the re-arm
    # (not counted as ARMED), the other 89 were answered while ARMED.
    assert r["agent_latency_quiet_ms"]["n"] == r["agent_latency_ms"]["n"] - 89


def test_the_cpu_sampler_sees_a_busy_descendant() -> None:
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])  # a child of ours
    try:
        sampler = CpuSampler(os.getpid(), period_s=0.1)  # this process and its descendants
        sampler.start()
        time.sleep(0.8)
        sampler.stop()
    finally:
        busy.kill()
        busy.wait()
    assert len(sampler.samples) >= 3
    busiest = max(sampler.samples, key=lambda s: sum(s["cpu_pct"].values()))
    assert sum(busiest["cpu_pct"].values()) > 30.0, sampler.samples
    assert all(0.0 <= s["steal_pct"] <= 100.0 for s in sampler.samples)


def test_the_retry_that_a_stale_starts_does_not_make_it_an_episode_boundary(tmp_path: Path) -> None:
    seen = made_up_run(range(300, 305))  # STALE at 1003.035
    START, END, ABORT = 0, 1, 4
    seen.events = [(1003.04, ABORT, 3), (1003.2, START, 3)]  # what the STALE itself caused
    assert analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)["stale"][0]["cause"] == "other"
    seen.events = [(1002.5, START, 3)]  # an episode started half a second before it
    assert analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)["stale"][0]["cause"] == "episode boundary"
    seen.events = [(1003.5, END, 2)]  # an episode's end half a second after it
    assert analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)["stale"][0]["cause"] == "episode boundary"


def made_up_steal(stolen_at: dict[float, float]) -> StealTrace:
    """A 20 ms trace from 998 s to 1007 s; ``stolen_at``: sample time -> CPU stolen since the sample before [ms]."""
    trace = StealTrace()
    total = 0.0
    for i in range(450):
        t = round(998.0 + i * 0.02, 2)
        total += stolen_at.get(t, 0.0)
        trace.times_s.append(t)
        trace.steal_ms.append(total)
    return trace


def test_the_steal_trace_tells_which_slow_answers_had_cpu_stolen_around_them(tmp_path: Path) -> None:
    seen = made_up_run(range(0))
    seen.states = [(999.0, ARMED, "agent commands pass")]
    seen.stale_counts = [(999.0, 2)]
    # Two slow answers: tick 200 (1002.00) with 30 ms of CPU stolen just before it, tick 400 (1004.00) without.
    for seq, late_s in ((200, 0.018), (400, 0.012)):
        stamp_ns, _ = seen.force[seq]
        seen.agent[seq] = (stamp_ns / 1e9 + late_s, stamp_ns + int(late_s * 1e9))
    steal = made_up_steal({1001.98: 30.0})
    assert steal.stolen_ms(1001.9, 1002.1) == 30.0 and steal.stolen_ms(1003.9, 1004.1) == 0.0
    assert steal.stolen_ms(990.0, 1000.0) is None  # before the trace began
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5, steal=steal)
    slowest = r["slowest_answers"]
    assert [round(s["latency_ms"]) for s in slowest[:2]] == [18, 12]
    assert slowest[0]["stolen_ms_around"] == 30.0 and slowest[1]["stolen_ms_around"] == 0.0
    # Steal-free: every answered tick but the stolen one (and its neighbours within the window).
    free = r["agent_latency_steal_free_ms"]
    assert abs(free["max"] - 12.0) < 1e-6 and free["n"] < r["agent_latency_ms"]["n"]
    assert r["agent_latency_ms"]["n"] - free["n"] <= 10  # 50 ms before to 20 ms after: a few ticks only


def test_the_steal_trace_reads_this_machine() -> None:
    trace = StealTrace(period_s=0.01)
    trace.start()
    time.sleep(0.2)
    trace.stop()
    assert len(trace.times_s) >= 5 and trace.steal_ms == sorted(trace.steal_ms)
    assert trace.stolen_ms(trace.times_s[0], trace.times_s[-1] - 0.001) is not None


def test_the_goals_latency_is_the_supervisors_own_last_report_before_the_stop(tmp_path: Path) -> None:
    seen = made_up_run(range(0))
    seen.states = [(999.0, ARMED, "agent commands pass")]

    def report(ticks: int, total: int, window_max: float, total_max: float) -> dict[str, str]:
        return {"ticks": str(ticks), "latency_max_ms": str(window_max), "total_ticks": str(total),
                "total_latency_p50_ms": "1.5", "total_latency_p99_ms": "3.0",
                "total_latency_max_ms": str(total_max), "total_deadline_misses": "0"}

    seen.supervisor += [(1001.0, report(100, 100, 4.0, 4.0)), (1002.0, report(100, 200, 9.0, 9.0)),
                        (1007.0, report(5, 205, 31.0, 31.0))]  # after the stop (1006): not the training's
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)
    sup = r["agent_latency_at_supervisor_ms"]
    assert sup["n"] == 200 and sup["max"] == 9.0 and sup["p99"] == 3.0 and sup["worst_window_max"] == 9.0
    assert analyse(made_up_run(range(0)), 999.0, 1006.0, tmp_path, 7.5)["agent_latency_at_supervisor_ms"] == {"n": 0}
    # The tick period while ARMED: 10 ms ticks, the start-up's gap before arming left out.
    armed = r["tick_period_armed_ms"]
    assert armed["n"] > 0 and abs(armed["max"] - 10.0) < 1e-3


def test_ticks_before_the_probe_first_hears_the_agent_are_not_missed_and_later_holes_are(tmp_path: Path) -> None:
    # The probe's reader matched the agent's writer late: the first 40 answers never reached it.
    seen = made_up_run(range(300, 303))
    for seq in range(40):
        del seen.agent[seq]
    r = analyse(seen, 999.0, 1006.0, tmp_path, idle_update_s=7.5)
    assert r["missed_ticks"] == 3, r["missed_detail"]
    assert [m["llc_seq"] for m in r["missed_detail"]] == [300, 301, 302]
