"""A single-threaded executor for the graph's nodes: rclpy's semantics at about 60 % of its cost per message.

Why: in lockstep the graph is CPU-bound, and most of its CPU goes to rclpy (docs/architecture.md,
"Speed in lockstep"). ``SingleThreadedExecutor`` rebuilds its wait set from every node's entities
before each callback, adds every waitable to it (each publisher and subscription carries QoS-event
handlers: two Python waitables each, the largest part of the cost), wraps each callback in a Task and
a coroutine, and runs one callback per wait. ``LeanExecutor`` keeps the entity lists between waits
(rebuilt only when the executor is woken: a node added or removed, an entity created or destroyed),
lets the waitables join one wait per ``WAITABLE_PERIOD_S``, runs every ready callback of a wait in
turn and calls plain callbacks directly. ``python bench/bench_rclpy_hop.py`` measures one topic hop
with either (default 265 us, LeanExecutor 161 us; bench_train_speed: the graph 2.3x -> 3.0x).

What it runs itself: subscriptions (raw or not), timers on any clock (simulated time included: timer
readiness is rcl's), services, guard conditions, in the standard executor's order (timers first).
What it hands to ``SingleThreadedExecutor``'s own implementation: waitables' work (the QoS event
handlers: rare), tasks (``create_task``, futures' callbacks) and nodes with clients or coroutine
callbacks, which need rclpy's Task machinery.
"""

from __future__ import annotations

import contextlib
import inspect
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.utilities import timeout_sec_to_nsec
from rclpy.waitable import NumberOfEntities

from sea_common.stalls import StallTrace, stall_trace_from_env

# Waitables (in these nodes: the QoS event handlers, which report incompatible QoS and the like) join
# at most one wait per this period of steady time: their events stay pending until taken, so one is
# seen late, never lost, and the 100 Hz waits do not pay for ~2 Python calls per publisher and
# subscription each [s].
WAITABLE_PERIOD_S = 0.1
_MESSAGE_ONLY = Subscription.CallbackType.MessageOnly


class _WaitOverError(Exception):
    """Internal: the rest of this wait's callbacks must not run (the graph changed or shutdown)."""


@dataclass
class _Plan:
    """What one wait waits on, kept until the executor is woken."""

    wait_set: Any
    waitables: list[Any]
    sub_handles: list[Any]
    timer_handles: list[Any]
    service_handles: list[Any]
    guard_handles: list[Any]  # the nodes' guard conditions, then the executor's wake and SIGINT ones
    by_pointer: dict[int, Any]  # handle pointer -> subscription, timer, service or node guard condition
    # Everything whose handle is held (in use) during a wait, so it cannot be destroyed under it.
    holds: list[Any] = field(default_factory=list)
    handle_holds: list[Any] = field(default_factory=list)  # the same without the waitables
    wake_pointers: frozenset[int] = frozenset()


