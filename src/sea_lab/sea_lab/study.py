"""Study files (config/experiments/<study>.yaml): variants x seeds of in-process training runs, validated.

API:

- ``Study``: name, description, seeds, episodes, episode_seconds, progress_every, checkpoint_every,
  base (flat dotted config overrides for every run), variants (name -> overrides), plots (metric
  names), and ``runs() -> list[RunSpec]`` (variant-major, seeds 1..N).
- ``RunSpec``: study, variant, seed, ``name`` ("<variant>-s<seed>"), ``cfg`` (the validated
  ``AgentConfig``: config/agent.yaml + base + variant + seed + episode length).
- ``find_study(name_or_path)``: a path to a .yaml file, else ``<name>.yaml`` in $SEA_CONFIG_DIR/experiments,
  the installed share folder or the workspace's config/experiments.
- ``load_study(path, seeds=None, episodes=None, episode_seconds=None)``: parse and check everything
  (fields, ranges, every run's config) before anything is written; ``StudyError`` names the problem.
- ``study_record(study)`` / ``study_from_record(record)``: the resolved study as stored in a study
  folder (``study.yaml``, key ``format: sea-rl-study/1``), for ``--resume``.
- ``load_run_policy(run_dir)`` / ``variant_runs(study_dir, variant)``: a study run's latest policy and
  config, and the runs of one variant (``compare --policies NAME=STUDY_DIR:VARIANT``).
- ``run_key(spec, episodes)`` / ``identical_runs(study)``: what decides a run's first episodes; runs
  that train exactly alike over the study's length -> the first of them (trained once, copied).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from sea_agent.config import AgentConfig, load_agent_config

if TYPE_CHECKING:
    from sea_agent.sim.env import EnvConfig

STUDY_FORMAT = "sea-rl-study/1"
PLOT_METRICS = ("episode_reward", "mae_n", "kl", "entropy", "explained_variance", "lr")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_KEYS = {"study", "description", "seeds", "episodes", "episode_seconds", "progress_every", "checkpoint_every",
         "base", "variants", "plots", "env", "residual_base_gains", "residual_base_dob"}


class StudyError(ValueError):
    """A study file or study folder is unusable; the message names the file and the problem."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a study."""

    study: str
    variant: str
    seed: int
    cfg: AgentConfig
    env: str = ""  # the study's env section, canonical YAML ("" = the nominal simulator): part of run_key

    @property
    def name(self) -> str:
        return f"{self.variant}-s{self.seed}"


@dataclass(frozen=True)
class Study:
    """A validated study (see the module docstring)."""

    name: str
    description: str
    seeds: int
    episodes: int
    episode_seconds: float
    progress_every: int
    checkpoint_every: int
    base: dict[str, Any]
    variants: dict[str, dict[str, Any]]
    plots: tuple[str, ...]
    source: str = ""
    config_path: str | None = None  # agent YAML the runs start from (None: config/agent.yaml)
    env: dict[str, Any] = field(default_factory=dict)  # the env section: {"randomise": ranges} or {}
    # The residual runs' base (config/pid_tuned.yaml's gains when the study was made: a later tune-pid does
    # not change a study's runs); None without residual runs.
    residual_base_gains: dict[str, float] | None = None
    # The dob base's PID gains and DOB (config/pid_dob.yaml's when the study was made); None without dob runs.
    residual_base_dob: dict[str, Any] | None = None
    _runs: list[RunSpec] = field(default_factory=list, compare=False, repr=False)

    def runs(self) -> list[RunSpec]:
        return list(self._runs)

    def env_config(self, residual_base: str = "tuned-pid") -> EnvConfig:
        """The environment runs with this residual base train in: the nominal simulator, or the env section's
        randomised one, with the base as the study recorded it."""
        from sea_agent.control.pid import PidGains
        from sea_agent.sim.env import EnvConfig, load_plant
        from sea_sim.randomise import ParamRanges

        if residual_base == "dob" and self.residual_base_dob:
            gains, dob = _dob_from_record(self.residual_base_dob)
        else:
            gains = PidGains(**self.residual_base_gains) if self.residual_base_gains else None
            dob = None
        ranges = self.env.get("randomise")
        if not ranges:
            return EnvConfig(base_gains=gains, base_dob=dob)
        return EnvConfig(randomise=ParamRanges.from_mapping(ranges, load_plant()), base_gains=gains, base_dob=dob)


def _config_dir_candidates() -> list[Path]:
    """$SEA_CONFIG_DIR/experiments, then the installed share of sea_lab (as sea_common.packages.config_file)."""
    from sea_common.packages import CONFIG_DIR_ENV, PackageError, package_prefix

    out = []
    env = os.environ.get(CONFIG_DIR_ENV)
    if env:
        out.append(Path(env) / "experiments")
    with contextlib.suppress(PackageError):
        out.append(package_prefix("sea_lab") / "share" / "sea_lab" / "config" / "experiments")
    return out


