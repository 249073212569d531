"""sea_agent.ppo.learner: the PPO update of complete episodes, in-process and in the learner process."""

import os
import signal
import time

import pytest
import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.learner import AsyncLearner, Learner, LearnerDied, LearnerError
from sea_agent.ppo.policy import FastPolicy
from sea_agent.ppo.schedule import LrSchedule
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode
from sea_sim.plant import PlantParams


def small_cfg(**ppo) -> AgentConfig:
    """The paper's algorithm on small nets and short episodes: fast enough for unit tests."""
    return AgentConfig().replace(formulation={"episode_seconds": 2.0, "seed": 3},
                                 ppo={"hidden_units": 32, "num_epochs": 3, "minibatch_size": 64, **ppo})


def episode(cfg: AgentConfig, learner: Learner | None = None, seed: int = 0):
    core = SeaEnvCore(cfg, EnvConfig(plant=PlantParams(), seed=seed))
    weights = learner.policy_weights() if learner is not None else None
    policy = FastPolicy(cfg, weights, seed=seed)
    return run_episode(core, policy, EpisodeBuffer(cfg.formulation.steps_per_episode)).batch


def params(learner: Learner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in learner.params]


def same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_update_trains_and_counts():
    cfg = small_cfg()
    learner = Learner(cfg)
    batch = episode(cfg, learner)
    before = params(learner)
    m = learner.update(batch)
    assert not same(before, params(learner))
    assert (m.policy_version, m.episodes_seen, learner.version, learner.episodes_seen) == (1, 1, 1, 1)
    assert m.steps == 200 and m.grad_steps == 3 * 4  # 3 epochs x ceil(200 / 64) minibatches
    assert m.lr == 5e-5 and m.kl_coeff_used == 0.2
    for name in ("loss_policy", "loss_value", "loss_kl", "entropy", "kl", "approx_kl", "clip_fraction",
                 "explained_variance", "mean_reward"):
        assert torch.isfinite(torch.tensor(getattr(m, name))), name
    # RLlib's rule on this update's mean KL.
    expected = 0.2 * (1.5 if m.kl > 0.02 else 0.5 if m.kl < 0.005 else 1.0)
    assert m.kl_coeff == pytest.approx(expected) and learner.kl_coeff == pytest.approx(expected)
    assert learner.models.obs_norm.count.item() == 200  # the episode folded in after the update
    assert m.policy_lag == 0


def test_lr_follows_the_schedule_over_episodes():
    cfg = small_cfg(num_epochs=1)
    learner = Learner(cfg)
    batch = episode(cfg)
    learner.update(batch, episodes=640)
    m = learner.update(batch)
    assert m.lr == pytest.approx(LrSchedule.from_config(cfg.ppo)(640))
    assert learner.lr == pytest.approx(LrSchedule.from_config(cfg.ppo)(641))
    for group in learner.optimizer.param_groups:
        assert group["lr"] == pytest.approx(m.lr)


def test_override_choice_mask_versus_keep():
    """'mask': an overridden step's sampled action cannot move the policy; 'keep': it does."""
    results = {}
    for handling in ("mask", "keep"):
        cfg = small_cfg(override_handling=handling)
        batch = episode(cfg)
        batch["overridden"][::3] = True
        weights = []
        for garbage in (0.0, 3.0):
            b = batch.clone()
            b["action"][::3] = garbage  # what the policy sampled there, ignored by safety
            learner = Learner(cfg)
            m = learner.update(b)
            weights.append(params(learner))
        results[handling] = same(*weights)
        if handling == "mask":
            assert m.learn_steps == 200 - len(range(0, 200, 3))
    assert results == {"mask": True, "keep": False}


def test_truncation_bootstraps_and_termination_does_not():
    cfg = small_cfg()
    learner = Learner(cfg)
    batch = episode(cfg)
    with torch.no_grad():
        v_next = learner.models.critic(batch["next"].select("observation").clone())["state_value"][-1]
    r = batch["next", "reward"][-1]
    truncated = batch.clone()
    learner.gae(truncated)
    torch.testing.assert_close(truncated["value_target"][-1], r + cfg.ppo.gamma * v_next)
    terminated = batch.clone()
    terminated["next", "terminated"][-1] = True
    terminated["next", "truncated"][-1] = False
    learner.gae(terminated)
    torch.testing.assert_close(terminated["value_target"][-1], r)


