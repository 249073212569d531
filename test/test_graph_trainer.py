"""The trainer against the real stand (sea_sim + sea_driver + sea_safety) in simulated time.

Short episodes; learns between them; survives a remote shutoff and re-arm in the middle of the run
without a restart; `--resume` continues from the checkpoint; `--residual` fine-tunes a pretrained run.
"""

from __future__ import annotations

import csv
import math
import threading
from pathlib import Path

import pytest
import torch
import yaml

from sea_msgs.msg import EpisodeEvent, SafetyStatus
from sea_msgs.srv import Rearm

pytestmark = pytest.mark.graph
CONFIG = Path(__file__).resolve().parent.parent / "config"
EPISODE_S = 2.0


def free_udp_ports(n: int) -> list[int]:
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def start_stand(launch, state_loss_prob: float = 0.0):
    # Ports of our own: another stand (a user's, a concurrent test) may hold the default ones.
    llc_port, driver_port = free_udp_ports(2)
    sim = launch("sea_sim", "sim", params_file=CONFIG / "sim.yaml",
                 params={"clock_mode": "lockstep", "use_sim_time": True, "port": llc_port,
                         "driver_port": driver_port, "command_loss_prob": 0.0, "state_loss_prob": state_loss_prob,
                         "lockstep_timeout_s": 0.05})
    driver = launch("sea_driver", "driver", params_file=CONFIG / "driver.yaml",
                    params={"use_sim_time": True, "llc_port": llc_port, "local_port": driver_port})
    safety = launch("sea_safety", "supervisor", params_file=CONFIG / "safety.yaml", params={"use_sim_time": True})
    return sim, driver, safety


class EventLog:
    def __init__(self, node) -> None:
        from sea_common.qos import EVENT_QOS, STATUS_QOS

        self.events: list[EpisodeEvent] = []
        self.status: SafetyStatus | None = None
        self.stale_counts: list[tuple[int, int]] = []  # (events seen so far, SafetyStatus.stale_count)
        self.lock = threading.Lock()
        node.create_subscription(EpisodeEvent, "/agent/episode", self._on_event, EVENT_QOS)
        node.create_subscription(SafetyStatus, "/safety/status", self._on_status, STATUS_QOS)

    def _on_event(self, msg: EpisodeEvent) -> None:
        with self.lock:
            self.events.append(msg)

    def _on_status(self, msg: SafetyStatus) -> None:
        self.status = msg
        with self.lock:
            self.stale_counts.append((len(self.events), msg.stale_count))

    def of(self, kind: int) -> list[EpisodeEvent]:
        with self.lock:
            return [e for e in self.events if e.event == kind]


def signed_off(log: EventLog) -> bool:
    status = log.status
    return (status is not None and status.state == SafetyStatus.STATE_DISARMED
            and "signed off" in status.reason)


def call(node, srv_type, name, request, wait_for):
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=30), f"{name} not offered"
    future = client.call_async(request)
    wait_for(future.done, 30, f"response of {name}")
    return future.result()


def start_training(launch, ros_node, wait_for, tmp_path, episodes: int):
    """The stand and a trainer writing to tmp_path/run, waited on until its first episode ended."""
    run = tmp_path / "run"
    log = EventLog(ros_node)
    start_stand(launch)
    trainer = launch("sea_agent", "trainer", "--episodes", str(episodes), "--episode-seconds", str(EPISODE_S),
                     "--run-dir", str(run))
    wait_for(lambda: log.of(EpisodeEvent.EVENT_END), 180, f"the first episode's end\n{trainer.output()[-3000:]}")
    return run, log, trainer


