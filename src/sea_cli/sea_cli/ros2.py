"""A `ros2` command for wheel installs (no ros2cli): the verbs this project's users type, ros2cli-style."""

from __future__ import annotations

import argparse
import faulthandler
import os
import shlex
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from sea_common.packages import PackageError, find_executable
from sea_common.spin import restore_sigint

# Verbs provided here; everything else says plainly it is not available (see docs/cli.md).
VERBS: dict[str, tuple[str, ...]] = {
    "run": (),
    "service": ("call", "list"),
    "topic": ("list", "echo", "hz"),
    "node": ("list",),
    "bag": ("info", "play"),
}
STREAMING = {("topic", "echo"), ("topic", "hz"), ("bag", "play")}  # Ctrl-C is their normal end
AVAILABLE = "run, service call/list, topic list/echo/hz, node list, bag info/play"
CLOCK_DEFAULT_HZ = 40.0  # as ros2 bag play --clock


def _not_available(words: Sequence[str]) -> int:
    print(f"ros2 {' '.join(words)}: not available on this install (ROS 2 from PyPI wheels has no ros2cli; "
          f"this project's ros2 provides only: {AVAILABLE}; see docs/cli.md)", file=sys.stderr)
    return 1


def _usage() -> str:
    return ("usage: ros2 <command> [<verb>] ...\n\n"
            "ros2 for this install (no ros2cli): the verbs of this project, with ros2cli's syntax.\n\n"
            "commands:\n"
            "  run      Run a package specific executable\n"
            "  service  call, list\n"
            "  topic    list, echo, hz\n"
            "  node     list\n"
            "  bag      info, play\n\n"
            "  Call `ros2 <command> <verb> -h` for more detailed usage.")


def _number(kind: type, low: float, strict: bool, what: str) -> Callable[[str], float]:
    """An argparse type: a number of ``kind`` above ``low`` (``strict``) or at least ``low``."""
    noun = "a number" if kind is float else "an integer"

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        if not (value > low if strict else value >= low):
            raise argparse.ArgumentTypeError(f"value must be {what}")
        return value

    return parse


_positive_float = _number(float, 0.0, True, "> 0")
_nonnegative_float = _number(float, 0.0, False, ">= 0")
_positive_int = _number(int, 0, True, "a positive integer")
_unsigned_int = _number(int, 0, False, "non-negative integer")


def _spin_time(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spin-time", type=_nonnegative_float, default=None, metavar="S",
                        help="wait this long for discovery (no daemon here; default: about 3.5 s, "
                             "until the graph settles)")


def _parser(command: str, verb: str) -> argparse.ArgumentParser:
    """The argument parser of `ros2 COMMAND VERB` (ros2cli's options, those this project implements)."""
    p = argparse.ArgumentParser(prog=f"ros2 {command} {verb}")
    if verb == "list":
        _list_arguments(p, command)
    elif (add_arguments := _VERB_ARGUMENTS.get((command, verb))) is not None:
        add_arguments(p)
    return p


def _service_call_arguments(p: argparse.ArgumentParser) -> None:
    """`ros2 service call NAME TYPE [VALUES]`: once, or repeated with --rate."""
    p.description = "Call a service"
    p.add_argument("service_name", help="Name of the ROS service to call to (e.g. '/add_two_ints')")
    p.add_argument("service_type", help="Type of the ROS service (e.g. 'std_srvs/srv/Empty')")
    p.add_argument("values", nargs="?", default="{}",
                   help="Values to fill the service request with in YAML format "
                        "(e.g. '{a: 1, b: 2}'), otherwise the service request will be published "
                        "with default values")
    p.add_argument("-r", "--rate", type=_positive_float, default=None, metavar="N",
                   help="Repeat the call at a specific rate in Hz")
    p.add_argument("--timeout", type=_nonnegative_float, default=10.0, metavar="S",
                   help="seconds to wait for the service and for its response (0: forever; default 10)")


def _list_arguments(p: argparse.ArgumentParser, command: str) -> None:
    """`ros2 node|service|topic list`: names (with types), counts, hidden ones."""
    p.description = f"Output a list of available {command}s"
    if command == "node":
        p.add_argument("-a", "--all", action="store_true", help="Display all nodes even hidden ones")
        p.add_argument("-c", "--count-nodes", action="store_true",
                       help="Only display the number of nodes")
    else:
        p.add_argument("-t", "--show-types", action="store_true", help="Additionally show the types")
        p.add_argument("-c", f"--count-{command}s", dest="count", action="store_true",
                       help=f"Only display the number of {command}s discovered")
        p.add_argument(f"--include-hidden-{command}s", dest="include_hidden", action="store_true",
                       help=f"Consider hidden {command}s as well")
    _spin_time(p)


