"""The 100 Hz control loop shared by the trainer, evaluate and pid nodes: sensors in, a command out.

The stand runs at its own pace and asks for actions (as RLlib's ExternalEnv): every complete
sensor sample from the driver is one tick. A subclass says what to command (`compute_command`)
and what to do with finished episodes; this base handles the topics, matching the three sensor
topics by stamp (sea_common.tick_join), the episode boundaries, the desired-force trajectory, what the safety supervisor
did to each command, the episode events and the per-episode metrics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from sea_agent.config import AgentConfig, from_ros_parameters, preset_spec
from sea_agent.config import param_specs as agent_param_specs
from sea_agent.control.residual import residual_base
from sea_agent.nodes.episode import EpisodeController, Outcome
from sea_agent.nodes.recorder_protocol import (
    RECORDED_FROM_THE_START,
    RECORDER_HARDWARE_ID,
    RECORDER_NODE,
    BagConfirmations,
    RecorderGate,
    whole_key,
)
from sea_agent.run_dir import wait_for_sim_clock
from sea_common import topics
from sea_common.deadline import DeadlineMonitor, StartupBacklog, deadline_status
from sea_common.node_main import EXIT_INTERRUPTED, run_node
from sea_common.packages import config_file
from sea_common.params import ParamSpec, declare_parameters, param, param_specs
from sea_common.qos import COMMAND_PUB_QOS, EVENT_QOS, SENSOR_PUB_QOS, SENSOR_QOS, STATUS_QOS
from sea_common.realtime import RealtimeParams
from sea_common.sign_off import SIGN_OFF_ACK_S, sign_off
from sea_common.tick_join import JoinedTick
from sea_common.tick_subscriber import stamp_ns, subscribe_ticks
from sea_msgs.msg import CurrentCommand, EpisodeEvent, ForceStamped, SafetyStatus
from sea_task.formulation import FormulationConfig
from sea_task.reward import MetricsAccumulator
from sea_task.trajectory import ChirpTrajectory, SineTrajectory

Trajectory = SineTrajectory | ChirpTrajectory

@dataclass(frozen=True)
class LoopParams(RealtimeParams):
    """The control loop's own parameters (beside the AgentConfig's formulation/ppo/prune)."""

    settle_seconds: float = param(0.0, "Zero-command pause between episodes (lets the pendulum settle)", "s",
                                  0.0, 60.0)
    learn_from_estop: bool = param(True, "An e-stop ends the episode as terminated and it is learned from "
                                   "(false: it is aborted like a shutoff and not learned from)")
    answer_deadline_s: float = param(0.01, "A tick answered later than this after its stamp is a deadline miss "
                                     "on /diagnostics (the supervisor goes STALE after 0.03 s unanswered)", "s",
                                     0.001, 0.1)
    diagnostics_period_s: float = param(1.0, "Period of the loop's /diagnostics (answer latency, deadline "
                                        "misses), steady clock", "s", 0.1, 60.0)
    wait_for_recorder: bool = param(False, "Start an episode only while the recorder node subscribes to the "
                                    "episode events, the desired force and the force, and says on /diagnostics that "
                                    "it records; abort the episode in flight when it stops recording, restarts or "
                                    "falls silent (the bring-up sets it: every learned episode has its whole bag)")
    recorder_silence_s: float = param(2.0, "wait_for_recorder: the recorder counts as gone after this long "
                                      "without its /diagnostics (recorder.yaml: every 0.5 s)", "s", 0.5, 120.0)
    safety_silence_s: float = param(0.5, "The supervisor counts as gone after this long of ROS time without "
                                    "/safety/status (it publishes every 0.1 s): the episode in flight is aborted, "
                                    "as when safety takes over", "s", 0.2, 60.0)
    bag_confirm_timeout_s: float = param(30.0, "wait_for_recorder: an ended episode is learned only once the "
                                         "recorder names its bag whole on /diagnostics; not within this long of ROS "
                                         "time (a restarted recorder names those it finds on disk), it is not "
                                         "learned from", "s", 1.0, 3600.0)


LOOP_SPECS: list[ParamSpec] = param_specs(LoopParams)


@dataclass
class StepRecord:
    """One acting tick: what was observed, asked for, and (later) applied."""

    sample: JoinedTick
    desired_force_n: float
    requested_a: float
    obs: list[float]
    extra: Any = None  # the subclass's per-step data (e.g. the policy output)


@dataclass
class EpisodeData:
    """An episode in progress or just finished."""

    index: int
    trajectory: Trajectory
    seed: int
    policy_version: int
    started_wall_s: float
    started_stamp_ns: int
    # Only the newest step is kept: an episode's 6,000 records, alive till its end, would be scanned by every
    # collection of the garbage collector (pauses of several ms on the 100 Hz thread). What outlives a step is
    # in the subclass's buffer and in the counters.
    last_step: StepRecord | None = None
    step_count: int = 0
    overridden_steps: int = 0  # steps whose command safety changed, as known when each step completed
    applied: dict[int, tuple[float, int]] = field(default_factory=dict)  # llc_seq -> (current_a, limit)
    safety_events: int = 0
    final_sample: JoinedTick | None = None
    final_desired_n: float = math.nan
    outcome: Outcome | None = None
    end_reason: str = ""

    def stand_time_s(self, stamp_ns: int) -> float:
        """Time into the episode on the stand's clock [s]: the tick's stamp against the first tick's.

        F_d(t) follows the stand, not the step count: a state datagram lost on the way is in no topic,
        and counting steps would shift F_d 10 ms against the plant at each loss.
        """
        return (stamp_ns - self.started_stamp_ns) / 1e9

    def applied_for(self, record: StepRecord) -> tuple[float, int]:
        """(current that reached the motor [A], CurrentCommand.LIMIT_*) for a step; unknown -> request."""
        return self.applied.get(record.sample.llc_seq, (record.requested_a, CurrentCommand.LIMIT_NONE))

    def overridden(self, record: StepRecord) -> bool:
        current, limit = self.applied_for(record)
        return limit not in (CurrentCommand.LIMIT_NONE,) or abs(current - record.requested_a) > 1e-9


class ResidualBase:
    """The residual formulation's base controller on the graph: one element of the batched base the
    in-process environment runs (``control.residual``: the tuned PID, or DOB + PID), told after each tick
    what reached the motor."""

    def __init__(self, form: FormulationConfig) -> None:
        self.spec = residual_base(form.residual_base, form.current_limit_a, form.dt_s)
        self.batch = self.spec.batch(1)
        self._base_a = 0.0

    def reset(self) -> None:
        self.batch.reset()
        self._base_a = 0.0

    def step(self, desired_n: float, force_n: float) -> float:
        self._base_a = float(self.batch.step(np.array([desired_n]), np.array([force_n]))[0])
        return self._base_a

    def applied(self, applied_a: float, residual_a: float) -> None:
        """What reached the motor of the last request and the policy's residual in it: the PID's
        anti-windup takes the base part (applied - residual), the DOB's observer the total."""
        self.batch.applied(np.array([applied_a]), np.array([residual_a]))


