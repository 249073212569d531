"""Hypothesis: the batched supervisor equals B scalar Supervisors on the in-process env's inputs.

Commands, states, mechanisms, reasons and transitions, element by element, after every call, on
generated ticks (limit violations, the boundary region, NaN and inf), agent answers (out of range,
non-finite, missing, repeated), re-arms, and element states moved between the two forms.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sea_safety.supervisor import Command, Limit, SafetyConfig, SensorTick, State, Supervisor
from sea_safety.supervisor_batch import BatchCommand, SupervisorBatch, SupervisorBatchError

TICK_S = 0.01
NOTE = "in-process env reset"
# What the comparison leaves out: counters, the log (compared call by call) and the write-only stamps.
NOT_COMPARED = {"config", "counters", "_transitions", "_stamps"}

angles = st.one_of(
    st.floats(-0.4, 0.4),
    st.sampled_from([0.0, -0.0, 0.19, 0.2, -0.2, 0.25, -0.25, 0.2501, -0.2501, 0.3, 0.35, 0.3501, -0.3501, 0.5,
                     math.nan, math.inf, -math.inf]),
)
forces = st.one_of(
    st.floats(-2000.0, 2000.0),
    st.sampled_from([0.0, 1700.0, 1700.01, -1700.01, 3000.0, math.nan, -math.inf]),
)
rates = st.one_of(st.just(0.0), st.floats(-50.0, 50.0), st.sampled_from([math.nan, math.inf, 1e308]))
currents = st.one_of(
    st.floats(-1.0, 1.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.75, -0.75, 0.7500001, 1.5, -1.5000001, 0.0, -0.0, 0.3]),
)
configs = st.builds(
    SafetyConfig,
    saturation_enabled=st.booleans(),
    agent_limit_a=st.sampled_from([0.75, 0.5]),
    boundary_enabled=st.booleans(),
    boundary_hysteresis_rad=st.sampled_from([0.0, 0.05, 0.1]),
    restoring_current_a=st.sampled_from([0.1, 0.2, 0.75, 1.5]),
    estop_enabled=st.booleans(),
    current_monitor_enabled=st.booleans(),
    current_limit_a=st.sampled_from([1.5, 0.6, 0.3]),
    stale_enabled=st.booleans(),
    agent_timeout_s=st.sampled_from([0.005, 0.01, 0.02, 0.03, 0.05]),
)


def same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


def check_command(b: int, want: Command | None, got: BatchCommand) -> None:
    have = got.command(b)
    assert (want is None) == (have is None), (b, want, have)
    if want is None or have is None:
        return
    assert same_float(want.current_a, have.current_a), (b, want, have)
    assert same_float(want.requested_a, have.requested_a), (b, want, have)
    assert (want.llc_seq, want.limit, want.motor_enable, want.llc_rearm, want.state) == (
        have.llc_seq, have.limit, have.motor_enable, have.llc_rearm, have.state), (b, want, have)


def whole(mask: np.ndarray) -> np.ndarray | None:
    """None for a mask of every element: the env's call, which takes its own path."""
    return None if mask.all() else mask


def comparable(sup: Supervisor) -> dict[str, str]:
    """What decides a supervisor's future, as text (repr tells NaN and -0.0 apart)."""
    return {k: repr(v) for k, v in vars(sup).items() if k not in NOT_COMPARED}


class Pair:
    """B scalar supervisors and one batch, fed the same inputs, compared after every call."""

    def __init__(self, config: SafetyConfig, b: int) -> None:
        self.b = b
        self.scalar = [Supervisor(config) for _ in range(b)]
        self.batch = SupervisorBatch(config, b)
        self.seq = np.zeros(b, np.int64)  # newest tick per element (0: none yet)

    def compare(self) -> None:
        logged = self.batch.pop_transitions()
        for b, sup in enumerate(self.scalar):
            assert self.batch.state[b] == sup.state, (b, sup.status())
            status = sup.status()
            assert self.batch.mechanism[b] == status.mechanism, (b, status)
            assert self.batch.reason(b) == status.reason, b
            assert [t for e, t in logged if e == b] == sup.pop_transitions(), b

    def tick(self, mask: np.ndarray, gaps: np.ndarray, q, force, q_dot, q_ddot) -> None:
        self.seq = np.where(mask, self.seq + gaps, self.seq)
        now = self.seq * TICK_S
        got = self.batch.on_tick(self.seq, now, q, force, q_dot, q_ddot, now, whole(mask))
        for b in range(self.b):
            want = None
            if mask[b]:
                tick = SensorTick(int(self.seq[b]), float(now[b]), float(q[b]), float(force[b]), float(q_dot[b]),
                                  float(q_ddot[b]))
                want = self.scalar[b].on_tick(tick, float(now[b]))
            check_command(b, want, got)
        self.compare()

    def agent(self, mask: np.ndarray, current: np.ndarray) -> None:
        mask = mask & (self.seq > 0)  # the agent answers a tick it has seen
        now = self.seq * TICK_S
        got = self.batch.on_agent_command(self.seq, current, now, whole(mask))
        for b in range(self.b):
            want = self.scalar[b].on_agent_command(int(self.seq[b]), float(current[b]), float(now[b])) if mask[b] \
                else None
            check_command(b, want, got)
        self.compare()

    def rearm(self, mask: np.ndarray) -> None:
        now = self.seq * TICK_S
        ok = self.batch.rearm(NOTE, now, whole(mask))
        for b in range(self.b):
            want = self.scalar[b].rearm(True, True, NOTE, float(now[b])).success if mask[b] else False
            assert ok[b] == want, b
        self.compare()

    def swap(self, b: int, to_batch: bool) -> None:
        """Move element b's state across: scalar -> batch (load) or batch -> scalar (supervisor)."""
        if to_batch:
            self.batch.load(b, copy.deepcopy(self.scalar[b]))
        else:
            exported = self.batch.supervisor(b)
            assert comparable(exported) == comparable(self.scalar[b]), b
            self.scalar[b] = exported
        self.compare()


@given(data=st.data())
@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
def test_the_batch_equals_b_scalar_supervisors(data: st.DataObject) -> None:
    config = data.draw(configs, label="config")
    n = data.draw(st.integers(1, 4), label="B")
    pair = Pair(config, n)
    masks = st.lists(st.booleans(), min_size=n, max_size=n).map(lambda v: np.array(v, bool))
    floats = lambda s: st.lists(s, min_size=n, max_size=n).map(lambda v: np.array(v, np.float64))  # noqa: E731
    for _ in range(data.draw(st.integers(1, 40), label="calls")):
        kind = data.draw(st.sampled_from(["tick", "tick", "agent", "agent", "answered tick", "rearm", "swap"]))
        if kind in ("tick", "answered tick"):
            mask = data.draw(masks)
            gaps = np.array(data.draw(st.lists(st.sampled_from([1, 1, 1, 2, 3]), min_size=n, max_size=n)))
            calm = data.draw(st.booleans())  # mostly inside the limits, as training is
            q = data.draw(floats(st.floats(-0.3, 0.3) if calm else angles))
            force = data.draw(floats(st.floats(-100.0, 100.0) if calm else forces))
            q_dot = data.draw(floats(st.just(0.0) if calm else rates))
            q_ddot = data.draw(floats(st.floats(-10.0, 10.0) if calm else rates))
            pair.tick(mask, gaps, q, force, q_dot, q_ddot)
            if kind == "answered tick":  # the env's rhythm: the agent answers every tick
                pair.agent(mask, data.draw(floats(st.floats(-0.75, 0.75) if calm else currents)))
        elif kind == "agent":
            pair.agent(data.draw(masks), data.draw(floats(currents)))
        elif kind == "rearm":
            pair.rearm(data.draw(masks))
        else:
            pair.swap(data.draw(st.integers(0, n - 1)), data.draw(st.booleans()))
    for b in range(n):
        pair.swap(b, to_batch=False)


