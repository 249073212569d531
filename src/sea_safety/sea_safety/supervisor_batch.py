"""The supervisor's rules for B in-process stands at once: numpy arrays, held equal to B ``Supervisor``s by a test.

``supervisor.Supervisor`` is the one definition of the safety rules; this is its batched twin for the
subset of inputs the in-process env (``sea_agent.sim.env``) gives it, so that K stacked runs step their
K supervisors as arrays instead of K Python objects. ``test_supervisor_batch.py`` holds it equal to B
scalar supervisors on generated inputs: commands, states, mechanisms, reasons and transitions.

The subset (anything else raises ``SupervisorBatchError``):

- ``on_tick``: each element's ticks come with strictly increasing LLC sequence numbers from 0, less
  than 2**31 apart (no repeats, no LLC restart: on the 2**32 ring that is plain order).
- ``on_agent_command``: the agent answers the element's newest tick (its sequence number), any
  number of times (also not at all); the current may be anything, non-finite included.
- ``rearm``: the operator's re-arm with area_clear and encoder_recalibrated confirmed (the env's at
  reset).
- No timer checks, remote shutoff, e-stop switch, latch, sign-off or second agent: SHUTOFF and the
  sensor timeout are never reached, and ``load`` refuses a supervisor that has reached them.

API:

- ``SupervisorBatch(config, batch_size)``: ``on_tick(llc_seq, stamp_s, q_rad, force_n, q_dot_rad_s,
  q_ddot_rad_s2, now_s, mask=None)`` and ``on_agent_command(llc_seq, current_a, now_s, mask=None)`` ->
  ``BatchCommand``; ``rearm(note, now_s, mask=None)`` -> success per element; ``state`` and
  ``mechanism`` (uint8 arrays [B]), ``reason(b)``, ``pop_transitions()``; ``supervisor(b)`` (element b
  as a scalar ``Supervisor``) and ``load(b, supervisor)``; ``no_command`` (no element answered).
  Arrays have shape (B,); a mask leaves the other elements untouched.
- ``BatchCommand``: B commands, ``answered`` says which elements got one; ``command(b)``,
  ``with_command(b, command)``, ``merged(other, mask)``.

Internally an element's state is the branch of ``Supervisor._update`` that decided it last
(``_BRANCH_*``): state and mechanism follow from it, and so does the reason, except for the texts that
carry values (e-stop, invalid agent command), kept per element when they arise. Counters and the
status snapshot's counters are not kept (the env reads neither): ``supervisor(b)`` starts them at 0.
"""

from __future__ import annotations

import sys
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from sea_safety.supervisor import (
    _TIME_EPS_S,
    Command,
    Limit,
    SafetyConfig,
    SensorTick,
    State,
    Supervisor,
    Transition,
    _AgentRequest,
    _Latch,
)

# The branches of Supervisor._update, by priority; an element's state and mechanism follow from its branch.
_BRANCH_ESTOP = 0  # e-stop latched
_BRANCH_NO_TICK = 1  # no sensor tick yet
_BRANCH_BAD_SENSOR = 2  # a non-finite sensor value
_BRANCH_NO_AGENT = 3  # no agent command yet
_BRANCH_BOUNDARY = 4  # beyond the learning boundary
_BRANCH_BAD_AGENT = 5  # the agent's newest command is not finite
_BRANCH_AGENT_UNHEARD = 6  # no agent command since it was judged stale
_BRANCH_AGENT_TIMEOUT = 7  # the ticks awaiting the agent span agent_timeout_s
_BRANCH_ARMED = 8
_N_BRANCHES = 9
_STATE_OF = np.array([State.ESTOP, State.DISARMED, State.STALE, State.DISARMED, State.BOUNDARY, State.STALE,
                      State.STALE, State.STALE, State.ARMED], np.uint8)
_MECHANISM_OF = np.array([Limit.ESTOP, Limit.DISARMED, Limit.INVALID, Limit.DISARMED, Limit.BOUNDARY,
                          Limit.INVALID, Limit.STALE, Limit.STALE, Limit.NONE], np.uint8)
_SEQ_LIMIT = 1 << 31  # below half the LLC's 2**32 ring, a plain comparison is the ring's


class SupervisorBatchError(ValueError):
    """An input outside the subset the batched supervisor models (see the module docstring)."""


