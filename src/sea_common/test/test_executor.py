"""LeanExecutor runs the same callbacks as rclpy's SingleThreadedExecutor, in the same order per entity.

Each test runs in its own rclpy context; what is compared with rclpy's own executor is compared on
the same inputs.
"""

from __future__ import annotations

import gc
import io
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import rclpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Int64
from std_srvs.srv import Trigger

from sea_common.executor import EXECUTOR_ENV, LeanExecutor, make_executor
from sea_common.spin import spin_until_shutdown
from sea_common.stalls import STALL_TRACE_ENV, StallTrace

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
EXECUTORS = {"lean": LeanExecutor, "standard": SingleThreadedExecutor}


@pytest.fixture
def context() -> Iterator[rclpy.Context]:
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, condition: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        executor.spin_once(timeout_sec=0.05)


def wait_all_ready(context: rclpy.Context, subs: list) -> None:
    """Block until every subscription has a message waiting (a wait set of their own; nothing taken)."""
    wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, context.handle)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        wait_set.clear_entities()
        for sub in subs:
            wait_set.add_subscription(sub.handle)
        wait_set.wait(50_000_000)
        if len(wait_set.get_ready_entities("subscription")) == len(subs):
            return
    raise AssertionError("not every subscription had a message")


def wait_matched(executor, pub, subscribers: int = 1) -> None:
    spin_until(executor, lambda: pub.get_subscription_count() >= subscribers)


class Topics:
    """One node publishing on n topics, one node subscribing to them (half raw), spun by one executor."""

    def __init__(self, context: rclpy.Context, executor_class: type, n: int) -> None:
        self.executor = executor_class(context=context)
        self.pub_node = rclpy.create_node("exec_test_pub", context=context)
        self.sub_node = rclpy.create_node("exec_test_sub", context=context)
        self.received: dict[int, list[int]] = {k: [] for k in range(n)}
        self.pubs = [self.pub_node.create_publisher(Int64, f"/exec_test/t{k}", KEEP_ALL) for k in range(n)]
        for k in range(n):
            raw = k % 2 == 1
            self.sub_node.create_subscription(Int64, f"/exec_test/t{k}", self._sink(k, raw), KEEP_ALL, raw=raw)
        for node in (self.pub_node, self.sub_node):
            self.executor.add_node(node)
        for pub in self.pubs:
            wait_matched(self.executor, pub)

    def _sink(self, k: int, raw: bool) -> Callable[[object], None]:
        def on_message(msg: object) -> None:
            if raw:
                assert isinstance(msg, bytes)
                msg = deserialize_message(msg, Int64)
            self.received[k].append(msg.data)
        return on_message

    def count(self) -> int:
        return sum(len(v) for v in self.received.values())


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(schedule=st.lists(st.integers(min_value=0, max_value=3), min_size=1, max_size=60))
def test_every_message_arrives_once_and_in_order_per_topic(context: rclpy.Context, schedule: list[int]) -> None:
    topics = getattr(context, "_exec_test_topics", None)
    if topics is None:  # one graph for all examples: discovery takes longer than an example
        topics = Topics(context, LeanExecutor, 4)
        context._exec_test_topics = topics  # type: ignore[attr-defined]
    for v in topics.received.values():
        v.clear()
    expected: dict[int, list[int]] = {k: [] for k in range(4)}
    for i, k in enumerate(schedule):
        topics.pubs[k].publish(Int64(data=i))
        expected[k].append(i)
    spin_until(topics.executor, lambda: topics.count() >= len(schedule))
    topics.executor.spin_once(timeout_sec=0.01)  # nothing more may come
    assert topics.received == expected