def known_studies() -> list[str]:
    names: set[str] = set()
    for folder in _config_dir_candidates():
        if folder.is_dir():
            names.update(p.stem for p in folder.glob("*.yaml"))
    return sorted(names)


def find_study(name_or_path: str) -> Path:
    """The study file of a name (or the path itself); StudyError lists the known studies."""
    if name_or_path.endswith((".yaml", ".yml")) or os.sep in name_or_path:
        path = Path(name_or_path)
        if not path.is_file():
            raise StudyError(f"study file {path} does not exist")
        return path
    if not _NAME.match(name_or_path):
        raise StudyError(f"study name {name_or_path!r} is not a name (letters, digits, - _ .)")
    for folder in _config_dir_candidates():
        path = folder / f"{name_or_path}.yaml"
        if path.is_file():
            return path
    raise StudyError(f"unknown study {name_or_path!r}; known: {', '.join(known_studies()) or 'none'}")


def _int(doc: Mapping[str, Any], key: str, default: int | None, low: int, high: int, where: str) -> int:
    value = doc.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise StudyError(f"{where}: '{key}' must be an integer, got {value!r}")
    if not low <= value <= high:
        raise StudyError(f"{where}: '{key}' = {value} is outside [{low}, {high}]")
    return value


def _overrides(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise StudyError(f"{where} must be a mapping of dotted parameter names to values, got {value!r}")
    from sea_agent.config import flatten

    flat = flatten(value)
    for key in flat:
        if key.split(".", 1)[0] not in ("formulation", "ppo", "prune"):
            raise StudyError(f"{where}: '{key}' is not a formulation./ppo./prune. parameter")
    return flat


def parse_study(doc: Any, source: str, seeds: int | None = None, episodes: int | None = None,
                episode_seconds: float | None = None, config_path: str | None = None) -> Study:
    """A Study from a parsed YAML document; CLI values replace the file's."""
    where = source
    if not isinstance(doc, Mapping):
        raise StudyError(f"{where}: a study file is a mapping with 'study' and 'variants'")
    unknown = sorted(set(doc) - _KEYS - {"format", "config_path"})
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(sorted(_KEYS))})")
    name = doc.get("study")
    if not isinstance(name, str) or not _NAME.match(name):
        raise StudyError(f"{where}: 'study' must be a name (letters, digits, - _ .), got {name!r}")
    merged = dict(doc)
    for key, value in (("seeds", seeds), ("episodes", episodes)):
        if value is not None:
            merged[key] = value
    n_seeds = _int(merged, "seeds", 4, 1, 64, where)
    n_episodes = _int(merged, "episodes", 300, 1, 1_000_000, where)
    secs = episode_seconds if episode_seconds is not None else merged.get("episode_seconds", 60.0)
    if isinstance(secs, bool) or not isinstance(secs, int | float) or not (math.isfinite(secs) and 1.0 <= secs <= 3600):
        raise StudyError(f"{where}: 'episode_seconds' must be a number in [1, 3600] s, got {secs!r}")
    progress = _int(merged, "progress_every", 10, 1, 1_000_000, where)
    ckpt = _int(merged, "checkpoint_every", 10, 1, 1_000_000, where)
    base = _overrides(doc.get("base"), f"{where}: 'base'")
    raw_variants = doc.get("variants")
    if not isinstance(raw_variants, Mapping) or not raw_variants:
        raise StudyError(f"{where}: 'variants' must be a non-empty mapping of variant name -> overrides")
    variants: dict[str, dict[str, Any]] = {}
    for vname, vals in raw_variants.items():
        if not isinstance(vname, str) or not _NAME.match(vname):
            raise StudyError(f"{where}: variant name {vname!r} is not a name (letters, digits, - _ .)")
        variants[vname] = _overrides(vals, f"{where}: variant '{vname}'")
    plots = doc.get("plots", ["episode_reward"])
    if not isinstance(plots, list) or not all(p in PLOT_METRICS for p in plots):
        raise StudyError(f"{where}: 'plots' must be a list of {', '.join(PLOT_METRICS)}, got {plots!r}")
    description = str(doc.get("description", ""))
    config_path = config_path if config_path is not None else doc.get("config_path")
    env = _env_section(doc.get("env"), where)
    env_text = yaml.safe_dump(env, sort_keys=True) if env else ""
    runs = []
    from sea_common.params import ParameterError

    for vname, vals in variants.items():
        for seed in range(1, n_seeds + 1):
            overrides = {**base, **vals, "formulation.seed": seed, "formulation.episode_seconds": float(secs)}
            try:
                cfg = load_agent_config(config_path, overrides=overrides)
            except ParameterError as exc:
                raise StudyError(f"{where}: variant '{vname}': {exc}") from exc
            runs.append(RunSpec(name, vname, seed, cfg, env_text))
    bases = {r.cfg.formulation.residual_base for r in runs}
    gains = _residual_base_gains(doc.get("residual_base_gains"), where) if "tuned-pid" in bases else None
    dob = _residual_base_dob(doc.get("residual_base_dob"), where) if "dob" in bases else None
    recorded = {"tuned-pid": {"residual_base_gains": gains}, "dob": {"residual_base_dob": dob}}
    # part of what decides a residual run
    runs = [replace(r, env=r.env + yaml.safe_dump(recorded[r.cfg.formulation.residual_base], sort_keys=True))
            if r.cfg.formulation.residual else r for r in runs]
    return Study(name, description, n_seeds, n_episodes, float(secs), progress, ckpt, base, variants,
                 tuple(plots), source, config_path, env=env, residual_base_gains=gains, residual_base_dob=dob,
                 _runs=runs)


