"""The supervisor under the graph's faults: two agents at once, an LLC restart, its own restart."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sea_safety import lifemark
from sea_safety.supervisor import SafetyConfig, SensorTick, State, Supervisor

TICK_S = 0.01

# One step of the world: a tick (with the agent answering it or not, current in A), two agents
# appearing or one leaving, an LLC restart, a re-arm.
steps = st.lists(st.one_of(
    st.tuples(st.just("tick"), st.floats(-1.0, 1.0), st.booleans()),
    st.tuples(st.just("contested"), st.booleans(), st.just(False)),
    st.tuples(st.just("llc_restart"), st.just(0.0), st.just(False)),
    st.tuples(st.just("rearm"), st.just(0.0), st.just(False)),
), max_size=80)


@settings(max_examples=150, deadline=None)
@given(steps)
def test_contested_agents_and_llc_restarts_never_let_a_current_through(script) -> None:
    sup = Supervisor(SafetyConfig())
    seq, t_s = 0, 10.0
    contested = False
    latched = False
    heard_since_clear = False  # an agent command came since the contest ended (post-STALE rule)
    for kind, value, flag in script:
        if kind == "tick":
            seq += 4
            t_s += TICK_S
            outs = [sup.on_tick(SensorTick(seq, t_s, 0.0, 0.0), t_s)]
            if flag:
                outs.append(sup.on_agent_command(seq, value, t_s))
                if not contested:
                    heard_since_clear = True
            for cmd in outs:
                if cmd is None:
                    continue
                if contested or latched:
                    assert cmd.current_a == 0.0 and cmd.state != State.ARMED
                if latched:
                    assert not cmd.motor_enable
                if cmd.current_a != 0.0:
                    assert heard_since_clear and abs(cmd.current_a) <= 0.75
        elif kind == "contested":
            reason = "2 writer(s) on /agent/current_cmd (/pid, /trainer)" if value else None
            cmd = sup.set_agents_contested(reason, t_s)
            assert cmd is None or cmd.current_a == 0.0
            if contested and not value:
                heard_since_clear = False
            contested = bool(value)
            if contested:
                assert sup.state in (State.STALE, State.SHUTOFF, State.ESTOP, State.DISARMED)
                heard_since_clear = False
        elif kind == "llc_restart":
            cmd = sup.llc_restarted(t_s)
            latched = True
            assert sup.state == State.SHUTOFF and "LLC restarted" in sup.status().reason
            seq = 0  # the restarted LLC numbers from zero
        elif kind == "rearm":
            result = sup.rearm(True, True, "", t_s)
            if result.success:
                latched = False
        assert not latched or sup.state == State.SHUTOFF


def test_two_agents_give_stale_with_the_reason_then_a_new_command_arms() -> None:
    sup = Supervisor(SafetyConfig())
    sup.on_tick(SensorTick(0, 0.99, 0.0, 0.0), 0.99)
    sup.on_agent_command(0, 0.0, 0.99)  # the first agent command arms
    sup.on_tick(SensorTick(4, 1.0, 0.0, 0.0), 1.0)
    cmd = sup.on_agent_command(4, 0.3, 1.0)
    assert cmd is not None and cmd.current_a == 0.3 and sup.state == State.ARMED
    sup.on_tick(SensorTick(8, 1.01, 0.0, 0.0), 1.01)
    cmd = sup.set_agents_contested("2 writer(s) on /agent/current_cmd (/pid, /trainer)", 1.01)
    assert cmd is not None and cmd.current_a == 0.0  # the open tick is answered with zero at once
    status = sup.status()
    assert status.state == State.STALE and "/pid, /trainer" in status.reason
    assert sup.counters.agents_contested == 1
    sup.set_agents_contested(None, 1.02)
    cmd = sup.on_tick(SensorTick(12, 1.02, 0.0, 0.0), 1.02)
    assert cmd is not None and cmd.current_a == 0.0 and sup.state == State.STALE  # not before a new command
    sup.on_agent_command(12, 0.3, 1.02)
    assert sup.on_tick(SensorTick(16, 1.03, 0.0, 0.0), 1.03) is None  # ARMED again: awaits the agent
    cmd = sup.on_agent_command(16, 0.3, 1.03)
    assert cmd is not None and cmd.current_a == 0.3


def test_an_llc_restart_latches_like_a_shutoff_and_accepts_the_new_sequence() -> None:
    sup = Supervisor(SafetyConfig())
    sup.on_tick(SensorTick(40_000, 100.0, 0.0, 0.0), 100.0)
    sup.on_agent_command(40_000, 0.3, 100.0)
    sup.llc_restarted(100.005)
    assert sup.state == State.SHUTOFF and sup.status().reason == "LLC restarted"
    assert not sup.status().motor_enabled and sup.counters.llc_restarts == 1
    cmd = sup.on_tick(SensorTick(0, 100.01, 0.0, 0.0), 100.01)  # the new LLC's first tick is answered
    assert cmd is not None and cmd.current_a == 0.0 and not cmd.motor_enable
    refused = sup.rearm(True, False, "", 100.02)
    assert not refused.success and "encoder_recalibrated" in refused.message
    assert sup.rearm(True, True, "checked", 100.02).success


def test_start_up_reason_names_the_agent_once_ticks_arrive() -> None:
    sup = Supervisor(SafetyConfig())
    assert "no sensor data" in sup.status().reason
    sup.on_tick(SensorTick(4, 1.0, 0.0, 0.0), 1.0)
    assert sup.state == State.DISARMED and "agent" in sup.status().reason


def test_latch_for_a_restarted_supervisor_needs_the_operator() -> None:
    sup = Supervisor(SafetyConfig())
    sup.latch("supervisor restarted", 0.0)
    cmd = sup.on_tick(SensorTick(4, 1.0, 0.0, 0.0), 1.0)
    assert cmd is not None and cmd.current_a == 0.0 and sup.status().reason == "supervisor restarted"
    sup.on_agent_command(4, 0.5, 1.0)
    assert sup.state == State.SHUTOFF


def test_marker_fresh_start_restart_and_second_supervisor(tmp_path: Path) -> None:
    assert not lifemark.claim(tmp_path, False, pid=os.getpid()).restarted  # fresh
    lifemark.release(tmp_path, pid=os.getpid())
    assert not (tmp_path / lifemark.MARKER_NAME).exists()
    assert not lifemark.claim(tmp_path, False).restarted  # a clean stop before: fresh again
    (tmp_path / lifemark.MARKER_NAME).write_text(f"{_dead_pid()}\n")  # died without cleaning up
    kind = lifemark.claim(tmp_path, False)
    assert kind.restarted and "died" in kind.why
    assert lifemark.claim(None, True).restarted  # the bring-up's flag alone
    (tmp_path / lifemark.MARKER_NAME).write_text(f"{os.getppid()}\n")  # a live process
    with pytest.raises(lifemark.SecondSupervisorError):
        lifemark.claim(tmp_path, False)


def _dead_pid() -> int:
    import subprocess

    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid

