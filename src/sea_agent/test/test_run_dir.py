"""Where a resumed run goes on: never an episode index twice, and the learning a restart rolled back named."""

from __future__ import annotations

from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from sea_agent.run_dir import RunFolder, resume_point


def row(episode: int, used: bool) -> dict[str, str]:
    return {"episode": str(episode), "used_for_learning": str(used)}


def test_a_resume_numbers_on_after_every_logged_episode_and_names_the_rolled_back_ones() -> None:
    # Checkpoint before episode 3; episodes 3 and 5 were learned after it, 4 aborted.
    rows = [row(0, True), row(1, True), row(2, True), row(3, True), row(4, False), row(5, True)]
    point = resume_point(rows, checkpoint_next_episode=3)
    assert point.next_episode == 6 and point.rolled_back == [3, 5]
    assert resume_point([], 7).next_episode == 7 and resume_point([], 7).rolled_back == []


def test_an_episode_unconfirmed_at_the_checkpoint_and_learned_after_it_is_rolled_back() -> None:
    # Checkpoint before episode 4, taken while the bags of 2 and 3 were awaited: 2 was learned after it,
    # 3 refused (its bag never whole); 1 was in the checkpoint.
    rows = [row(0, True), row(1, True), row(2, True), row(3, False)]
    point = resume_point(rows, checkpoint_next_episode=4, unconfirmed=[2, 3])
    assert point.next_episode == 4 and point.rolled_back == [2]


@given(st.lists(st.tuples(st.integers(0, 50), st.booleans()), max_size=30), st.integers(0, 60),
       st.sets(st.integers(0, 60), max_size=4))
def test_a_resumed_run_never_reuses_an_index(logged: list[tuple[int, bool]], checkpoint_next: int,
                                             unconfirmed: set[int]) -> None:
    point = resume_point([row(e, u) for e, u in logged], checkpoint_next, unconfirmed)
    assert point.next_episode >= checkpoint_next
    assert all(point.next_episode > e for e, _ in logged)
    assert set(point.rolled_back) == {e for e, u in logged if u and (e >= checkpoint_next or e in unconfirmed)}


def test_rows_of_a_missing_csv_are_empty_and_appended_rows_read_back(tmp_path: Path) -> None:
    run = RunFolder(tmp_path / "run")
    assert run.rows("episodes.csv") == []
    run.append_row("episodes.csv", {"episode": 0, "used_for_learning": True})
    run.append_row("episodes.csv", {"episode": 1, "used_for_learning": False})
    assert run.rows("episodes.csv") == [row(0, True), row(1, False)]
