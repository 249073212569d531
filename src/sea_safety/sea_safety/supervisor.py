"""The safety supervisor's decision logic: a plain, ROS-free state machine that gates the agent's current.

The node (``supervisor_node``) feeds it sensor ticks, agent requests, timer checks and service calls,
and publishes what it returns. Everything here is deterministic in the times it is given, so the
hypothesis tests drive it directly.

States, by priority (the first that applies wins)::

    SHUTOFF   remote shutoff (6) latched: zero current, motor disabled      (leave: re-arm)
    ESTOP     |q| or |F| beyond the e-stop limits (1), latched: zero current (leave: re-arm)
    DISARMED  no sensor tick yet: zero current
    STALE     sensors older than sensor_timeout_s or a non-finite sensor value: zero current
    DISARMED  no agent command yet, or the agent signed off (it stopped): zero current
    BOUNDARY  |q| beyond the learning boundary (2) (hysteresis on the way back): restoring
              current of sign -q, whatever the agent asks. Entered only while the agent is live
              (a command since it was last judged stale); once entered it lasts until q is back
              inside, even if the agent dies meanwhile
    STALE     the agent is silent or not keeping up (below), or sent a non-finite value: zero
    ARMED     the agent's request passes, saturated to +-agent_limit_a

Whatever the state, a non-finite output is replaced by 0 and the current monitor (3) clamps
the output to +-current_limit_a (never above the supply's 1.5 A). The numbers are the paper's
(README "Safety"): 1 e-stop limits, 2 learning boundary, 3 current monitor, 4 e-stop switch (in
sea_sim), 5 remote monitoring (/safety/status, published by the node), 6 remote shutoff.

The tick contract (docs/architecture.md): at most one command per LLC sequence number; in
ARMED the supervisor waits for the agent's answer to tick k, in every other state it answers
tick k itself as soon as the sensors of tick k are in.

The restoring current hands control back to the agent. With the agent dead there is nobody to hand it
to: an excursion that began before the death still ends with q back inside (the stand away from its
e-stop limits), then the motor stays at zero, however the pendulum swings, until the agent commands
again. Hysteresis makes the restoring current add energy on each excursion, so a dead agent gets at
most one: the stand is left passive, and the e-stop limits still latch.

An agent that stops on purpose signs off (``agent_signed_off``: a command with LIMIT_DISARMED on
/agent/current_cmd): DISARMED, zero current at once, as before its first command; its silence after
that is no STALE, and the next agent command arms again. A stop is then no fault in the counters and
the log, and the motor gets its zero without waiting ``agent_timeout_s``.

The agent is judged by the ticks, in LLC time: it is stale when the supervisor has waited for its
answer on ticks spanning ``agent_timeout_s`` (from the first tick it waited on, unanswered, to the
newest), and it is armed again only by a command that arrives after that. Not by the time since
its last message: while the supervisor answers the ticks itself (BOUNDARY, STALE, ...) a lockstep
graph no longer waits for the agent, so simulated time then measures the graph's speed, not the
agent's liveness, and a live agent's answers are for ticks already past.

Sensors are judged on the ROS clock by ``check_timeouts`` (a timer): stale when two consecutive
checks, with no tick between them, find the newest tick older than ``sensor_timeout_s``. The
second check is there because rclpy's executor runs ready timers before ready subscriptions: the
first finding may concern a tick that is already waiting in the queue.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any

from sea_common.params import check_fields, config_from, param
from sea_common.tick_join import JoinedTick

# The supply's current limit [A]: no configuration may command more than this.
SUPPLY_LIMIT_A = 1.5
# The LLC's sequence numbers wrap at 2**32; compare them on the ring (RFC 1982).
_SEQ_MOD = 1 << 32
# A tick this far behind the newest one means the LLC restarted: forget the old sequence.
_RESYNC_SEQ = 4000
# Tick stamps kept to age agent answers (64 ticks = 0.64 s of LLC time at 100 Hz).
_STAMP_RING = 64
# Float slack when comparing an age with a timeout made of whole ticks (e.g. 3 x 0.01 s).
_TIME_EPS_S = 1e-9


class State(IntEnum):
    """Supervisor states; the values are sea_msgs/SafetyStatus.STATE_*."""

    DISARMED = 0
    ARMED = 1
    BOUNDARY = 2
    ESTOP = 3
    SHUTOFF = 4
    STALE = 5


class Limit(IntEnum):
    """What acted on the output; the values are sea_msgs/CurrentCommand.LIMIT_*."""

    NONE = 0
    SATURATION = 1
    BOUNDARY = 2
    ESTOP = 3
    SHUTOFF = 4
    STALE = 5
    INVALID = 6
    CLAMP = 7
    DISARMED = 8


class ConfigError(ValueError):
    """The supervisor's configuration is inconsistent; the message names the parameter."""


