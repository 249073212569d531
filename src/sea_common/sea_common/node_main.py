"""One ``main()`` for every node of the graph: start, spin, stop, with the same exit statuses everywhere.

Exit statuses: 0 after a stop on request (Ctrl-C, SIGTERM, rclpy.shutdown); 2 when the node could
not be built (a bad parameter, a missing checkpoint), or a callback raised one of its set-up errors
``LateSetupError`` (the supervisor's rival, found after its start): one line ``name: message`` on stderr, no
traceback; 130 when Ctrl-C or SIGTERM came while it was being built. Errors while running propagate
with their traceback, after the node's clean-up ran.
"""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import signal
import sys
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node

from sea_common.executor import make_executor
from sea_common.params import ParameterError
from sea_common.realtime import apply_realtime_priority
from sea_common.spin import SigintStop, defer_sigint, spin_until_shutdown

N = TypeVar("N", bound=Node)

EXIT_SETUP_ERROR = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT: what the bring-up counts as a clean stop
REALTIME_PARAMETER = "realtime_priority"


class LateSetupError(Exception):
    """Raised by a callback: what the start-up could not see yet makes the node unusable (exit status 2).

    Any other exception out of a callback is a crash, with its traceback (the bring-up respawns it).
    """


def run_node(factory: Callable[[], N], args: list[str] | None = None, *, name: str,
             setup_errors: tuple[type[Exception], ...] = (ParameterError,),
             close: Callable[[N], None] | None = None, sigint_keeps_context: bool = False) -> int:
    """Build the node, spin it until shutdown, clean up; returns the exit status (module docstring).

    Args:
        factory: builds the node (after ``rclpy.init``).
        args: the process's arguments (None: sys.argv), ROS arguments included.
        name: the node's name in the one-line set-up error.
        setup_errors: exceptions of the factory that are set-up errors (exit status 2).
        close: the node's own clean-up (files, sockets, helper processes), run before destroy_node.
        sigint_keeps_context: Ctrl-C while spinning leaves the ROS context up (``sea_common.spin.SigintStop``),
            so ``close`` may still publish (the agent's sign-off); SIGTERM still takes it down at once.
    """
    defer_sigint()  # a callback (an episode's end, a message on its way to a bag) is never cut by Ctrl-C
    # `kill -USR1 PID`: every thread's Python stack on stderr (the bring-up's log), the node running on:
    # how a node that stopped answering (alive, silent) shows where it hangs.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args)
    node: N | None = None
    executor: Executor | None = None
    try:
        built = _build_node(factory, name, setup_errors)
        if isinstance(built, int):
            return built
        node = built
        _settle(node)
        stop = SigintStop(node) if sigint_keeps_context else contextlib.nullcontext()
        # Single-threaded (sea_common.executor): every node's callbacks are short and share its state.
        try:
            executor = make_executor()
            executor.add_node(node)
        except Exception:
            if not rclpy.ok():  # Ctrl-C or SIGTERM just now: rclpy shut the context down under it
                return EXIT_INTERRUPTED
            raise
        return _spin(executor, stop, name)
    finally:
        _clean_up(node, executor, close)


def _build_node(factory: Callable[[], N], name: str, setup_errors: tuple[type[Exception], ...]) -> N | int:
    """The node, or the exit status when it could not be built (a set-up error, or a stop while building)."""
    try:
        node = factory()
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_INTERRUPTED
    except setup_errors as exc:
        if not rclpy.ok():  # Ctrl-C or SIGTERM while building: rclpy shut the context down under it
            return EXIT_INTERRUPTED
        print(f"{name}: {exc}", file=sys.stderr, flush=True)
        return EXIT_SETUP_ERROR
    except Exception:
        if not rclpy.ok():
            return EXIT_INTERRUPTED
        raise
    if not rclpy.ok():
        return EXIT_INTERRUPTED
    return node


def _settle(node: Node) -> None:
    """Readies the process for running: start-up's objects out of the collector's sight, realtime priority."""
    # What start-up built (modules, the node, torch's objects) lives till the end: out of the
    # collector's sight, a full collection scans only what the running node allocates, and takes
    # microseconds, not the tens of ms that stall a 100 Hz tick.
    gc.collect()
    gc.freeze()
    # Once the node exists, so that its own threads and the DDS threads are all covered.
    if node.has_parameter(REALTIME_PARAMETER):
        apply_realtime_priority(node.get_parameter(REALTIME_PARAMETER).value, node.get_logger())


def _spin(executor: Executor, stop: contextlib.AbstractContextManager, name: str) -> int:
    """Spins until shutdown; 0, or EXIT_SETUP_ERROR when a callback raised LateSetupError."""
    try:
        with stop:
            spin_until_shutdown(executor)
    except LateSetupError as exc:
        print(f"{name}: {exc}", file=sys.stderr, flush=True)
        return EXIT_SETUP_ERROR
    return 0


def _clean_up(node: N | None, executor: Executor | None, close: Callable[[N], None] | None) -> None:
    """The node's own clean-up, then its destruction (even if that failed), the executor, the context."""
    if node is not None:
        try:
            if close is not None:
                close(node)
        finally:
            node.destroy_node()
    if executor is not None:
        executor.shutdown()
    rclpy.try_shutdown()
