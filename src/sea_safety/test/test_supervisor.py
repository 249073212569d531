"""The supervisor's state machine, case by case: each mechanism, its switch, the tick contract."""

from __future__ import annotations

import math

import pytest

from sea_safety.supervisor import (
    Command,
    ConfigError,
    Limit,
    SafetyConfig,
    SensorTick,
    State,
    Supervisor,
)

TICK_S = 0.01


class Driver:
    """Plays the driver and the agent around one Supervisor: ticks every 10 ms of LLC time."""

    def __init__(self, **config: object) -> None:
        self.sup = Supervisor(SafetyConfig(**config))  # type: ignore[arg-type]
        self.seq = 0
        self.t_s = 100.0
        self.q_rad = 0.0
        self.force_n = 0.0
        self.commands: list[Command] = []

    def tick(self, q_rad: float | None = None, force_n: float | None = None,
             **extra: float) -> Command | None:
        """Next tick (seq + 4, t + 10 ms) with these sensor values; returns the supervisor's own answer."""
        if q_rad is not None:
            self.q_rad = q_rad
        if force_n is not None:
            self.force_n = force_n
        self.seq += 4
        self.t_s += TICK_S
        cmd = self.sup.on_tick(SensorTick(self.seq, self.t_s, self.q_rad, self.force_n, **extra), self.t_s)
        return self._keep(cmd)

    def agent(self, current_a: float, seq: int | None = None) -> Command | None:
        cmd = self.sup.on_agent_command(self.seq if seq is None else seq, current_a, self.t_s)
        return self._keep(cmd)

    def step(self, current_a: float, **tick: float) -> Command:
        """A full tick: sensors, then the agent's answer; returns whichever command went out."""
        own = self.tick(**tick)
        answer = self.agent(current_a)
        cmd = own or answer
        assert cmd is not None and cmd.llc_seq == self.seq
        assert not (own and answer), "two commands for one tick"
        return cmd

    def arm(self) -> None:
        self.tick()
        self.agent(0.0)
        assert self.sup.state == State.ARMED

    def _keep(self, cmd: Command | None) -> Command | None:
        if cmd is not None:
            self.commands.append(cmd)
        return cmd


def test_starts_disarmed_and_answers_ticks_with_zero() -> None:
    d = Driver()
    assert d.sup.state == State.DISARMED
    cmd = d.tick()
    assert cmd is not None and cmd.current_a == 0.0 and cmd.limit == Limit.DISARMED
    assert d.sup.state == State.DISARMED  # sensors alone do not arm it


def test_first_agent_command_arms_and_then_the_agent_answers_each_tick() -> None:
    d = Driver()
    d.arm()
    assert d.tick() is None  # ARMED: the supervisor waits for the agent's answer
    cmd = d.agent(0.5)
    assert cmd is not None and cmd.current_a == 0.5 and cmd.limit == Limit.NONE and cmd.motor_enable
    assert d.agent(0.6) is None  # at most one command per llc_seq


@pytest.mark.parametrize("request_a, expected_a", [
    (0.75, 0.75), (0.7500001, 0.75), (-3.0, -0.75), (1e308, 0.75), (-1e308, -0.75), (0.1, 0.1),
])
def test_agent_saturation(request_a: float, expected_a: float) -> None:
    d = Driver()
    d.arm()
    cmd = d.step(request_a)
    assert cmd.current_a == expected_a
    assert cmd.requested_a == request_a
    assert cmd.limit == (Limit.SATURATION if abs(request_a) > 0.75 else Limit.NONE)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_agent_command_gives_zero_and_stale_until_a_valid_one(bad: float) -> None:
    d = Driver()
    d.arm()
    cmd = d.step(bad)
    assert cmd.current_a == 0.0 and cmd.limit == Limit.INVALID
    assert d.sup.state == State.STALE
    own = d.tick()  # STALE: the supervisor answers the next tick itself
    assert own is not None and own.current_a == 0.0
    d.agent(0.3)  # a valid command: fresh again, armed from the next tick
    assert d.sup.state == State.ARMED
    assert d.step(0.3).current_a == 0.3