@dataclass(frozen=True)
class SafetyConfig:
    """Limits and switches of the supervisor's mechanisms (config/safety.yaml, node sea_safety).

    Numbered as the paper (and the README) number its six: 1 e-stop limits, 2 learning boundary,
    3 current monitor, 4 e-stop switch (sea_sim's /sea_sim/estop_switch), 5 remote monitoring
    (/safety/status), 6 remote shutoff. The agent's saturation and the stale-input zero are ours,
    beside the six. Each field is a parameter (sea_common.params.param); construction checks them all.
    """

    saturation_enabled: bool = param(True, "Agent saturation (beside the paper's six): saturate the agent's "
                                     "request to +-agent_limit_a")
    agent_limit_a: float = param(0.75, "Agent saturation (paper: 0.75 A)", "A", 0.0, SUPPLY_LIMIT_A)
    boundary_enabled: bool = param(True, "Mechanism 2: learning boundary with restoring current")
    boundary_rad: float = param(0.25, "Learning boundary on |q| (paper: 0.25 rad)", "rad", 0.01, 0.35)
    boundary_hysteresis_rad: float = param(0.05, "The agent gets control back once |q| < boundary_rad minus "
                                           "this", "rad", 0.0, 0.2)
    restoring_current_a: float = param(0.2, "Constant restoring current beyond the boundary; its sign is that "
                                       "of -q", "A", 0.0, SUPPLY_LIMIT_A)
    estop_enabled: bool = param(True, "Mechanism 1: e-stop limits, the software mirror of the LLC's, latched")
    estop_q_rad: float = param(0.35, "E-stop limit on |q| (paper: 0.35 rad)", "rad", 0.01, 1.0)
    estop_force_n: float = param(1700.0, "E-stop limit on |F| (paper: 1700 N)", "N", 1.0, 5000.0)
    current_monitor_enabled: bool = param(True, "Mechanism 3: current monitor, a hard clamp on every output, "
                                          "whatever the state")
    current_limit_a: float = param(1.5, "Hard clamp (the supply's limit)", "A", 0.0, SUPPLY_LIMIT_A)
    stale_enabled: bool = param(True, "Stale-input zero (beside the paper's six): stale or non-finite inputs "
                                "give zero current")
    sensor_timeout_s: float = param(0.04, "Sensor ticks older than this (ROS clock, on two consecutive checks) "
                                    "are stale (4 ticks)", "s", 0.005, 1.0)
    # Shorter than the driver's 50 ms watchdog, so the supervisor acts first.
    agent_timeout_s: float = param(0.03, "The agent is stale when the ticks it is awaited on span this long "
                                   "unanswered (LLC time); keep it below the driver's cmd_timeout_s", "s",
                                   0.005, 1.0)
    shutoff_enabled: bool = param(True, "Mechanism 6: /remote_shutoff latches SHUTOFF and disables the motor")

    def __post_init__(self) -> None:
        check_fields(self, ConfigError)
        # What one field's range cannot say.
        if self.boundary_hysteresis_rad >= self.boundary_rad:
            raise ConfigError(f"parameter 'boundary_hysteresis_rad': {self.boundary_hysteresis_rad} must lie "
                              f"in [0, boundary_rad) ({self.boundary_rad})")
        if self.boundary_enabled and self.estop_enabled and self.boundary_rad >= self.estop_q_rad:
            raise ConfigError(
                f"parameter 'boundary_rad': {self.boundary_rad} must lie inside estop_q_rad "
                f"({self.estop_q_rad}), or the restoring current never gets a chance"
            )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> SafetyConfig:
        """Build from parameter values by name; unknown names are ignored (they belong to the node)."""
        names = set(cls.__dataclass_fields__)
        return config_from(cls, {k: v for k, v in values.items() if k in names})


