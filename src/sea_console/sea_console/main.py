"""`ros2 run sea_console console`: the node on its own thread, the web server (and Foxglove) in this one."""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import uvicorn
    from rclpy.executors import SingleThreadedExecutor

    from sea_console.foxglove_bridge import FoxgloveBridge
    from sea_console.live import LiveModel
    from sea_console.node import ConsoleNode
    from sea_console.security import Guard

TOKEN_ENV = "SEA_CONSOLE_TOKEN"  # how the bring-up hands over the token (not on the command line: ps shows it)
EXIT_USAGE = 2


class UsageError(ValueError):
    """A bad option; the message names it."""


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="ros2 run sea_console console", allow_abbrev=False,
        description="Web console of the stand: live plots, safety state, training, remote shutoff and re-arm; "
                    "and the same live data for the Foxglove app.")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1; 0.0.0.0 for a phone on the LAN: use HTTPS)")
    parser.add_argument("--port", type=int, default=8600, help="port of the page and API (default 8600)")
    parser.add_argument("--token", default=None,
                        help=f"the access token (default: ${TOKEN_ENV}, else a new random one, printed in the URL)")
    parser.add_argument("--certfile", type=Path, default=None, help="TLS certificate (PEM): serve HTTPS")
    parser.add_argument("--keyfile", type=Path, default=None, help="TLS private key (PEM) of --certfile")
    parser.add_argument("--foxglove-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    parser.add_argument("--foxglove-host", default="127.0.0.1",
                        help="Foxglove listens here (default 127.0.0.1: its protocol has no authentication)")
    parser.add_argument("--no-foxglove", action="store_true", help="no Foxglove server")
    parser.add_argument("--run-root", type=Path, default=Path("runs"),
                        help="where the trainer's run folders are, for episodes.csv (default ./runs)")
    parser.add_argument("--run-dir", type=Path, default=None, help="the run folder itself, if not under --run-root")
    return parser.parse_args(list(argv))


def check_args(args: argparse.Namespace) -> None:
    """Raises UsageError naming the first bad option."""
    for name in ("port", "foxglove_port"):
        value = getattr(args, name)
        if not 1 <= value <= 65535:
            raise UsageError(f"--{name.replace('_', '-')} {value}: not a port (1-65535)")
    for name in ("host", "foxglove_host"):
        try:
            ipaddress.ip_address(getattr(args, name))
        except ValueError:
            raise UsageError(f"--{name.replace('_', '-')} {getattr(args, name)!r}: not an IP address") from None
    if (args.certfile is None) != (args.keyfile is None):
        raise UsageError("--certfile and --keyfile go together")
    for name in ("certfile", "keyfile"):
        path = getattr(args, name)
        if path is not None and not path.is_file():
            raise UsageError(f"--{name} {path}: no such file")
    if args.certfile is not None:
        check_tls_files(args.certfile, args.keyfile)


def check_tls_files(certfile: Path, keyfile: Path) -> None:
    """Raises UsageError unless the two make a TLS server's certificate and key.

    Checked before anything starts: uvicorn would find out only once the node runs, in a traceback.
    """
    import ssl

    def encrypted() -> bytes:  # without this, OpenSSL would ask for a passphrase on the terminal
        raise UsageError(f"--keyfile {keyfile}: the key is encrypted (give the console an unencrypted key)")

    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER).load_cert_chain(certfile, keyfile, password=encrypted)
    except ssl.SSLError as exc:
        why = "the key is not the certificate's" if "KEY_VALUES_MISMATCH" in str(exc) else \
            "not a PEM certificate and its PEM private key"
        raise UsageError(f"--certfile {certfile} --keyfile {keyfile}: {why} ({exc.reason or exc})") from None
    except OSError as exc:
        raise UsageError(f"--certfile {certfile} --keyfile {keyfile}: {exc.strerror or exc}") from None


def is_loopback(host: str) -> bool:
    return ipaddress.ip_address(host).is_loopback


def console_url(host: str, port: int, https: bool, token: str | None) -> str:
    """The page's address; the token goes in the fragment, which browsers never send to the server."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"{'https' if https else 'http'}://{shown}:{port}/" + (f"#token={token}" if token else "")


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point; exits 2 with one line on a bad option."""
    from rclpy.utilities import remove_ros_args

    raw = list(sys.argv if argv is None else argv)
    args = parse_args(remove_ros_args(raw)[1:])
    from sea_console.security import TokenError, check_token_strength, generate_token

    try:
        check_args(args)
        given = args.token or os.environ.get(TOKEN_ENV)
        token = check_token_strength(given) if given else generate_token()
    except (UsageError, TokenError) as exc:
        print(f"sea_console: error: {exc}", file=sys.stderr)
        sys.exit(EXIT_USAGE)
    run(args, raw, token, print_token=not given)


