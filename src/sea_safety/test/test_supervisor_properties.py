"""Hypothesis: arbitrary sequences of sensor ticks, agent commands, timeouts and service calls never break
the supervisor's invariants (output bounds per state, one command per tick, latches, the restoring sign)."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from sea_safety.supervisor import Command, Limit, SafetyConfig, SensorTick, State, Supervisor

ZERO_STATES = {State.ESTOP, State.SHUTOFF, State.STALE, State.DISARMED}
LATCHED = {State.ESTOP, State.SHUTOFF}
NASTY = [math.nan, math.inf, -math.inf, 1e308, -1e308, 0.75, -0.75, 0.7500001, -1.5, 1.5000001, 0.0, -0.0]

angles = st.one_of(
    st.floats(-0.5, 0.5),
    st.sampled_from([0.0, 0.2, -0.2, 0.25, -0.25, 0.2501, 0.35, 0.3501, -0.3501, 0.5, math.nan, math.inf]),
)
forces = st.one_of(
    st.floats(-2500.0, 2500.0),
    st.sampled_from([0.0, 1700.0, 1700.01, -1700.01, 3000.0, math.nan, -math.inf]),
)
currents = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(NASTY))
configs = st.builds(
    SafetyConfig,
    agent_limit_a=st.sampled_from([0.75, 0.5]),
    boundary_hysteresis_rad=st.sampled_from([0.0, 0.05, 0.1]),
    restoring_current_a=st.sampled_from([0.1, 0.2, 0.75, 1.5]),
    agent_timeout_s=st.sampled_from([0.02, 0.03, 0.05]),
    sensor_timeout_s=st.sampled_from([0.02, 0.04]),
)


class SupervisorMachine(RuleBasedStateMachine):
    """Plays driver, agent and operator against one Supervisor and checks every command it emits."""

    @initialize(config=configs)
    def start(self, config: SafetyConfig) -> None:
        self.cfg = config
        self.sup = Supervisor(config)
        self.seq = 0
        self.t_s = 50.0
        self.q_rad = 0.0
        self.force_n = 0.0
        self.last_seq: int | None = None
        self.latched = False  # the model: ESTOP or SHUTOFF entered, no successful re-arm since
        self.shutoff = False
        self.rearm_owed = False  # a successful re-arm whose llc_rearm has not gone out yet
        self.commands = 0
        self.stamps: dict[int, float] = {}  # tick seq -> LLC stamp, for the agent's age
        self.agent_heard = False  # a command came since the agent was last judged stale
        self.suspect = False  # the last timer check found the newest tick too old
        self.wait_since_s: float | None = None  # first tick awaiting the agent with nothing answered since
        self.switch_pressed = False  # the LLC's e-stop switch, as last reported
        self.signed_off = False  # the agent signed off, no agent command since
        self.last_state: State | None = None  # the state of the last command emitted

    # ---- the world ----------------------------------------------------------------------------------
    @rule(q=angles, force=forces, skipped=st.integers(0, 3))
    def tick(self, q: float, force: float, skipped: int) -> None:
        self.seq += 4 * (1 + skipped)
        self.t_s += 0.01 * (1 + skipped)
        self.q_rad, self.force_n = q, force
        self.stamps[self.seq] = self.t_s
        cmd = self.sup.on_tick(SensorTick(self.seq, self.t_s, q, force), self.t_s)
        finite = math.isfinite(q) and math.isfinite(force)
        if self.cfg.estop_enabled and finite and (abs(q) > self.cfg.estop_q_rad
                                                  or abs(force) > self.cfg.estop_force_n):
            assert self.sup.state in LATCHED, f"limit exceeded (q={q}, F={force}) but {self.sup.state.name}"
            self.rearm_owed = False
        if not finite:
            assert self.sup.state in LATCHED | {State.STALE}, f"non-finite sensor but {self.sup.state.name}"
        if self.sup.state == State.ARMED:
            # Armed means: the agent spoke since it was last judged stale, and the ticks it is
            # awaited on (nothing answered since the first of them) span less than agent_timeout_s.
            assert self.agent_heard, "armed without a command since the agent went stale"
            if cmd is None and self.wait_since_s is None:
                self.wait_since_s = self.t_s
            assert self.wait_since_s is None or self.t_s - self.wait_since_s < self.cfg.agent_timeout_s - 1e-9
        elif self.sup.state == State.STALE and self._agent_timed_out(self.sup.status().reason):
            self.agent_heard = False
        self.suspect = False
        self._check(cmd)

    @staticmethod
    def _agent_timed_out(reason: str) -> bool:
        """STALE because the agent went quiet; an agent that sent a non-finite command is alive."""
        return reason.startswith("agent stale") or "has not answered" in reason

    @rule(current=currents, offset=st.sampled_from([0, 0, 0, -4, 4, -40]))
    def agent(self, current: float, offset: int) -> None:
        self.agent_heard = True
        self.signed_off = False
        self._check(self.sup.on_agent_command(self.seq + offset, current, self.t_s))

    @rule(offset=st.sampled_from([0, -4, -40]))
    def agent_signs_off(self, offset: int) -> None:
        self.agent_heard = False
        self.signed_off = True
        cmd = self.sup.agent_signed_off(self.seq + offset, self.t_s)
        assert self.sup.state in LATCHED | {State.STALE, State.DISARMED}, self.sup.state.name
        self._check(cmd)

    @rule(dt=st.floats(0.0, 0.2))
    def time_passes(self, dt: float) -> None:
        self.t_s += dt
        self.sup.check_timeouts(self.t_s)
        last_tick_s = self.stamps.get(self.seq)
        too_old = last_tick_s is not None and self.t_s - last_tick_s > self.cfg.sensor_timeout_s + 1e-9
        if too_old and self.suspect:  # two checks in a row, no tick between
            assert self.sup.state in LATCHED | {State.STALE}, "sensors stale but " + self.sup.state.name
        self.suspect = too_old

    @rule()
    def remote_shutoff(self) -> None:
        ok, _, cmd = self.sup.remote_shutoff(self.t_s)
        assert ok and self.sup.state == State.SHUTOFF
        self.shutoff = True
        self.rearm_owed = False
        self._check(cmd)

    @rule(pressed=st.booleans())
    def estop_switch(self, pressed: bool) -> None:
        cmd = self.sup.estop_switch(pressed, self.t_s)
        if pressed:
            assert self.sup.state == State.SHUTOFF  # a press latches, a repeated press too
            if not self.switch_pressed:
                self.shutoff = True
                self.rearm_owed = False
        else:
            assert cmd is None  # a release changes nothing: it is no restart
        self.switch_pressed = pressed
        self._check(cmd)

    @rule(area_clear=st.booleans(), encoder=st.booleans())
    def rearm(self, area_clear: bool, encoder: bool) -> None:
        was = self.sup.state
        result = self.sup.rearm(area_clear, encoder, "", self.t_s)
        if result.success:
            assert area_clear and not self.switch_pressed
            assert encoder or was != State.SHUTOFF
            assert math.isfinite(self.q_rad) and abs(self.q_rad) <= self.cfg.estop_q_rad
            assert math.isfinite(self.force_n) and abs(self.force_n) <= self.cfg.estop_force_n
            assert self.sup.state not in LATCHED
            self.latched = self.shutoff = False
            self.rearm_owed = True
        else:
            assert result.message.startswith("refused")
            assert self.sup.state == was

    # ---- the invariants -----------------------------------------------------------------------------
    def _check(self, cmd: Command | None) -> None:
        if self.sup.state in LATCHED:
            self.latched = True
        if cmd is None:
            return
        self.commands += 1
        self.wait_since_s = None
        c = cmd.current_a
        assert math.isfinite(c) and abs(c) <= 1.5, cmd
        if self.last_seq is not None:
            assert cmd.llc_seq > self.last_seq, "two commands for one tick, or an older tick answered"
        self.last_seq = cmd.llc_seq
        if cmd.state == State.ARMED:
            assert abs(c) <= self.cfg.agent_limit_a, cmd
        if self.signed_off:
            # Nobody to hand control to: zero, the restoring current included, and never STALE for it.
            assert c == 0.0 and cmd.state != State.ARMED, cmd
        if cmd.state in ZERO_STATES:
            assert c == 0.0 and math.copysign(1.0, c) == 1.0, cmd  # exactly +0.0
        if cmd.state == State.BOUNDARY and self.last_state != State.BOUNDARY:
            # An excursion begins only with a live agent: a dead one gets no new restoring current.
            assert self.agent_heard, "restoring current for an agent judged stale, with no command since"
        self.last_state = cmd.state
        if cmd.state == State.BOUNDARY:
            # Positive current pushes toward q > 0: restoring means the sign of -q, full magnitude.
            assert c == -math.copysign(self.cfg.restoring_current_a, self.q_rad), (cmd, self.q_rad)
            assert cmd.limit == Limit.BOUNDARY
        assert cmd.motor_enable == (cmd.state != State.SHUTOFF)
        if cmd.llc_rearm:
            assert self.rearm_owed, "llc_rearm without a successful re-arm, or twice"
        self.rearm_owed = False

    @invariant()
    def latched_states_leave_only_through_rearm(self) -> None:
        if self.latched:
            assert self.sup.state in LATCHED, f"left a latched state to {self.sup.state.name} without re-arm"
        if self.shutoff:
            assert self.sup.state == State.SHUTOFF

    @invariant()
    def a_signed_off_agent_is_never_armed_nor_stale(self) -> None:
        if self.signed_off:
            assert self.sup.state not in (State.ARMED, State.BOUNDARY)
            if self.sup.state == State.STALE:  # only for the sensors or two writers, never the silence
                assert "agent" not in self.sup.status().reason or "writers" in self.sup.status().reason

    @invariant()
    def status_is_consistent(self) -> None:
        status = self.sup.status()
        assert status.state == self.sup.state
        assert status.motor_enabled == (not self.shutoff)
        if status.state in ZERO_STATES:
            assert status.mechanism != Limit.NONE


TestSupervisorMachine = SupervisorMachine.TestCase
TestSupervisorMachine.settings = settings(max_examples=300, stateful_step_count=60, deadline=None,
                                          suppress_health_check=[HealthCheck.too_slow])


@given(request_a=currents, q=st.floats(-0.249, 0.249), force=st.floats(-1699.0, 1699.0))
@settings(max_examples=300, deadline=None)
def test_armed_output_is_the_saturated_request(request_a: float, q: float, force: float) -> None:
    sup = Supervisor()
    sup.on_tick(SensorTick(4, 1.0, q, force), 1.0)
    sup.on_agent_command(4, 0.0, 1.0)
    assert sup.state == State.ARMED
    assert sup.on_tick(SensorTick(8, 1.01, q, force), 1.01) is None
    cmd = sup.on_agent_command(8, request_a, 1.01)
    assert cmd is not None
    if math.isfinite(request_a):
        assert cmd.current_a == max(-0.75, min(0.75, request_a))
    else:
        assert cmd.current_a == 0.0 and cmd.limit == Limit.INVALID


@given(
    gain=st.floats(5.0, 20.0),  # rad/s^2 per A: positive current pushes toward q > 0
    restoring_a=st.floats(0.1, 0.5),
    q0=st.floats(-0.2, 0.2),
    outward_a=st.floats(0.0, 0.75),
)
@settings(max_examples=60, deadline=None)
def test_restoring_current_brings_a_toy_pendulum_back_inside(gain: float, restoring_a: float, q0: float,
                                                             outward_a: float) -> None:
    """A toy pendulum driven outward by a wrong-sign agent: every boundary excursion ends back inside."""
    assume(abs(q0) > 1e-3)
    sup = Supervisor(SafetyConfig(restoring_current_a=restoring_a, estop_enabled=False))
    omega2, damping, dt = 9.81 / 0.3, 2.0, 0.001
    q, q_dot, current, seq, t = q0, 0.0, 0.0, 0, 0.0
    excursion_ticks, longest = 0, 0
    for _ in range(800):  # 8 s
        for _ in range(10):  # 1 kHz integration between 100 Hz ticks
            q_ddot = -omega2 * math.sin(q) - damping * q_dot + gain * current
            q_dot += q_ddot * dt
            q += q_dot * dt
        seq, t = seq + 4, t + 0.01
        cmd = sup.on_tick(SensorTick(seq, t, q, 0.0), t)
        answer = sup.on_agent_command(seq, math.copysign(outward_a, q), t)  # always pushes outward
        cmd = cmd or answer
        assert cmd is not None
        current = cmd.current_a
        if sup.state == State.BOUNDARY:
            assert current * q < 0.0  # accelerates toward q = 0
            excursion_ticks += 1
            longest = max(longest, excursion_ticks)
        else:
            excursion_ticks = 0
        assert abs(q) < math.pi / 2
    assert longest < 300, f"stuck beyond the boundary for {longest} ticks"


@given(
    restoring_a=st.floats(0.1, 0.5),
    death_tick=st.integers(250, 500),
    outward_a=st.floats(0.3, 0.75),
    damping=st.floats(0.0, 0.3),
)
@settings(max_examples=60, deadline=None)
def test_a_dead_agent_gets_at_most_one_return_then_zero(restoring_a: float, death_tick: int, outward_a: float,
                                                        damping: float) -> None:
    """A toy pendulum swinging through the boundary; the agent dies at death_tick (it answers no more).

    After the death the motor carries at most the one restoring excursion already begun, then exactly
    zero for good, however often the pendulum swings out again.
    """
    sup = Supervisor(SafetyConfig(restoring_current_a=restoring_a, estop_enabled=False))
    gain, omega2, dt = 15.0, 9.81 / 0.3, 0.001
    q, q_dot, current, seq, t = 0.1, 0.0, 0.0, 0, 0.0
    after: list[tuple[State, float]] = []
    excursions = 0
    for k in range(1200):  # 12 s
        for _ in range(10):
            q_ddot = -omega2 * math.sin(q) - damping * q_dot + gain * current
            q_dot += q_ddot * dt
            q += q_dot * dt
        seq, t = seq + 4, t + 0.01
        cmd = sup.on_tick(SensorTick(seq, t, q, 0.0), t)
        if k < death_tick:  # alive: pushes outward with the swing
            answer = sup.on_agent_command(seq, math.copysign(outward_a, q_dot), t)
            cmd = cmd or answer
        else:
            sup.check_timeouts(t)
        if cmd is None:
            continue  # awaiting the (dead) agent: no command this tick
        current = cmd.current_a
        excursions += cmd.state == State.BOUNDARY
        if k >= death_tick:
            after.append((cmd.state, current))
    assert excursions > 0, "the pendulum never reached the boundary"
    states = [s for s, _ in after]
    first_other = next((i for i, s in enumerate(states) if s != State.BOUNDARY), len(states))
    assert all(s == State.BOUNDARY for s in states[:first_other])  # the excursion begun before the death
    assert all(c == 0.0 and s != State.BOUNDARY for s, c in after[first_other:]), after[first_other:][:5]
    assert after, "no command after the death"
