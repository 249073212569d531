"""Intervals for claims between controllers: the 95 % t interval over training seeds, plant seeds nested inside."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from sea_agent.sim.scenarios import mean_ci95

TRAINING_SEEDS = "training seeds"
PLANT_SEEDS = "plant seeds"


class StatsError(ValueError):
    """Bad input to a statistics helper; the message names the argument."""


class Interval(NamedTuple):
    """A mean and its 95 % t interval, with what the interval is over."""

    mean: float  # nan when there is no finite value
    half_width: float  # half-width of the 95 % t interval; nan with fewer than 2 values
    n: int  # how many values the interval is over: training seeds, or the plant seeds of one group
    over: str  # TRAINING_SEEDS or PLANT_SEEDS

    @property
    def label(self) -> str:
        """What the interval is over, as tables print it: ``training seeds (n=4)``."""
        return f"{self.over} (n={self.n})"


def nested_interval(values_by_group: Mapping[int, Sequence[float]]) -> Interval:
    """The 95 % t interval of a controller's score, its plant seeds nested in its training seeds.

    ``values_by_group`` maps a training seed (a PPO policy; a baseline is one "training seed") to its
    scores, one per plant seed. With two or more groups each group is first averaged over its plant
    seeds and the interval is the t interval over those group means (``n`` = training seeds): the
    plant seeds of one policy are not independent draws of the controller. With one group it is the t
    interval over that group's values (``n`` = plant seeds).

    Non-finite values (nan, inf) are left out; a group with no finite value is dropped, and the kind of
    interval follows the groups that remain (no group: mean nan, ``n`` 0). Fewer than 2 values under the
    interval: half-width nan. The groups are taken in the order of their keys, so the result does not
    depend on the mapping's order.
    """
    if not isinstance(values_by_group, Mapping):
        raise StatsError("values_by_group must map a training seed to its values, got "
                         f"{type(values_by_group).__name__}")
    try:
        keys = sorted(values_by_group)
    except TypeError as exc:
        raise StatsError(f"values_by_group: its keys must be comparable training seeds ({exc})") from None
    groups = [finite for key in keys if len(finite := _finite(values_by_group[key], key))]
    if len(groups) >= 2:
        mean, half = mean_ci95([float(g.mean()) for g in groups])
        return Interval(mean, half, len(groups), TRAINING_SEEDS)
    values = groups[0] if groups else np.zeros(0)
    mean, half = mean_ci95(values)
    return Interval(mean, half, len(values), PLANT_SEEDS)


def _finite(values: Sequence[float], key: object) -> np.ndarray:
    """A group's finite values as floats; StatsError naming the group when they are not numbers."""
    if isinstance(values, str | bytes):  # a string is a sequence, but not of scores
        raise StatsError(f"values_by_group[{key!r}] must be a sequence of numbers, got {values!r}")
    try:
        v = np.asarray([float(x) for x in values], float)
    except (TypeError, ValueError) as exc:
        raise StatsError(f"values_by_group[{key!r}] must be a sequence of numbers ({exc})") from None
    return v[np.isfinite(v)] if len(v) else v


def format_interval(mean: float, half_width: float, digits: int = 1) -> str:
    """``mean ± half-width`` as tables print it: the mean alone without an interval, ``-`` without a mean."""
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f}" + (f" ± {half_width:.{digits}f}" if math.isfinite(half_width) else "")
