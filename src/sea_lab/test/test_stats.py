"""nested_interval: the t interval over training seeds (plant seeds averaged first), over plant seeds for one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sea_lab.stats import PLANT_SEEDS, TRAINING_SEEDS, Interval, StatsError, format_interval, nested_interval

# Student's t 0.975 quantiles in closed form: 1 degree of freedom (Cauchy) and 2 degrees of freedom.
T975_DOF1 = math.tan(math.pi * (0.975 - 0.5))
T975_DOF2 = (2 * 0.975 - 1) / math.sqrt(2 * 0.975 * (1 - 0.975))

scores = st.floats(-1e6, 1e6, allow_nan=False)
def same(a: Interval, b: Interval) -> bool:
    """Equal intervals, nan equal to nan."""
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


groups = st.dictionaries(st.integers(0, 100), st.lists(scores, min_size=1, max_size=6), min_size=1, max_size=6)


def test_two_training_seeds_give_the_t_interval_over_their_plant_seed_means() -> None:
    by_seed = {0: [4.0, 5.0, 9.0], 1: [10.0, 12.0, 11.0]}  # seed means 6 and 11
    got = nested_interval(by_seed)
    means = np.array([6.0, 11.0])
    assert got.over == TRAINING_SEEDS and got.n == 2 and got.label == "training seeds (n=2)"
    assert got.mean == pytest.approx(8.5)
    assert got.half_width == pytest.approx(T975_DOF1 * means.std(ddof=1) / math.sqrt(2), rel=1e-4)


def test_one_group_gives_the_t_interval_over_its_plant_seeds() -> None:
    values = np.array([4.0, 5.0, 9.0])
    got = nested_interval({0: list(values)})
    assert got.over == PLANT_SEEDS and got.n == 3 and got.label == "plant seeds (n=3)"
    assert got.mean == pytest.approx(6.0)
    assert got.half_width == pytest.approx(T975_DOF2 * values.std(ddof=1) / math.sqrt(3), rel=1e-4)


def test_unequal_groups_weigh_each_training_seed_once() -> None:
    got = nested_interval({0: [1.0], 1: [3.0, 3.0, 3.0, 3.0]})
    assert got.mean == pytest.approx(2.0)  # the pooled mean would be 2.6


def test_non_finite_values_are_left_out_and_an_empty_group_is_dropped() -> None:
    got = nested_interval({0: [2.0, math.nan, 4.0], 1: [math.nan, math.inf], 2: [5.0, 7.0]})
    assert same(got, nested_interval({0: [2.0, 4.0], 2: [5.0, 7.0]}))
    assert got.n == 2 and got.mean == pytest.approx(4.5)
    # One group left: the interval is over its plant seeds, and says so.
    assert nested_interval({0: [math.nan], 3: [1.0, 2.0]}).label == "plant seeds (n=2)"


def test_nothing_finite_gives_no_mean_and_no_interval() -> None:
    for empty in ({}, {0: []}, {0: [math.nan], 1: [math.inf]}):
        got = nested_interval(empty)
        assert math.isnan(got.mean) and math.isnan(got.half_width) and got.n == 0


@pytest.mark.parametrize(("bad", "names"), [
    ([1.0, 2.0], "values_by_group must map"),
    ({0: "12"}, "values_by_group[0]"),
    ({0: [1.0, "x"]}, "values_by_group[0]"),
    ({0: [1.0], "a": [2.0]}, "comparable"),
])
def test_bad_input_is_refused_naming_the_argument(bad: object, names: str) -> None:
    with pytest.raises(StatsError, match=names.replace("[", r"\[").replace("]", r"\]")):
        nested_interval(bad)  # type: ignore[arg-type]


def test_format_interval() -> None:
    assert format_interval(8.54, 1.26) == "8.5 ± 1.3"
    assert format_interval(8.54, math.nan, 0) == "9"
    assert format_interval(math.nan, math.nan) == "-"


@given(groups)
def test_the_mean_is_the_mean_of_the_group_means(by_seed: dict[int, list[float]]) -> None:
    got = nested_interval(by_seed)
    group_means = [float(np.mean(v)) for v in by_seed.values()]
    assert got.mean == pytest.approx(float(np.mean(group_means)), rel=1e-9, abs=1e-6)
    assert got.n == (len(by_seed) if len(by_seed) >= 2 else len(next(iter(by_seed.values()))))


@given(groups, st.randoms(use_true_random=False))
def test_the_order_of_the_groups_does_not_matter(by_seed: dict[int, list[float]], rnd) -> None:
    keys = list(by_seed)
    rnd.shuffle(keys)
    shuffled = {k: by_seed[k] for k in keys}
    assert same(nested_interval(shuffled), nested_interval(by_seed))


@given(st.integers(), scores)
def test_one_group_of_one_value_has_no_interval(seed: int, value: float) -> None:
    got = nested_interval({seed: [value]})
    assert got.mean == value and math.isnan(got.half_width) and got.label == "plant seeds (n=1)"


@given(groups)
def test_a_nan_among_the_values_changes_nothing(by_seed: dict[int, list[float]]) -> None:
    with_nan = {k: [*v, math.nan] for k, v in by_seed.items()}
    assert same(nested_interval(with_nan), nested_interval(by_seed))
