"""When episodes start, end, pause and abort, decided from ticks and the safety supervisor's state."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from sea_msgs.msg import SafetyStatus

# Safety states in which the agent's commands (possibly overridden) still reach the motor.
RUNNING_STATES = frozenset({SafetyStatus.STATE_ARMED, SafetyStatus.STATE_BOUNDARY})


class Phase(enum.Enum):
    WAITING = "waiting for the supervisor to arm"
    SETTLING = "settling between episodes"
    RUNNING = "running an episode"
    PAUSED = "paused: safety took over"
    DONE = "all episodes done"


class Outcome(enum.Enum):
    TRUNCATED = "truncated"  # time limit: bootstrapped, used for learning
    TERMINATED = "terminated"  # e-stop during the episode: terminal, used for learning
    ABORTED = "aborted"  # shutoff or stale inputs: recorded, not used for learning


@dataclass(frozen=True)
class Decision:
    """What the trainer must do on this tick."""

    act: bool  # query the policy and publish its command
    start: bool = False  # this tick is the first of a new episode
    end: Outcome | None = None  # the running episode ended before this tick
    resume: bool = False  # the supervisor re-armed after a pause
    pause_reason: str = ""  # non-empty: safety took over on this tick


class EpisodeController:
    """Tick-driven episode state machine; no ROS, no clocks: it counts ticks.

    Args:
        steps_per_episode: ticks in one episode (episode_seconds x control rate).
        settle_steps: ticks of no commands between episodes (lets the pendulum come to rest).
        episodes: learning episodes to run in total (counts only used episodes), 0 = no limit.
        learn_from_estop: an e-stop ends the episode as TERMINATED and it is learned from;
            otherwise it is ABORTED like a shutoff.
    """

    def __init__(self, steps_per_episode: int, settle_steps: int = 0, episodes: int = 0,
                 learn_from_estop: bool = True) -> None:
        if steps_per_episode < 2:
            raise ValueError(f"steps_per_episode must be >= 2, got {steps_per_episode}")
        self.steps_per_episode = steps_per_episode
        self.settle_steps = settle_steps
        self.episodes = episodes
        self.learn_from_estop = learn_from_estop
        self.phase = Phase.WAITING
        self.step_in_episode = 0
        self.completed = 0  # episodes used for learning
        self.aborted = 0
        self._settle_left = 0
        self._safety_state = SafetyStatus.STATE_DISARMED
        self._was_paused = False

    @property
    def safety_state(self) -> int:
        return self._safety_state

    def on_safety_state(self, state: int) -> Outcome | None:
        """Feed each /safety/status; returns the outcome if this ends the running episode."""
        self._safety_state = state
        if state in RUNNING_STATES:
            return None
        outcome = None
        if self.phase is Phase.RUNNING:
            if state == SafetyStatus.STATE_ESTOP and self.learn_from_estop:
                outcome = Outcome.TERMINATED
                self.completed += 1
            else:
                outcome = Outcome.ABORTED
                self.aborted += 1
            self.step_in_episode = 0
        if self.phase not in (Phase.DONE, Phase.WAITING):
            # Not at the start: before the first arming nothing was paused (and nothing resumes).
            self.phase = Phase.PAUSED
            self._was_paused = True
        return outcome

    def abort(self) -> Outcome | None:
        """End the running episode as ABORTED for a reason of the caller's (the recorder went away);
        the next one starts after the settle time, when on_tick's hold_start allows. None if none ran."""
        if self.phase is not Phase.RUNNING:
            return None
        self.aborted += 1
        self.step_in_episode = 0
        self.phase = Phase.SETTLING
        self._settle_left = self.settle_steps
        return Outcome.ABORTED

    def unlearn(self) -> None:
        """An ended episode counted as learned is not learned from after all (its bag was never confirmed
        whole): it counts as aborted, and if the run was done, one more episode runs."""
        self.completed = max(0, self.completed - 1)
        self.aborted += 1
        if self.phase is Phase.DONE:
            self.phase = Phase.SETTLING
            self._settle_left = self.settle_steps

    def on_tick(self, hold_start: bool = False) -> Decision:
        """Feed each complete sensor sample; returns what to do with it.

        hold_start: do not start the next episode on this tick (the trainer's learner is behind);
            the stand waits between episodes, answered with zero requests, and a running episode
            is never cut short by it.
        """
        if self.phase is Phase.DONE:
            return Decision(act=False)
        if self._safety_state not in RUNNING_STATES:
            return Decision(act=False)
        resume = False
        if self.phase in (Phase.WAITING, Phase.PAUSED):
            resume = self._was_paused
            self._was_paused = False
            self.phase = Phase.SETTLING
            self._settle_left = self.settle_steps
        if self.phase is Phase.SETTLING:
            if self._settle_left > 0:
                self._settle_left -= 1
                return Decision(act=False, resume=resume)
            if hold_start:
                return Decision(act=False, resume=resume)
            if self.episodes and self.completed >= self.episodes:
                # Resumed from a checkpoint taken after the last episode (a kill while the learner drained).
                self.phase = Phase.DONE
                return Decision(act=False, resume=resume)
            self.phase = Phase.RUNNING
            self.step_in_episode = 1
            return Decision(act=True, start=True, resume=resume)
        # RUNNING
        if self.step_in_episode >= self.steps_per_episode:
            self.completed += 1
            self.step_in_episode = 0
            if self.episodes and self.completed >= self.episodes:
                self.phase = Phase.DONE
                return Decision(act=False, end=Outcome.TRUNCATED)
            if self.settle_steps > 0 or hold_start:
                self.phase = Phase.SETTLING
                self._settle_left = max(self.settle_steps - 1, 0)
                return Decision(act=False, end=Outcome.TRUNCATED)
            self.step_in_episode = 1
            return Decision(act=True, start=True, end=Outcome.TRUNCATED)
        self.step_in_episode += 1
        return Decision(act=True)