@dataclass(frozen=True, slots=True)
class SensorTick:
    """The sensors of one control tick, as the driver published them (one stamp, one LLC seq)."""

    llc_seq: int
    stamp_s: float
    q_rad: float
    force_n: float
    q_dot_rad_s: float = 0.0
    q_ddot_rad_s2: float = 0.0

    @classmethod
    def from_joined(cls, tick: JoinedTick) -> SensorTick:
        """The supervisor's view of a tick joined from the driver's three topics (sea_common.tick_join)."""
        return cls(tick.llc_seq, tick.stamp_ns * 1e-9, tick.q_rad, tick.force_n, tick.q_dot_rad_s,
                   tick.q_ddot_rad_s2)

    def first_non_finite(self) -> str | None:
        """Name and value of the first non-finite field, or None if all are finite."""
        for name in ("q_rad", "force_n", "q_dot_rad_s", "q_ddot_rad_s2", "stamp_s"):
            value = getattr(self, name)
            if not math.isfinite(value):
                return f"{name}={value!r}"
        return None


@dataclass(frozen=True, slots=True)
class Command:
    """What the supervisor publishes on /current_cmd for one tick."""

    llc_seq: int
    current_a: float
    requested_a: float
    limit: Limit
    motor_enable: bool
    llc_rearm: bool
    state: State


@dataclass(frozen=True, slots=True)
class Transition:
    """One state change, to be logged once."""

    time_s: float
    from_state: State
    to_state: State
    mechanism: Limit
    reason: str


@dataclass(frozen=True, slots=True)
class RearmResult:
    """Answer to a re-arm request."""

    success: bool
    message: str
    state: State


@dataclass
class Counters:
    """Event counters since start (reported on /safety/status)."""

    transitions: int = 0
    estop: int = 0
    shutoff: int = 0
    boundary: int = 0
    stale: int = 0
    saturation: int = 0
    clamp: int = 0
    rearm: int = 0
    rearm_refused: int = 0
    ticks: int = 0
    commands: int = 0
    agent_commands: int = 0
    agent_late: int = 0
    resyncs: int = 0
    agents_contested: int = 0  # times a second agent appeared on /agent/current_cmd
    llc_restarts: int = 0  # LLC restarts the driver reported


@dataclass(frozen=True)
class Status:
    """A snapshot for /safety/status."""

    state: State
    mechanism: Limit
    reason: str
    last_change_s: float
    counters: Counters
    motor_enabled: bool
    q_rad: float
    force_n: float


@dataclass
class _AgentRequest:
    llc_seq: int
    current_a: float


@dataclass
class _Latch:
    active: bool = False
    reason: str = ""


def _seq_diff(seq: int, than: int) -> int:
    """Signed distance from ``than`` to ``seq`` on the 2**32 ring."""
    diff = (seq - than) % _SEQ_MOD
    return diff - _SEQ_MOD if diff >= _SEQ_MOD // 2 else diff