def test_agent_request_that_arrives_before_the_sensors_is_held_for_its_tick() -> None:
    d = Driver()
    d.arm()
    assert d.agent(0.4, seq=d.seq + 4) is None
    cmd = d.tick()
    assert cmd is not None and cmd.current_a == 0.4 and cmd.llc_seq == d.seq


@pytest.mark.parametrize("q_rad, sign", [(0.26, -1.0), (-0.26, 1.0), (0.34, -1.0), (-0.3499, 1.0)])
def test_boundary_restoring_current_has_the_sign_of_minus_q(q_rad: float, sign: float) -> None:
    d = Driver(restoring_current_a=0.3)
    d.arm()
    cmd = d.tick(q_rad=q_rad)
    assert d.sup.state == State.BOUNDARY
    assert cmd is not None and cmd.current_a == sign * 0.3 and cmd.limit == Limit.BOUNDARY
    assert d.agent(-sign * 0.75) is None  # the agent's (outward) request is overridden, not added


def test_boundary_hysteresis() -> None:
    d = Driver(boundary_rad=0.25, boundary_hysteresis_rad=0.05)
    d.arm()
    d.step(0.0, q_rad=0.25)
    assert d.sup.state == State.ARMED  # on the boundary is still inside
    d.tick(q_rad=0.251)
    for q in (0.24, 0.21, 0.2, 0.249, 0.3):
        d.tick(q_rad=q)
        assert d.sup.state == State.BOUNDARY, q
    d.tick(q_rad=0.199)
    d.agent(0.1)
    assert d.sup.state == State.ARMED
    assert d.step(0.1, q_rad=0.24).current_a == 0.1  # back inside: no chatter at 0.24
    assert d.sup.counters.boundary == 1


def test_an_agent_judged_stale_gets_no_restoring_current_until_it_commands_again() -> None:
    d = Driver()
    d.arm()
    for _ in range(10):
        d.tick(q_rad=0.1)
    assert d.sup.state == State.STALE
    cmd = d.tick(q_rad=0.3)
    assert d.sup.state == State.STALE and cmd is not None and cmd.current_a == 0.0
    d.agent(0.1)  # alive again: the boundary hands control back as before
    assert d.sup.state == State.BOUNDARY
    cmd = d.tick(q_rad=0.3)
    assert cmd is not None and cmd.current_a < 0.0


def test_an_excursion_begun_before_the_agent_died_ends_back_inside_then_zero() -> None:
    d = Driver()
    d.arm()
    cmd = d.tick(q_rad=0.3)
    assert d.sup.state == State.BOUNDARY and cmd is not None and cmd.current_a < 0.0
    for q in (0.29, 0.27, 0.24, 0.21):  # the agent is dead: nothing answers these ticks but the supervisor
        cmd = d.tick(q_rad=q)
        assert d.sup.state == State.BOUNDARY and cmd is not None and cmd.current_a < 0.0, q
    for _ in range(10):
        cmd = d.tick(q_rad=0.1)
    assert d.sup.state == State.STALE and cmd is not None and cmd.current_a == 0.0
    for q in (0.27, 0.3, -0.3):  # it swings out again: no second excursion for a dead agent
        cmd = d.tick(q_rad=q)
        assert d.sup.state == State.STALE and (cmd is None or cmd.current_a == 0.0), q


@pytest.mark.parametrize("q_rad, force_n", [(0.351, 0.0), (-0.36, 0.0), (0.0, 1700.1), (0.1, -2000.0)])
def test_estop_latches_until_rearm(q_rad: float, force_n: float) -> None:
    d = Driver()
    d.arm()
    cmd = d.tick(q_rad=q_rad, force_n=force_n)
    assert d.sup.state == State.ESTOP
    assert cmd is not None and cmd.current_a == 0.0 and cmd.limit == Limit.ESTOP
    for _ in range(5):
        own = d.tick(q_rad=0.0, force_n=0.0)
        d.agent(0.5)
        assert own is not None and own.current_a == 0.0 and d.sup.state == State.ESTOP
    assert d.sup.counters.estop == 1