@dataclass(frozen=True)
class BatchCommand:
    """B commands, as ``supervisor.Command`` has them; only elements with ``answered`` got one.

    Read-only by contract (some arrays are shared between batches and read-only in fact).
    """

    answered: np.ndarray  # bool: a command for the element's open tick came out of this call
    llc_seq: np.ndarray  # int64
    current_a: np.ndarray  # float64
    requested_a: np.ndarray  # float64
    limit: np.ndarray  # uint8, Limit
    motor_enable: np.ndarray  # bool
    llc_rearm: np.ndarray  # bool
    state: np.ndarray  # uint8, State

    @classmethod
    def none(cls, batch_size: int) -> BatchCommand:
        """No command for any element."""
        b = batch_size
        return cls(np.zeros(b, bool), np.zeros(b, np.int64), np.zeros(b), np.zeros(b),
                   np.zeros(b, np.uint8), np.ones(b, bool), np.zeros(b, bool), np.zeros(b, np.uint8))

    def with_command(self, b: int, cmd: Command | None) -> BatchCommand:
        """A new batch: this one with element b's entry ``cmd`` (None: no command)."""
        out = BatchCommand(*(getattr(self, f).copy() for f in _COMMAND_FIELDS))
        out.answered[b] = cmd is not None
        if cmd is not None:
            out.llc_seq[b], out.current_a[b], out.requested_a[b] = cmd.llc_seq, cmd.current_a, cmd.requested_a
            out.limit[b], out.motor_enable[b] = int(cmd.limit), cmd.motor_enable
            out.llc_rearm[b], out.state[b] = cmd.llc_rearm, int(cmd.state)
        return out

    def command(self, b: int) -> Command | None:
        """Element b's command as a scalar ``Command``, or None."""
        if not self.answered[b]:
            return None
        return Command(int(self.llc_seq[b]), float(self.current_a[b]), float(self.requested_a[b]),
                       Limit(int(self.limit[b])), bool(self.motor_enable[b]), bool(self.llc_rearm[b]),
                       State(int(self.state[b])))

    def merged(self, other: BatchCommand, mask: np.ndarray) -> BatchCommand:
        """A new batch: ``other``'s entries where ``mask``, this one's elsewhere."""
        return BatchCommand(*(np.where(mask, getattr(other, f), getattr(self, f)) for f in _COMMAND_FIELDS))


_COMMAND_FIELDS = tuple(BatchCommand.__dataclass_fields__)


