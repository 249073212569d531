"""`ros2 run sea_data export RUN_DIR --format minari`: a trainer run's episode bags as an offline-RL dataset.

The layout (docs/recording.md, "Episodes as a Minari dataset"): one Minari episode per episode bag. A bag
of T control ticks (the driver's force samples, START to END; sea_data.dataset) gives T observations and
T - 1 steps: step t is the agent's action on tick t and its reward is scored on tick t + 1, as the trainer
scores it. The last tick's action has its outcome outside the bag (the tick after it lies in the next
bag), so it is no step; it is still in the infos.

- ``observations`` [T, 5] float64: q [rad], q_dot [rad/s], q_ddot [rad/s^2], F [N], F_d [N], raw, as the
  trainer observed them (sea_data.dataset.OBS_KEYS).
- ``actions`` [T - 1, 1] float32: the normalised policy action, the commanded current on
  /agent/current_cmd over ``formulation.current_limit_a`` (the policy's Gaussian sample clipped to
  [-1, 1]; the unclipped sample is not recorded).
- ``rewards`` [T - 1]: -(F_d - F)^2 / D of tick t + 1, D = the run's ``formulation.reward_divisor``.
- ``terminations`` / ``truncations`` [T - 1]: on the last step only; terminated when the END says
  ``terminated`` (an e-stop the trainer learned from), truncated otherwise (the time limit, and a cut
  episode kept with --include-partial).
- ``infos`` [T] per tick, aligned with the observations (index t is tick t, not the step that led to
  it): ``stamp_ns``, ``llc_seq``, ``desired_force_n`` [N], ``action_a`` (commanded current [A]),
  ``applied_current_a`` (what sea_safety sent to the motor [A], NaN if not recorded), ``limit``
  (CurrentCommand.LIMIT_*, -1 if not recorded), ``overridden`` (safety changed the command, as the
  trainer counts it), ``valid`` (observation and action recorded), ``policy_version``.

Left out unless --include-partial: partial bags (never closed: the recorder was killed), episodes that
ended in an ABORT (shutoff, stale inputs, an e-stop with learn_from_estop false), and incomplete ones
(closed without their END, begun late). A partial bag is read from a closed copy (sea_data.repair) in a
temporary folder; the run folder is never written to.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import sys
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sea_common import topics
from sea_common.cli import strip_ros_args
from sea_common.provenance import config_hash
from sea_data.bags import BAGS_SUBDIR, BagError, BagInfo, bag_info, find_bag_dirs
from sea_data.dataset import OBS_KEYS, RecordedEpisode, load_episode
from sea_data.repair import close_partial_bag
from sea_task.reward import step_reward

FORMATS = ("minari",)
NAMESPACE = "sea"  # the default dataset id is sea/<run name>-v0
# The run's formulation values the export needs (config.yaml, agent section).
REQUIRED_FORMULATION = ("current_limit_a", "reward_divisor", "force_amplitude_n")
# A step counts as overridden when the current that reached the motor differs from the request by more
# than this, or a limit acted: the trainer's rule (sea_agent's EpisodeData.overridden) [A].
OVERRIDE_TOLERANCE_A = 1e-9
# Units of the observation columns, in OBS_KEYS order (stored in the dataset's metadata).
OBS_UNITS = ("rad", "rad/s", "rad/s^2", "N", "N")
KEPT_BY_FLAG = " (--include-partial keeps it)"


class ExportError(RuntimeError):
    """A run folder cannot be exported; the message names the argument or file and what to do."""


# ---- the run folder ----------------------------------------------------------------------------


@dataclass(frozen=True)
class RunRecord:
    """What a trainer run folder records about itself (config.yaml), as the dataset's provenance.

    git_revision, config_hash and started_utc are None where config.yaml does not record them.
    """

    path: Path
    run_id: str
    formulation: dict[str, Any]
    git_revision: str | None
    config_hash: str | None
    started_utc: str | None

    @property
    def current_limit_a(self) -> float:
        """The policy's current saturation: action 1.0 commands this current [A]."""
        return float(self.formulation["current_limit_a"])

    @property
    def reward_divisor(self) -> float:
        """D in r = -(F_d - F)^2 / D [N^2]."""
        return float(self.formulation["reward_divisor"])

    @property
    def force_amplitude_n(self) -> float:
        """Amplitude of F_d: the bound of the observation's F_d [N]."""
        return float(self.formulation["force_amplitude_n"])