def _residual_base_gains(recorded: Any, where: str) -> dict[str, float]:
    """The residual base's gains: those a study folder recorded, else config/pid_tuned.yaml's now."""
    from sea_agent.control.baselines import GAIN_KEYS, BaselineError, load_tuned_gains
    from sea_agent.control.pid import PidError, PidGains

    if recorded is None:
        try:
            g = load_tuned_gains()
        except BaselineError as exc:
            raise StudyError(f"{where}: residual variants need the tuned PID: {exc}") from exc
        return {k: float(getattr(g, k)) for k in GAIN_KEYS}
    try:
        return {k: float(getattr(PidGains(**recorded), k)) for k in GAIN_KEYS}
    except (TypeError, PidError) as exc:
        raise StudyError(f"{where}: 'residual_base_gains': {exc}") from exc


def _residual_base_dob(recorded: Any, where: str) -> dict[str, Any]:
    """The dob base: the one a study folder recorded, else config/pid_dob.yaml's now (checked either way)."""
    from sea_agent.control.baselines import GAIN_KEYS, BaselineError, load_dob
    from sea_agent.control.dob import DobError
    from sea_agent.control.pid import PidError

    if recorded is None:
        try:
            g, d = load_dob()
        except (BaselineError, DobError) as exc:
            raise StudyError(f"{where}: dob residual variants need config/pid_dob.yaml: {exc}") from exc
        recorded = {"gains": {k: float(getattr(g, k)) for k in GAIN_KEYS},
                    "model_a": list(d.model.a), "model_b": list(d.model.b), "q_cutoff_hz": d.q_cutoff_hz,
                    "q_order": d.q_order}
    try:
        _dob_from_record(recorded)
    except (KeyError, TypeError, PidError, DobError) as exc:
        raise StudyError(f"{where}: 'residual_base_dob': {exc}") from exc
    return recorded


def _dob_from_record(d: dict[str, Any]):
    from sea_agent.control.dob import DobSettings, NominalModel
    from sea_agent.control.pid import PidGains

    return PidGains(**d["gains"]), DobSettings(NominalModel(tuple(d["model_a"]), tuple(d["model_b"])),
                                              q_cutoff_hz=float(d["q_cutoff_hz"]), q_order=int(d["q_order"]))