@pytest.mark.parametrize("kind", list(EXECUTORS))
def test_timers_follow_simulated_time_like_rclpys_executor(context: rclpy.Context, kind: str) -> None:
    executor = EXECUTORS[kind](context=context)
    clock_node = rclpy.create_node("exec_test_clock", context=context)
    node = rclpy.create_node("exec_test_timer", context=context,
                             parameter_overrides=[Parameter("use_sim_time", value=True)])
    fired: list[int] = []
    node.create_timer(0.1, lambda: fired.append(node.get_clock().now().nanoseconds))
    clock_pub = clock_node.create_publisher(Clock, "/clock", 10)
    for n in (clock_node, node):
        executor.add_node(n)
    wait_matched(executor, clock_pub)
    # 1 s of simulated time in 50 ms steps, each step waited on until the node's clock shows it.
    for step in range(1, 21):
        t_ns = step * 50_000_000
        clock_pub.publish(Clock(clock=Time(nanoseconds=t_ns).to_msg()))
        spin_until(executor, lambda t_ns=t_ns: node.get_clock().now().nanoseconds >= t_ns)
        for _ in range(3):
            executor.spin_once(timeout_sec=0.0)
    assert len(fired) == 10, fired  # every 100 ms of simulated time, none while it stands still
    assert all(t % 100_000_000 == 0 for t in fired)