def test_rearm_after_estop_needs_area_clear_and_limits_clear() -> None:
    d = Driver()
    d.arm()
    d.tick(q_rad=0.4)
    result = d.sup.rearm(False, True, "", d.t_s)
    assert not result.success and "area_clear" in result.message and result.state == State.ESTOP
    d.tick(q_rad=0.37)
    result = d.sup.rearm(True, False, "", d.t_s)
    assert not result.success and "0.37 rad" in result.message
    d.tick(q_rad=0.1, force_n=1800.0)
    result = d.sup.rearm(True, False, "", d.t_s)
    assert not result.success and "1800 N" in result.message
    d.tick(q_rad=0.1, force_n=100.0)
    d.agent(0.0)  # the agent kept answering (late: the supervisor answers while latched)
    result = d.sup.rearm(True, False, "checked", d.t_s)  # encoder confirmation not needed after ESTOP
    assert result.success and d.sup.state == State.ARMED
    assert d.sup.counters.rearm == 1 and d.sup.counters.rearm_refused == 3
    cmds = [d.step(0.2, q_rad=0.1) for _ in range(3)]
    assert [c.llc_rearm for c in cmds] == [True, False, False]  # clears the LLC's e-stop once


def test_remote_shutoff_latches_answers_the_open_tick_and_disables_the_motor() -> None:
    d = Driver()
    d.arm()
    d.tick()  # open tick: the agent has not answered yet
    ok, message, cmd = d.sup.remote_shutoff(d.t_s)
    assert ok and "SHUTOFF" in message
    assert cmd is not None and cmd.llc_seq == d.seq and cmd.current_a == 0.0 and not cmd.motor_enable
    assert cmd.limit == Limit.SHUTOFF
    assert d.agent(0.5) is None  # that tick is answered
    own = d.tick()
    assert own is not None and own.current_a == 0.0 and not own.motor_enable
    ok, message, cmd = d.sup.remote_shutoff(d.t_s)
    assert ok and "already" in message and cmd is None and d.sup.counters.shutoff == 1


def test_rearm_after_shutoff_needs_the_encoder_confirmation() -> None:
    d = Driver()
    d.arm()
    d.sup.remote_shutoff(d.t_s)
    d.tick()
    d.agent(0.0)
    result = d.sup.rearm(True, False, "", d.t_s)
    assert not result.success and "encoder_recalibrated" in result.message and d.sup.state == State.SHUTOFF
    result = d.sup.rearm(True, True, "recalibrated", d.t_s)
    assert result.success and d.sup.state == State.ARMED
    cmd = d.step(0.3)
    assert cmd.current_a == 0.3 and cmd.motor_enable and cmd.llc_rearm


def test_shutoff_cancels_a_rearm_not_yet_sent() -> None:
    d = Driver()
    d.arm()
    d.tick(q_rad=0.4)
    d.tick(q_rad=0.0)
    assert d.sup.rearm(True, False, "", d.t_s).success
    d.sup.remote_shutoff(d.t_s)
    cmds = [d.tick() for _ in range(3)]
    assert all(c is not None and not c.llc_rearm and c.current_a == 0.0 for c in cmds)


def test_shutoff_disabled_by_parameter_is_refused_with_the_reason() -> None:
    d = Driver(shutoff_enabled=False)
    d.arm()
    ok, message, cmd = d.sup.remote_shutoff(d.t_s)
    assert not ok and "shutoff_enabled" in message and cmd is None and d.sup.state == State.ARMED


def test_rearm_refused_without_fresh_sensors() -> None:
    d = Driver()
    assert not d.sup.rearm(True, True, "", d.t_s).success  # no data at all
    d.arm()
    d.sup.remote_shutoff(d.t_s)
    d.sup.check_timeouts(d.t_s + 1.0)
    d.sup.check_timeouts(d.t_s + 1.02)
    result = d.sup.rearm(True, True, "", d.t_s + 1.02)
    assert not result.success and "stale" in result.message


