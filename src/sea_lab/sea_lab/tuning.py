"""Seeded gain search for the baselines (Optuna TPE) with the stability check: Kp x 1.5 must not oscillate.

API:

- ``Param(name, low, high, log=True)``: one searched value.
- ``Verdict``: what an objective says of one candidate: ``cost`` (mean MAE [N]), ``estops``,
  ``oscillating`` (the Kp x margin check failed), ``detail`` (anything to keep).
- ``GainSearch(space, objective, n_trials, seed).run() -> SearchResult``: Optuna's TPE sampler,
  seeded, with the candidate's feasibility (no e-stop, no oscillation at Kp x 1.5) as a constraint,
  so the best trial is the lowest cost among feasible ones. Any callable ``params -> Verdict`` works
  (a toy objective in the test; ``BaselineObjective`` for the real thing).
- ``BaselineObjective(cfg, make_controller, ...)``: runs ``make_controller(params, kp_factor)`` on the
  training distribution (``scenarios.training_sines``) over several plant seeds through the
  in-process env (the learner's own supervisor and plant), then the margin check.
- ``gain_margin(cfg, make_controller, params, ...) -> MarginReport``: the Kp factor at which the loop
  first e-stops, hits the learning boundary or oscillates (high-frequency error RMS above
  ``oscillation_limit_n``), on a geometric ladder of factors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sea_agent.config import AgentConfig
from sea_agent.control.baselines import Controller
from sea_agent.sim.scenarios import Outcome, run_baseline, training_sines
from sea_sim.plant import PlantParams
from sea_task.trajectory import SineTrajectory

MARGIN_FACTOR = 1.5  # issue 12: a candidate whose loop oscillates at Kp x 1.5 is rejected
MARGIN_LADDER = (1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0)

# A controller factory: (params, Kp factor) -> a fresh obs -> current [A] controller.
ControllerFactory = Callable[[Mapping[str, float], float], Controller]


class TuningError(ValueError):
    """A bad search setting; the message names it."""


@dataclass(frozen=True)
class Param:
    """One searched value, uniform (or log-uniform) in [low, high]."""

    name: str
    low: float
    high: float
    log: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise TuningError(f"search range of {self.name}: need low < high, got [{self.low}, {self.high}]")
        if self.log and self.low <= 0:
            raise TuningError(f"search range of {self.name}: a log range needs low > 0, got {self.low}")


@dataclass
class Verdict:
    """One candidate's score."""

    cost: float  # what is minimised (mean MAE [N])
    estops: int = 0  # episodes that e-stopped at the candidate's own gains
    oscillating: bool = False  # the Kp x MARGIN_FACTOR check failed
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.estops == 0 and not self.oscillating and math.isfinite(self.cost)


@dataclass
class TrialRecord:
    number: int
    params: dict[str, float]
    verdict: Verdict


@dataclass
class SearchResult:
    best_params: dict[str, float] | None  # None: no feasible candidate was found
    best: Verdict | None
    trials: list[TrialRecord]
    seed: int

    @property
    def feasible_trials(self) -> int:
        return sum(1 for t in self.trials if t.verdict.feasible)