def test_services_answer_and_entities_created_while_spinning_are_served(context: rclpy.Context) -> None:
    server = rclpy.create_node("exec_test_server", context=context)
    calls: list[str] = []

    def on_trigger(_req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        calls.append("trigger")
        resp.success, resp.message = True, f"call {len(calls)}"
        return resp

    server.create_service(Trigger, "/exec_test/trigger", on_trigger)
    late: list[int] = []
    # A timer creates a subscription while the executor spins (the recorder does this on discovery).
    holder: dict[str, object] = {}

    def create_late() -> None:
        if "sub" not in holder:
            holder["sub"] = server.create_subscription(Int64, "/exec_test/late", lambda m: late.append(m.data),
                                                       KEEP_ALL)

    server.create_timer(0.01, create_late)
    lean = LeanExecutor(context=context)
    lean.add_node(server)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set() and context.ok():
            lean.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        client_node = rclpy.create_node("exec_test_client", context=context)
        standard = SingleThreadedExecutor(context=context)
        standard.add_node(client_node)
        client = client_node.create_client(Trigger, "/exec_test/trigger")
        assert client.wait_for_service(timeout_sec=30.0)
        for k in (1, 2):
            future = client.call_async(Trigger.Request())
            standard.spin_until_future_complete(future, timeout_sec=30.0)
            assert future.result() is not None and future.result().success
            assert future.result().message == f"call {k}"
        pub = client_node.create_publisher(Int64, "/exec_test/late", KEEP_ALL)
        spin_until(standard, lambda: pub.get_subscription_count() >= 1)
        for i in range(5):
            pub.publish(Int64(data=i))
        deadline = time.monotonic() + 30.0
        while len(late) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert late == list(range(5))
    finally:
        stop.set()
        thread.join(timeout=10.0)


def test_a_callbacks_exception_reaches_the_caller_of_spin_once(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    node = rclpy.create_node("exec_test_raise", context=context)

    def boom() -> None:
        raise RuntimeError("from the timer")

    node.create_timer(0.01, boom)
    executor.add_node(node)
    with pytest.raises(RuntimeError, match="from the timer"):
        spin_until(executor, lambda: False, timeout_s=30.0)


def test_shutdown_from_another_thread_ends_the_spin(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    node = rclpy.create_node("exec_test_shutdown", context=context)
    node.create_subscription(Int64, "/exec_test/never", lambda m: None, KEEP_ALL)
    executor.add_node(node)
    timer = threading.Timer(0.3, lambda: rclpy.shutdown(context=context))
    timer.start()
    started = time.monotonic()
    spin_until_shutdown(executor)  # blocks in the wait: no timeout, nothing ever published
    assert not context.ok()
    assert time.monotonic() - started < 20.0


def test_qos_events_reach_their_callback_through_rclpys_task_path(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    node = rclpy.create_node("exec_test_events", context=context)
    events: list[object] = []
    node.create_subscription(Int64, "/exec_test/qos", lambda m: None,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
                             event_callbacks=SubscriptionEventCallbacks(incompatible_qos=events.append))
    node.create_publisher(Int64, "/exec_test/qos", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor.add_node(node)
    spin_until(executor, lambda: bool(events))
    assert events[0].total_count >= 1


def test_a_node_with_a_client_is_spun_by_rclpys_own_path(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    node = rclpy.create_node("exec_test_both", context=context)
    node.create_service(Trigger, "/exec_test/self", lambda _q, r: setattr(r, "success", True) or r)
    client = node.create_client(Trigger, "/exec_test/self")
    executor.add_node(node)
    assert client.wait_for_service(timeout_sec=30.0)
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=30.0)
    assert future.done() and future.result().success
    executor.spin_once(timeout_sec=0.0)
    assert executor._plan is None  # no fast-path plan for a node with clients


def test_make_executor_follows_the_environment(monkeypatch: pytest.MonkeyPatch, context: rclpy.Context) -> None:
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    assert type(make_executor(context=context)) is LeanExecutor
    monkeypatch.setenv(EXECUTOR_ENV, "standard")
    assert type(make_executor(context=context)) is SingleThreadedExecutor
    monkeypatch.setenv(EXECUTOR_ENV, "fast")
    with pytest.raises(ValueError, match=EXECUTOR_ENV):
        make_executor(context=context)


def test_the_stall_trace_names_the_long_callbacks_of_a_wait(context: rclpy.Context) -> None:
    out = io.StringIO()
    executor = LeanExecutor(context=context, stalls=StallTrace(0.015, out=out))
    node = rclpy.create_node("exec_test_stalls", context=context)
    ran: list[str] = []

    def slow_tick() -> None:
        time.sleep(0.03)
        ran.append("slow")

    def quick_tick() -> None:
        ran.append("quick")

    node.create_timer(0.01, slow_tick)
    node.create_timer(0.01, quick_tick)
    executor.add_node(node)
    spin_until(executor, lambda: ran.count("slow") >= 2 and ran.count("quick") >= 2)
    lines = out.getvalue().splitlines()
    assert len(lines) >= 2 and all("ms callback test_the_stall_trace_names_the_long_callbacks_of_a_wait."
                                   "<locals>.slow_tick" in line for line in lines), lines
    executor.shutdown()
    node.destroy_node()


def test_make_executor_reads_the_stall_trace_threshold(monkeypatch: pytest.MonkeyPatch,
                                                       context: rclpy.Context) -> None:
    monkeypatch.setenv(STALL_TRACE_ENV, "fast")
    with pytest.raises(ValueError, match=STALL_TRACE_ENV):
        make_executor(context=context)
    monkeypatch.setenv(STALL_TRACE_ENV, "4")
    executor = make_executor(context=context)
    try:
        assert executor._call.__self__.threshold_s == 0.004
        assert any(getattr(cb, "__self__", None) is executor._call.__self__ for cb in gc.callbacks)
    finally:
        executor._call.__self__.remove_gc_hook()


def test_a_shutdown_between_two_ready_callbacks_ends_the_spin_quietly(context: rclpy.Context) -> None:
    # As Ctrl-C does: rclpy's signal handler shuts the context down while the executor is running
    # the callbacks of one wait; taking the next ready message then fails inside rclpy.
    executor = LeanExecutor(context=context)
    node = rclpy.create_node("exec_test_sigint", context=context)
    calls: list[str] = []

    def on_message(name: str) -> Callable[[Int64], None]:
        def callback(_msg: Int64) -> None:
            calls.append(name)
            rclpy.shutdown(context=context)
        return callback

    pubs = []
    for name in ("a", "b", "c"):
        node.create_subscription(Int64, f"/exec_test/sigint_{name}", on_message(name), KEEP_ALL)
        pubs.append(node.create_publisher(Int64, f"/exec_test/sigint_{name}", KEEP_ALL))
    executor.add_node(node)
    for pub in pubs:
        wait_matched(executor, pub)
    for pub in pubs:
        pub.publish(Int64(data=1))
    wait_all_ready(context, list(node.subscriptions))  # so that one wait returns all three
    spin_until_shutdown(executor)  # returns normally, no error from the takes after shutdown
    assert not context.ok()
    assert len(calls) == 1


def wait_timer_ready(timer) -> None:
    deadline = time.monotonic() + 30.0
    while not timer.handle.is_timer_ready():
        assert time.monotonic() < deadline, "timer never became ready"
        time.sleep(0.005)


def ready_sub_and_timer(context: rclpy.Context, name: str, on_timer: Callable[[], None]):
    """A node whose subscription has a message waiting and whose timer is due, for the same next wait."""
    node = rclpy.create_node(name, context=context)
    got: list[int] = []
    sub = node.create_subscription(Int64, f"/exec_test/{name}", lambda m: got.append(m.data), KEEP_ALL)
    pub = node.create_publisher(Int64, f"/exec_test/{name}", KEEP_ALL)
    timer = node.create_timer(0.05, on_timer)
    return node, sub, pub, timer, got


def test_an_entity_destroyed_by_an_earlier_callback_of_the_same_wait_is_not_called(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    holder: dict[str, object] = {}

    def destroy_sub() -> None:
        if "sub" in holder:
            node.destroy_subscription(holder.pop("sub"))

    node, sub, pub, timer, got = ready_sub_and_timer(context, "exec_test_destroy", destroy_sub)
    holder["sub"] = sub
    executor.add_node(node)
    wait_matched(executor, pub)
    executor.spin_once(timeout_sec=0.0)
    pub.publish(Int64(data=7))
    wait_all_ready(context, [sub])
    wait_timer_ready(timer)
    for _ in range(5):
        executor.spin_once(timeout_sec=0.0)
    assert "sub" not in holder  # the timer ran (timers before subscriptions) ...
    assert got == []  # ... and the subscription it destroyed was not called


def test_executor_shutdown_in_a_callback_stops_the_rest_of_the_wait(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    calls: list[str] = []

    def on_timer() -> None:
        calls.append("timer")
        executor.shutdown()

    node, sub, pub, timer, got = ready_sub_and_timer(context, "exec_test_exshutdown", on_timer)
    executor.add_node(node)
    wait_matched(executor, pub)
    pub.publish(Int64(data=1))
    wait_all_ready(context, [sub])
    wait_timer_ready(timer)
    executor.spin_once(timeout_sec=0.0)
    executor.spin_once(timeout_sec=0.0)
    assert calls == ["timer"] and got == []


def test_a_removed_node_gets_no_more_callbacks(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    node, sub, pub, _timer, got = ready_sub_and_timer(context, "exec_test_remove", lambda: None)
    executor.add_node(node)
    wait_matched(executor, pub)
    executor.spin_once(timeout_sec=0.0)
    pub.publish(Int64(data=1))
    wait_all_ready(context, [sub])
    executor.remove_node(node)
    for _ in range(3):
        executor.spin_once(timeout_sec=0.0)
    assert got == []


def test_a_guard_trigger_survives_an_exception_earlier_in_the_wait(context: rclpy.Context) -> None:
    executor = LeanExecutor(context=context)
    guard_calls: list[str] = []
    raised: list[bool] = []

    def boom_once() -> None:
        if not raised:
            raised.append(True)
            raise RuntimeError("boom")

    node, _sub, _pub, timer, _got = ready_sub_and_timer(context, "exec_test_guard", boom_once)
    guard = node.create_guard_condition(lambda: guard_calls.append("guard"))
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.0)
    guard.trigger()
    wait_timer_ready(timer)
    with pytest.raises(RuntimeError, match="boom"):
        executor.spin_once(timeout_sec=0.0)
    spin_until(executor, lambda: bool(guard_calls))
    assert guard_calls == ["guard"]
