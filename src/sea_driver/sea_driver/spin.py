"""Spinning a node's executor until shutdown, the same way in every node of the graph."""

from __future__ import annotations

import signal

from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


def spin_until_shutdown(executor: Executor) -> None:
    """Spin until Ctrl-C, SIGTERM or rclpy.shutdown; return normally on any of them.

    A shutdown that lands between two of the executor's waits makes rclpy raise RCLError
    ("the given context is not valid") instead of ExternalShutdownException: seen on Ctrl-C of
    a busy recorder, which then exited 1 with a traceback. Once the context is gone that is a
    shutdown like the others; while it is still valid the error is real and propagates.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if executor.context.ok():
            raise


def restore_sigint() -> None:
    """Give SIGINT its default meaning if this process inherited it ignored.

    A non-interactive shell starts background jobs (``make train &`` in a script) with SIGINT
    ignored, and an ignored signal stays ignored across exec: Ctrl-C, ``kill -INT`` and the
    bring-up's clean stop (SIGINT to each node) would then do nothing to Python code that relies on
    KeyboardInterrupt. Called by the processes that start others or stop on KeyboardInterrupt.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