def test_bad_batches_are_refused_and_leave_the_learner_as_it_was():
    cfg = small_cfg()
    learner = Learner(cfg)
    batch = episode(cfg)
    before = params(learner)
    nan = batch.clone()
    nan["observation"][5, 3] = float("nan")
    with pytest.raises(LearnerError, match="non-finite"):
        learner.update(nan)
    with pytest.raises(LearnerError, match="lacks"):
        learner.update(batch.exclude("sample_log_prob"))
    with pytest.raises(LearnerError, match="finished episode"):
        learner.update(batch[:-1])
    blow_up = batch.clone()
    blow_up["sample_log_prob"][:] = -1e30  # ratio exp(1e30): the loss is not finite
    with pytest.raises(LearnerError, match="non-finite loss"):
        learner.update(blow_up)
    assert same(before, params(learner)) and learner.version == 0 and learner.episodes_seen == 0
    assert learner.models.obs_norm.count.item() == 0
    learner.update(batch)  # and it still learns afterwards
    assert learner.version == 1


def test_weights_only_load_starts_counters_afresh():
    cfg = small_cfg()
    trained = Learner(cfg)
    trained.update(episode(cfg, trained))
    trained.update(episode(cfg, trained, seed=1))
    fresh = Learner(cfg)
    fresh.load_state_dict(trained.state_dict(), weights_only=True)
    assert same(params(fresh), params(trained))
    assert torch.equal(fresh.models.obs_norm.loc, trained.models.obs_norm.loc)
    assert (fresh.version, fresh.episodes_seen, fresh.kl_coeff) == (0, 0, 0.2)
    assert fresh.optimizer.state_dict()["state"] == {}
    full = Learner(cfg)
    full.load_state_dict(trained.state_dict())
    assert (full.version, full.episodes_seen, full.kl_coeff) == (2, 2, trained.kl_coeff)


def test_state_of_another_network_shape_is_refused():
    state = Learner(small_cfg()).state_dict()
    with pytest.raises(LearnerError, match="do not fit"):
        Learner(small_cfg(hidden_units=16)).load_state_dict(state)


def test_async_learner_equals_the_in_process_update_and_survives_a_bad_request():
    cfg = small_cfg()
    batch = episode(cfg)
    sync = Learner(cfg)
    m_sync = sync.update(batch)
    with AsyncLearner(cfg) as learner:
        assert learner.poll() is None  # nothing in flight
        assert learner.initial_weights.version == 0
        learner.submit(batch)
        with pytest.raises(LearnerError, match="in flight"):
            learner.submit(batch)
        result = learner.wait(timeout_s=120)
        assert result.weights.version == 1
        ours = sync.policy_weights().state_dict
        assert all(torch.equal(result.weights.state_dict[k], ours[k]) for k in ours), "bit for bit"
        assert result.metrics.loss_policy == m_sync.loss_policy and result.metrics.kl == m_sync.kl
        # An exception inside the learner comes back with its traceback; the learner keeps serving.
        learner.submit(batch.exclude("sample_log_prob"))
        with pytest.raises(LearnerError, match="lacks"):
            learner.wait(timeout_s=60)
        assert learner.alive()
        state = learner.state_dict(timeout_s=60)
        assert state["version"] == 1 and state["episodes_seen"] == 1
        learner.submit(batch)
        deadline = time.monotonic() + 120
        while (res := learner.poll()) is None:
            assert time.monotonic() < deadline, "poll never delivered"
            time.sleep(0.05)
        assert res.weights.version == 2
        # A state asked for without waiting comes after the update submitted before it, and other
        # replies (the update's) are not taken for it.
        learner.submit(batch)
        seq = learner.request_state()
        deadline = time.monotonic() + 120
        while (asked := learner.poll_state(seq)) is None:
            assert time.monotonic() < deadline, "poll_state never delivered"
            time.sleep(0.05)
        assert asked["version"] == 3 and asked["episodes_seen"] == 3
        assert learner.poll().weights.version == 3  # the update's reply waited in the stash