def read_run(path: Path) -> RunRecord:
    """The run folder's record (config.yaml as the trainer writes it: sea_agent.run_dir.RunFolder).

    Raises:
        ExportError: path is no trainer run folder, or config.yaml lacks what the export needs.
    """
    if not path.exists():
        raise ExportError(f"RUN_DIR {path} does not exist")
    if not path.is_dir():
        raise ExportError(f"RUN_DIR {path} is not a folder")
    config = path / "config.yaml"
    if not config.is_file():
        raise ExportError(f"RUN_DIR {path} is not a trainer run folder: it has no config.yaml "
                          "(the trainer writes one when it starts)")
    if not (path / BAGS_SUBDIR).is_dir():
        raise ExportError(f"RUN_DIR {path} has no {BAGS_SUBDIR}/ folder: no episode of it was recorded")
    try:
        record = yaml.safe_load(config.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ExportError(f"{config} cannot be read: {exc}") from exc
    agent = record.get("agent") if isinstance(record, dict) else None
    nodes = [v for v in agent.values() if isinstance(v, dict)] if isinstance(agent, dict) else []
    params = nodes[0].get("ros__parameters") if nodes else None
    if not isinstance(params, dict):
        raise ExportError(f"{config} has no agent: <node>: ros__parameters: section: not a trainer's config.yaml")
    formulation = {k.removeprefix("formulation."): v for k, v in params.items() if k.startswith("formulation.")}
    for key in REQUIRED_FORMULATION:
        value = formulation.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value <= 0:
            raise ExportError(f"{config}: formulation.{key} is {value!r}; the export needs a positive number")
    revision = record.get("git_revision")
    started = record.get("started_utc")
    return RunRecord(
        path=path, run_id=path.resolve().name, formulation=formulation,
        # "unknown" is what the trainer writes when git could not tell: no revision recorded.
        git_revision=str(revision) if revision and revision != "unknown" else None,
        config_hash=config_hash(agent),  # the trainer's own (RunFolder.write_config), as in its bags
        started_utc=str(started) if started else None,
    )


# ---- which bags, and why not ---------------------------------------------------------------------


def leave_out_reason(info: BagInfo) -> str | None:
    """Why an episode bag is left out by default (None: it holds a whole, learned-from episode)."""
    custom = info.custom_data
    if not info.complete:
        if custom.get("closed") == "false":
            return "partial bag: never closed (the recorder was killed or the disk filled)"
        return f"partial bag: {info.problem}"
    end_reason = custom.get("end_reason", "")
    if custom.get("end_event") == "ABORT" or end_reason.startswith("aborted"):
        return f"aborted episode: {end_reason.removeprefix('aborted: ') or 'no reason recorded'}"
    if custom.get("complete") != "true":
        if custom.get("begun_late") == "true":
            return "incomplete episode: recorded from after its start (begun late)"
        return f"incomplete episode: closed without its END ({custom.get('closed_by', 'closed_by not recorded')})"
    return None


@dataclass(frozen=True)
class ExportedEpisode:
    """One episode bag to export: its folder name, its ticks, and whether it was never closed."""

    bag: str
    episode: RecordedEpisode
    partial: bool


@dataclass
class Selection:
    """The episode bags to export and those left out (bag folder name, reason)."""

    episodes: list[ExportedEpisode] = field(default_factory=list)
    left_out: list[tuple[str, str]] = field(default_factory=list)


def select_episodes(run: RunRecord, include_partial: bool, workdir: Path) -> Selection:
    """Read the run's episode bags, in episode order; between bags are no episodes and are passed over.

    Args:
        run: the run folder.
        include_partial: keep partial, aborted and incomplete episodes.
        workdir: where closed copies of partial bags are made (a temporary folder).

    Raises:
        ExportError: the run has no episode bags.
    """
    bags_dir = run.path / BAGS_SUBDIR
    found = find_bag_dirs([bags_dir])
    if not found:
        raise ExportError(f"no bags in {bags_dir}")
    selection = Selection()
    seen = 0
    for path in found:
        info = bag_info(path)
        if info.kind == "between":
            continue
        seen += 1
        if info.kind not in ("episode", ""):
            selection.left_out.append((path.name, f"not an episode bag (kind {info.kind!r})"))
            continue
        reason = leave_out_reason(info)
        if reason is not None and not include_partial:
            selection.left_out.append((path.name, reason + KEPT_BY_FLAG))
            continue
        try:
            episode = load_episode(path) if info.complete else _load_partial(path, workdir)
        except BagError as exc:
            selection.left_out.append((path.name, f"cannot be read: {exc}"))
            continue
        if episode.n_ticks < 2:
            selection.left_out.append((path.name, f"{episode.n_ticks} control tick(s): no complete step"))
            continue
        selection.episodes.append(ExportedEpisode(path.name, episode, partial=not info.complete))
    if not seen:
        raise ExportError(f"no episode bags in {bags_dir} (between bags only)")
    return selection


def _load_partial(path: Path, workdir: Path) -> RecordedEpisode:
    """A partial bag's episode, from a closed copy (sea_data.repair) in workdir: the run stays as it is."""
    copy = workdir / path.name
    shutil.copytree(path, copy)
    if close_partial_bag(copy, idle_s=0.0) is None:
        raise BagError(f"{path}: {bag_info(path).problem}")
    return load_episode(copy)


# ---- episodes as arrays --------------------------------------------------------------------------


def episode_arrays(episode: RecordedEpisode, run: RunRecord) -> dict[str, Any]:
    """One episode in Minari's layout (the module docstring): observations, actions, rewards,
    terminations, truncations and the per-tick infos."""
    ticks = episode.ticks
    n = episode.n_ticks
    observations = np.stack([ticks[k] for k in OBS_KEYS], axis=-1).astype(np.float64)
    action_a = ticks["action_a"]
    applied_a = ticks["applied_a"]
    # Unknown applied current (no /current_cmd of that tick): the request stands, as in the trainer.
    known = ~np.isnan(applied_a)
    overridden = known & ((ticks["limit"] > 0) | (np.abs(applied_a - action_a) > OVERRIDE_TOLERANCE_A))
    end = episode.end or {}
    terminated = str(end.get("end_reason", "")).startswith("terminated")
    terminations = np.zeros(n - 1, dtype=bool)
    truncations = np.zeros(n - 1, dtype=bool)
    (terminations if terminated else truncations)[-1] = True
    return {
        "observations": observations,
        "actions": (action_a[:-1] / run.current_limit_a).astype(np.float32)[:, None],
        "rewards": np.asarray(step_reward(ticks["desired_force_n"][1:], ticks["force_n"][1:], run.reward_divisor),
                              dtype=np.float64),
        "terminations": terminations,
        "truncations": truncations,
        "infos": {
            "stamp_ns": ticks["stamp_ns"].astype(np.int64),
            "llc_seq": ticks["llc_seq"].astype(np.int64),
            "desired_force_n": ticks["desired_force_n"].astype(np.float64),
            "action_a": action_a.astype(np.float64),
            "applied_current_a": applied_a.astype(np.float64),
            "limit": ticks["limit"].astype(np.int64),
            "overridden": overridden,
            "valid": ~(np.isnan(observations).any(axis=-1) | np.isnan(action_a)),
            "policy_version": ticks["policy_version"].astype(np.int64),
        },
    }


def episode_attributes(exported: ExportedEpisode) -> dict[str, Any]:
    """Per-episode metadata (Minari's episode metadata; HDF5 attributes): where it came from and how it
    ended. Entries the bag does not record are left out."""
    episode = exported.episode
    custom = episode.info.custom_data
    first = episode.start or episode.end or {}
    end = episode.end or {}
    out: dict[str, Any] = {
        "bag": exported.bag,
        "ticks": episode.n_ticks,
        "partial": exported.partial,
        "complete": custom.get("complete") == "true",
        "source": episode.source,
        "trajectory": episode.trajectory,
        "end_event": custom.get("end_event", ""),
        "end_reason": str(end.get("end_reason", custom.get("end_reason", ""))),
    }
    if episode.episode is not None:
        out["run_episode"] = int(episode.episode)
    if first:
        out["frequency_hz"] = float(first["frequency_hz"])
        out["trajectory_seed"] = int(first["seed"])
        out["policy_version"] = int(first["policy_version"])
    if "used_for_learning" in custom:
        out["used_for_learning"] = custom["used_for_learning"] == "true"
    for key in ("config_hash", "git_revision"):
        if custom.get(key):
            out[key] = custom[key]
    return {k: v for k, v in out.items() if v != ""}


def spaces(run: RunRecord) -> tuple[Any, Any]:
    """(observation space, action space): gymnasium Boxes with the bounds the stand holds.

    Only F_d is bounded (+-force_amplitude_n); q, its derivatives and F are not bounded by anything in
    the loop (the e-stop acts at 0.35 rad / 1700 N after the fact: the tick that trips it lies beyond).
    The action is the normalised command in [-1, 1] (x current_limit_a: the current [A]).
    """
    from gymnasium import spaces as gym_spaces

    amplitude = run.force_amplitude_n
    low = np.array([-np.inf, -np.inf, -np.inf, -np.inf, -amplitude])
    high = np.array([np.inf, np.inf, np.inf, np.inf, amplitude])
    return (gym_spaces.Box(low, high, dtype=np.float64),
            gym_spaces.Box(-1.0, 1.0, (1,), dtype=np.float32))


# ---- the Minari dataset --------------------------------------------------------------------------


def default_dataset_id(run: RunRecord) -> str:
    """sea/<run name>-v0, the run name with anything outside Minari's [-_A-Za-z0-9] as "_"."""
    name = re.sub(r"[^-\w]", "_", run.run_id, flags=re.ASCII)
    return f"{NAMESPACE}/{name}-v0"


def check_dataset_id(dataset_id: str) -> None:
    """Raises ExportError unless dataset_id is a Minari id with a version: (namespace/)name-vN."""
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)  # TypeError: no -vN (0.5.4 reads the version as int(None))
    except (ValueError, TypeError):
        raise ExportError(f"--dataset-id {dataset_id!r} is not a Minari dataset id: (namespace/)name-vN, "
                          "e.g. sea/my-run-v0") from None