def test_trainer_learns_survives_shutoff_and_resumes(launch, ros_node, wait_for, tmp_path) -> None:
    from std_srvs.srv import Trigger

    run, log, trainer = start_training(launch, ros_node, wait_for, tmp_path, episodes=3)
    steps = round(EPISODE_S * 100)
    wait_for(lambda: any(e.episode == 1 for e in log.of(EpisodeEvent.EVENT_START)), 60, "episode 1 start")
    # ---- remote shutoff in the middle of an episode, then re-arm ----------------------------
    assert call(ros_node, Trigger, "/remote_shutoff", Trigger.Request(), wait_for).success
    wait_for(lambda: log.status is not None and log.status.state == SafetyStatus.STATE_SHUTOFF, 30, "SHUTOFF")
    aborted = wait_for(lambda: log.of(EpisodeEvent.EVENT_ABORT), 30, "the interrupted episode's ABORT")
    assert aborted[0].episode == 1 and not aborted[0].used_for_learning
    refused = call(ros_node, Rearm, "/safety/rearm", Rearm.Request(area_clear=True, encoder_recalibrated=False),
                   wait_for)
    assert not refused.success, "re-arm after a shutoff must require the encoder recalibration"
    rearmed = call(ros_node, Rearm, "/safety/rearm", Rearm.Request(area_clear=True, encoder_recalibrated=True,
                                                                   operator_note="test"), wait_for)
    assert rearmed.success, rearmed.message
    wait_for(lambda: log.of(EpisodeEvent.EVENT_RESUME), 60, "RESUME after re-arm")

    # ---- the run finishes by itself: 3 learned episodes, updates, a checkpoint ----------------
    wait_for(lambda: not trainer.alive(), 240, f"the trainer to finish\n{trainer.output()[-3000:]}")
    assert trainer.proc.returncode == 0, trainer.output()[-3000:]
    ends = log.of(EpisodeEvent.EVENT_END)
    assert [e.episode for e in ends] == [0, 1, 2]  # the aborted index is run again
    for e in ends:
        assert e.steps == steps, "every tick of the episode was answered"
        assert e.used_for_learning and e.end_reason == "truncated"
        assert e.sim_time_s == pytest.approx(EPISODE_S, abs=0.05)
    updates = log.of(EpisodeEvent.EVENT_UPDATE)
    assert [u.episode for u in updates] == [0, 1, 2], "each learned episode's batch was updated on"
    assert all(u.lr > 0 and u.entropy == u.entropy and u.approx_kl >= 0 for u in updates)
    assert [e.policy_version for e in ends] == sorted(e.policy_version for e in ends), "versions only grow"
    rows = list(csv.DictReader((run / "episodes.csv").open()))
    assert [r["used_for_learning"] for r in rows] == ["True", "False", "True", "True"]
    checkpoints = sorted((run / "checkpoints").glob("ckpt_*.pt"))
    assert checkpoints and checkpoints[-1].name == "ckpt_000003.pt"

    # ---- --resume continues the same run from its checkpoint -----------------------------------
    n_before = len(log.events)
    resumed = launch("sea_agent", "trainer", "--resume", str(run), "--episodes", "4", "--episode-seconds",
                     str(EPISODE_S), name="trainer-resumed")
    wait_for(lambda: not resumed.alive(), 240, f"the resumed trainer to finish\n{resumed.output()[-3000:]}")
    assert resumed.proc.returncode == 0, resumed.output()[-3000:]
    with log.lock:
        new = log.events[n_before:]
    starts = [e for e in new if e.event == EpisodeEvent.EVENT_START]
    assert starts and starts[0].episode == 3, f"resume must continue at episode 3, started {starts}"
    assert starts[0].policy_version == 3, "resumed with the weights of the three updates"
    assert (run / "checkpoints" / "ckpt_000004.pt").is_file()


def test_ctrl_c_with_an_update_in_flight_learns_it_and_checkpoints(launch, ros_node, wait_for, tmp_path) -> None:
    # SIGINT right after an episode ends: its update is still running in the learner when rclpy's
    # context goes away; shutdown must finish it and write the checkpoint, and exit 0.
    import signal

    run, log, trainer = start_training(launch, ros_node, wait_for, tmp_path, episodes=50)
    stale_before = log.status.stale_count if log.status is not None else 0
    trainer.send(signal.SIGINT)
    # Signed off first (the context stays up after Ctrl-C), then the update and the checkpoint.
    wait_for(lambda: signed_off(log), 30, f"the supervisor to report the sign-off, now {log.status}")
    assert trainer.proc.wait(120) == 0, trainer.output()[-3000:]
    assert log.status is not None and log.status.stale_count == stale_before, log.status
    assert "Traceback" not in trainer.output(), trainer.output()[-3000:]
    checkpoints = sorted((run / "checkpoints").glob("ckpt_*.pt"))
    assert checkpoints, trainer.output()[-3000:]
    with (run / "updates.csv").open() as f:
        assert len(list(csv.DictReader(f))) >= 1  # the in-flight update was learned, not dropped