class GainSearch:
    """Optuna TPE over ``space``, seeded; infeasible candidates are constrained out, not just penalised."""

    def __init__(self, space: Sequence[Param], objective: Callable[[dict[str, float]], Verdict],
                 n_trials: int, seed: int = 0, n_startup_trials: int | None = None,
                 enqueue: Sequence[Mapping[str, float]] = (),
                 on_trial: Callable[[TrialRecord], None] | None = None, timeout_s: float | None = None,
                 stop: Callable[[], bool] | None = None) -> None:
        if n_trials < 1:
            raise TuningError(f"n_trials must be >= 1, got {n_trials}")
        names = [p.name for p in space]
        if len(set(names)) != len(names) or not names:
            raise TuningError(f"search space needs distinct names, got {names}")
        self.space = list(space)
        self.objective = objective
        self.n_trials = n_trials
        self.seed = seed
        self.n_startup_trials = n_startup_trials if n_startup_trials is not None else min(10, max(1, n_trials // 5))
        self.enqueue = [dict(e) for e in enqueue]
        self.on_trial = on_trial
        self.timeout_s = timeout_s  # stop starting trials after this long (n_trials is then an upper bound)
        self.stop = stop  # after each trial: True ends the search (e.g. a budget of episodes is spent)

    def run(self) -> SearchResult:
        import optuna

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        records: list[TrialRecord] = []

        sampler = optuna.samplers.TPESampler(seed=self.seed, n_startup_trials=self.n_startup_trials,
                                             multivariate=True)
        study = optuna.create_study(direction="minimize", sampler=sampler)
        for point in self.enqueue:  # known candidates first (e.g. the paper's gains), clipped into range
            study.enqueue_trial({p.name: min(max(point[p.name], p.low), p.high) for p in self.space
                                 if p.name in point})

        def objective(trial: optuna.trial.Trial) -> float:
            params = {p.name: trial.suggest_float(p.name, p.low, p.high, log=p.log) for p in self.space}
            verdict = self.objective(dict(params))
            # Constraint values <= 0 mean feasible (Optuna's convention).
            trial.set_constraint("estops", float(verdict.estops))
            trial.set_constraint("oscillating", 1.0 if verdict.oscillating else 0.0)
            rec = TrialRecord(trial.number, dict(params), verdict)
            records.append(rec)
            if self.on_trial is not None:
                self.on_trial(rec)
            return verdict.cost if math.isfinite(verdict.cost) else 1e9

        def maybe_stop(study: optuna.Study, _trial: optuna.trial.FrozenTrial) -> None:
            if self.stop is not None and self.stop():
                study.stop()

        study.optimize(objective, n_trials=self.n_trials, timeout=self.timeout_s, callbacks=[maybe_stop])
        feasible = [r for r in records if r.verdict.feasible]
        if not feasible:
            return SearchResult(None, None, records, self.seed)
        best = min(feasible, key=lambda r: r.verdict.cost)
        return SearchResult(best.params, best.verdict, records, self.seed)


def oscillates(outcome: Outcome, limit_n: float) -> bool:
    """E-stop, a learning-boundary entry, or a high-frequency error RMS above limit_n."""
    return outcome.estop or outcome.boundary_hits > 0 or outcome.hf_error_rms_n > limit_n


@dataclass
class MarginReport:
    """The Kp factor ladder's result for one candidate."""

    margin: float  # largest ladder factor that still passed (0: even x1.0 failed)
    failed_at: float  # first failing factor (inf: none failed up to the ladder's top)
    reason: str  # why it failed there


class BaselineObjective:
    """Mean MAE on the training sines over plant seeds, then the Kp x MARGIN_FACTOR check."""

    def __init__(self, cfg: AgentConfig, make_controller: ControllerFactory, seeds: Sequence[int],
                 n_frequencies: int = 5, seconds: float = 60.0, check_frequencies_hz: Sequence[float] = (),
                 oscillation_limit_n: float | None = None, margin_factor: float = MARGIN_FACTOR,
                 plant: PlantParams | None = None) -> None:
        if not seeds:
            raise TuningError("need at least one plant seed")
        self.cfg = cfg
        self.make_controller = make_controller
        self.seeds = list(seeds)
        self.sines = training_sines(cfg, n_frequencies)
        f = cfg.formulation
        check = check_frequencies_hz or (f.freq_min_hz, f.freq_max_hz)
        self.check_sines = [SineTrajectory(x, f.force_amplitude_n) for x in check]
        self.seconds = seconds
        # Half the amplitude: the paper's "violent" PID, not the backlash spikes of a calm one.
        self.oscillation_limit_n = (oscillation_limit_n if oscillation_limit_n is not None
                                    else 0.5 * f.force_amplitude_n)
        self.margin_factor = margin_factor
        self.plant = plant  # None: config/sim.yaml's plant

    def episode(self, params: Mapping[str, float], kp_factor: float, trajectory: SineTrajectory,
                seed: int) -> Outcome:
        return run_baseline(self.cfg, self.make_controller(params, kp_factor), trajectory, seed, self.seconds,
                            plant=self.plant)

    def check(self, params: Mapping[str, float], kp_factor: float) -> tuple[bool, str]:
        """(passes, reason) of the loop at Kp x kp_factor on the check sines, first plant seed."""
        for sine in self.check_sines:
            o = self.episode(params, kp_factor, sine, self.seeds[0])
            if oscillates(o, self.oscillation_limit_n):
                why = ("e-stop" if o.estop else "boundary" if o.boundary_hits else
                       f"HF error {o.hf_error_rms_n:.0f} N RMS")
                return False, f"{why} at {sine.label}"
        return True, ""

    def __call__(self, params: dict[str, float]) -> Verdict:
        maes: list[float] = []
        per_freq: dict[str, list[float]] = {}
        for sine in self.sines:
            for seed in self.seeds:
                o = self.episode(params, 1.0, sine, seed)
                if o.estop:  # no point scoring the rest: the candidate is out
                    return Verdict(cost=float(np.mean([*maes, o.mae_n])), estops=1, oscillating=True,
                                   detail={"reason": f"e-stop at {sine.label}, seed {seed}"})
                maes.append(o.mae_n)
                per_freq.setdefault(sine.label, []).append(o.mae_n)
        cost = float(np.mean(maes))
        ok, why = self.check(params, self.margin_factor)
        return Verdict(cost=cost, oscillating=not ok,
                       detail={"reason": why, "mae_by_frequency_n": {k: float(np.mean(v)) for k, v in
                                                                     per_freq.items()}})


def gain_margin(objective: BaselineObjective, params: Mapping[str, float],
                ladder: Sequence[float] = MARGIN_LADDER) -> MarginReport:
    """Walk up the ladder of Kp factors until the check fails."""
    passed = 0.0
    for factor in ladder:
        ok, why = objective.check(params, factor)
        if not ok:
            return MarginReport(passed, factor, why)
        passed = factor
    return MarginReport(passed, math.inf, "")