def _topic_echo_arguments(p: argparse.ArgumentParser) -> None:
    """`ros2 topic echo TOPIC [TYPE]`: printing, truncation and QoS options."""
    p.description = "Output messages from a topic"
    p.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    p.add_argument("message_type", nargs="?", help="Type of the ROS message (e.g. 'std_msgs/msg/String')")
    p.add_argument("--once", action="store_true", help="Print the first message received and then exit.")
    p.add_argument("--field", default=None,
                   help="Echo a selected field of a message. Use '.' to select sub-fields "
                        "(e.g. --field header.stamp)")
    p.add_argument("--timeout", type=_positive_float, default=None, metavar="N",
                   help="Set a timeout in seconds for waiting")
    p.add_argument("--csv", action="store_true", help="Output all recursive fields separated by commas")
    p.add_argument("-f", "--full-length", action="store_true",
                   help="Output all elements for arrays, bytes, and string")
    p.add_argument("-l", "--truncate-length", type=_unsigned_int, default=128,
                   help="The length to truncate arrays, bytes, and string to (default: 128)")
    p.add_argument("--no-arr", action="store_true", help="Don't print array fields of messages")
    p.add_argument("--no-str", action="store_true", help="Don't print string fields of messages")
    p.add_argument("--flow-style", action="store_true", help="Print collections in the flow style")
    p.add_argument("--qos-reliability", choices=["reliable", "best_effort"], default=None)
    p.add_argument("--qos-durability", choices=["transient_local", "volatile"], default=None)
    p.add_argument("--qos-depth", type=_positive_int, default=None, metavar="N")
    p.add_argument("--spin-time", type=_nonnegative_float, default=5.0, metavar="S",
                   help="how long to wait for the topic to be discovered when no type is given "
                        "(default 5)")


def _topic_hz_arguments(p: argparse.ArgumentParser) -> None:
    """`ros2 topic hz TOPIC`: the window and which clock measures the rate."""
    p.description = ("Print the average receiving rate to screen (by receipt time: the system "
                     "clock, or /clock with --use-sim-time)")
    p.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    p.add_argument("-w", "--window", dest="window_size", type=_positive_int, default=10000,
                   metavar="WINDOW",
                   help="window size, in # of messages, for calculating rate (default: 10000)")
    p.add_argument("-s", "--use-sim-time", action="store_true",
                   help="measure on the ROS clock driven by /clock (simulated time)")
    p.add_argument("--wall-time", action="store_true",
                   help="calculates rate using wall time (overrides --use-sim-time)")


def _bag_info_arguments(p: argparse.ArgumentParser) -> None:
    """`ros2 bag info BAG`."""
    p.description = "Print information about a bag to the screen"
    p.add_argument("bag_path", type=Path, help="Bag to open (folder, .mcap or .db3 file)")


def _bag_play_arguments(p: argparse.ArgumentParser) -> None:
    """`ros2 bag play BAG`: rate, loop, /clock, topics, delay, discovery wait."""
    p.description = "Play back ROS data from a bag"
    p.add_argument("bag_path", type=Path, help="Bag to open (folder, .mcap or .db3 file)")
    p.add_argument("-r", "--rate", type=_positive_float, default=1.0,
                   help="rate at which to play back messages")
    p.add_argument("-l", "--loop", action="store_true",
                   help="enables loop playback when playing a bagfile")
    p.add_argument("--clock", type=_positive_float, nargs="?", const=CLOCK_DEFAULT_HZ, default=None,
                   metavar="HZ", help=f"publish to /clock at a specific frequency in Hz (default "
                   f"{CLOCK_DEFAULT_HZ:g}); the bag's own /clock is then not replayed")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                   help="topics to replay (default all)")
    p.add_argument("-d", "--delay", type=_nonnegative_float, default=0.0, metavar="S",
                   help="sleep duration before play (each loop), in seconds")
    p.add_argument("--spin-time", type=_nonnegative_float, default=3.0, metavar="S",
                   help="at most this long to wait until the subscribers seen are matched (default 3); "
                        "use --delay to give slow discovery time")


_VERB_ARGUMENTS: dict[tuple[str, str], Callable[[argparse.ArgumentParser], None]] = {
    ("service", "call"): _service_call_arguments,
    ("topic", "echo"): _topic_echo_arguments,
    ("topic", "hz"): _topic_hz_arguments,
    ("bag", "info"): _bag_info_arguments,
    ("bag", "play"): _bag_play_arguments,
}