@pytest.mark.parametrize("seed", range(12))
def test_long_random_sequences(seed: int) -> None:
    """Deep states hypothesis' short examples seldom reach: long runs of every kind of call."""
    rng = np.random.default_rng(seed)
    config = SafetyConfig(saturation_enabled=seed % 3 != 0, boundary_enabled=seed % 4 != 1,
                          boundary_hysteresis_rad=(0.0, 0.05, 0.1)[seed % 3], estop_enabled=seed % 5 != 2,
                          current_monitor_enabled=seed % 2 == 0, current_limit_a=(1.5, 0.6, 0.3)[seed % 3],
                          stale_enabled=seed % 6 != 3, agent_timeout_s=(0.005, 0.01, 0.02, 0.05)[seed % 4])
    n = 1 + seed % 4
    pair = Pair(config, n)
    specials = {"q": [0.2501, -0.3501, 0.5, math.nan, math.inf], "force": [1700.01, -3000.0, math.nan],
                "rate": [math.nan, math.inf], "current": [math.nan, -math.inf, 1e300, 0.7500001, -1.5000001]}

    def values(scale: float, kind: str) -> np.ndarray:
        out = rng.uniform(-scale, scale, n)
        odd = rng.random(n) < 0.1
        out[odd] = rng.choice(specials[kind], odd.sum())
        return out

    for _ in range(400):
        mask = rng.random(n) < 0.85
        kind = rng.choice(["tick", "tick", "tick", "agent", "agent", "rearm", "swap"])
        if kind == "tick":
            pair.tick(mask, rng.choice([1, 1, 1, 1, 2, 3], n), values(0.33, "q"), values(500.0, "force"),
                      values(2.0, "rate"), values(20.0, "rate"))
        elif kind == "agent":
            pair.agent(mask, values(1.0, "current"))
        elif kind == "rearm":
            pair.rearm(mask)
        else:
            pair.swap(int(rng.integers(n)), bool(rng.random() < 0.5))
    for b in range(n):
        pair.swap(b, to_batch=False)


def test_the_env_rhythm_with_estop_and_rearm_at_reset() -> None:
    """Ticks, one answer per tick, an excursion through the boundary into the e-stop, a reset re-arm."""
    config = SafetyConfig(agent_timeout_s=0.005)
    pair = Pair(config, 3)
    everyone = np.ones(3, bool)
    ones = np.ones(3, np.int64)
    zeros = np.zeros(3)
    path = np.concatenate([np.linspace(0.0, 0.3, 30), np.linspace(0.3, 0.1, 10), np.linspace(0.1, 0.4, 10)])
    for k, q_rad in enumerate(path):
        q = np.array([q_rad, -q_rad, 0.7 * q_rad])
        pair.tick(everyone, ones, q, 20.0 * q, zeros, zeros)
        pair.agent(everyone, np.array([0.75, -0.75, math.nan if k % 7 == 3 else 0.3]))
    assert pair.batch.state.tolist() == [State.ESTOP, State.ESTOP, State.BOUNDARY]
    # The env's reset: a tick at rest (no answer to the last one), then the re-arm where latched.
    pair.tick(everyone, ones, zeros, zeros, zeros, zeros)
    pair.rearm(np.isin(pair.batch.state, (State.ESTOP, State.SHUTOFF)))
    pair.agent(everyone, np.full(3, 0.1))
    pair.tick(everyone, ones, zeros, zeros, zeros, zeros)
    got = pair.batch.on_agent_command(pair.seq, np.full(3, 0.1), pair.seq * TICK_S)
    assert got.answered.all() and got.llc_rearm.tolist() == [True, True, False]
    assert got.limit.tolist() == [Limit.NONE] * 3


def test_inputs_outside_the_subset_are_refused() -> None:
    batch = SupervisorBatch(SafetyConfig(), 2)
    one = np.ones(2, np.int64)
    zeros = np.zeros(2)
    batch.on_tick(one, zeros, zeros, zeros, zeros, zeros, zeros)
    with pytest.raises(SupervisorBatchError, match="newer llc_seq"):
        batch.on_tick(one, zeros, zeros, zeros, zeros, zeros, zeros)
    with pytest.raises(SupervisorBatchError, match="newest tick"):
        batch.on_agent_command(one + 1, zeros, zeros)
    sup = Supervisor(SafetyConfig())
    sup.remote_shutoff(1.0)
    with pytest.raises(SupervisorBatchError, match="SHUTOFF"):
        batch.load(0, sup)