def test_rearm_while_armed_sends_the_llc_rearm_only() -> None:
    d = Driver()
    d.arm()
    result = d.sup.rearm(True, False, "", d.t_s)
    assert result.success and "nothing latched" in result.message and d.sup.state == State.ARMED
    assert d.step(0.1).llc_rearm


def test_stale_sensors_on_the_timer_then_recovery() -> None:
    d = Driver(sensor_timeout_s=0.04, agent_timeout_s=0.1)
    d.arm()
    d.step(0.2)
    d.sup.check_timeouts(d.t_s + 0.04)
    assert d.sup.state == State.ARMED  # exactly the timeout is not yet stale
    d.sup.check_timeouts(d.t_s + 0.0401)
    assert d.sup.state == State.ARMED  # too old once: the tick may be waiting in the executor's queue
    d.sup.check_timeouts(d.t_s + 0.06)
    assert d.sup.state == State.STALE and d.sup.status().mechanism == Limit.STALE
    assert "sensor" in d.sup.status().reason
    own = d.tick()
    assert d.sup.state == State.ARMED and own is None  # a fresh tick and a fresh agent: armed again


@pytest.mark.parametrize("field", ["q_rad", "force_n", "q_dot_rad_s", "q_ddot_rad_s2"])
def test_non_finite_sensor_value_gives_zero(field: str) -> None:
    d = Driver()
    d.arm()
    values = {"q_rad": 0.0, "force_n": 0.0, "q_dot_rad_s": 0.0, "q_ddot_rad_s2": 0.0, field: math.nan}
    q, f = values.pop("q_rad"), values.pop("force_n")
    cmd = d.tick(q_rad=q, force_n=f, **values)
    assert cmd is not None and cmd.current_a == 0.0 and cmd.limit == Limit.INVALID
    assert d.sup.state == State.STALE and field in d.sup.status().reason


def test_dead_agent_goes_stale_within_the_timeout_and_the_supervisor_answers() -> None:
    d = Driver(agent_timeout_s=0.03)
    d.arm()
    d.step(0.5)
    answers = [d.tick() for _ in range(4)]
    # Ticks 10, 20, 30 ms after the agent's last answer are still awaited; at 40 ms it is stale.
    assert answers[:3] == [None, None, None]
    assert answers[3] is not None and answers[3].current_a == 0.0 and answers[3].limit == Limit.STALE
    assert d.sup.state == State.STALE and d.sup.counters.stale == 1


def test_a_live_agent_that_fell_behind_while_the_supervisor_answered_is_not_stale() -> None:
    """Lockstep runs ahead of the agent in BOUNDARY; its answers then are for past ticks."""
    d = Driver(agent_timeout_s=0.03)
    d.arm()
    for _ in range(10):
        d.tick(q_rad=0.3)
        d.agent(0.1, seq=d.seq - 24)  # alive, six ticks behind
    assert d.sup.state == State.BOUNDARY
    d.tick(q_rad=0.1)  # back inside: the agent is awaited, not declared stale
    assert d.sup.state == State.ARMED
    assert d.agent(0.1) is not None  # it caught up


def test_an_agent_that_never_answers_the_open_tick_goes_stale() -> None:
    d = Driver(agent_timeout_s=0.03)
    d.arm()
    d.step(0.1)
    states, answers = [], []
    for _ in range(4):
        answers.append(d.tick())
        states.append((d.sup.state, d.sup.status().reason))
        d.agent(0.1, seq=d.seq - 8)  # alive but always two ticks late
    assert [s for s, _ in states[:3]] == [State.ARMED] * 3 and answers[:3] == [None] * 3
    assert states[3][0] == State.STALE and "not answered" in states[3][1]
    assert answers[3] is not None and answers[3].current_a == 0.0