def datasets_root(out: Path | None) -> Path:
    """--out, else Minari's own root (MINARI_DATASETS_PATH, else ~/.minari/datasets)."""
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ExportError(f"--out {out} is not a folder")
        return out
    from minari.storage import get_dataset_path

    return Path(get_dataset_path())


def check_target(target: Path, force: bool) -> None:
    """Refuse to write over a dataset (unless force) or over anything that is not a Minari dataset."""
    if not target.exists() or (target.is_dir() and not any(target.iterdir())):
        return
    if not (target / "data" / "metadata.json").is_file():
        raise ExportError(f"{target} exists and is no Minari dataset: not replaced (choose another --out or "
                          "--dataset-id)")
    if not force:
        raise ExportError(f"{target} holds a Minari dataset already: --force replaces it, or choose another "
                          "--out or --dataset-id")


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Minari 0.5.4 takes its datasets root from MINARI_DATASETS_PATH only (no data_path argument)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def dataset_metadata(run: RunRecord, selection: Selection, include_partial: bool) -> dict[str, Any]:
    """The dataset's own metadata beside Minari's: provenance, the formulation, units, what was left out.

    Keys the run does not record (git revision, start time, the plant) are left out.
    """
    meta: dict[str, Any] = {
        "run_id": run.run_id,
        "config_hash": run.config_hash,
        "git_revision": run.git_revision,
        "started_utc": run.started_utc,
        "formulation": dict(run.formulation),
        "observation_keys": list(OBS_KEYS),
        "observation_units": list(OBS_UNITS),
        "action": "commanded current / formulation.current_limit_a (infos action_a: the current [A])",
        "include_partial": include_partial,
        "left_out": [f"{bag}: {reason}" for bag, reason in selection.left_out],
    }
    # The simulator publishes its ground truth: bags holding it were recorded on sea_sim. The plant's
    # parameters (sim.yaml, plant.*) are not in the run folder.
    if all(e.episode.info.counts.get(topics.GROUND_TRUTH.name, 0) > 0 for e in selection.episodes):
        meta["plant"] = "sea_sim"
    return {k: v for k, v in meta.items() if v is not None}


