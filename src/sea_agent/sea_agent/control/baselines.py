"""The named baselines (paper-pid, tuned-pid, dob): their parameter files, loaders and controller factories,
and the pid node's options that run each on the graph (``PID_NODE_OPTIONS``).

Files (ROS parameters of the ``pid`` node, ``pid: ros__parameters:``), written by tune-pid:

- ``config/pid_tuned.yaml``: ``pid.kp_a_per_n``, ``pid.ki_a_per_n_s``, ``pid.kd_a_s_per_n``,
  ``pid.error_filter_hz`` (the tuned PID; ``pid --gains tuned``);
- ``config/pid_dob.yaml``: the same four for the DOB's outer PID, plus ``dob.q_cutoff_hz``,
  ``dob.q_order``, ``dob.model_a``, ``dob.model_b`` (the identified ARX model; ``pid --controller dob``).

Provenance (search seed, trials, margins, fit error) is written as YAML in comment lines (``#
tuning: ...``): the ROS parameter parser reads every top-level key as a node and wants
homogeneous arrays, so it cannot sit beside ``pid:`` as data.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sea_agent.control.dob import DobController, DobSettings, NominalModel
from sea_agent.control.pid import PidController, PidGains
from sea_common.packages import CONFIG_DIR_ENV, PackageError, config_file

BASELINES = ("paper-pid", "tuned-pid", "dob")
# Each baseline as the graph runs it: the options of `ros2 run sea_agent pid` (compare --through-graph).
PID_NODE_OPTIONS = {"paper-pid": ("--gains", "paper"), "tuned-pid": ("--gains", "tuned"),
                    "dob": ("--controller", "dob")}
TUNED_FILE = "pid_tuned.yaml"
DOB_FILE = "pid_dob.yaml"
GAIN_KEYS = {"kp_a_per_n": "pid.kp_a_per_n", "ki_a_per_n_s": "pid.ki_a_per_n_s",
             "kd_a_s_per_n": "pid.kd_a_s_per_n", "error_filter_hz": "pid.error_filter_hz"}


# A controller as the in-process loop runs it: observation -> commanded current [A].
Controller = Callable[[np.ndarray], float]


class BaselineError(ValueError):
    """An unknown baseline or an unusable parameter file; the message names it."""


def config_dir() -> Path:
    """Where tune-pid writes its files: $SEA_CONFIG_DIR if set, else the folder agent.yaml really lives in.

    With the workspace's --symlink-install build the installed agent.yaml links to the checkout's config/,
    so a written file is the checkout's (commit it; a rebuild installs it for ``pid --gains tuned``).
    """
    env = os.environ.get(CONFIG_DIR_ENV)
    return Path(env) if env else config_file("agent.yaml").resolve().parent


def _baseline_file(name: str) -> Path:
    """A baseline's parameter file, found as every parameter file is (sea_common.packages.config_file)."""
    try:
        return config_file(name)
    except PackageError as exc:
        raise BaselineError(f"{exc} (run `ros2 run sea_lab tune-pid` first)") from None


def read_provenance(path: Path) -> dict[str, Any]:
    """The commented ``tuning:`` block of a file written by ``write_params`` ({} if none)."""
    lines = [ln[2:] for ln in path.read_text().splitlines() if ln.startswith("# ")]
    start = next((i for i, ln in enumerate(lines) if ln.startswith("tuning:")), None)
    if start is None:
        return {}
    doc = yaml.safe_load("\n".join(lines[start:])) or {}
    return dict(doc.get("tuning") or {})


