"""EpisodeController: episode boundaries, pauses on safety take-over, resume after re-arm."""

from hypothesis import given
from hypothesis import strategies as st

from sea_agent.nodes.episode import EpisodeController, Outcome, Phase
from sea_msgs.msg import SafetyStatus as S


def run_ticks(ctrl: EpisodeController, n: int):
    return [ctrl.on_tick() for _ in range(n)]


def test_nothing_happens_until_armed() -> None:
    ctrl = EpisodeController(steps_per_episode=5)
    assert not any(d.act for d in run_ticks(ctrl, 10))
    assert ctrl.phase is Phase.WAITING


def test_back_to_back_episodes_share_the_boundary_tick() -> None:
    ctrl = EpisodeController(steps_per_episode=5, episodes=2)
    ctrl.on_safety_state(S.STATE_ARMED)
    decisions = run_ticks(ctrl, 12)
    assert decisions[0].start and decisions[0].act
    assert sum(d.act for d in decisions[:5]) == 5
    assert decisions[5].end is Outcome.TRUNCATED and decisions[5].start
    assert decisions[10].end is Outcome.TRUNCATED and not decisions[10].act
    assert ctrl.phase is Phase.DONE and ctrl.completed == 2
    assert not decisions[11].act


def test_settle_ticks_between_episodes() -> None:
    ctrl = EpisodeController(steps_per_episode=3, settle_steps=2)
    ctrl.on_safety_state(S.STATE_ARMED)
    acts = [d.act for d in run_ticks(ctrl, 10)]
    # settle(2) + run 3 + end/settle 2 + run 3
    assert acts == [False, False, True, True, True, False, False, True, True, True]


def test_shutoff_aborts_then_rearm_resumes_with_a_fresh_episode() -> None:
    ctrl = EpisodeController(steps_per_episode=100)
    ctrl.on_safety_state(S.STATE_ARMED)
    run_ticks(ctrl, 10)
    assert ctrl.on_safety_state(S.STATE_SHUTOFF) is Outcome.ABORTED
    assert not any(d.act for d in run_ticks(ctrl, 5))
    assert ctrl.on_safety_state(S.STATE_ARMED) is None
    d = ctrl.on_tick()
    assert d.resume and d.start and d.act
    assert ctrl.completed == 0 and ctrl.aborted == 1


def test_estop_terminates_and_counts_unless_configured_to_abort() -> None:
    ctrl = EpisodeController(steps_per_episode=100)
    ctrl.on_safety_state(S.STATE_ARMED)
    run_ticks(ctrl, 3)
    assert ctrl.on_safety_state(S.STATE_ESTOP) is Outcome.TERMINATED
    ctrl = EpisodeController(steps_per_episode=100, learn_from_estop=False)
    ctrl.on_safety_state(S.STATE_ARMED)
    run_ticks(ctrl, 3)
    assert ctrl.on_safety_state(S.STATE_ESTOP) is Outcome.ABORTED


def test_boundary_override_does_not_pause() -> None:
    ctrl = EpisodeController(steps_per_episode=100)
    ctrl.on_safety_state(S.STATE_ARMED)
    run_ticks(ctrl, 3)
    assert ctrl.on_safety_state(S.STATE_BOUNDARY) is None
    assert ctrl.on_tick().act


STATES = st.sampled_from([S.STATE_ARMED, S.STATE_BOUNDARY, S.STATE_ESTOP, S.STATE_SHUTOFF, S.STATE_STALE,
                          S.STATE_DISARMED])


@given(st.lists(st.one_of(st.just("tick"), STATES), max_size=400), st.integers(2, 20))
def test_never_acts_unless_supervisor_runs_and_episodes_have_bounded_length(events, steps) -> None:
    ctrl = EpisodeController(steps_per_episode=steps)
    state = S.STATE_DISARMED
    run_length = 0
    for event in events:
        if event == "tick":
            d = ctrl.on_tick()
            if d.act:
                assert state in (S.STATE_ARMED, S.STATE_BOUNDARY)
            run_length = 1 if d.start else run_length + int(d.act)
            assert run_length <= steps
        else:
            state = event
            ctrl.on_safety_state(state)
            if state not in (S.STATE_ARMED, S.STATE_BOUNDARY):
                run_length = 0