class ControlLoopNode(Node):
    """Base node: subscribe sensors and safety, publish commands, desired force and episode events."""

    source: int = CurrentCommand.SOURCE_AGENT

    def __init__(self, node_name: str, extra_specs: Sequence[ParamSpec] = (), episodes: int = 0,
                 episode_seconds: float | None = None, overrides: dict[str, Any] | None = None) -> None:
        super().__init__(node_name)
        preset = declare_parameters(self, [preset_spec()])
        specs = [s for s in agent_param_specs(preset["ppo.preset"]) if s.name != "ppo.preset"]
        values = declare_parameters(self, [*specs, *LOOP_SPECS, *extra_specs])
        values.update(preset)
        if episode_seconds is not None:
            values["formulation.episode_seconds"] = float(episode_seconds)
        values.update(overrides or {})  # command-line choices (--residual) over the parameter files
        self.cfg: AgentConfig = from_ros_parameters(values)
        self.values = values
        form = self.cfg.formulation
        # The residual's base controller: its command for the tick is the observation's sixth value.
        self.base = ResidualBase(form) if form.residual else None
        self.rate_hz = form.control_rate_hz
        self.steps_per_episode = max(2, round(form.episode_seconds * self.rate_hz))
        self.episodes = EpisodeController(self.steps_per_episode, round(values["settle_seconds"] * self.rate_hz),
                                          episodes, values["learn_from_estop"])
        self.metrics = MetricsAccumulator(form.force_amplitude_n, form.reward_divisor)
        self.episode: EpisodeData | None = None
        self.next_episode_index = 0
        self.last_status: SafetyStatus | None = None
        self.run_id = ""
        self.ticks = 0
        self._recorder_seen = not values["wait_for_recorder"]
        self._recorder_gate = RecorderGate(values["recorder_silence_s"]) if values["wait_for_recorder"] else None
        self._bags = BagConfirmations(values["bag_confirm_timeout_s"])
        self._status_ns = 0
        self._tick_ns = 0
        self._answered_seq = 0  # llc_seq of the newest tick this node answered (its sign-off names it)
        self._backlog = StartupBacklog()
        self._safety_silent = False
        self._safety_silence_ns = int(values["safety_silence_s"] * 1e9)

        self.deadline = DeadlineMonitor(values["answer_deadline_s"])
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, 10)
        # On the steady clock: the report must come while simulated time stands still, too.
        self.create_timer(values["diagnostics_period_s"], self.on_diagnostics_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.cmd_pub = self.create_publisher(CurrentCommand, topics.AGENT_COMMAND.name, COMMAND_PUB_QOS)
        self.desired_pub = self.create_publisher(ForceStamped, topics.DESIRED_FORCE.name, SENSOR_PUB_QOS)
        self.event_pub = self.create_publisher(EpisodeEvent, topics.EPISODE.name, EVENT_QOS)
        self.tick_join = subscribe_ticks(self, self._maybe_tick)
        self.create_subscription(SafetyStatus, topics.SAFETY_STATUS.name, self.on_safety_status, STATUS_QOS)
        # What actually went to the motor: depth 10 so a busy tick does not lose one.
        self.create_subscription(CurrentCommand, topics.MOTOR_COMMAND.name, self.on_applied_command, SENSOR_QOS)
        if self._recorder_gate is not None:
            self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, self.on_diagnostics, 50)

    # ---- subclass interface --------------------------------------------------------
    def choose_trajectory(self, index: int) -> tuple[Trajectory, int]:
        """The F_d of episode `index` and the seed it was drawn from."""
        raise NotImplementedError

    def compute_command(self, obs: list[float]) -> tuple[float, Any, int]:
        """(current to request [A], per-step data, policy version) for the observation (5 values, 6 with
        a residual: ``residual_command`` adds a policy's output to the base's)."""
        raise NotImplementedError

    def residual_command(self, obs: list[float], policy_a: float) -> float:
        """The current to request: the policy's own command, or with a residual base + residual, within the
        current limit."""
        if self.base is None:
            return policy_a
        limit = self.cfg.formulation.current_limit_a
        return min(max(obs[5] + policy_a, -limit), limit)

    def on_transition(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                      reward: float | None) -> None:
        """Step `step` is complete: its next observation and reward are known (None: the episode was
        cut by the safety supervisor before a next tick came)."""

    def on_episode_start(self, episode: EpisodeData) -> None:
        """Called before the first command of an episode (swap weights here)."""

    def on_episode_end(self, episode: EpisodeData, summary: EpisodeEvent) -> None:
        """Called with every finished episode (ended, terminated or aborted) and its END/ABORT event."""

    def shutdown(self) -> None:
        """Called once on the way out (Ctrl-C, SIGTERM): finish files, stop helpers."""

    # ---- what reached the motor, what the supervisor does ---------------------------------
    def on_applied_command(self, msg: CurrentCommand) -> None:
        if self.episode is not None:
            self.episode.applied[msg.llc_seq] = (msg.current_a, msg.limit)

    def on_safety_status(self, msg: SafetyStatus) -> None:
        previous = self.last_status.state if self.last_status is not None else None
        if self._safety_silent:
            previous = SafetyStatus.STATE_STALE  # what the silence counted as
            self._safety_silent = False
        self.last_status = msg
        # Stand time of the newest tick when it came: a restarted supervisor stamps 0 before its first /clock.
        self._status_ns = self._tick_ns
        outcome = self.episodes.on_safety_state(msg.state)
        if self.episode is not None and msg.state != previous and msg.state == SafetyStatus.STATE_BOUNDARY:
            self.episode.safety_events += 1
        if outcome is not None:
            # Stamped just after the newest tick this episode acted on, not at the status's own stamp: the
            # recorder splits bags by it, and the supervisor runs ahead of this node's ticks (at the status's
            # stamp the ABORT could come after the retry's START, and the retry's first ticks in no bag).
            end_ns = self._tick_ns + 1 if self._tick_ns else stamp_ns(msg.header.stamp)
            self._finish(outcome, None, f"{msg.state_name}: {msg.reason}", end_ns)
        if msg.state != previous and msg.state not in (SafetyStatus.STATE_ARMED, SafetyStatus.STATE_BOUNDARY):
            if previous is not None:
                self._event(EpisodeEvent.EVENT_PAUSE, self.next_episode_index, end_reason=msg.reason)
            if previous in (SafetyStatus.STATE_ARMED, SafetyStatus.STATE_BOUNDARY):
                self.get_logger().warning(f"safety took over ({msg.state_name}: {msg.reason}); waiting for re-arm")
            else:  # the start, or one not-armed state after another: no take-over to warn about
                self.get_logger().info(f"safety not armed ({msg.state_name}: {msg.reason})")

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.hardware_id == RECORDER_HARDWARE_ID:
                self._recorder_gate.heartbeat(  # type: ignore[union-attr]
                    {kv.key: kv.value for kv in status.values}, stamp_ns(msg.header.stamp), status.message)
                if self._bags.awaited:
                    self._bags.settle(self._recorder_gate, stamp_ns(msg.header.stamp))  # type: ignore[arg-type]

    def when_bag_whole(self, episode: EpisodeData, commit: Callable[[], None],
                       refuse: Callable[[str], None]) -> None:
        """Run commit once the recorder names the ended episode's bag whole (at once without
        wait_for_recorder), or refuse(why) when it does not within bag_confirm_timeout_s."""
        if self._recorder_gate is None:
            commit()
            return
        self._bags.expect(whole_key(self.run_id, episode.index, episode.started_stamp_ns),
                          self.get_clock().now().nanoseconds, self._recorder_gate.instance, commit, refuse)
        self._bags.settle(self._recorder_gate, self.get_clock().now().nanoseconds)

    @property
    def bags_awaited(self) -> int:
        """Ended episodes waiting for the recorder's word on their bags."""
        return len(self._bags.awaited)

    def _check_safety_alive(self, now_ns: int) -> None:
        """A supervisor that fell silent (killed, hung) gates nothing: what the agent sends reaches no motor,
        so the episode in flight is aborted as if safety took over; its next status decides again."""
        if (self.last_status is None or self._safety_silent or not self._status_ns
                or now_ns - self._status_ns <= self._safety_silence_ns):
            return
        self._safety_silent = True
        silent_s = (now_ns - self._status_ns) / 1e9
        outcome = self.episodes.on_safety_state(SafetyStatus.STATE_STALE)
        if outcome is not None:
            self._finish(outcome, None, f"supervisor silent for {silent_s:.1f} s", now_ns)
        if self.episodes.phase.name != "DONE":
            self._event(EpisodeEvent.EVENT_PAUSE, self.next_episode_index, end_reason="supervisor silent")
        self.get_logger().warning(f"no /safety/status for {silent_s:.1f} s: the supervisor is gone; "
                                  "waiting for it and a re-arm")

    # ---- ticks (the three sensor topics joined by sea_common.tick_subscriber) ----------------
    def _maybe_tick(self, sample: JoinedTick) -> None:
        self.ticks += 1
        self._tick_ns = sample.stamp_ns
        self._check_safety_alive(sample.stamp_ns)
        recording = True
        if self._recorder_gate is not None:
            recording = self._recorder_subscribed()
            problem = (self._recorder_gate.problem(sample.stamp_ns, self.episode is not None) if recording
                       else "not subscribed yet")
            recording = not problem
            if problem and self.episode is not None:
                outcome = self.episodes.abort()
                if outcome is not None:
                    self.get_logger().warning(f"episode {self.episode.index} aborted: recorder {problem}; the "
                                              "next episode starts once it records again")
                    self._finish(outcome, None, f"recorder {problem}", sample.stamp_ns)
            elif self.episode is None and recording:
                self._recorder_gate.note_waiting_over(self.get_logger())
            elif problem:
                self._recorder_gate.note_waiting(problem, self.get_logger())
        if self._bags.awaited:  # a deadline passes while no heartbeat comes, too
            self._bags.settle(self._recorder_gate, sample.stamp_ns)  # type: ignore[arg-type]
        decision = self.episodes.on_tick(hold_start=self.hold_start() or not recording)
        if decision.end is not None:
            self._finish(decision.end, sample, "time limit")
        if decision.resume:
            self.get_logger().info("supervisor re-armed: resuming")
            self._event(EpisodeEvent.EVENT_RESUME, self.next_episode_index)
        if decision.start:
            self._start(sample)
        if decision.act and self.episode is not None:
            self._act(sample)
        else:
            # Not acting (waiting, settling, paused): still answer every tick with a zero request.
            # The supervisor arms, and leaves STALE, only on fresh agent commands; it gates
            # whatever we send, so a zero request is always safe.
            # The start-up's backlog goes unanswered: the supervisor arms on a fresh answer.
            if not self._backlog.skip((self.get_clock().now().nanoseconds - sample.stamp_ns) * 1e-9):
                self._publish_command(sample, 0.0, 0)

    # ---- episodes --------------------------------------------------------------------
    def _start(self, sample: JoinedTick) -> None:
        if self._recorder_gate is not None:
            self._recorder_gate.episode_started()
        index = self.next_episode_index
        trajectory, seed = self.choose_trajectory(index)
        self.episode = EpisodeData(index, trajectory, seed, 0, time.monotonic(), sample.stamp_ns)
        if self.base is not None:
            self.base.reset()
        self.on_episode_start(self.episode)
        self.metrics.reset()
        self._event(EpisodeEvent.EVENT_START, index, stamp_ns=sample.stamp_ns)

    def hold_start(self) -> bool:
        """Whether the next episode must wait (subclasses: the trainer's learner is behind)."""
        return False

    def _recorder_subscribed(self) -> bool:
        """wait_for_recorder: whether the recorder reads RECORDED_FROM_THE_START (looked up until it does)."""
        if not self._recorder_seen:
            self._recorder_seen = all(any(i.node_name == RECORDER_NODE for i in self.get_subscriptions_info_by_topic(t))
                                      for t in RECORDED_FROM_THE_START)
            if self._recorder_seen:
                self.get_logger().info("the recorder subscribes: episodes may start")
        return self._recorder_seen

    def _act(self, sample: JoinedTick) -> None:
        episode = self.episode
        assert episode is not None
        desired_n = float(episode.trajectory.force_n(episode.stand_time_s(sample.stamp_ns)))
        obs = self._observe(episode, sample, desired_n)
        if episode.last_step is not None and sample.is_finite():
            # Step t is scored on tick t+1: the first measurement its action can have changed.
            reward = self.metrics.add(desired_n, sample.force_n)
            self._complete(episode, episode.last_step, obs, reward)
        if not sample.is_finite():
            self.get_logger().error("non-finite sensor sample: commanding zero", throttle_duration_sec=1.0)
            requested, extra, version = 0.0, None, episode.policy_version
        else:
            requested, extra, version = self.compute_command(obs)
        episode.policy_version = version
        episode.last_step = StepRecord(sample, desired_n, requested, obs, extra)
        episode.step_count += 1
        self._publish_command(sample, requested, version)
        desired = ForceStamped(llc_seq=sample.llc_seq, force_n=desired_n)
        desired.header.stamp.sec, desired.header.stamp.nanosec = divmod(sample.stamp_ns, 1_000_000_000)
        self.desired_pub.publish(desired)

    def _observe(self, episode: EpisodeData, sample: JoinedTick, desired_n: float) -> list[float]:
        """The tick's observation: q, q_dot, q_ddot, F, F_d, and with a residual the base's command for it
        (the base first learns what reached the motor of its last command: its anti-windup)."""
        obs = [sample.q_rad, sample.q_dot_rad_s, sample.q_ddot_rad_s2, sample.force_n, desired_n]
        if self.base is not None:
            last = episode.last_step
            if last is not None:
                # Known once the supervisor's answer for that tick is in (usually before the next tick;
                # a later one leaves that tick without anti-windup).
                applied_a, _ = episode.applied_for(last)
                self.base.applied(applied_a, float(getattr(last.extra, "current_a", 0.0)))
            obs.append(self.base.step(desired_n, sample.force_n))
        return obs

    def _complete(self, episode: EpisodeData, step: StepRecord, next_obs: list[float] | None,
                  reward: float | None) -> None:
        """Step ``step`` is complete: counted, handed to ``on_transition``, and what reached the motor for it
        and before it forgotten (the dict stays a few entries long)."""
        if episode.overridden(step):
            episode.overridden_steps += 1
        self.on_transition(episode, step, next_obs, reward)
        seq = step.sample.llc_seq
        for old in [k for k in episode.applied if k <= seq]:
            del episode.applied[old]

    def _publish_command(self, sample: JoinedTick, current_a: float, version: int) -> None:
        msg = CurrentCommand(llc_seq=sample.llc_seq, source=self.source, current_a=float(current_a),
                             requested_a=float(current_a), limit=CurrentCommand.LIMIT_NONE, motor_enable=True,
                             llc_rearm=False, policy_version=version)
        now = self.get_clock().now()
        msg.header.stamp = now.to_msg()
        self.cmd_pub.publish(msg)
        self._answered_seq = sample.llc_seq
        self.deadline.add((now.nanoseconds - sample.stamp_ns) / 1e9)

    def sign_off(self, ack_timeout_s: float = SIGN_OFF_ACK_S) -> bool:
        """Tell the supervisor this agent stops (``sea_common.sign_off``). Called first on the way out,
        before the slow part of ``shutdown`` (the learner's last update, the checkpoint), while nothing
        answers the ticks any more; returns whether the supervisor's reader acknowledged it."""
        return sign_off(self, self.cmd_pub, self._answered_seq, self.source, ack_timeout_s)

    def on_diagnostics_timer(self) -> None:
        status = deadline_status(f"{self.get_name()}: control loop", self.deadline.report(), self.deadline.deadline_s)
        array = DiagnosticArray(status=[status, *self.extra_diagnostics()])
        array.header.stamp = self.get_clock().now().to_msg()
        if self.context.ok():
            self.diag_pub.publish(array)

    def extra_diagnostics(self) -> list[Any]:
        """Further /diagnostics entries of the subclass, sent with the loop's (the trainer's progress)."""
        return []

    def _finish(self, outcome: Outcome, final: JoinedTick | None, reason: str,
                end_stamp_ns: int | None = None) -> None:
        episode = self.episode
        if episode is None:
            return
        self.episode = None
        episode.outcome = outcome
        episode.end_reason = outcome.value if outcome is not Outcome.ABORTED else f"aborted: {reason}"
        if outcome is Outcome.TERMINATED:
            episode.end_reason = f"terminated: {reason}"
        last = episode.last_step
        if final is not None and final.is_finite() and last is not None:
            episode.final_sample = final
            episode.final_desired_n = float(episode.trajectory.force_n(episode.stand_time_s(final.stamp_ns)))
            reward = self.metrics.add(episode.final_desired_n, final.force_n)
            next_obs = self._observe(episode, final, episode.final_desired_n)
            self._complete(episode, last, next_obs, reward)
        elif last is not None:
            self._complete(episode, last, None, None)
        if outcome is not Outcome.TRUNCATED:
            episode.safety_events += 1  # the take-over that ended it
        m = self.metrics.result()
        kind = EpisodeEvent.EVENT_ABORT if outcome is Outcome.ABORTED else EpisodeEvent.EVENT_END
        summary = self._event(
            kind, episode.index, end_reason=episode.end_reason, used=outcome is not Outcome.ABORTED,
            steps=episode.step_count, episode_reward=m.reward_sum, mae_n=m.mae_n,
            max_overshoot_pct=m.max_overshoot_pct, safety_events=episode.safety_events,
            overridden_steps=episode.overridden_steps,
            wall_time_s=time.monotonic() - episode.started_wall_s,
            sim_time_s=((final.stamp_ns if final else last.sample.stamp_ns if last is not None
                         else episode.started_stamp_ns) - episode.started_stamp_ns) / 1e9,
            episode=episode, stamp_ns=final.stamp_ns if final is not None else end_stamp_ns)
        if outcome is not Outcome.ABORTED:
            self.next_episode_index += 1
        self.on_episode_end(episode, summary)

    def _event(self, kind: int, index: int, end_reason: str = "", used: bool = False,
               episode: EpisodeData | None = None, stamp_ns: int | None = None, **fields: float) -> EpisodeEvent:
        ep = episode or self.episode
        msg = EpisodeEvent(run_id=self.run_id, episode=index, event=kind, end_reason=end_reason,
                           used_for_learning=used)
        if ep is not None:
            msg.trajectory = ep.trajectory.label
            msg.frequency_hz = float(ep.trajectory.start_frequency_hz)
            msg.seed = ep.seed
            msg.policy_version = ep.policy_version
        for key, value in fields.items():
            setattr(msg, key, type(getattr(msg, key))(value))
        if stamp_ns:  # the tick it belongs to: the recorder splits bags by stamps
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        else:
            msg.header.stamp = self.get_clock().now().to_msg()
        # After Ctrl-C the context is gone while shutdown still finishes the run (the learner's
        # last updates, the checkpoint): those events go to the run's CSVs, not to a dead topic.
        if self.context.ok():
            self.event_pub.publish(msg)
        return msg