def _run(argv: list[str]) -> int:
    """`ros2 run [--prefix PREFIX] PKG EXE [args...]`: exec the executable (same pid, signals go to it)."""
    usage = "usage: ros2 run [-h] [--prefix PREFIX] package_name executable_name ..."
    prefix: list[str] = []
    while argv and argv[0].startswith("-"):
        if argv[0] in ("-h", "--help"):
            print(usage + "\n\nRun a package specific executable (arguments after it, --ros-args "
                  "included, are passed to it)")
            return 0
        if argv[0] == "--prefix" and len(argv) > 1:
            prefix, argv = shlex.split(argv[1]), argv[2:]
        elif argv[0].startswith("--prefix="):
            prefix, argv = shlex.split(argv[0].split("=", 1)[1]), argv[1:]
        else:
            print(f"{usage}\nros2 run: error: unrecognized option {argv[0]}", file=sys.stderr)
            return 2
    if len(argv) < 2:
        print(f"{usage}\nros2 run: error: the following arguments are required: "
              "package_name, executable_name", file=sys.stderr)
        return 2
    package, executable, rest = argv[0], argv[1], argv[2:]
    try:
        path = find_executable(package, executable)
    except PackageError as exc:
        print(exc, file=sys.stderr)
        return 1
    cmd = [*prefix, str(path), *rest]
    sys.stdout.flush()
    try:
        os.execvp(cmd[0], cmd)
    except OSError as exc:
        print(f"ros2 run: cannot execute {cmd[0]}: {exc.strerror}", file=sys.stderr)
        return 1
    return 1  # not reached: exec replaced this process


def _fix_clock_argument(argv: list[str]) -> list[str]:
    """`--clock BAG` means the default frequency, not a frequency called BAG."""
    out = list(argv)
    for i, word in enumerate(out):
        if word == "--clock" and i + 1 < len(out):
            try:
                float(out[i + 1])
            except ValueError:
                out.insert(i + 1, str(CLOCK_DEFAULT_HZ))
            break
    return out


def _dispatch(command: str, verb: str, args: argparse.Namespace) -> int:
    # rclpy is imported here, not at the top: `ros2 run` and `ros2 bag info` start without it.
    if (command, verb) == ("bag", "info"):
        from sea_cli.bag_info import BagError, format_info, summarize

        try:
            print("\n" + format_info(summarize(args.bag_path)))
        except BagError as exc:
            print(exc, file=sys.stderr)
            return 1
        return 0
    from sea_cli import ros_verbs as rv

    try:
        if (command, verb) == ("service", "call"):
            return rv.service_call(args.service_name, args.service_type, args.values, args.rate,
                                   args.timeout or None)
        if verb == "list" and command == "node":
            return rv.node_list(args.all, args.count_nodes, args.spin_time)
        if verb == "list" and command == "topic":
            return rv.topic_list(args.show_types, args.count, args.include_hidden, args.spin_time)
        if verb == "list" and command == "service":
            return rv.service_list(args.show_types, args.count, args.include_hidden, args.spin_time)
        if (command, verb) == ("topic", "echo"):
            return rv.topic_echo(
                args.topic_name, args.message_type, once=args.once, field=args.field,
                truncate_length=None if args.full_length else args.truncate_length, no_arr=args.no_arr,
                no_str=args.no_str, flow_style=args.flow_style, csv=args.csv, timeout_s=args.timeout,
                discovery_s=args.spin_time, qos_reliability=args.qos_reliability,
                qos_durability=args.qos_durability, qos_depth=args.qos_depth)
        if (command, verb) == ("topic", "hz"):
            return rv.topic_hz(args.topic_name, args.window_size, args.use_sim_time, args.wall_time)
        if (command, verb) == ("bag", "play"):
            return rv.bag_play(args.bag_path, rate=args.rate, loop=args.loop, clock_hz=args.clock,
                               topics=args.topics, delay_s=args.delay, discovery_s=args.spin_time)
    except rv.CliError as exc:
        print(exc, file=sys.stderr)
        return 1
    raise AssertionError(f"no handler for {command} {verb}")  # VERBS and _dispatch disagree


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: `python -m sea_cli.ros2 COMMAND [VERB] ...` (installed as `ros2`).

    Returns:
        The exit status: 0 success, 1 failure (one line on stderr says why), 2 bad usage;
        `ros2 run` replaces this process with the executable.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    # Output goes to pipes (bring-up, tests, `| grep`): flush line by line.
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(line_buffering=True)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0
    command = args[0]
    if command not in VERBS:
        return _not_available(args[:1])
    if command == "run":
        return _run(args[1:])
    if len(args) < 2 or args[1] in ("-h", "--help"):
        print(f"usage: ros2 {command} <verb> ...\n\nverbs: {', '.join(VERBS[command])}")
        return 0 if len(args) >= 2 else 2
    verb = args[1]
    if verb not in VERBS[command]:
        return _not_available(args[:2])
    rest = args[2:]
    if (command, verb) == ("bag", "play"):
        rest = _fix_clock_argument(rest)
    parsed = _parser(command, verb).parse_args(rest)
    # `kill -USR1 <pid>` prints every thread's stack to stderr: for a verb that does not stop.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    # The verbs run their nodes in contexts of their own, where rclpy installs no signal
    # handler: Ctrl-C is Python's KeyboardInterrupt, which must not be left ignored.
    restore_sigint()
    try:
        return _dispatch(command, verb, parsed)
    except KeyboardInterrupt:
        return 0 if (command, verb) in STREAMING else 130


if __name__ == "__main__":
    sys.exit(main())