@given(settle=st.integers(0, 3), holds=st.lists(st.booleans(), min_size=40, max_size=40))
def test_holding_the_start_never_cuts_an_episode_and_delays_only_starts(settle: int, holds: list[bool]) -> None:
    steps = 4
    ctrl = EpisodeController(steps_per_episode=steps, settle_steps=settle)
    ctrl.on_safety_state(S.STATE_ARMED)
    running, length = False, 0
    for hold in holds:
        d = ctrl.on_tick(hold_start=hold)
        if d.end is not None:
            assert running and length == steps  # every episode runs its full length, hold or not
            running = False
        if d.start:
            assert not hold  # a start happens only when not held
            running, length = True, 0
        if running:
            assert d.act
            length += 1
        else:
            assert not d.act


def test_a_held_boundary_waits_with_zero_requests_then_starts_when_released() -> None:
    ctrl = EpisodeController(steps_per_episode=3)
    ctrl.on_safety_state(S.STATE_ARMED)
    run_ticks(ctrl, 3)  # episode 0
    d = ctrl.on_tick(hold_start=True)
    assert d.end is Outcome.TRUNCATED and not d.start and not d.act
    assert not any(ctrl.on_tick(hold_start=True).act for _ in range(5))
    d = ctrl.on_tick(hold_start=False)
    assert d.start and d.act and ctrl.completed == 1


def test_abort_ends_only_a_running_episode_and_the_next_waits_for_the_settle_and_the_hold() -> None:
    c = EpisodeController(steps_per_episode=10, settle_steps=2)
    assert c.abort() is None  # nothing runs yet
    c.on_safety_state(S.STATE_ARMED)
    for _ in range(2):
        assert not c.on_tick().act
    assert c.on_tick().start
    assert c.abort() is Outcome.ABORTED and c.aborted == 1 and c.completed == 0
    assert c.abort() is None
    assert [c.on_tick(hold_start=True).act for _ in range(5)] == [False] * 5  # settled, then held
    assert c.on_tick().start


def test_recorder_gate_says_why_episodes_must_wait_or_stop() -> None:
    from sea_agent.nodes.recorder_protocol import RecorderGate

    gate = RecorderGate(silence_s=2.0)
    s = 1_000_000_000
    assert gate.problem(0, in_episode=False) == "not reporting yet"
    gate.heartbeat({"instance": "a", "recording": "true"}, 10 * s, "recording")
    assert gate.problem(11 * s, in_episode=False) == ""
    gate.episode_started()
    assert gate.problem(12 * s, in_episode=True) == ""
    assert gate.problem(12 * s + 1, in_episode=True).startswith("silent for 2.0")
    gate.heartbeat({"instance": "a", "recording": "false"}, 13 * s, "paused: disk almost full")
    assert gate.problem(13 * s, in_episode=True) == "not recording (paused: disk almost full)"
    gate.heartbeat({"instance": "b", "recording": "true"}, 14 * s, "recording")
    assert gate.problem(14 * s, in_episode=True) == "restarted"  # the bag in flight lacks its beginning
    assert gate.problem(14 * s, in_episode=False) == ""  # the next episode may start with it
    gate.episode_started()
    assert gate.problem(14 * s, in_episode=True) == ""


def test_the_first_arming_is_no_resume_and_a_later_one_is() -> None:
    c = EpisodeController(steps_per_episode=10)
    c.on_safety_state(S.STATE_DISARMED)  # the start: waiting for the first agent command
    c.on_safety_state(S.STATE_ARMED)
    first = c.on_tick()
    assert first.start and not first.resume
    c.on_safety_state(S.STATE_SHUTOFF)
    c.on_safety_state(S.STATE_ARMED)
    assert c.on_tick().resume


def test_unlearn_counts_the_episode_aborted_and_a_done_run_runs_one_more() -> None:
    c = EpisodeController(steps_per_episode=3, settle_steps=1, episodes=1)
    c.on_safety_state(S.STATE_ARMED)
    decisions = [c.on_tick() for _ in range(5)]
    assert decisions[-1].end is Outcome.TRUNCATED and c.phase is Phase.DONE and c.completed == 1
    c.unlearn()  # its bag was never confirmed whole
    assert (c.completed, c.aborted, c.phase) == (0, 1, Phase.SETTLING)
    assert not c.on_tick().act  # the settle tick
    assert c.on_tick().start