def run_control_node(factory: Callable[[], ControlLoopNode], argv: list[str], name: str, realtime: bool) -> int:
    """``sea_common.node_main.run_node`` for the trainer, evaluate and pid: returns the exit status.

    ``argv`` is the process's command line: config/agent.yaml is its parameter file unless it names
    one, and the node runs on simulated time when /clock is published (unless ``realtime``).
    Anything that fails while the node is being built is a set-up error (a bad parameter, a missing
    checkpoint, an unusable run folder): one line naming the cause, exit status 2. On the way out
    ``shutdown()`` saves what it can (the learner's last updates, the checkpoint, the trace files), after
    the node signed off (``sign_off``): Ctrl-C leaves the ROS context up for it (``SigintStop``).
    """
    ros_args = list(argv)
    if "--params-file" not in ros_args:
        ros_args = [*ros_args, "--ros-args", "--params-file", str(config_file("agent.yaml"))]
    try:
        if not realtime and wait_for_sim_clock(ros_args):
            ros_args = [*ros_args, "--ros-args", "-p", "use_sim_time:=true"]
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    def close(node: ControlLoopNode) -> None:
        try:
            node.sign_off()
        finally:
            node.shutdown()

    return run_node(factory, ros_args, name=name, setup_errors=(Exception,), close=close, sigint_keeps_context=True)