def _fmt(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else repr(value)


@dataclass
class Supervisor:
    """The state machine. Times are ROS time [s] (simulated time in the simulated clock modes)."""

    config: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        self.counters = Counters()
        self._state = State.DISARMED
        self._mechanism = Limit.DISARMED
        self._reason = "start-up: no sensor data yet"
        self._last_change_s = 0.0
        self._transitions: list[Transition] = []
        self._shutoff = _Latch()
        self._estop = _Latch()
        self._rearm_pending = False
        self._in_boundary = False
        # Sensors.
        self._tick: SensorTick | None = None
        self._tick_rx_s = 0.0
        self._sensors_stale = False
        self._stale_suspect = False  # the last timer check found the newest tick too old
        self._stamps: OrderedDict[int, float] = OrderedDict()
        self._answered_seq: int | None = None
        self._wait_since_s: float | None = None  # LLC stamp of the first tick awaiting the agent, unanswered
        # Agent.
        self._agent: _AgentRequest | None = None  # newest request by llc_seq
        self._agent_for_tick: _AgentRequest | None = None  # request for a tick not yet seen here
        self._agent_invalid: str | None = None
        self._agent_heard = False  # a command came since the agent was last judged stale
        self._signed_off: str | None = None  # why the agent is gone, after its sign-off (until it commands again)
        self._agents_contested: str | None = None  # why two agents are refused, while they are
        self._estop_switch_pressed = False  # the LLC's e-stop switch, as the driver last reported it

    # ---- inputs -------------------------------------------------------------------------------------
    def on_tick(self, tick: SensorTick, now_s: float) -> Command | None:
        """The sensors of a tick are in. Returns the command for it now, unless the agent is awaited."""
        if self._tick is not None:
            step = _seq_diff(tick.llc_seq, self._tick.llc_seq)
            if step <= 0 and step > -_RESYNC_SEQ:
                return None  # a repeat or an older tick: already dealt with
            if step <= -_RESYNC_SEQ:
                self._resync()
        self.counters.ticks += 1
        self._tick = tick
        self._tick_rx_s = now_s
        self._sensors_stale = self._stale_suspect = False
        self._stamps[tick.llc_seq] = tick.stamp_s
        while len(self._stamps) > _STAMP_RING:
            self._stamps.popitem(last=False)
        self._update(now_s, new_tick=True)
        held = self._agent_for_tick
        if held is not None and held.llc_seq == tick.llc_seq:
            self._agent_for_tick = None
            return self._answer(tick.llc_seq, held.current_a)
        if held is not None and _seq_diff(held.llc_seq, tick.llc_seq) < 0:
            self._agent_for_tick = None  # it answers a tick that never reached us
        if self._state == State.ARMED:
            if self._wait_since_s is None:
                self._wait_since_s = tick.stamp_s
            return None  # wait for the agent's answer to this tick
        return self._answer(tick.llc_seq, self._agent_request_for(tick.llc_seq))

    def on_agent_command(self, llc_seq: int, current_a: float, now_s: float) -> Command | None:
        """The agent's request for tick ``llc_seq``. Returns the command if it answers the open tick."""
        self.counters.agent_commands += 1
        self._signed_off = None
        if self._agents_contested is None:
            self._agent_heard = True  # while two agents write, no command counts as an answer
        request = _AgentRequest(llc_seq, current_a)
        if self._agent is None or _seq_diff(llc_seq, self._agent.llc_seq) > 0 or (
            _seq_diff(llc_seq, self._agent.llc_seq) <= -_RESYNC_SEQ
        ):
            self._agent = request
        if math.isfinite(current_a):
            self._agent_invalid = None
        else:
            self._agent_invalid = f"agent command for tick {llc_seq} is not finite ({current_a!r})"
        tick = self._tick
        if tick is None or _seq_diff(llc_seq, tick.llc_seq) > 0:
            # The agent saw this tick before we did: hold the request until its sensors arrive.
            self._agent_for_tick = request
            self._update(now_s)
            return None
        self._update(now_s)
        if tick is not None and llc_seq == tick.llc_seq and self._unanswered(llc_seq):
            return self._answer(llc_seq, current_a)
        if tick is not None and llc_seq != tick.llc_seq:
            self.counters.agent_late += 1  # answers a tick that is no longer the newest: dropped
        return None

    def agent_signed_off(self, llc_seq: int, now_s: float) -> Command | None:
        """The agent stops on purpose (a trainer's end or Ctrl-C), after its answer to tick ``llc_seq``.

        DISARMED with zero current, as before the first agent command (not even the restoring
        current: nobody is left to hand control back to); no STALE for the silence that follows. The
        next agent command arms again. Returns the zero command for the open tick if it is unanswered.
        """
        self._agent = None
        self._agent_for_tick = None
        self._agent_invalid = None
        self._agent_heard = False
        self._signed_off = f"the agent signed off after tick {llc_seq}: waiting for an agent command"
        return self._zero_open_tick(now_s)

    def check_timeouts(self, now_s: float) -> None:
        """Called by a timer on the ROS clock: sensors that stopped coming make the state STALE.

        Declared on the second consecutive call that finds the newest tick too old (see the module
        docstring); a tick in between clears the suspicion.
        """
        if self._tick is None:
            return
        too_old = now_s - self._tick_rx_s > self.config.sensor_timeout_s + _TIME_EPS_S
        stale = too_old and self._stale_suspect
        self._stale_suspect = too_old
        if stale != self._sensors_stale:
            self._sensors_stale = stale
            self._update(now_s)

    def set_agents_contested(self, reason: str | None, now_s: float) -> Command | None:
        """More than one writer on /agent/current_cmd (reason), or one again (None).

        While contested, both are refused: zero current, STALE with the reason. When one is gone, the
        rules after STALE apply: armed again only by an agent command that comes after that.
        Returns the command for the open tick if it must be answered now.
        """
        if reason == self._agents_contested:
            return None
        if reason is not None and self._agents_contested is None:
            self.counters.agents_contested += 1
        self._agents_contested = reason
        self._agent_heard = False
        self._agent_for_tick = None
        if reason is None:
            self._update(now_s)
            return None
        return self._zero_open_tick(now_s)

    def latch(self, reason: str, now_s: float) -> Command | None:
        """Latch SHUTOFF for a reason of the graph's (the LLC or this supervisor restarted).

        As after /remote_shutoff, only an operator's re-arm (with the encoder confirmed) leaves it:
        what the latch guarded (the LLC's e-stop, this node's state) was lost, so nobody may assume
        the stand is as it was. Returns the command for the open tick if it must be answered now.
        """
        if not self._shutoff.active:
            self._shutoff = _Latch(True, reason)
            self.counters.shutoff += 1
        else:
            self._shutoff = _Latch(True, f"{self._shutoff.reason}; {reason}")
        self._rearm_pending = False
        return self._zero_open_tick(now_s)

    def llc_restarted(self, now_s: float) -> Command | None:
        """The driver saw the LLC restart: forget its old sequence and latch (reason "LLC restarted")."""
        self.counters.llc_restarts += 1
        self._resync()
        self._tick = None  # the old tick's seq means nothing to the new LLC
        return self.latch("LLC restarted", now_s)

    def estop_switch(self, pressed: bool, now_s: float) -> Command | None:
        """The LLC reports its e-stop switch (mechanism 4) pressed or released.

        Pressing it severs motor power in the LLC; releasing it gives the power back, and a stand must
        not start moving on a release (resetting an e-stop is not a restart, IEC 60204-1). So a press
        latches SHUTOFF here, and re-arm is refused while the switch is pressed.
        """
        was = self._estop_switch_pressed
        self._estop_switch_pressed = bool(pressed)
        if pressed and not was:
            return self.latch("e-stop switch pressed (the LLC reports motor power off)", now_s)
        return None

    def remote_shutoff(self, now_s: float) -> tuple[bool, str, Command | None]:
        """Latch SHUTOFF at once. Returns (accepted, message, command for the open tick if any)."""
        if not self.config.shutoff_enabled:
            return False, "remote shutoff is disabled (parameter shutoff_enabled is false)", None
        if self._shutoff.active:
            return True, "already in SHUTOFF: zero current, motor disabled", None
        self._shutoff = _Latch(True, f"remote shutoff at t={now_s:.3f} s")
        self.counters.shutoff += 1
        self._rearm_pending = False  # a re-arm not yet sent must never follow a shutoff
        self._update(now_s)
        command = None
        if self._tick is not None and self._unanswered(self._tick.llc_seq):
            command = self._answer(self._tick.llc_seq, self._agent_request_for(self._tick.llc_seq))
        return True, "SHUTOFF latched: zero current, motor disabled until /safety/rearm", command

    def rearm(self, area_clear: bool, encoder_recalibrated: bool, note: str, now_s: float) -> RearmResult:
        """Leave SHUTOFF or ESTOP if the operator confirmed what is needed and no limit is violated.

        In any other state a successful call only sends the LLC re-arm (it may have latched an
        e-stop between two ticks that the supervisor never saw).
        """
        refusal = self._rearm_refusal(area_clear, encoder_recalibrated)
        if refusal is not None:
            self.counters.rearm_refused += 1
            return RearmResult(False, refusal, self._state)
        was = self._state
        latched = self._shutoff.active or self._estop.active
        self._shutoff = _Latch()
        self._estop = _Latch()
        self._in_boundary = False
        self.counters.rearm += 1
        self._rearm_pending = True
        self._update(now_s, reason_prefix=f"re-armed ({note})" if note else "re-armed")
        if latched:
            message = (f"re-armed from {was.name}: now {self._state.name}; "
                       "LLC re-arm goes with the next command")
        else:
            message = f"nothing latched here ({was.name}); LLC re-arm goes with the next command"
        return RearmResult(True, message, self._state)

    # ---- outputs ------------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self._state

    def status(self) -> Status:
        """A snapshot of state, reason and counters."""
        tick = self._tick
        return Status(
            state=self._state,
            mechanism=self._mechanism,
            reason=self._reason,
            last_change_s=self._last_change_s,
            counters=replace(self.counters),
            motor_enabled=not self._shutoff.active,
            q_rad=tick.q_rad if tick else math.nan,
            force_n=tick.force_n if tick else math.nan,
        )

    def pop_transitions(self) -> list[Transition]:
        """State changes since the last call, oldest first (each is to be logged once)."""
        out, self._transitions = self._transitions, []
        return out

    # ---- internals ----------------------------------------------------------------------------------
    def _resync(self) -> None:
        """The LLC restarted (its sequence jumped far back): forget sequence-bound memory."""
        self.counters.resyncs += 1
        self._stamps.clear()
        self._answered_seq = None
        self._wait_since_s = None
        self._agent = None
        self._agent_for_tick = None

    def _zero_open_tick(self, now_s: float) -> Command | None:
        """The state judged anew after authority was taken away; the open tick, if unanswered, gets zero now."""
        self._update(now_s)
        tick = self._tick
        if tick is not None and self._unanswered(tick.llc_seq):
            return self._answer(tick.llc_seq, 0.0)
        return None

    def _unanswered(self, seq: int) -> bool:
        return self._answered_seq is None or _seq_diff(seq, self._answered_seq) > 0

    def _agent_request_for(self, seq: int) -> float:
        agent = self._agent
        return agent.current_a if agent is not None and agent.llc_seq == seq else 0.0

    def _agent_stale(self) -> str | None:
        """Why the agent counts as stale, or None (see the module docstring)."""
        if not self._agent_heard:
            return "agent stale: waiting for a new agent command"
        timeout = self.config.agent_timeout_s
        tick, since = self._tick, self._wait_since_s
        if tick is not None and since is not None and tick.stamp_s - since >= timeout - _TIME_EPS_S:
            self._agent_heard = False  # armed again only by a command that comes after this
            return f"agent has not answered the ticks of the last {timeout} s"
        return None

    def _limit_violation(self, tick: SensorTick) -> str | None:
        cfg = self.config
        if abs(tick.q_rad) > cfg.estop_q_rad:
            return f"|q| = {_fmt(abs(tick.q_rad))} rad beyond the e-stop limit {cfg.estop_q_rad} rad"
        if abs(tick.force_n) > cfg.estop_force_n:
            return f"|F| = {_fmt(abs(tick.force_n))} N beyond the e-stop limit {cfg.estop_force_n} N"
        return None

    def _rearm_refusal(self, area_clear: bool, encoder_recalibrated: bool) -> str | None:
        if not area_clear:
            return "refused: confirm area_clear (the stand is clear of people and obstacles)"
        if self._estop_switch_pressed:
            return "refused: the e-stop switch is still pressed (motor power off): release it first"
        if self._shutoff.active and not encoder_recalibrated:
            return ("refused: after a remote shutoff, recalibrate the joint encoder "
                    "and confirm encoder_recalibrated")
        tick = self._tick
        if tick is None:
            return "refused: no sensor data yet, the limits cannot be checked"
        if self._sensors_stale:
            return "refused: sensor data is stale, the limits cannot be checked"
        bad = tick.first_non_finite()
        if bad is not None:
            return f"refused: the newest sensor tick is not finite ({bad}), the limits cannot be checked"
        violation = self._limit_violation(tick)
        if violation is not None:
            return f"refused: {violation}"
        return None

    def _update(self, now_s: float, new_tick: bool = False, reason_prefix: str = "") -> None:
        """Work out the state from the latches and the newest inputs; record a change once."""
        cfg = self.config
        tick = self._tick
        state, mechanism, reason = State.ARMED, Limit.NONE, "agent commands pass"
        bad_sensor = tick.first_non_finite() if tick is not None else None
        check_estop = cfg.estop_enabled and not self._estop.active
        if new_tick and check_estop and tick is not None and bad_sensor is None:
            violation = self._limit_violation(tick)
            if violation is not None:
                self._estop = _Latch(True, violation)
                self.counters.estop += 1
                self._rearm_pending = False
        if self._shutoff.active:
            state, mechanism, reason = State.SHUTOFF, Limit.SHUTOFF, self._shutoff.reason
        elif self._estop.active:
            state, mechanism, reason = State.ESTOP, Limit.ESTOP, self._estop.reason
        elif tick is None:
            state, mechanism, reason = State.DISARMED, Limit.DISARMED, "start-up: no sensor data yet"
        elif cfg.stale_enabled and bad_sensor is not None:
            state, mechanism, reason = State.STALE, Limit.INVALID, f"sensor value not finite: {bad_sensor}"
        elif cfg.stale_enabled and self._sensors_stale:
            state, mechanism, reason = (State.STALE, Limit.STALE,
                                        f"no sensor tick for more than {cfg.sensor_timeout_s} s")
        elif self._agents_contested is not None:
            state, mechanism, reason = State.STALE, Limit.STALE, self._agents_contested
        elif self._agent is None:
            # Before the first agent command nothing is armed, not even the restoring current.
            state, mechanism, reason = (State.DISARMED, Limit.DISARMED,
                                        self._signed_off or "waiting for the first agent command")
        elif cfg.boundary_enabled and self._boundary(tick) and (self._agent_heard or self._state == State.BOUNDARY):
            state, mechanism, reason = (State.BOUNDARY, Limit.BOUNDARY,
                                        f"|q| beyond the learning boundary {cfg.boundary_rad} rad: restoring")
        elif cfg.stale_enabled and self._agent_invalid is not None:
            state, mechanism, reason = State.STALE, Limit.INVALID, self._agent_invalid
        elif cfg.stale_enabled and (why := self._agent_stale()) is not None:
            state, mechanism, reason = State.STALE, Limit.STALE, why
        if reason_prefix:
            reason = f"{reason_prefix}; {reason}"
        self._set(state, mechanism, reason, now_s)

    def _boundary(self, tick: SensorTick) -> bool:
        """Learning boundary with hysteresis: enter beyond boundary_rad, leave inside it minus hysteresis."""
        cfg = self.config
        q = abs(tick.q_rad)
        if self._in_boundary:
            self._in_boundary = q >= cfg.boundary_rad - cfg.boundary_hysteresis_rad
        else:
            self._in_boundary = q > cfg.boundary_rad
        return self._in_boundary

    def _set(self, state: State, mechanism: Limit, reason: str, now_s: float) -> None:
        if state == self._state and mechanism == self._mechanism:
            # Same state, newer reason (DISARMED: no sensor data -> no agent command yet): say the true one.
            self._reason = reason
            return
        if state != self._state:
            self.counters.transitions += 1
            if state == State.BOUNDARY:
                self.counters.boundary += 1
            elif state == State.STALE:
                self.counters.stale += 1
            self._transitions.append(Transition(now_s, self._state, state, mechanism, reason))
        self._state, self._mechanism, self._reason = state, mechanism, reason
        self._last_change_s = now_s

    def _answer(self, seq: int, requested_a: float) -> Command:
        """The command for tick ``seq`` in the present state, through the current monitor."""
        cfg = self.config
        state = self._state
        if state == State.ARMED:
            current, limit = requested_a, Limit.NONE
            if not math.isfinite(current):
                current, limit = 0.0, Limit.INVALID  # stale_enabled false: still never pass it on
            elif cfg.saturation_enabled and abs(current) > cfg.agent_limit_a:
                current, limit = math.copysign(cfg.agent_limit_a, current), Limit.SATURATION
                self.counters.saturation += 1
        elif state == State.BOUNDARY and self._tick is not None:
            # Positive current pushes toward q > 0, so the restoring current has the sign of -q.
            current = -math.copysign(cfg.restoring_current_a, self._tick.q_rad)
            limit = Limit.BOUNDARY
        else:
            current, limit = 0.0, self._mechanism if self._mechanism != Limit.NONE else Limit.DISARMED
        if cfg.current_monitor_enabled and abs(current) > cfg.current_limit_a:
            current, limit = math.copysign(cfg.current_limit_a, current), Limit.CLAMP
            self.counters.clamp += 1
        if not math.isfinite(current):
            current, limit = 0.0, Limit.INVALID
        if current == 0.0:
            current = 0.0  # never -0.0: "exactly zero" on the wire
        rearm, self._rearm_pending = self._rearm_pending, False
        self._answered_seq = seq
        self._wait_since_s = None
        self.counters.commands += 1
        return Command(seq, current, requested_a, limit, not self._shutoff.active, rearm, state)