class LeanExecutor(SingleThreadedExecutor):
    """``SingleThreadedExecutor`` with a fast path for the entities of the graph's 100 Hz nodes."""

    def __init__(self, *, context: Context | None = None, stalls: StallTrace | None = None) -> None:
        self._plan: _Plan | None = None
        self._next_waitables_s = 0.0
        self._call = stalls.run if stalls is not None else _call_direct
        super().__init__(context=context)

    def add_node(self, node: Any) -> bool:
        """Add a node; the next wait is planned anew."""
        self._plan = None
        return super().add_node(node)

    def remove_node(self, node: Any) -> None:
        """Remove a node; none of its callbacks runs after this (the plan is dropped)."""
        self._plan = None
        super().remove_node(node)

    def wake(self) -> None:
        """Something changed (node or entity added or removed): rebuild the plan before the next wait."""
        self._plan = None
        super().wake()

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait for work and run every callback that is ready (at most one wait)."""
        if self._is_shutdown:
            return
        plan = self._plan
        if plan is None and not self._needs_standard_path():
            plan = self._plan = self._build_plan()
        if plan is None or self._has_pending_tasks():
            self._plan = None
            super().spin_once(timeout_sec)
            return
        self._cb_iter = None  # the standard path's generator must not replay an old wait later
        self._spin_plan(plan, timeout_sec_to_nsec(timeout_sec))

    def spin_once_until_future_complete(self, future: Any, timeout_sec: Any = None) -> None:
        # Futures are completed by tasks: the standard implementation handles them.
        self._plan = None
        super().spin_once_until_future_complete(future, timeout_sec)

    # ---- internals ----------------------------------------------------------------------------

    def _has_pending_tasks(self) -> bool:
        with self._tasks_lock:
            if not self._tasks:
                return False
            self._tasks = [t for t in self._tasks if not t[0].done()]
            return bool(self._tasks)

    def _needs_standard_path(self) -> bool:
        for node in self.get_nodes():
            if any(True for _ in node.clients):  # a generator, always truthy itself
                return True
            for entity in (*node.subscriptions, *node.timers, *node.services, *node.guards):
                if inspect.iscoroutinefunction(entity.callback):
                    return True
        return False

    def _build_plan(self) -> _Plan:
        subscriptions: list[Any] = []
        timers: list[Any] = []
        services: list[Any] = []
        guards: list[Any] = []
        waitables: list[Any] = []
        for node in self.get_nodes():
            subscriptions.extend(node.subscriptions)
            timers.extend(node.timers)
            services.extend(node.services)
            guards.extend(node.guards)
            waitables.extend(node.waitables)
        wake_guards = [gc for gc in (self._guard, self._sigint_gc) if gc is not None]
        count = NumberOfEntities(len(subscriptions), len(guards) + len(wake_guards), len(timers), 0, len(services))
        for waitable in waitables:
            count += waitable.get_num_entities()
        wait_set = _rclpy.WaitSet(count.num_subscriptions, count.num_guard_conditions, count.num_timers,
                                  count.num_clients, count.num_services, count.num_events, self._context.handle)
        handle_holds = [e.handle for e in (*subscriptions, *timers, *services, *guards, *wake_guards)]
        handle_holds.append(self._context.handle)
        # Ready entities come back as handle pointers; several nodes' entities never share one.
        by_pointer = {e.handle.pointer: e for e in (*subscriptions, *timers, *services, *guards)}
        return _Plan(
            wait_set=wait_set, waitables=waitables,
            sub_handles=[e.handle for e in subscriptions], timer_handles=[e.handle for e in timers],
            service_handles=[e.handle for e in services],
            guard_handles=[e.handle for e in (*guards, *wake_guards)],
            by_pointer=by_pointer, holds=handle_holds + waitables, handle_holds=handle_holds,
            wake_pointers=frozenset(gc.handle.pointer for gc in wake_guards),
        )

    def _spin_plan(self, plan: _Plan, timeout_ns: int) -> None:
        now_s = time.monotonic()
        with_waitables = bool(plan.waitables) and now_s >= self._next_waitables_s
        if with_waitables:
            self._next_waitables_s = now_s + WAITABLE_PERIOD_S
            if timeout_ns < 0 or timeout_ns > WAITABLE_PERIOD_S * 1e9:
                timeout_ns = int(WAITABLE_PERIOD_S * 1e9)  # so the next wait with waitables comes in time
        elif plan.waitables:
            remaining_ns = int((self._next_waitables_s - now_s) * 1e9)
            timeout_ns = remaining_ns if timeout_ns < 0 else min(timeout_ns, remaining_ns)
        holds = plan.holds if with_waitables else plan.handle_holds
        entered = 0
        try:
            try:
                for hold in holds:
                    hold.__enter__()
                    entered += 1
            except InvalidHandle:
                self._plan = None  # an entity was destroyed: rebuild next time
                return
            self._wait_and_run(plan, timeout_ns, with_waitables)
        finally:
            for hold in holds[:entered]:
                hold.__exit__(None, None, None)

    def _wait_and_run(self, plan: _Plan, timeout_ns: int, with_waitables: bool) -> None:
        wait_set = plan.wait_set
        wait_set.clear_entities()
        for handle in plan.sub_handles:
            wait_set.add_subscription(handle)
        for handle in plan.guard_handles:
            wait_set.add_guard_condition(handle)
        for handle in plan.timer_handles:
            wait_set.add_timer(handle)
        for handle in plan.service_handles:
            wait_set.add_service(handle)
        if with_waitables:
            for waitable in plan.waitables:
                waitable.add_to_wait_set(wait_set)

        wait_set.wait(timeout_ns)
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()

        timers_ready = wait_set.get_ready_entities("timer")
        subs_ready = wait_set.get_ready_entities("subscription")
        guards_ready = wait_set.get_ready_entities("guard_condition")
        services_ready = wait_set.get_ready_entities("service")
        waitables_ready = [w for w in plan.waitables if w.is_ready(wait_set)] if with_waitables else []

        if guards_ready and plan.wake_pointers.intersection(guards_ready):
            self._plan = None
        try:
            self._run_ready(plan, timers_ready, subs_ready, guards_ready, services_ready)
        except ExternalShutdownException:
            raise
        except Exception as exc:
            # Ctrl-C's handler shuts the context down at any point of the run: a take or a publish after
            # it fails inside rclpy (RuntimeError, RCLError). Then it is a shutdown like the others.
            if not self._context.ok():
                raise ExternalShutdownException() from exc
            raise
        for waitable in waitables_ready:
            data = waitable.take_data()
            self.create_task(waitable.execute, data)  # run by the standard path at the next spin

    def _run_ready(self, plan: _Plan, timers_ready: list[int], subs_ready: list[int], guards_ready: list[int],
                   services_ready: list[int]) -> None:
        # The standard executor's order: timers, subscriptions, guard conditions, services. Like rclpy,
        # nothing more of this wait runs once a callback changed the graph (an entity or node destroyed
        # or added: the plan is gone), shut the executor down, or the context went down: what is left
        # stays ready for the next wait, except guard triggers, which the wait consumed: re-triggered.
        guards = [gc for gc in self._entities(plan, guards_ready) if gc.callback is not None]
        call = self._call
        try:
            for tmr in self._entities(plan, timers_ready):
                if tmr.handle.is_timer_ready():
                    self._check_go_on(plan)
                    tmr.handle.call_timer()
                    call(tmr.callback)
            for sub in self._entities(plan, subs_ready):
                self._check_go_on(plan)
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is not None:
                    if sub._callback_type is _MESSAGE_ONLY:
                        call(sub.callback, taken[0])
                    else:
                        call(sub.callback, *taken)
            while guards:
                self._check_go_on(plan)
                call(guards.pop(0).callback)
            for srv in self._entities(plan, services_ready):
                self._check_go_on(plan)
                request, header = srv.handle.service_take_request(srv.srv_type.Request)
                if header is not None:
                    response = call(srv.callback, request, srv.srv_type.Response())
                    srv.send_response(response, header)
        except _WaitOverError:
            pass
        finally:
            for gc in guards:  # ready, not run: their trigger must not be lost
                with contextlib.suppress(InvalidHandle):
                    gc.trigger()

    @staticmethod
    def _entities(plan: _Plan, pointers: list[int]) -> Iterator[Any]:
        for pointer in pointers:
            entity = plan.by_pointer.get(pointer)
            if entity is not None:
                yield entity

    def _check_go_on(self, plan: _Plan) -> None:
        if not self._context.ok():
            raise ExternalShutdownException()
        if self._plan is not plan or self._is_shutdown:
            raise _WaitOverError()

def _call_direct(callback: Any, *args: Any) -> Any:
    return callback(*args)


EXECUTOR_ENV = "SEA_EXECUTOR"
EXECUTOR_CHOICES = ("lean", "standard")


def make_executor(*, context: Context | None = None) -> SingleThreadedExecutor:
    """The executor of the graph's nodes: ``LeanExecutor``, or rclpy's own with ``SEA_EXECUTOR=standard``.

    The environment variable is the escape hatch (and the A/B switch of bench/bench_train_speed.py):
    the same node code runs on either, callback for callback. ``SEA_STALL_TRACE_MS`` (sea_common.stalls)
    has the lean executor report its long callbacks and the process's long collections on stderr.
    """
    choice = os.environ.get(EXECUTOR_ENV, "lean").strip().lower() or "lean"
    if choice not in EXECUTOR_CHOICES:
        raise ValueError(f"{EXECUTOR_ENV}={choice!r}: expected one of {', '.join(EXECUTOR_CHOICES)}")
    stalls = stall_trace_from_env()
    if choice == "standard":
        return SingleThreadedExecutor(context=context)
    if stalls is not None:
        stalls.install_gc_hook()
    return LeanExecutor(context=context, stalls=stalls)