def test_a_tick_between_two_timer_checks_clears_the_suspicion() -> None:
    d = Driver(sensor_timeout_s=0.04)
    d.arm()
    d.sup.check_timeouts(d.t_s + 0.05)
    d.t_s += 0.04
    d.step(0.1)  # the tick that was waiting in the queue
    d.sup.check_timeouts(d.t_s + 0.01)
    assert d.sup.state == State.ARMED


def test_stale_agent_is_armed_again_only_by_a_new_command() -> None:
    d = Driver(agent_timeout_s=0.03)
    d.arm()
    d.step(0.2)
    answers = [d.tick() for _ in range(4)]
    assert answers[3] is not None and d.sup.state == State.STALE
    for _ in range(20):  # the supervisor answers every tick itself, whatever the time
        cmd = d.tick()
        assert cmd is not None and cmd.current_a == 0.0 and d.sup.state == State.STALE
    d.agent(0.2)  # a late answer, but proof of life
    assert d.sup.state == State.ARMED
    assert d.step(0.2).current_a == 0.2


def test_an_agent_that_signs_off_disarms_at_once_and_its_silence_is_no_stale() -> None:
    d = Driver(agent_timeout_s=0.03)
    d.arm()
    d.step(0.4)
    assert d.tick() is None  # awaited: the agent stops before answering it
    cmd = d.sup.agent_signed_off(d.seq - 4, d.t_s)
    assert cmd is not None and cmd.llc_seq == d.seq and cmd.current_a == 0.0 and cmd.limit == Limit.DISARMED
    assert d.sup.state == State.DISARMED and "signed off after tick" in d.sup.status().reason
    for _ in range(50):  # half a second of silence: answered with zero, no STALE
        cmd = d.tick()
        assert cmd is not None and cmd.current_a == 0.0 and d.sup.state == State.DISARMED
    assert d.sup.counters.stale == 0
    d.agent(0.3)  # the next agent (a resumed trainer) arms as at start-up
    assert d.sup.state == State.ARMED and d.step(0.3).current_a == 0.3


def test_a_sign_off_beyond_the_boundary_gives_zero_not_the_restoring_current() -> None:
    # As before an agent's first command: the restoring current hands control back to an agent, and none is left.
    d = Driver()
    d.arm()
    d.tick(q_rad=0.3)
    assert d.sup.state == State.BOUNDARY
    assert d.sup.agent_signed_off(d.seq, d.t_s) is None  # the tick was answered (restoring) already
    cmd = d.tick(q_rad=0.3)
    assert cmd is not None and cmd.current_a == 0.0 and d.sup.state == State.DISARMED


def test_a_sign_off_leaves_a_latch_latched() -> None:
    d = Driver()
    d.arm()
    d.sup.remote_shutoff(d.t_s)
    d.sup.agent_signed_off(d.seq, d.t_s)
    assert d.sup.state == State.SHUTOFF
    d.agent(0.1)
    assert d.sup.state == State.SHUTOFF  # only a re-arm leaves it, a new agent or not


def test_late_agent_answers_are_dropped() -> None:
    d = Driver()
    d.arm()
    d.tick()
    old = d.seq
    d.tick()
    assert d.agent(0.5, seq=old) is None
    assert d.sup.counters.agent_late == 1
    assert d.agent(0.5).current_a == 0.5  # type: ignore[union-attr]


def test_llc_restart_resynchronises() -> None:
    d = Driver()
    d.arm()
    d.seq = 10_000_000
    d.step(0.2)
    d.seq = 0  # the LLC restarted
    cmd = d.tick()
    assert cmd is not None  # an agent answering old seqs is gone: the supervisor answers itself
    assert d.sup.counters.resyncs == 1
    d.agent(0.2)
    assert d.step(0.2).current_a == 0.2


def test_repeated_tick_is_ignored() -> None:
    d = Driver()
    d.arm()
    tick = SensorTick(d.seq, d.t_s, 0.0, 0.0)
    assert d.sup.on_tick(tick, d.t_s) is None
    assert d.sup.counters.ticks == 1


