"""`ros2 run sea_lab tune-pid [--controller pid|dob]`: seeded search of the baseline's gains into config/."""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sea_agent.config import load_agent_config
from sea_agent.control.baselines import (
    DOB_FILE,
    TUNED_FILE,
    BaselineError,
    config_dir,
    dob_factory,
    gains_to_params,
    pid_factory,
    write_params,
)
from sea_agent.control.dob import DobError, NominalModel
from sea_agent.control.pid import PidGains
from sea_lab.tuning import (
    MARGIN_FACTOR,
    BaselineObjective,
    GainSearch,
    MarginReport,
    Param,
    SearchResult,
    TrialRecord,
    gain_margin,
)
from sea_sim.plant import PlantError, PlantParams, load_plant_params

PID_SPACE = (Param("kp_a_per_n", 1e-3, 0.05), Param("ki_a_per_n_s", 1e-5, 0.02),
             Param("kd_a_s_per_n", 1e-6, 2e-3), Param("error_filter_hz", 0.3, 10.0))
# The DOB changes what the outer PID sees, so its PID is searched with it (Kd stays 0: it never helped).
DOB_SPACE = (Param("q_cutoff_hz", 0.2, 20.0), Param("kp_a_per_n", 1e-3, 0.05), Param("ki_a_per_n_s", 1e-5, 0.02),
             Param("error_filter_hz", 0.3, 10.0))


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--plant-seeds: expected comma-separated integers, got {text!r}") from exc
    if not seeds:
        raise argparse.ArgumentTypeError("--plant-seeds: give at least one seed")
    return seeds


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2 run sea_lab tune-pid", description=__doc__.splitlines()[0])
    p.add_argument("--controller", choices=("pid", "dob"), default="pid",
                   help="pid: Kp, Ki, Kd, error filter; dob: Q cut-off with its own Kp, Ki, error filter")
    p.add_argument("--trials", type=int, default=100, help="candidates to evaluate (default 100)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--plant-seeds", type=_seeds, default=[1000, 1001],
                   help="plant noise seeds of the training episodes (default 1000,1001)")
    p.add_argument("--frequencies", type=int, default=4,
                   help="training sines, evenly over 0.05-0.35 Hz (default 4)")
    p.add_argument("--episode-seconds", type=float, default=60.0, help="episode length [s] (default 60)")
    p.add_argument("--timeout-min", type=float, help="start no trial after this many minutes")
    p.add_argument("--model", type=Path, help="dob: the nominal model written by `identify --out`")
    p.add_argument("--plant", type=Path, help="plant file in config/sim.yaml's layout (default: config/sim.yaml)")
    p.add_argument("--out", type=Path, help=f"parameter file (default config/{TUNED_FILE} or config/{DOB_FILE})")
    p.add_argument("--log", type=Path, help="CSV of every trial (default: beside --out, .trials.csv)")
    return p


def read_model(path: Path) -> tuple[NominalModel, dict]:
    try:
        doc = yaml.safe_load(path.read_text())
        return NominalModel.from_mapping(doc["model"]), dict(doc.get("fit") or {})
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BaselineError(f"{path}: not a model file of `identify --out` ({exc})") from exc


@dataclass(frozen=True)
class _Search:
    """What the search of one controller needs: its space, fixed gains, controller factory, starting points,
    the parameter file it writes, and (dob) the nominal model and its fit."""

    space: tuple[Param, ...]
    base: PidGains
    factory: Callable[..., Any]
    enqueue: list[dict[str, float]]
    out: Path
    model: NominalModel | None = None
    fit: dict | None = None


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    opts = parser().parse_args(argv)
    if opts.trials < 1 or opts.frequencies < 1 or not (math.isfinite(opts.episode_seconds)
                                                        and opts.episode_seconds > 0):
        print("tune-pid: error: --trials and --frequencies must be >= 1, --episode-seconds > 0", file=sys.stderr)
        return 2
    cfg = load_agent_config()
    try:
        search = _search_for(opts)
        plant = _plant(opts.plant, opts.out)
    except (BaselineError, DobError) as exc:
        print(f"tune-pid: error: {exc}", file=sys.stderr)
        return 2
    objective = BaselineObjective(cfg, search.factory, opts.plant_seeds, opts.frequencies, opts.episode_seconds,
                                  plant=plant)
    log_path = opts.log or search.out.with_suffix(".trials.csv")
    log_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = _run_search(opts, search, objective, log_path, t0)
    if result.best_params is None:
        print(f"tune-pid: no feasible candidate in {opts.trials} trials (all e-stopped or oscillated at "
              f"Kp x {MARGIN_FACTOR}); nothing written", file=sys.stderr)
        return 1
    margin = gain_margin(objective, result.best_params)
    params, tuning = _best_params(opts, search, objective, result, margin, t0)
    header = (f"Written by `ros2 run sea_lab tune-pid {' '.join(argv)}`.\n"
              "ROS parameters of the `pid` node; the commented `tuning:` block is provenance.")
    write_params(search.out, params, tuning, header)
    print(f"best: {params} mean MAE {result.best.cost:.2f} N; gain margin {margin.margin:g} "
          f"({margin.reason or 'no failure on the ladder'}); {result.feasible_trials}/{len(result.trials)} feasible; "
          f"wrote {search.out}, trials {log_path}", flush=True)
    return 0