def _env_section(value: Any, where: str) -> dict[str, Any]:
    """The study's ``env:`` section, checked: ``{randomise: stand | {key: range}}`` or nothing.

    ``randomise: stand`` is ``sea_sim.randomise.STAND_RANGES``; a mapping is checked as
    ``ParamRanges.from_mapping`` checks it (against config/sim.yaml's plant).
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping) or set(value) - {"randomise"}:
        raise StudyError(f"{where}: 'env' must be a mapping with the one key 'randomise', got {value!r}")
    ranges = value.get("randomise")
    if ranges is None:
        return {}
    from sea_agent.sim.env import load_plant
    from sea_sim.randomise import STAND_RANGES, ParamRanges, RandomiseError

    if ranges == "stand":
        ranges = STAND_RANGES
    if not isinstance(ranges, Mapping):
        raise StudyError(f"{where}: 'env.randomise' must be 'stand' or a mapping of ranges, got {ranges!r}")
    try:
        checked = ParamRanges.from_mapping(ranges, load_plant())
    except RandomiseError as exc:
        raise StudyError(f"{where}: 'env.randomise': {exc}") from exc
    return {"randomise": checked.to_mapping()}


def load_study(path: Path, seeds: int | None = None, episodes: int | None = None,
               episode_seconds: float | None = None) -> Study:
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StudyError(f"{path}: not a readable YAML file ({first})") from exc
    return parse_study(doc, str(path), seeds, episodes, episode_seconds)


def study_record(study: Study) -> dict[str, Any]:
    """The resolved study, for DIR/study.yaml."""
    return {"format": STUDY_FORMAT, "study": study.name, "description": study.description,
            "seeds": study.seeds, "episodes": study.episodes, "episode_seconds": study.episode_seconds,
            "progress_every": study.progress_every, "checkpoint_every": study.checkpoint_every,
            "base": study.base, "variants": study.variants, "plots": list(study.plots),
            "config_path": study.config_path, **({"env": study.env} if study.env else {}),
            **({"residual_base_gains": study.residual_base_gains} if study.residual_base_gains else {}),
            **({"residual_base_dob": study.residual_base_dob} if study.residual_base_dob else {})}


def study_from_record(folder: Path, episodes: int | None = None) -> Study:
    """The Study stored in a study folder; StudyError when the folder is not one."""
    path = folder / "study.yaml"
    if not path.is_file():
        raise StudyError(f"{folder} is not a study folder (no study.yaml): --resume takes the DIR an experiment wrote")
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise StudyError(f"{path}: unreadable ({type(exc).__name__})") from exc
    if not isinstance(doc, Mapping) or doc.get("format") != STUDY_FORMAT:
        raise StudyError(f"{path}: not a {STUDY_FORMAT} study record")
    return parse_study(doc, str(path), episodes=episodes)


@dataclass(frozen=True)
class StudyRunPolicy:
    """A study run's latest policy: what ``compare`` and the study report evaluate."""

    spec: RunSpec
    policy: dict[str, Any]  # the policy network's state dict
    version: int
    episodes_done: int
    train_wall_s: float


def is_study_run(path: Path) -> bool:
    """A run folder an experiment wrote: DIR/<variant>-s<seed>/ with its state, inside a study folder."""
    return (path / "checkpoints" / "state.pt").is_file() and (path.parent / "study.yaml").is_file()


def load_run_policy(run_dir: Path) -> StudyRunPolicy:
    """The latest policy of a study run (``checkpoints/state.pt``) with its run's config; StudyError
    when the folder is not a study run or its state is unreadable."""
    from sea_agent.moved import torch_load

    study = study_from_record(run_dir.parent)
    specs = {s.name: s for s in study.runs()}
    if run_dir.name not in specs:
        raise StudyError(f"{run_dir}: not a run of study '{study.name}' (its runs: {', '.join(specs)})")
    path = run_dir / "checkpoints" / "state.pt"
    try:
        state = torch_load(path)
        learner = state["run"]["learner"]
        return StudyRunPolicy(specs[run_dir.name], learner["policy"], int(learner["version"]),
                              int(state["episodes_done"]), float(state["train_wall_s"]))
    except (OSError, RuntimeError, KeyError, TypeError, EOFError) as exc:
        raise StudyError(f"{path}: not a readable study checkpoint ({type(exc).__name__}: {exc})") from exc


def variant_runs(study_dir: Path, variant: str) -> list[Path]:
    """The run folders of one variant of a study folder, by seed; StudyError naming the variants."""
    study = study_from_record(study_dir)
    if variant not in study.variants:
        raise StudyError(f"{study_dir}: study '{study.name}' has no variant {variant!r} "
                         f"(its variants: {', '.join(study.variants)})")
    runs = [study_dir / s.name for s in study.runs() if s.variant == variant]
    found = [r for r in runs if is_study_run(r)]
    if not found:
        raise StudyError(f"{study_dir}: variant {variant!r} has no run with a checkpoint yet")
    return found


def run_key(spec: RunSpec, episodes: int) -> tuple:
    """What decides a run's first ``episodes`` episodes: its seed, its config but for the learning-rate
    fields, and the rate its schedule gives every update of those episodes."""
    from sea_agent.config import to_flat_dict
    from sea_agent.ppo.schedule import LrSchedule

    rest = sorted((k, repr(v)) for k, v in to_flat_dict(spec.cfg).items() if not k.startswith("ppo.lr_"))
    schedule = LrSchedule.from_config(spec.cfg.ppo)
    return (spec.seed, spec.env, tuple(rest), tuple(schedule(e) for e in range(episodes)))


def identical_runs(study: Study) -> dict[str, str]:
    """Runs that train exactly alike over the study's episodes (equal ``run_key``), each mapped to the
    first of them: paper-lr's constant and lr_beta for the 500 episodes lr_beta holds its start rate.
    The experiment trains the first and copies it."""
    first: dict[tuple, str] = {}
    out: dict[str, str] = {}
    for spec in study.runs():
        key = run_key(spec, study.episodes)
        if key in first:
            out[spec.name] = first[key]
        else:
            first[key] = spec.name
    return out
