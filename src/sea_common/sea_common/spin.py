"""Spinning a node's executor until shutdown, the same way in every node of the graph."""

from __future__ import annotations

import signal
import time

from rclpy.executors import Executor, ExternalShutdownException

# How long a RuntimeError out of the spin waits for the context to go down before it counts as real [s].
SHUTDOWN_GRACE_S = 1.0


def spin_until_shutdown(executor: Executor) -> None:
    """Spin until Ctrl-C, SIGTERM or rclpy.shutdown; return normally on any of them.

    A shutdown that lands between two of the executor's waits makes rclpy raise RCLError
    ("the given context is not valid") instead of ExternalShutdownException: seen on Ctrl-C of
    a busy recorder, which then exited 1 with a traceback. A Ctrl-C that lands inside rclpy's
    conversion of a taken message comes out as RuntimeError ("Unable to convert call argument"):
    pybind11 swallows the KeyboardInterrupt, and rclpy's own signal handler shuts the context
    down a moment later (seen on the supervisor at the end of `make train`, 2 of 20 SIGINTs into a
    busy LeanExecutor). So a RuntimeError while the context goes down within SHUTDOWN_GRACE_S is a
    shutdown like the others; while it stays valid the error is real and propagates.
    """
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # RCLError included
        if not _goes_down(executor.context, SHUTDOWN_GRACE_S):
            raise


def _goes_down(context: object, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while context.ok():  # type: ignore[attr-defined]
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def restore_sigint() -> None:
    """Give SIGINT its default meaning if this process inherited it ignored.

    A non-interactive shell starts background jobs (``make train &`` in a script) with SIGINT
    ignored, and an ignored signal stays ignored across exec: Ctrl-C, ``kill -INT`` and the
    bring-up's clean stop (SIGINT to each node) would then do nothing to Python code that relies on
    KeyboardInterrupt. Called by the processes that start others or stop on KeyboardInterrupt.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def defer_sigint() -> None:
    """Make Ctrl-C end the spin between two callbacks, never inside one. Call it before ``rclpy.init``.

    Python's default handler raises KeyboardInterrupt wherever the main thread is: in the middle of
    a callback (seen: the trainer's episode-end callback cut after the END event and before the
    episode was queued for the learner, so a Ctrl-C right then lost that episode's update), or
    inside rclpy's message conversion (a RuntimeError). With this handler the signal is only noted;
    rclpy's own handler, which ``rclpy.init`` installs on top and which chains to this one, shuts
    the context down, and the executor stops before its next callback. SIGINT ignored stays ignored
    (see restore_sigint).
    """
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _note_sigint)


def _note_sigint(_signum: int, _frame: object) -> None:
    """Nothing to do here: rclpy's handler, which runs first, shuts the context down."""