def _plant(path: Path | None, out: Path | None = None) -> PlantParams | None:
    """The plant of --plant (None: config/sim.yaml's); BaselineError naming the file."""
    if path is None:
        return None
    if out is None:  # the default file is the nominal plant's baseline, which the residual builds on
        raise BaselineError("--plant needs --out FILE: config/pid_tuned.yaml holds the nominal plant's gains")
    if not path.is_file():
        raise BaselineError(f"--plant: no such file {path}")
    try:
        return load_plant_params(path)
    except (PlantError, ValueError, TypeError) as exc:
        raise BaselineError(f"--plant {path}: {exc}") from exc


def _search_for(opts: argparse.Namespace) -> _Search:
    """The search of --controller (pid, or dob with its --model).

    Raises:
        BaselineError, DobError: dob without a (readable) model.
    """
    if opts.controller == "pid":
        base = PidGains()
        # Known starting points: the paper's gains and the hand-found Kp 0.01, Ki ~0.
        enqueue = [{"kp_a_per_n": 0.02, "ki_a_per_n_s": 0.002, "kd_a_s_per_n": 1e-6, "error_filter_hz": 1.0},
                   {"kp_a_per_n": 0.01, "ki_a_per_n_s": 1e-5, "kd_a_s_per_n": 1e-6, "error_filter_hz": 1.0}]
        return _Search(PID_SPACE, base, pid_factory(base), enqueue, opts.out or config_dir() / TUNED_FILE)
    if opts.model is None:
        raise BaselineError("--controller dob needs --model FILE (from `identify --out`)")
    model, fit = read_model(opts.model)
    base = PidGains(kd_a_s_per_n=0.0)
    factory = dob_factory(base, model)
    enqueue = [{"q_cutoff_hz": 2.0, "kp_a_per_n": 0.01, "ki_a_per_n_s": 1e-4, "error_filter_hz": 1.0}]
    return _Search(DOB_SPACE, base, factory, enqueue, opts.out or config_dir() / DOB_FILE, model, fit)


def _run_search(opts: argparse.Namespace, search: _Search, objective: BaselineObjective, log_path: Path,
                t0: float) -> SearchResult:
    """The gain search; every trial is a row of the CSV log and a progress line."""
    with open(log_path, "w", newline="") as fh:
        names = [p.name for p in search.space]
        w = csv.writer(fh)
        w.writerow(["trial", *names, "mae_n", "estops", "oscillating", "feasible", "reason"])

        def on_trial(rec: TrialRecord) -> None:
            v = rec.verdict
            w.writerow([rec.number, *(f"{rec.params[n]:.6g}" for n in names), f"{v.cost:.3f}", v.estops,
                        int(v.oscillating), int(v.feasible), v.detail.get("reason", "")])
            fh.flush()
            print(f"trial {rec.number}: " + ", ".join(f"{n} {rec.params[n]:.4g}" for n in names)
                  + f" -> MAE {v.cost:.2f} N" + ("" if v.feasible else f" REJECTED ({v.detail.get('reason')})")
                  + f" | {time.perf_counter() - t0:.0f} s", flush=True)

        return GainSearch(search.space, objective, opts.trials, opts.seed, enqueue=search.enqueue, on_trial=on_trial,
                          timeout_s=opts.timeout_min * 60 if opts.timeout_min else None).run()


def _best_params(opts: argparse.Namespace, search: _Search, objective: BaselineObjective, result: SearchResult,
                 margin: MarginReport, t0: float) -> tuple[dict, dict]:
    """The ROS parameters of the best candidate, and the `tuning:` provenance block written with them."""
    space = search.space
    gain_names = ("kp_a_per_n", "ki_a_per_n_s", "kd_a_s_per_n", "error_filter_hz")
    full = {**{k: getattr(search.base, k) for k in gain_names}, **result.best_params}
    gains = PidGains(**{k: full[k] for k in gain_names})
    params: dict = gains_to_params(gains)
    tuning = {"method": "optuna TPESampler (multivariate, constraints: no e-stop, no oscillation at Kp x "
                        f"{MARGIN_FACTOR})", "sampler_seed": opts.seed, "trials": len(result.trials),
              "feasible_trials": result.feasible_trials, "plant_seeds": opts.plant_seeds,
              "training_frequencies_hz": [round(s.frequency_hz, 4) for s in objective.sines],
              "episode_seconds": opts.episode_seconds,
              "plant_file": str(opts.plant) if opts.plant else "config/sim.yaml",
              "mean_mae_n": round(result.best.cost, 3),
              "mae_by_frequency_n": {k: round(v, 3) for k, v in result.best.detail["mae_by_frequency_n"].items()},
              "gain_margin": margin.margin, "margin_failed_at": margin.failed_at if math.isfinite(margin.failed_at)
              else "none up to 8", "margin_failure": margin.reason,
              "oscillation_limit_n": objective.oscillation_limit_n,
              "search_space": {p.name: [p.low, p.high, "log" if p.log else "linear"] for p in space},
              "wall_s": round(time.perf_counter() - t0, 1)}
    if opts.controller == "dob":
        model = search.model
        assert model is not None  # a dob search has its model (_search_for)
        params.update({"dob.q_cutoff_hz": float(full["q_cutoff_hz"]), "dob.q_order": 2,
                       "dob.model_a": list(model.a), "dob.model_b": list(model.b)})
        tuning["model_file"] = str(opts.model)
        tuning["model_fit"] = search.fit
    return params, tuning


if __name__ == "__main__":
    sys.exit(main())