def test_episode_boundaries_with_weight_swaps_and_checkpoints_leave_no_tick_unanswered(
        launch, ros_node, wait_for, tmp_path) -> None:
    # Every boundary swaps in new weights and is due a checkpoint (checkpoint_every 1) while the
    # learner is busy with the episode just ended: nothing of it may stall the 100 Hz thread. In
    # lockstep a stall of more than lockstep_timeout_s (0.25 s wall) lets simulated time go on
    # unanswered, and the supervisor goes STALE after 30 ms of it.
    run = tmp_path / "run"
    log = EventLog(ros_node)
    start_stand(launch)
    trainer = launch("sea_agent", "trainer", "--episodes", "3", "--episode-seconds", str(EPISODE_S),
                     "--run-dir", str(run), "--ros-args", "-p", "checkpoint_every:=1")
    wait_for(lambda: not trainer.alive(), 240, f"the trainer to finish\n{trainer.output()[-3000:]}")
    assert trainer.proc.returncode == 0, trainer.output()[-3000:]
    ends = log.of(EpisodeEvent.EVENT_END)
    assert [e.episode for e in ends] == [0, 1, 2]
    # Episode 1 starts with ep 0's update running; episode 2 waits for it (at most one finished
    # episode waits for the learner) and starts on its weights.
    assert [e.policy_version for e in ends] == [0, 0, 1], "new weights at the boundary they are ready for"
    assert all(e.steps == round(EPISODE_S * 100) for e in ends)
    # The trainer signed off on its way out: DISARMED, and its silence after that is no STALE either.
    wait_for(lambda: signed_off(log), 30, f"the supervisor to report the sign-off, now {log.status}")
    with log.lock:
        counts = [n for _seen, n in log.stale_counts]
    assert counts and max(counts) == 0, f"STALE while training or after: {log.status}"
    assert not log.of(EpisodeEvent.EVENT_ABORT) and not log.of(EpisodeEvent.EVENT_PAUSE)
    # Each checkpoint waits until the learner has taken every finished episode: the last holds all 3.
    assert sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1].name == "ckpt_000003.pt"