def run(args: argparse.Namespace, ros_argv: list[str], token: str, print_token: bool) -> None:
    """The console until SIGINT/SIGTERM: the node spinning on its own thread, the web server on this one."""
    import faulthandler
    import signal

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from sea_console.live import LiveModel
    from sea_console.node import ConsoleNode
    from sea_console.security import Guard

    logging.basicConfig(level=logging.INFO, format="[sea_console] %(message)s", stream=sys.stdout)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: its stacks, as the nodes do
    log = logging.getLogger("sea_console")
    # uvicorn owns SIGINT/SIGTERM (it stops the server; the node is stopped after it).
    rclpy.init(args=ros_argv, signal_handler_options=SignalHandlerOptions.NO)
    guard = Guard(token)
    model = LiveModel(run_root=args.run_root.resolve(), run_dir=args.run_dir.resolve() if args.run_dir else None)
    node = ConsoleNode(model)
    bridge = None if args.no_foxglove else _start_foxglove(args, node, guard, log)
    executor, thread = _spin_in_thread(node)
    server = _web_server(args, model, node, guard, token if print_token else None, log)
    # uvicorn stops on SIGINT/SIGTERM, then raises the signal again for whoever installed a handler
    # before it: here that is Python's default one, so a clean stop ends in KeyboardInterrupt.
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    if bridge is not None:
        bridge.stop()
    executor.shutdown(timeout_sec=2.0)  # the spin returns; only then are the node's handles destroyed
    thread.join(2.0)
    node.destroy_node()
    rclpy.try_shutdown()


def _start_foxglove(args: argparse.Namespace, node: ConsoleNode, guard: Guard,
                    log: logging.Logger) -> FoxgloveBridge | None:
    """The Foxglove server fed by the node (None: it did not start; the page works without it)."""
    from sea_console.foxglove_bridge import FoxgloveBridge
    from sea_console.node import serialize

    def shutoff() -> tuple[bool, str]:
        result = node.stand_services.shutoff()
        return result.success, result.message

    try:
        bridge = FoxgloveBridge(args.foxglove_host, args.foxglove_port,
                                lambda client, tok: not guard.locked_out(client) and guard.check(client, tok),
                                shutoff, serialize)
        node.foxglove_sink = bridge.publish
        node.create_timer(1.0, bridge.resend_status)
        where = "" if is_loopback(args.foxglove_host) else " (NOT loopback: anyone on the network can watch)"
        log.info(f"Foxglove: ws://{args.foxglove_host}:{args.foxglove_port}{where}")
    except Exception as exc:  # the page works without it: say why and go on
        log.error(f"Foxglove server not started on port {args.foxglove_port}: {exc}")
        return None
    return bridge


def _spin_in_thread(node: ConsoleNode) -> tuple[SingleThreadedExecutor, threading.Thread]:
    """The node's executor, spinning on a daemon thread until it is shut down."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin() -> None:
        with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
            executor.spin()

    thread = threading.Thread(target=spin, name="ros", daemon=True)
    thread.start()
    return executor, thread


def _web_server(args: argparse.Namespace, model: LiveModel, node: ConsoleNode, guard: Guard, shown_token: str | None,
                log: logging.Logger) -> uvicorn.Server:
    """The uvicorn server of the page, the API and the live WebSocket (HTTPS with --certfile); logs its URL."""
    import uvicorn

    from sea_console.api import WS_MAX_MESSAGE_BYTES, create_app

    https = args.certfile is not None
    if not is_loopback(args.host) and not https:
        log.warning(f"listening on {args.host} without --certfile: the token crosses the network in clear text")
    app = create_app(model, node.stand_services, guard)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning", access_log=False,
                            ws_max_size=WS_MAX_MESSAGE_BYTES, timeout_graceful_shutdown=2,
                            ssl_certfile=str(args.certfile) if https else None,
                            ssl_keyfile=str(args.keyfile) if https else None)
    server = uvicorn.Server(config)
    log.info(f"console: {console_url(args.host, args.port, https, shown_token)}")
    return server


if __name__ == "__main__":
    main()