def test_the_learner_process_writes_checkpoints_after_the_updates_asked_before(tmp_path):
    cfg = small_cfg()
    batch = episode(cfg)
    rng = torch.Generator().manual_seed(5).get_state()
    fields = {"next_episode": 4, "completed": 3, "policy_rng": rng, "run_id": "r1",
              "extra": {"training_s": 12.5, "queued_batches": [batch]}}
    with AsyncLearner(cfg) as learner:
        learner.submit(batch)
        seq = learner.request_checkpoint(tmp_path / "checkpoints", fields)  # without waiting
        deadline = time.monotonic() + 120
        while (path := learner.poll_checkpoint(seq)) is None:
            assert time.monotonic() < deadline, "poll_checkpoint never delivered"
            time.sleep(0.05)
        assert learner.poll().weights.version == 1  # the update's reply waited in the stash
        state = ckpt.load(path)
        assert path == tmp_path / "checkpoints" / ckpt.checkpoint_name(3)
        # The learner's state after the update submitted before, and the trainer's fields as given.
        assert state.policy_version == 1 and state.episodes_seen == 1
        assert (state.next_episode, state.completed, state.run_id) == (4, 3, "r1")
        assert torch.equal(state.policy_rng, rng) and state.extra["training_s"] == 12.5
        assert torch.equal(state.extra["queued_batches"][0]["observation"], batch["observation"])
        # A folder that cannot be written: one line saying which file, and the learner serves on.
        blocked = tmp_path / "file"
        blocked.write_text("not a folder")
        with pytest.raises(LearnerError, match="cannot write checkpoint"):
            learner.checkpoint(blocked / "sub", fields, timeout_s=60)
        assert learner.alive()
        assert learner.checkpoint(tmp_path / "again", fields, timeout_s=60).is_file()


def test_a_killed_learner_is_reported_not_waited_for():
    cfg = small_cfg(num_epochs=200)  # a long update, so the kill lands while it runs
    batch = episode(cfg)
    learner = AsyncLearner(cfg)
    try:
        learner.submit(batch)
        # At once: the fused update of this batch can end within half a second on an idle machine.
        os.kill(learner.pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(LearnerDied, match="signal 9"):
            learner.wait(timeout_s=300)
        assert time.monotonic() - t0 < 30
        with pytest.raises(LearnerDied):
            learner.submit(batch)
        with pytest.raises(LearnerDied):
            learner.state_dict(timeout_s=5)
        with pytest.raises(LearnerDied):
            learner.request_state()
        with pytest.raises(LearnerDied):
            learner.request_checkpoint("unused", {})
    finally:
        learner.close()


ORPHAN_SCRIPT = """
import sys, time
from sea_agent.config import AgentConfig
from sea_agent.ppo.learner import AsyncLearner

if __name__ == "__main__":
    learner = AsyncLearner(AgentConfig().replace(ppo={"hidden_units": 16}))
    with open(sys.argv[1] + ".tmp", "w") as f:
        f.write(str(learner.pid))
    import os
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
    time.sleep(600)
"""


def test_the_learner_process_does_not_outlive_a_killed_trainer(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "trainer_stand_in.py"
    script.write_text(ORPHAN_SCRIPT)
    pid_file = tmp_path / "learner.pid"
    # No pipes: the orphaned learner would inherit them; the pid comes through a file, with a deadline.
    proc = subprocess.Popen([sys.executable, str(script), str(pid_file)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while not pid_file.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"the trainer stand-in did not start its learner (exit {proc.poll()})")
            time.sleep(0.1)
        child = int(pid_file.read_text())
        os.kill(proc.pid, signal.SIGKILL)  # no close(), no atexit: the learner is orphaned
        proc.wait(timeout=30)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail("the orphaned learner process was still running 60 s after its trainer died")
    finally:
        if proc.poll() is None:
            proc.kill()