def test_desired_force_follows_the_stands_clock_when_state_datagrams_are_lost(launch, ros_node, wait_for,
                                                                              tmp_path) -> None:
    """F_d(t) with t on the stand's clock: each /agent/desired_force equals F_d at its tick's ground-truth
    time into the episode, across lost state datagrams (step counting shifts it 10 ms at each loss)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from sea_msgs.msg import ForceStamped, PlantTruth
    from sea_task.trajectory import trajectory_from_label

    def stamp_ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    desired: list[ForceStamped] = []
    truth: list[PlantTruth] = []
    log = EventLog(ros_node)
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)
    ros_node.create_subscription(ForceStamped, "/agent/desired_force", desired.append, deep)
    ros_node.create_subscription(PlantTruth, "/sea_sim/ground_truth", truth.append, deep)
    start_stand(launch, state_loss_prob=0.05)
    pid = launch("sea_agent", "pid", "--trajectory", "chirp", "--episodes", "1", "--episode-seconds", "3",
                 "--out", str(tmp_path / "pid"))
    wait_for(lambda: log.of(EpisodeEvent.EVENT_END), 180, f"the episode's end\n{pid.output()[-3000:]}")
    start = log.of(EpisodeEvent.EVENT_START)[0]
    t0_ns = stamp_ns(start)
    end_ns = stamp_ns(log.of(EpisodeEvent.EVENT_END)[0])
    wait_for(lambda: truth and stamp_ns(truth[-1]) >= end_ns, 60, "ground truth up to the episode's end")
    episode = [m for m in desired if t0_ns <= stamp_ns(m) <= end_ns]
    assert len(episode) > 250, len(episode)
    truth_ns = {stamp_ns(m) for m in truth}
    gaps = [b - a for a, b in zip(map(stamp_ns, episode), map(stamp_ns, episode[1:]), strict=False)]
    assert sum(g > 15_000_000 for g in gaps) >= 3, "no lost ticks: the test would prove nothing"
    trajectory = trajectory_from_label(start.trajectory, 3.0)
    # The tick's stamp is the stand's clock (the probe may miss a sample of either topic under load).
    assert sum(stamp_ns(m) in truth_ns for m in episode) >= 0.9 * len(episode)
    for msg in episode:
        t_s = (stamp_ns(msg) - t0_ns) / 1e9
        assert msg.force_n == pytest.approx(float(trajectory.force_n(t_s)), abs=1e-9), t_s


def test_a_residual_trainer_fine_tunes_a_pretrained_run_on_the_stand(launch, ros_node, wait_for, tmp_path,
                                                                     tiny_pretraining) -> None:
    pretrained = tiny_pretraining / "residual-s1"
    # Without --residual the pretrained residual policy does not fit: named before anything runs.
    wrong = launch("sea_agent", "trainer", "--init-from", str(pretrained), "--episodes", "1", "--realtime",
                   "--run-dir", str(tmp_path / "wrong"), name="trainer-wrong")
    wait_for(lambda: not wrong.alive(), 60, "the mismatched trainer to stop")
    assert wrong.proc.returncode == 2 and "add --residual tuned-pid" in wrong.output(), wrong.output()[-2000:]

    log = EventLog(ros_node)
    start_stand(launch)
    run = tmp_path / "run"
    trainer = launch("sea_agent", "trainer", "--residual", "tuned-pid", "--init-from", str(pretrained),
                     "--critic-warmup", "1", "--episodes", "2", "--episode-seconds", str(EPISODE_S),
                     "--run-dir", str(run))
    wait_for(lambda: not trainer.alive(), 240, f"the trainer to finish\n{trainer.output()[-3000:]}")
    assert trainer.proc.returncode == 0, trainer.output()[-3000:]
    config = yaml.safe_load((run / "config.yaml").read_text())
    params = next(iter(config["agent"].values()))["ros__parameters"] if "agent" in config else config
    flat = yaml.safe_dump(params)
    assert "residual_base: tuned-pid" in flat
    ends = log.of(EpisodeEvent.EVENT_END)
    assert [e.episode for e in ends] == [0, 1] and all(e.used_for_learning for e in ends)
    # The base tracks from the first tick: no violent start (a policy from scratch starts near 100 N here).
    assert ends[0].mae_n < 30.0 and ends[0].max_overshoot_pct < 100.0, ends[0]
    updates = list(csv.DictReader((run / "updates.csv").open()))
    assert len(updates) == 2
    assert math.isnan(float(updates[0]["kl"])) and math.isfinite(float(updates[1]["kl"])), updates
    state = torch.load(sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1], weights_only=False)
    first = next(v for k, v in state["learner"]["policy"].items() if k.endswith("weight"))
    assert first.shape[1] == 6  # q, q_dot, q_ddot, F, F_d and the base's command
    # The checkpoint carries the run's config: compare (and evaluate) build the residual policy from it.
    from sea_agent.config import AgentConfig
    from sea_lab.compare import load_policy

    _, policy, cfg = load_policy(str(run), AgentConfig())
    assert cfg.formulation.residual_base == "tuned-pid" and policy.obs_dim == 6


def test_a_residual_trainer_learns_on_the_dob_base(launch, ros_node, wait_for, tmp_path) -> None:
    log = EventLog(ros_node)
    start_stand(launch)
    run = tmp_path / "run"
    trainer = launch("sea_agent", "trainer", "--residual", "dob", "--episodes", "1", "--episode-seconds",
                     str(EPISODE_S), "--run-dir", str(run))
    wait_for(lambda: not trainer.alive(), 240, f"the trainer to finish\n{trainer.output()[-3000:]}")
    assert trainer.proc.returncode == 0, trainer.output()[-3000:]
    ends = log.of(EpisodeEvent.EVENT_END)
    learned = [e for e in ends if e.used_for_learning]  # an episode the recorder missed is run again
    assert len(learned) == 1, ends
    assert learned[0].mae_n < 30.0 and learned[0].max_overshoot_pct < 100.0, learned[0]
    from sea_agent.config import AgentConfig
    from sea_lab.compare import load_policy

    _, policy, cfg = load_policy(str(run), AgentConfig())
    assert cfg.formulation.residual_base == "dob" and policy.obs_dim == 6