# ---- each switch turns its mechanism off, and only it ------------------------------------------------
def test_saturation_switch() -> None:
    d = Driver(saturation_enabled=False)
    d.arm()
    assert d.step(1.2).current_a == 1.2
    cmd = d.step(1e308)
    assert cmd.current_a == 1.5 and cmd.limit == Limit.CLAMP  # the current monitor still acts


def test_current_monitor_switch_and_its_limit() -> None:
    d = Driver(saturation_enabled=False, current_limit_a=1.0)
    d.arm()
    assert d.step(1.2).current_a == 1.0
    d = Driver(saturation_enabled=False, current_monitor_enabled=False)
    d.arm()
    assert d.step(1.4).current_a == 1.4
    assert d.step(math.nan).current_a == 0.0  # a non-finite output never goes out, switch or not


def test_boundary_switch() -> None:
    d = Driver(boundary_enabled=False)
    d.arm()
    assert d.step(0.5, q_rad=0.3).current_a == 0.5 and d.sup.state == State.ARMED


def test_estop_switch() -> None:
    d = Driver(estop_enabled=False, boundary_enabled=False)
    d.arm()
    assert d.step(0.5, q_rad=0.4, force_n=2000.0).current_a == 0.5 and d.sup.state == State.ARMED


def test_stale_switch() -> None:
    d = Driver(stale_enabled=False)
    d.arm()
    for _ in range(10):
        d.tick()
    assert d.sup.state == State.ARMED
    cmd = d.step(math.nan)
    assert cmd.current_a == 0.0 and cmd.limit == Limit.INVALID


@pytest.mark.parametrize("kwargs, name", [
    ({"boundary_rad": 0.35}, "boundary_rad"),
    ({"boundary_hysteresis_rad": 0.3}, "boundary_hysteresis_rad"),
    ({"agent_limit_a": 2.0}, "agent_limit_a"),
    ({"current_limit_a": -1.0}, "current_limit_a"),
    ({"sensor_timeout_s": 0.0}, "sensor_timeout_s"),
    ({"restoring_current_a": math.nan}, "restoring_current_a"),
])
def test_bad_config_names_the_parameter(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(ConfigError, match=f"'{name}'"):
        SafetyConfig(**kwargs)  # type: ignore[arg-type]


def test_transitions_are_reported_once_each() -> None:
    d = Driver()
    d.arm()
    for _ in range(3):
        d.step(0.0)
    d.tick(q_rad=0.3)
    d.tick(q_rad=0.3)
    d.tick(q_rad=0.4)
    transitions = d.sup.pop_transitions()
    assert [(t.from_state, t.to_state) for t in transitions] == [
        (State.DISARMED, State.ARMED), (State.ARMED, State.BOUNDARY), (State.BOUNDARY, State.ESTOP)]
    assert d.sup.pop_transitions() == []
    assert d.sup.status().counters.transitions == 3


def test_the_estop_switch_latches_shutoff_and_its_release_is_no_restart() -> None:
    d = Driver()
    d.arm()
    assert d.step(0.3).current_a == 0.3
    d.tick()  # open tick: the press answers it
    cmd = d.sup.estop_switch(True, d.t_s)
    assert cmd is not None and cmd.current_a == 0.0 and not cmd.motor_enable
    assert d.sup.state == State.SHUTOFF and "e-stop switch pressed" in d.sup.status().reason
    assert d.sup.estop_switch(True, d.t_s) is None and d.sup.counters.shutoff == 1  # a repeat is no new press
    result = d.sup.rearm(True, True, "", d.t_s)
    assert not result.success and "still pressed" in result.message
    d.sup.estop_switch(False, d.t_s)  # released: the motor has power again, the supervisor stays latched
    for _ in range(5):
        cmd = d.step(0.3)
        assert cmd.current_a == 0.0 and not cmd.motor_enable and d.sup.state == State.SHUTOFF
    assert d.sup.rearm(True, True, "switch released", d.t_s).success
    assert d.step(0.3).current_a == 0.3