def write_minari(run: RunRecord, selection: Selection, dataset_id: str, root: Path, *, force: bool,
                 include_partial: bool) -> Path:
    """Write the selected episodes as Minari dataset dataset_id under root; returns its folder.

    Built in a staging folder under root and moved into place at the end: a failed export leaves no
    half-written dataset, and one it replaces (force) stays until the new one is whole.
    """
    import minari
    from minari.data_collector import EpisodeBuffer
    from minari.namespace import NAMESPACE_METADATA_FILENAME

    target = root / dataset_id
    check_target(target, force)
    observation_space, action_space = spaces(run)
    buffers = [EpisodeBuffer(**episode_arrays(e.episode, run)) for e in selection.episodes]
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".sea-export-", dir=root))
    try:
        with _minari_root(staging), warnings.catch_warnings():
            # Minari's reminders of what a recorded run has no value for (author, code_permalink, env).
            warnings.simplefilter("ignore", UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id, buffers, observation_space=observation_space, action_space=action_space,
                algorithm_name="PPO (sea_agent trainer)",
                description=(f"sea-rl trainer run {run.run_id}: PPO force control of a series elastic actuator, "
                             "from its episode bags (sea_data.export; layout: docs/recording.md)"))
            dataset.storage.update_metadata(dataset_metadata(run, selection, include_partial))
            dataset.storage.update_episode_metadata([episode_attributes(e) for e in selection.episodes])
        check_target(target, force)  # again: another export may have finished meanwhile
        if target.exists():
            shutil.rmtree(target)
        # Minari marks each namespace level with a metadata file; those missing under root come along.
        for level in reversed(Path(dataset_id).parents[:-1]):
            marker, made = root / level / NAMESPACE_METADATA_FILENAME, staging / level / NAMESPACE_METADATA_FILENAME
            if made.is_file() and not marker.exists():
                marker.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(made, marker)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