class SupervisorBatch:
    """B supervisors' in-process behaviour as arrays (see the module docstring)."""

    def __init__(self, config: SafetyConfig, batch_size: int) -> None:
        if batch_size < 1:
            raise SupervisorBatchError(f"batch_size must be >= 1, got {batch_size}")
        self.config = config
        self.batch_size = b = int(batch_size)
        self._reference = Supervisor(config)  # lends its message texts (its state is never used)
        self.no_command = BatchCommand.none(b)
        self._motor_on = np.ones(b, bool)  # every command's motor_enable (SHUTOFF is never reached)
        for shared in (*(getattr(self.no_command, f) for f in _COMMAND_FIELDS), self._motor_on):
            shared.flags.writeable = False
        self._all = np.ones(b, bool)
        self._cond = np.zeros((_N_BRANCHES, b), bool)  # one row per branch; the first True one decides
        self._cond[_BRANCH_ARMED] = True
        self._branch = np.full(b, _BRANCH_NO_TICK, np.uint8)
        self.state = _STATE_OF[self._branch]
        self.mechanism = _MECHANISM_OF[self._branch]
        self._last_change_s = np.zeros(b)
        # The newest tick, and what the rules ask of it (computed once per tick).
        self._has_tick = np.zeros(b, bool)
        self._seq = np.full(b, -1, np.int64)  # -1 before the first tick: any first seq is newer
        # The tick's values, one row each (views, written in place), so that one call judges them all.
        self._values = np.zeros((5, b))
        self._stamp_s, self._q_rad, self._force_n, self._q_dot_rad_s, self._q_ddot_rad_s2 = self._values
        self._rx_s = np.zeros(b)
        self._bad = np.zeros(b, bool)  # a non-finite value in the tick
        self._over = np.zeros(b, bool)  # |q| or |F| beyond the e-stop limits
        self._beyond = np.zeros(b, bool)  # |q| > boundary_rad
        self._outside = np.zeros(b, bool)  # |q| >= boundary_rad - boundary_hysteresis_rad
        # Latches and flags.
        self._estop = np.zeros(b, bool)
        self._in_boundary = np.zeros(b, bool)
        self._rearm_pending = np.zeros(b, bool)
        self._answered_seq = np.full(b, -1, np.int64)  # -1: nothing answered yet
        self._waiting = np.zeros(b, bool)  # a tick awaits the agent, unanswered since _wait_since_s
        self._wait_since_s = np.zeros(b)
        self._agent_seq = np.full(b, -1, np.int64)  # the held agent request's tick; -1: none
        self._agent_a = np.zeros(b)
        self._invalid = np.zeros(b, bool)  # the agent's newest command is not finite
        self._heard = np.zeros(b, bool)  # a command came since the agent was last judged stale
        # Texts with values, per element, kept only while they apply.
        self._estop_reasons: dict[int, str] = {}
        self._invalid_reasons: dict[int, str] = {}
        self._reasons: dict[int, str] = {}  # the reason until the element's next update (re-arm, load)
        self._transitions: list[tuple[int, Transition]] = []

    # ---- inputs -------------------------------------------------------------------------------------
    def on_tick(self, llc_seq: np.ndarray, stamp_s: np.ndarray, q_rad: np.ndarray, force_n: np.ndarray,
                q_dot_rad_s: np.ndarray, q_ddot_rad_s2: np.ndarray, now_s: np.ndarray,
                mask: np.ndarray | None = None) -> BatchCommand:
        """The sensors of a tick are in (``Supervisor.on_tick`` per element): the commands due now."""
        seq = np.array(llc_seq, np.int64)  # a copy: the commands keep it
        m = self._all if mask is None else np.asarray(mask, bool)
        stale = seq <= self._seq
        if mask is not None:
            stale &= m
        if np.count_nonzero(stale):  # (the first tick's _seq is -1: a negative seq is refused too)
            raise SupervisorBatchError(f"elements {np.flatnonzero(stale).tolist()}: a tick must have a newer "
                                       "llc_seq than the last (repeats and LLC restarts are the scalar Supervisor's)")
        values = self._values
        if mask is None:
            self._seq = seq.copy()  # not the commands' array: masked ticks write into it
            values[0], values[1], values[2], values[3], values[4] = stamp_s, q_rad, force_n, q_dot_rad_s, q_ddot_rad_s2
            self._rx_s = np.array(now_s, np.float64)
            self._has_tick.fill(True)
        else:
            for row, new in zip((self._seq, *values, self._rx_s),
                                (seq, stamp_s, q_rad, force_n, q_dot_rad_s, q_ddot_rad_s2, now_s), strict=True):
                np.copyto(row, new, where=m, casting="unsafe")
            self._has_tick |= m
        self._judge_ticks()
        # An armed element whose tick changes nothing (inside the limits and the boundary, awaiting no
        # older tick) stays armed: the full update would decide so too.
        trouble = self._bad | self._over | self._beyond | self._in_boundary | self._waiting
        trouble |= self._branch != _BRANCH_ARMED
        if mask is None and not np.count_nonzero(trouble):
            self._forget_reasons(None)
            self._wait_since_s = self._stamp_s.copy()  # every element waits for the agent's answer
            self._waiting.fill(True)
            return self.no_command
        if np.count_nonzero(trouble & m):
            self._update(m, np.asarray(now_s, np.float64), new_tick=True)
        else:
            self._forget_reasons(mask)
        armed = (self._branch == _BRANCH_ARMED) & m
        # Armed: wait for the agent's answer to this tick; every other state answers it now.
        start = armed & ~self._waiting
        np.copyto(self._wait_since_s, self._stamp_s, where=start)
        self._waiting |= armed
        due = m & ~armed
        if not np.count_nonzero(due):
            return self.no_command
        request = np.where(self._agent_seq == seq, self._agent_a, 0.0)
        return self._answer(due, seq, request)

    def on_agent_command(self, llc_seq: np.ndarray, current_a: np.ndarray, now_s: np.ndarray,
                         mask: np.ndarray | None = None) -> BatchCommand:
        """The agent's request for each element's newest tick (``Supervisor.on_agent_command`` per element)."""
        seq = np.array(llc_seq, np.int64)  # copies: the commands keep them
        current = np.array(current_a, np.float64)
        m = self._all if mask is None else np.asarray(mask, bool)
        off = seq != self._seq
        if mask is not None:
            off &= m
        if np.count_nonzero(off):
            raise SupervisorBatchError(f"elements {np.flatnonzero(off).tolist()}: the agent must answer the newest "
                                       "tick (early and late answers are the scalar Supervisor's)")
        newer = seq > self._agent_seq  # the held request is for an older tick, or there is none (-1)
        if mask is not None:
            newer &= m
        np.copyto(self._agent_seq, seq, where=newer)
        np.copyto(self._agent_a, current, where=newer)
        finite = np.isfinite(current)
        # An armed element that hears a finite answer to the tick it judged stays armed: nothing the
        # update reads has changed since that judgement.
        calm = (self._branch == _BRANCH_ARMED) & finite
        if mask is None:
            quiet = np.count_nonzero(calm) == self.batch_size
            self._heard.fill(True)
        else:
            quiet = np.count_nonzero(calm & m) == np.count_nonzero(m)
            self._heard |= m
        if quiet:
            self._forget_reasons(mask)
            if self._invalid_reasons:  # an invalid flag has its text: without texts there is none to clear
                self._invalid &= ~m
        else:
            np.copyto(self._invalid, ~finite, where=m)
            for b in np.flatnonzero(m & ~finite).tolist():
                self._invalid_reasons[b] = (f"agent command for tick {int(seq[b])} is not finite "
                                            f"({float(current[b])!r})")
            self._update(m, np.asarray(now_s, np.float64), new_tick=False)
        if self._invalid_reasons:
            for b in [b for b in self._invalid_reasons if not self._invalid[b]]:
                del self._invalid_reasons[b]
        due = seq > self._answered_seq  # the newest tick is not answered yet
        if mask is not None:
            due &= m
        return self._answer(due, seq, current)

    def rearm(self, note: str, now_s: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """The operator's re-arm (area clear, encoder recalibrated) on the masked elements; success per element.

        As ``Supervisor.rearm``: refused without a finite tick inside the e-stop limits; else the
        latches and the boundary are cleared and the LLC re-arm goes with the next command.
        """
        m = self._all if mask is None else np.asarray(mask, bool)
        ok = m & self._has_tick & ~self._bad & ~self._over
        if not np.count_nonzero(ok):
            return ok
        self._estop &= ~ok
        for b in [b for b in self._estop_reasons if ok[b]]:
            del self._estop_reasons[b]
        self._in_boundary &= ~ok
        self._rearm_pending |= ok
        self._update(ok, np.broadcast_to(np.asarray(now_s, np.float64), ok.shape),
                     prefix=f"re-armed ({note})" if note else "re-armed")
        return ok

    # ---- outputs ------------------------------------------------------------------------------------
    def reason(self, b: int) -> str:
        """Element b's reason for its state, as ``Supervisor.status().reason`` says it."""
        held = self._reasons.get(b)
        return held if held is not None else self._branch_reason(b)

    def pop_transitions(self) -> list[tuple[int, Transition]]:
        """(element, state change) since the last call, oldest first."""
        out, self._transitions = self._transitions, []
        return out

    def supervisor(self, b: int) -> Supervisor:
        """Element b as a scalar ``Supervisor`` that goes on as this element would (counters start at 0)."""
        sup = Supervisor(self.config)
        sup._state = State(int(self.state[b]))
        sup._mechanism = Limit(int(self.mechanism[b]))
        sup._reason = self.reason(b)
        sup._last_change_s = float(self._last_change_s[b])
        sup._estop = _Latch(True, self._estop_reasons[b]) if self._estop[b] else _Latch()
        sup._rearm_pending = bool(self._rearm_pending[b])
        sup._in_boundary = bool(self._in_boundary[b])
        if self._has_tick[b]:
            sup._tick = self._sensor_tick(b)
            sup._tick_rx_s = float(self._rx_s[b])
            sup._stamps = OrderedDict([(sup._tick.llc_seq, sup._tick.stamp_s)])
        sup._answered_seq = int(self._answered_seq[b]) if self._answered_seq[b] >= 0 else None
        sup._wait_since_s = float(self._wait_since_s[b]) if self._waiting[b] else None
        sup._agent = _AgentRequest(int(self._agent_seq[b]), float(self._agent_a[b])) if self._agent_seq[b] >= 0 \
            else None
        sup._agent_invalid = self._invalid_reasons[b] if self._invalid[b] else None
        sup._agent_heard = bool(self._heard[b])
        return sup

    def load(self, b: int, sup: Supervisor) -> None:
        """Put a scalar supervisor's state into element b (raises if it left the modelled subset)."""
        outside = [name for name, off in (
            ("SHUTOFF latched", sup._shutoff.active), ("sensors judged stale", sup._sensors_stale),
            ("a sensor timeout suspected", sup._stale_suspect), ("two agents", sup._agents_contested is not None),
            ("the agent signed off", sup._signed_off is not None),
            ("an agent request ahead of the ticks", sup._agent_for_tick is not None),
            ("the e-stop switch pressed", sup._estop_switch_pressed)) if off]
        tick = sup._tick
        for name, seq in (("tick", tick.llc_seq if tick else 0), ("answered", sup._answered_seq or 0),
                          ("agent request", sup._agent.llc_seq if sup._agent else 0)):
            if not 0 <= seq < _SEQ_LIMIT:
                outside.append(f"a {name} llc_seq {seq} outside [0, 2**31)")
        branch = self._branch_of(sup)
        if (_STATE_OF[branch], _MECHANISM_OF[branch]) != (int(sup._state), int(sup._mechanism)):
            outside.append(f"state {sup._state.name} with mechanism {sup._mechanism.name}")
        if outside:
            raise SupervisorBatchError(f"element {b}: the supervisor has {', '.join(outside)}, which the batched "
                                       "supervisor does not model")
        self._has_tick[b] = tick is not None
        if tick is not None:
            self._seq[b], self._stamp_s[b], self._q_rad[b] = tick.llc_seq, tick.stamp_s, tick.q_rad
            self._force_n[b], self._q_dot_rad_s[b], self._q_ddot_rad_s2[b] = (tick.force_n, tick.q_dot_rad_s,
                                                                               tick.q_ddot_rad_s2)
            self._rx_s[b] = sup._tick_rx_s
        else:
            self._seq[b] = -1
        self._judge_ticks()
        self._estop[b] = sup._estop.active
        self._estop_reasons.pop(b, None)
        if sup._estop.active:
            self._estop_reasons[b] = sup._estop.reason
        self._in_boundary[b] = sup._in_boundary
        self._rearm_pending[b] = sup._rearm_pending
        self._answered_seq[b] = -1 if sup._answered_seq is None else sup._answered_seq
        self._waiting[b] = sup._wait_since_s is not None
        self._wait_since_s[b] = sup._wait_since_s or 0.0
        agent = sup._agent
        self._agent_seq[b], self._agent_a[b] = (agent.llc_seq, agent.current_a) if agent is not None else (-1, 0.0)
        self._invalid[b] = sup._agent_invalid is not None
        self._invalid_reasons.pop(b, None)
        if sup._agent_invalid is not None:
            self._invalid_reasons[b] = sup._agent_invalid
        self._heard[b] = sup._agent_heard
        self._branch[b] = branch
        self.state[b], self.mechanism[b] = _STATE_OF[branch], _MECHANISM_OF[branch]
        self._reasons[b] = sup._reason
        self._last_change_s[b] = sup._last_change_s

    # ---- internals ----------------------------------------------------------------------------------
    def _judge_ticks(self) -> None:
        """What the rules ask of each element's newest tick (Supervisor: first_non_finite, the limits)."""
        cfg = self.config
        q_abs = np.abs(self._q_rad)
        self._bad = ~np.isfinite(self._values).all(axis=0)
        self._over = (q_abs > cfg.estop_q_rad) | (np.abs(self._force_n) > cfg.estop_force_n)
        self._beyond = q_abs > cfg.boundary_rad
        self._outside = q_abs >= cfg.boundary_rad - cfg.boundary_hysteresis_rad

    def _branch_of(self, sup: Supervisor) -> int:
        """The update branch that gives a loaded supervisor's state and mechanism."""
        state, mechanism = sup._state, sup._mechanism
        if state == State.ESTOP:
            return _BRANCH_ESTOP
        if state == State.DISARMED:
            return _BRANCH_NO_TICK if sup._tick is None else _BRANCH_NO_AGENT
        if state == State.BOUNDARY:
            return _BRANCH_BOUNDARY
        if state == State.ARMED:
            return _BRANCH_ARMED
        if mechanism == Limit.INVALID:
            return _BRANCH_BAD_SENSOR if sup._tick is not None and sup._tick.first_non_finite() else _BRANCH_BAD_AGENT
        return _BRANCH_AGENT_UNHEARD

    def _forget_reasons(self, mask: np.ndarray | None) -> None:
        """An update re-derives the reason: held ones (re-arm prefix, loaded text) of the masked elements go."""
        if self._reasons:
            for b in [b for b in self._reasons if mask is None or mask[b]]:
                del self._reasons[b]

    def _update(self, m: np.ndarray, now_s: np.ndarray, new_tick: bool = False, prefix: str = "") -> None:
        """``Supervisor._update`` on the masked elements: latch the e-stop, decide the branch, log changes."""
        cfg = self.config
        if new_tick and cfg.estop_enabled:
            violation = self._over & ~self._bad & ~self._estop & m
            if np.count_nonzero(violation):
                for b in np.flatnonzero(violation).tolist():
                    self._estop_reasons[b] = self._reference._limit_violation(self._sensor_tick(b)) or ""
                self._estop |= violation
                self._rearm_pending &= ~violation
        cond = self._cond
        cond[_BRANCH_ESTOP] = self._estop
        np.logical_not(self._has_tick, out=cond[_BRANCH_NO_TICK])
        np.logical_and(self._bad, cfg.stale_enabled, out=cond[_BRANCH_BAD_SENSOR])
        np.less(self._agent_seq, 0, out=cond[_BRANCH_NO_AGENT])
        if cfg.boundary_enabled:
            # Hysteresis (Supervisor._boundary): judged only where no branch above decides.
            reached = ~cond[:_BRANCH_BOUNDARY].any(axis=0) & m
            inside_out = self._beyond | (self._in_boundary & self._outside)
            np.copyto(self._in_boundary, inside_out, where=reached)
            np.logical_and(inside_out, self._heard | (self._branch == _BRANCH_BOUNDARY), out=cond[_BRANCH_BOUNDARY])
        if cfg.stale_enabled:
            cond[_BRANCH_BAD_AGENT] = self._invalid
            np.logical_not(self._heard, out=cond[_BRANCH_AGENT_UNHEARD])
            timeout = self._stamp_s - self._wait_since_s >= cfg.agent_timeout_s - _TIME_EPS_S
            np.logical_and(self._waiting, timeout, out=cond[_BRANCH_AGENT_TIMEOUT])
        branch = cond.argmax(axis=0).astype(np.uint8)
        if cfg.stale_enabled:
            # Judged stale: armed again only by a command that comes after this.
            np.logical_and(self._heard, branch != _BRANCH_AGENT_TIMEOUT, out=self._heard, where=m)
        self._forget_reasons(None if m is self._all else m)
        changed = (branch != self._branch) & m
        if np.count_nonzero(changed):
            before = self.state, self.mechanism  # replaced below, not changed in place
            np.copyto(self._branch, branch, where=changed)
            self.state = _STATE_OF[self._branch]
            self.mechanism = _MECHANISM_OF[self._branch]
        if prefix:
            for b in np.flatnonzero(m).tolist():
                self._reasons[b] = f"{prefix}; {self._branch_reason(b)}"
        if np.count_nonzero(changed):
            for b in np.flatnonzero(changed).tolist():
                was_state, was_mechanism = int(before[0][b]), int(before[1][b])
                state, mechanism = int(self.state[b]), int(self.mechanism[b])
                if state != was_state:
                    self._transitions.append((b, Transition(float(now_s[b]), State(was_state), State(state),
                                                            Limit(mechanism), self.reason(b))))
                if state != was_state or mechanism != was_mechanism:
                    self._last_change_s[b] = now_s[b]

    def _answer(self, due: np.ndarray, seq: np.ndarray, requested_a: np.ndarray) -> BatchCommand:
        """``Supervisor._answer`` for the ``due`` elements: their commands, through the current monitor."""
        n_due = np.count_nonzero(due)
        if not n_due:
            return self.no_command
        cfg = self.config
        branch = self._branch
        armed = branch == _BRANCH_ARMED
        magnitude = np.abs(requested_a)
        passes = cfg.agent_limit_a if cfg.saturation_enabled else sys.float_info.max  # inf and NaN never pass
        if cfg.current_monitor_enabled:
            passes = min(passes, cfg.current_limit_a)
        if np.count_nonzero(armed & (magnitude <= passes) & due) == n_due:
            # Every due element is armed with a request that no limit touches (finite: NaN compares False).
            current = requested_a + 0.0  # never -0.0: "exactly zero" on the wire
            limit = np.zeros(self.batch_size, np.uint8)
        else:
            current, limit = self._limited(armed, requested_a, magnitude)
        if n_due == self.batch_size:
            rearm, self._rearm_pending = self._rearm_pending, np.zeros(self.batch_size, bool)
            self._answered_seq = seq.copy()
            self._waiting = np.zeros(self.batch_size, bool)
        else:
            rearm = self._rearm_pending & due
            self._rearm_pending &= ~due
            np.copyto(self._answered_seq, seq, where=due)
            self._waiting &= ~due
        return BatchCommand(due, seq, current, requested_a, limit, self._motor_on, rearm, self.state.copy())

    def _limited(self, armed: np.ndarray, requested_a: np.ndarray,
                 magnitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(current, limit) of every element in its state: saturation, restoring current, zero, clamp."""
        cfg = self.config
        invalid = ~np.isfinite(requested_a)
        current = np.where(invalid, 0.0, requested_a)
        limit = np.where(invalid, np.uint8(Limit.INVALID), np.uint8(Limit.NONE))
        if cfg.saturation_enabled:
            saturated = magnitude > cfg.agent_limit_a  # NaN: False; inf: already invalid above
            saturated &= ~invalid
            current = np.where(saturated, np.copysign(cfg.agent_limit_a, current), current)
            limit[saturated] = Limit.SATURATION
        boundary = self._branch == _BRANCH_BOUNDARY
        # Positive current pushes toward q > 0, so the restoring current has the sign of -q.
        restoring = -np.copysign(cfg.restoring_current_a, self._q_rad)
        current = np.where(armed, current, np.where(boundary, restoring, 0.0))
        limit = np.where(armed, limit, self.mechanism)  # the mechanism is never NONE outside ARMED
        if cfg.current_monitor_enabled:
            clamp = np.abs(current) > cfg.current_limit_a
            current = np.where(clamp, np.copysign(cfg.current_limit_a, current), current)
            limit[clamp] = Limit.CLAMP
        # Every branch above is finite (no NaN reaches the output), so the scalar's last guard never acts.
        return current + 0.0, limit.astype(np.uint8)

    def _sensor_tick(self, b: int) -> SensorTick:
        return SensorTick(int(self._seq[b]), float(self._stamp_s[b]), float(self._q_rad[b]), float(self._force_n[b]),
                          float(self._q_dot_rad_s[b]), float(self._q_ddot_rad_s2[b]))

    def _branch_reason(self, b: int) -> str:
        """The reason ``Supervisor._update`` gives for element b's branch (texts as there)."""
        cfg = self.config
        branch = int(self._branch[b])
        if branch == _BRANCH_ESTOP:
            return self._estop_reasons[b]
        if branch == _BRANCH_NO_TICK:
            return "start-up: no sensor data yet"
        if branch == _BRANCH_BAD_SENSOR:
            return f"sensor value not finite: {self._sensor_tick(b).first_non_finite()}"
        if branch == _BRANCH_NO_AGENT:
            return "waiting for the first agent command"
        if branch == _BRANCH_BOUNDARY:
            return f"|q| beyond the learning boundary {cfg.boundary_rad} rad: restoring"
        if branch == _BRANCH_BAD_AGENT:
            return self._invalid_reasons[b]
        if branch == _BRANCH_AGENT_UNHEARD:
            return "agent stale: waiting for a new agent command"
        if branch == _BRANCH_AGENT_TIMEOUT:
            return f"agent has not answered the ticks of the last {cfg.agent_timeout_s} s"
        return "agent commands pass"