def _read_node(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    if not path.is_file():
        raise BaselineError(f"{path}: no such parameter file (run `ros2 run sea_lab tune-pid` first)")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
        params = doc["pid"]["ros__parameters"]
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        raise BaselineError(f"{path}: expected 'pid: ros__parameters:' with pid.* keys ({exc})") from exc
    return dict(params), read_provenance(path)


def read_params(path: Path) -> dict[str, Any]:
    """The ``pid: ros__parameters:`` mapping of a baseline file."""
    return _read_node(path)[0]


def gains_from_params(params: Mapping[str, Any], dt_s: float = 0.01, limit_a: float = 0.75) -> PidGains:
    """PidGains from ``pid.*`` ROS parameter values (missing keys: the paper's)."""
    paper = PidGains()
    try:
        values = {field: float(params.get(key, getattr(paper, field))) for field, key in GAIN_KEYS.items()}
    except (TypeError, ValueError) as exc:
        raise BaselineError(f"PID gains: every pid.* value must be a number ({exc})") from exc
    return PidGains(**values, output_limit_a=limit_a, dt_s=dt_s)


def gains_to_params(g: PidGains) -> dict[str, float]:
    return {key: float(getattr(g, field)) for field, key in GAIN_KEYS.items()}


def load_tuned_gains(path: Path | None = None) -> PidGains:
    params, _ = _read_node(path or _baseline_file(TUNED_FILE))
    return gains_from_params(params)


def dob_from_params(params: Mapping[str, Any]) -> DobSettings:
    try:
        model = NominalModel(tuple(params["dob.model_a"]), tuple(params["dob.model_b"]))
        return DobSettings(model, q_cutoff_hz=float(params["dob.q_cutoff_hz"]), q_order=int(params["dob.q_order"]))
    except KeyError as exc:
        raise BaselineError(f"DOB parameters: missing {exc.args[0]}") from exc


def load_dob(path: Path | None = None) -> tuple[PidGains, DobSettings]:
    params, _ = _read_node(path or _baseline_file(DOB_FILE))
    return gains_from_params(params), dob_from_params(params)


def write_params(path: Path, params: Mapping[str, Any], tuning: Mapping[str, Any], header: str) -> None:
    """Write ``pid: ros__parameters: params`` plus the provenance, with a comment header."""
    doc = {"pid": {"ros__parameters": dict(params)}}
    prov = yaml.safe_dump({"tuning": dict(tuning)}, sort_keys=False, default_flow_style=None)
    lines = "".join(f"# {line}\n" for line in [*header.splitlines(), *prov.splitlines()])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(lines + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def with_kp_factor(g: PidGains, kp_factor: float) -> PidGains:
    return PidGains(g.kp_a_per_n * kp_factor, g.ki_a_per_n_s, g.kd_a_s_per_n, g.error_filter_hz, g.output_limit_a,
                    g.dt_s)


def pid_controller(pid: PidController) -> Controller:
    """Adapt a ``PidController`` (``step(desired_n, measured_n)``) to observation -> current."""
    pid.reset()

    def control(obs: np.ndarray) -> float:
        return pid.step(float(obs[4]), float(obs[3]))

    return control


def pid_factory(base: PidGains | None = None):
    """(params, kp_factor) -> PID controller; params override ``base``'s fields by name."""
    base = base or PidGains()

    def make(params: Mapping[str, float], kp_factor: float = 1.0) -> Controller:
        values = {f: float(params.get(f, getattr(base, f))) for f in GAIN_KEYS}
        g = PidGains(**values, output_limit_a=base.output_limit_a, dt_s=base.dt_s)
        return pid_controller(PidController(with_kp_factor(g, kp_factor)))

    return make


def dob_controller(gains: PidGains, settings: DobSettings) -> Controller:
    ctl = DobController(gains, settings)

    def control(obs) -> float:
        return ctl.step(float(obs[4]), float(obs[3]))

    return control


def dob_factory(gains: PidGains, model: NominalModel, q_order: int = 2):
    """(params with q_cutoff_hz and optionally PID fields, kp_factor) -> DOB + PID controller."""

    def make(params: Mapping[str, float], kp_factor: float = 1.0) -> Controller:
        values = {f: float(params.get(f, getattr(gains, f))) for f in GAIN_KEYS}
        g = PidGains(**values, output_limit_a=gains.output_limit_a, dt_s=gains.dt_s)
        settings = DobSettings(model, q_cutoff_hz=float(params["q_cutoff_hz"]),
                               q_order=int(params.get("q_order", q_order)))
        return dob_controller(with_kp_factor(g, kp_factor), settings)

    return make


def baseline_controller(name: str, tuned_path: Path | None = None, dob_path: Path | None = None):
    """A zero-argument factory of fresh controllers for a named baseline (compare)."""
    if name == "paper-pid":
        return lambda: pid_controller(PidController(PidGains()))
    if name == "tuned-pid":
        g = load_tuned_gains(tuned_path)
        return lambda: pid_controller(PidController(g))
    if name == "dob":
        g, s = load_dob(dob_path)
        return lambda: dob_controller(g, s)
    raise BaselineError(f"unknown baseline {name!r}: use {', '.join(BASELINES)}")