# ---- the command ---------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one line (main prints it and exits 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ExportError(message)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: `ros2 run sea_data export RUN_DIR [--format minari] [--out DIR] ...`."""
    parser = _Parser(prog="export", description="A trainer run's episode bags as an offline-RL dataset "
                     "(Minari): observations, actions, rewards and what safety did, step by step.")
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the trainer's run folder (runs/<run-id>)")
    parser.add_argument("--format", default="minari", choices=FORMATS, help="dataset format (default minari)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="datasets root: the dataset goes to DIR/<dataset id> (default: Minari's, "
                        "MINARI_DATASETS_PATH or ~/.minari/datasets)")
    parser.add_argument("--dataset-id", default=None, metavar="ID",
                        help="Minari dataset id, (namespace/)name-vN (default sea/<run name>-v0)")
    parser.add_argument("--include-partial", action="store_true",
                        help="keep partial bags, aborted and incomplete episodes (left out by default)")
    parser.add_argument("--force", action="store_true", help="replace a Minari dataset of that id under DIR")
    try:
        args = parser.parse_args(strip_ros_args(list(sys.argv[1:] if argv is None else argv)))
        run = read_run(args.run_dir)
        dataset_id = args.dataset_id or default_dataset_id(run)
        check_dataset_id(dataset_id)
        root = datasets_root(args.out)
        check_target(root / dataset_id, args.force)  # before reading every bag
        with tempfile.TemporaryDirectory(prefix="sea-export-") as workdir:
            selection = select_episodes(run, args.include_partial, Path(workdir))
        for bag, reason in selection.left_out:
            print(f"export: left out {bag}: {reason}")
        if not selection.episodes:
            raise ExportError(f"no episode of {run.path} to export: all {len(selection.left_out)} left out")
        target = write_minari(run, selection, dataset_id, root, force=args.force,
                              include_partial=args.include_partial)
    except (ExportError, BagError) as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 1
    steps = sum(e.episode.n_ticks - 1 for e in selection.episodes)
    print(f"export: {len(selection.episodes)} episodes, {steps} steps -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
