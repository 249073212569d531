"""The plan of a bring-up: which node processes to start, and what to do when one dies (pure: no processes).

API: ``plan_graph(mode, ...) -> GraphPlan`` (``NodeSpec`` per node, ``SafeStateAction`` per safe-state
call), ``BringupError`` for what is wrong before anything starts, ``params_file``. The launcher that runs a
plan is ``sea_bringup.bringup.GraphLauncher``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sea_bringup.respawn import run_folder_of
from sea_common import topics
from sea_common.packages import PackageError, config_file, find_executable

SAFE_STATE_TIMEOUT_S = 8.0  # a safe-state service call gives up after this long

# The graph's nodes (docs/architecture.md): package, executable, parameter file, how to stop it.
# Stop order: the trainer first (it checkpoints on SIGINT), then the recorder (it finalizes the
# bag of the episode in progress), then the motor path from the top: safety, driver, simulator.
MOTOR_PATH = ("sea_safety", "sea_driver", "sea_sim")


class BringupError(RuntimeError):
    """Bad arguments or configuration, found before anything was started."""


@dataclass(frozen=True)
class NodeSpec:
    """One supervised process.

    Attributes:
        name: Node name; prefixes every line of its output.
        argv: Command line.
        stop_rank: Stop order (lower first); nodes of one rank stop together.
        stop_grace_s: How long SIGINT may take before SIGTERM.
        motor_path: Part of the path to the motor (safety, driver, simulator).
        finishes: Exit status 0 means the job is done (the trainer's budget), not a failure.
        respawn: Restarted when it dies (sea_bringup.respawn: budget per hour, backoff).
        restart_args: Added to its argv on a restart (the supervisor's ``-p restarted:=true``).
        resume_dir: The trainer's run folder: a restart resumes it from its latest checkpoint.
        optional: Not part of the graph's function (the console): its death is reported, the graph goes on.
    """

    name: str
    argv: list[str]
    stop_rank: int = 0
    stop_grace_s: float = 10.0
    motor_path: bool = False
    finishes: bool = False
    respawn: bool = False
    restart_args: tuple[str, ...] = ()
    resume_dir: str | None = None
    optional: bool = False


@dataclass(frozen=True)
class SafeStateAction:
    """A command that puts the graph in a safe state when a node died.

    It runs when every node in `needs_alive` is still up and the dead node is in `on_death_of`
    (empty: any node).
    """

    name: str
    argv: list[str]
    needs_alive: tuple[str, ...] = ()
    on_death_of: tuple[str, ...] = ()

    def applies(self, dead: str, alive: set[str]) -> bool:
        """Whether to run it after `dead` died, with `alive` still running."""
        needed = all(n in alive for n in self.needs_alive)
        return needed and (not self.on_death_of or dead in self.on_death_of)


@dataclass
class GraphPlan:
    """What to start and what to do when something dies."""

    description: str
    nodes: list[NodeSpec]
    safe_state: list[SafeStateAction] = field(default_factory=list)
    run_dir: str | None = None  # the run folder: the night's record goes to its bringup/


def params_file(filename: str, config_dir: Path | None) -> Path:
    """The parameter file: config_dir/filename if given, else as every node finds it (config_file).

    Raises:
        BringupError: The file is not found.
    """
    try:
        return config_file(filename, config_dir)
    except PackageError as exc:
        raise BringupError(f"{exc} (give --config-dir, or run make setup)") from None


def _ros2cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "sea_cli.ros2", *args]


def _option_value(args: Sequence[str], option: str) -> str | None:
    """The value of `--option VALUE` or `--option=VALUE` in args (the last one wins)."""
    value = None
    for i, arg in enumerate(args):
        if arg == option and i + 1 < len(args):
            value = args[i + 1]
        elif arg.startswith(option + "="):
            value = arg.split("=", 1)[1]
    return value


def plan_graph(mode: str, *, realtime: bool = False, no_sim: bool = False, llc_host: str | None = None,
               trainer_args: Sequence[str] = (), config_dir: Path | None = None,
               resolve: Callable[[str, str], Path] = find_executable,
               console_args: Sequence[str] | None = None, agent: str = "pid",
               sim_params: Sequence[str] = (), udp_ports: tuple[int, int] | None = None) -> GraphPlan:
    """The processes of `stand` (sea_sim, sea_driver, sea_safety), `train` (+ trainer, recorder) or `evaluate`
    (+ `ros2 run sea_agent pid|evaluate` and the recorder: the run ends with the controller's episodes).

    Args:
        mode: "stand", "train" or "evaluate".
        realtime: sea_sim paced by the wall clock, every node on the system clock.
        no_sim: A real stand: no sea_sim (implies real time).
        llc_host: Address of the LLC for the driver (requires no_sim).
        trainer_args: Passed to the trainer (train) or the controller (evaluate) before its ROS arguments.
        config_dir: Where the parameter files are (default: the installed ones, see config_file).
        resolve: Finds an executable like `ros2 run` (injectable for tests).
        console_args: Start sea_console with these options (None: no console).
        agent: evaluate: the controller's executable, "pid" or "evaluate" (sea_agent's).
        sim_params: ``NAME:=VALUE`` parameters of sea_sim over its file's (seed, encoder offset, plant.*).
        udp_ports: (LLC port, driver port) of sea_sim and sea_driver instead of their files' (needs the sim).

    Raises:
        BringupError: Inconsistent options, or an executable or parameter file missing.
    """
    _check_options(mode, agent=agent, no_sim=no_sim, llc_host=llc_host, trainer_args=trainer_args,
                   sim_params=sim_params, udp_ports=udp_ports)
    simulated = not (realtime or no_sim)
    build = _NodeBuilder(resolve, config_dir, ["-p", f"use_sim_time:={'true' if simulated else 'false'}"])
    nodes: list[NodeSpec] = []
    if console_args is not None:
        nodes.append(_console_node(build, console_args, trainer_args))
    run_root: str | None
    if mode == "train":
        run_root = _train_nodes(build, nodes, trainer_args, simulated)
    elif mode == "evaluate":
        run_root = _evaluate_nodes(build, nodes, agent, trainer_args, simulated)
    else:
        run_root = None
    nodes += _motor_path_nodes(build, run_root, simulated=simulated, no_sim=no_sim, llc_host=llc_host,
                               sim_params=sim_params, udp_ports=udp_ports)
    return GraphPlan(description=f"{mode} ({_clock_description(simulated, no_sim, llc_host)})", nodes=nodes,
                     safe_state=_safe_state_actions(no_sim), run_dir=run_root)


def _check_options(mode: str, *, agent: str, no_sim: bool, llc_host: str | None, trainer_args: Sequence[str],
                   sim_params: Sequence[str], udp_ports: tuple[int, int] | None) -> None:
    """Raises BringupError for options that contradict each other (before anything is resolved)."""
    if mode not in ("stand", "train", "evaluate"):
        raise BringupError(f"unknown mode {mode!r}: use stand, train or evaluate")
    if mode == "evaluate" and agent not in ("pid", "evaluate"):
        raise BringupError(f"unknown agent {agent!r}: use pid or evaluate")
    if (sim_params or udp_ports) and no_sim:
        raise BringupError("sea_sim parameters and ports need the simulator: leave out --no-sim")
    if llc_host is not None and not no_sim:
        raise BringupError("--llc-host points the driver at a real LLC: add --no-sim "
                           "(a real stand has no simulator)")
    if trainer_args and mode == "stand":
        raise BringupError(f"unknown arguments for stand: {' '.join(trainer_args)}")


@dataclass(frozen=True)
class _NodeBuilder:
    """Makes the NodeSpec of a package's executable: its path, parameter file and clock arguments."""

    resolve: Callable[[str, str], Path]
    config_dir: Path | None
    time_args: list[str]

    def __call__(self, name: str, package: str, executable: str, config: str | None, *,
                 extra: Sequence[str] = (), params: Sequence[str] = (), **spec: object) -> NodeSpec:
        try:
            path = self.resolve(package, executable)
        except PackageError as exc:
            raise BringupError(f"{name}: {exc} (build the workspace: bash tools/bootstrap.sh)") from None
        # None: the node finds its own files (pid adds pid_tuned.yaml or pid_dob.yaml to agent.yaml).
        files = ["--params-file", str(params_file(config, self.config_dir))] if config else []
        argv = [str(path), *extra, "--ros-args", *files, *self.time_args, *params]
        return NodeSpec(name=name, argv=argv, **spec)  # type: ignore[arg-type]


def _console_node(build: _NodeBuilder, console_args: Sequence[str], trainer_args: Sequence[str]) -> NodeSpec:
    """sea_console: watches and calls services only; stopped first, and its death stops nothing (optional):
    it is restarted within the budget, as the trainer and the recorder."""
    try:
        console = build.resolve("sea_console", "console")
    except PackageError as exc:
        raise BringupError(f"sea_console: {exc} (build the workspace, or leave it out: --no-console)") from None
    run_dir_arg = _option_value(trainer_args, "--run-dir")
    return NodeSpec(name="sea_console", argv=[
        str(console), *console_args, *(["--run-dir", run_dir_arg] if run_dir_arg else []),
        "--ros-args", *build.time_args], stop_rank=0, stop_grace_s=5.0, optional=True, respawn=True)


def _recorder_node(build: _NodeBuilder, run_dir: str) -> NodeSpec:
    """sea_data's recorder, writing the bags of the run folder; stopped after the trainer or controller."""
    return build("recorder", "sea_data", "recorder", "recorder.yaml", stop_rank=1,
                 stop_grace_s=20.0, params=["-p", f"run_dir:={run_dir}"], respawn=True)


def _train_nodes(build: _NodeBuilder, nodes: list[NodeSpec], trainer_args: Sequence[str], simulated: bool) -> str:
    """Appends the trainer and the recorder to `nodes`; the run folder (given, resumed, or a new one)."""
    extra = list(trainer_args)
    if not simulated and "--realtime" not in extra:
        extra.append("--realtime")
    resume = _option_value(extra, "--resume")
    run_dir = _option_value(extra, "--run-dir") or (str(run_folder_of(resume)) if resume else None)
    if run_dir is None:
        # A run folder of the bring-up's choosing, so that a respawned trainer can resume it.
        run_dir = str(Path("runs") / time.strftime("%Y%m%d-%H%M%S", time.gmtime()))
        extra += ["--run-dir", run_dir]
    # Every learned episode has its whole bag: episodes wait for the recorder, and one in flight
    # when it stops recording or dies is aborted (docs/cli.md).
    nodes.append(build("trainer", "sea_agent", "trainer", "agent.yaml", extra=extra, stop_rank=0,
                       stop_grace_s=60.0, finishes=True, respawn=True, resume_dir=run_dir,
                       params=["-p", "wait_for_recorder:=true"]))
    nodes.append(_recorder_node(build, run_dir))
    return run_dir


def _evaluate_nodes(build: _NodeBuilder, nodes: list[NodeSpec], agent: str, trainer_args: Sequence[str],
                    simulated: bool) -> str:
    """Appends the controller and the recorder to `nodes`; the run folder (its --out, or a new one).

    The controller's run folder (episodes.csv, traces) is the recorder's (bags/); its episodes wait
    for the recorder; it is not respawned (a restart would be another episode).
    """
    extra = list(trainer_args)
    run_dir = _option_value(extra, "--out")
    if run_dir is None:
        run_dir = str(Path("runs") / time.strftime(f"eval-%Y%m%d-%H%M%S-{agent}", time.gmtime()))
        extra += ["--out", run_dir]
    if not simulated and "--realtime" not in extra:
        extra.append("--realtime")
    nodes.append(build(agent, "sea_agent", agent, None, extra=extra, stop_rank=0, finishes=True,
                       params=["-p", "wait_for_recorder:=true"]))
    nodes.append(_recorder_node(build, run_dir))
    return run_dir


def _motor_path_nodes(build: _NodeBuilder, run_root: str | None, *, simulated: bool, no_sim: bool,
                      llc_host: str | None, sim_params: Sequence[str],
                      udp_ports: tuple[int, int] | None) -> list[NodeSpec]:
    """The supervisor, the driver and (unless a real stand) the simulator, in their stop order."""
    # A respawned supervisor comes up latched (docs/safety.md "Restarts"); its marker lives in the run folder.
    marker = ["-p", f"marker_dir:={Path(run_root).resolve()}"] if run_root else []
    nodes = [build("sea_safety", "sea_safety", "supervisor", "safety.yaml", stop_rank=2, stop_grace_s=5.0,
                   motor_path=True, params=marker, respawn=True, restart_args=("-p", "restarted:=true"))]
    ports = [f"llc_port:={udp_ports[0]}", f"local_port:={udp_ports[1]}"] if udp_ports else []
    driver = [*([f"llc_host:={llc_host}"] if llc_host else []), *ports]
    nodes.append(build("sea_driver", "sea_driver", "driver", "driver.yaml", stop_rank=3, stop_grace_s=5.0,
                       motor_path=True, params=[a for p in driver for a in ("-p", p)], respawn=True))
    if not no_sim:
        clock_mode = "lockstep" if simulated else "realtime"
        ports = [f"port:={udp_ports[0]}", f"driver_port:={udp_ports[1]}"] if udp_ports else []
        sim = [f"clock_mode:={clock_mode}", *ports, *sim_params]
        nodes.append(build("sea_sim", "sea_sim", "sim", "sim.yaml", stop_rank=4, stop_grace_s=5.0,
                           motor_path=True, params=[a for p in sim for a in ("-p", p)]))
    return nodes


def _safe_state_actions(no_sim: bool) -> list[SafeStateAction]:
    """The service calls that make the graph safe when a node died."""
    call_timeout = str(SAFE_STATE_TIMEOUT_S - 2)  # the call reports its own timeout before we kill it
    safe_state = [
        # Cut the motor, latched, as an operator would from anywhere (safety mechanism 6).
        SafeStateAction("remote_shutoff", _ros2cli("service", "call", topics.REMOTE_SHUTOFF.name,
                                                   "std_srvs/srv/Trigger", "--timeout", call_timeout),
                        needs_alive=("sea_safety",)),
    ]
    if not no_sim:
        # The supervisor or the driver is gone: nothing gates the motor any more; sever the
        # simulated motor power (safety mechanism 4) while the simulator is still up.
        safe_state.append(SafeStateAction(
            "estop_switch", _ros2cli("service", "call", topics.ESTOP_SWITCH.name, "std_srvs/srv/SetBool",
                                     "{data: true}", "--timeout", call_timeout),
            needs_alive=("sea_sim",), on_death_of=("sea_safety", "sea_driver")))
    return safe_state


def _clock_description(simulated: bool, no_sim: bool, llc_host: str | None) -> str:
    """How the graph keeps time, for the plan's description."""
    if simulated:
        return "simulated time, sea_sim lockstep"
    if no_sim:
        return "real time, real stand" + (f" at {llc_host}" if llc_host else "")
    return "real time, sea_sim realtime"