@given(total=st.integers(1, 5), completed=st.integers(0, 8), settle=st.integers(0, 3))
def test_a_resumed_run_runs_only_the_episodes_it_still_owes(total: int, completed: int, settle: int) -> None:
    # A checkpoint taken after the last episode (the trainer killed while its learner drained) starts none.
    c = EpisodeController(steps_per_episode=3, settle_steps=settle, episodes=total)
    c.completed = completed
    c.on_safety_state(S.STATE_ARMED)
    starts = sum(d.start for d in run_ticks(c, 200))
    assert starts == max(0, total - completed) and c.phase is Phase.DONE
    assert c.completed == max(total, completed)


def test_bag_confirmations_commit_in_order_only_the_bags_named_whole_and_refuse_the_late_ones() -> None:
    from sea_agent.nodes.recorder_protocol import BagConfirmations, RecorderGate, whole_key

    s = 1_000_000_000
    gate, bags = RecorderGate(silence_s=2.0), BagConfirmations(timeout_s=5.0)
    gate.heartbeat({"instance": "a", "recording": "true", "whole_episodes": ""}, 120 * s, "")
    done: list[str] = []
    for episode, start_ns in ((3, 100 * s), (4, 110 * s), (5, 115 * s)):
        bags.expect(whole_key("run", episode, start_ns), 121 * s, gate.instance,
                    lambda e=episode: done.append(f"learn {e}"),
                    lambda why, e=episode: done.append(f"refuse {e}: {why}"))
    # Episode 3 of an earlier life of the run (another START stamp) is whole: not ours.
    gate.heartbeat({"instance": "a", "recording": "true", "whole_episodes": f"run:3:{90 * s},run:4:{110 * s}"},
                   122 * s, "")
    bags.settle(gate, 122 * s)
    assert done == ["learn 4"] and len(bags.awaited) == 2
    bags.settle(gate, 126 * s)  # not yet past 121 s + 5 s
    assert done == ["learn 4"]
    bags.settle(gate, 126 * s + 1)
    assert done[1:] == ["refuse 3: the recorder did not name its bag whole within 5 s",
                        "refuse 5: the recorder did not name its bag whole within 5 s"] and not bags.awaited


def test_a_bag_that_cannot_become_whole_any_more_is_refused_at_once() -> None:
    from sea_agent.nodes.recorder_protocol import BagConfirmations, RecorderGate, whole_key

    s = 1_000_000_000
    gate, bags = RecorderGate(silence_s=2.0), BagConfirmations(timeout_s=30.0)
    done: list[str] = []
    gate.heartbeat({"instance": "a", "recording": "true"}, 10 * s, "")
    for episode in (1, 2):
        bags.expect(whole_key("run", episode, episode * s), 11 * s, gate.instance,
                    lambda e=episode: done.append(f"learn {e}"), lambda why, e=episode: done.append(f"{e}: {why}"))
    # A restarted recorder names the whole bags it found on disk: episode 1's is, episode 2's is not.
    gate.heartbeat({"instance": "b", "recording": "true", "whole_episodes": f"run:1:{s}"}, 12 * s, "")
    bags.settle(gate, 12 * s)
    assert done == ["learn 1", "2: the recorder restarted before it had the bag whole"]
    bags.expect(whole_key("run", 3, 3 * s), 13 * s, gate.instance, lambda: done.append("learn 3"),
                lambda why: done.append(f"3: {why}"))
    gate.heartbeat({"instance": "b", "recording": "false"}, 13 * s, "paused: disk almost full")
    bags.settle(gate, 13 * s)  # a paused recorder drops what comes: the END too
    assert done[-1] == "3: the recorder stopped recording before it had the bag whole"


def test_a_bag_the_recorder_names_never_whole_is_refused_at_once_not_after_the_timeout() -> None:
    from sea_agent.nodes.recorder_protocol import BagConfirmations, RecorderGate, whole_key

    s = 1_000_000_000
    gate, bags = RecorderGate(silence_s=2.0), BagConfirmations(timeout_s=30.0)
    done: list[str] = []
    gate.heartbeat({"instance": "a", "recording": "true"}, 10 * s, "")
    for episode in (1, 2):
        bags.expect(whole_key("run", episode, episode * s), 11 * s, gate.instance,
                    lambda e=episode: done.append(f"learn {e}"), lambda why, e=episode: done.append(f"{e}: {why}"))
    gate.heartbeat({"instance": "a", "recording": "true", "whole_episodes": f"run:2:{2 * s}",
                    "never_whole_episodes": f"run:1:{s}"}, 11 * s, "")
    bags.settle(gate, 11 * s)  # the same second: no 30 s wait
    assert done == ["1: the recorder says its bag will never be whole (recorded from after the episode's start)",
                    "learn 2"] and not bags.awaited
