"""sea_agent.ppo.checkpoint: save -> load reproduces actions and updates bit for bit; atomic, checked files."""

import numpy as np
import pytest
import torch

from sea_agent.config import AgentConfig
from sea_agent.ppo import checkpoint as ckpt
from sea_agent.ppo.buffer import EpisodeBuffer
from sea_agent.ppo.learner import Learner
from sea_agent.ppo.policy import FastPolicy
from sea_agent.sim.env import EnvConfig, SeaEnvCore
from sea_agent.sim.inprocess import run_episode
from sea_sim.plant import PlantParams

CFG = AgentConfig().replace(formulation={"episode_seconds": 2.0, "seed": 1},
                            ppo={"hidden_units": 32, "num_epochs": 2, "minibatch_size": 64})


def batch_for(policy: FastPolicy, seed: int):
    core = SeaEnvCore(CFG, EnvConfig(plant=PlantParams(), seed=seed))
    return run_episode(core, policy, EpisodeBuffer(200)).batch


def trained():
    learner = Learner(CFG)
    policy = FastPolicy(CFG, learner.policy_weights())
    for seed in (0, 1):
        learner.update(batch_for(policy, seed))
        policy.load(learner.policy_weights())
    return learner, policy


def test_resume_reproduces_actions_and_updates_bit_for_bit(tmp_path):
    learner, policy = trained()
    path = ckpt.save(tmp_path / "checkpoints", ckpt.TrainerState(
        learner=learner.state_dict(), policy_rng=policy.rng_state(), next_episode=7, completed=2, run_id="run-a",
        config={"ppo.gamma": 0.99}, extra={"aborted": 1}))
    assert path.name == "ckpt_000002.pt"

    state = ckpt.load(path)
    assert (state.next_episode, state.completed, state.run_id, state.extra) == (7, 2, "run-a", {"aborted": 1})
    assert (state.policy_version, state.episodes_seen) == (2, 2)
    learner2 = Learner(CFG, seed=99)  # a different init: everything must come from the file
    learner2.load_state_dict(state.learner)
    policy2 = FastPolicy(CFG, seed=42)
    policy2.load(learner2.policy_weights())
    policy2.set_rng_state(state.policy_rng)

    rng = np.random.default_rng(0)
    for _ in range(200):
        obs = rng.normal(size=5) * [0.1, 0.5, 5, 60, 50]
        a, b = policy.act(obs), policy2.act(obs)
        assert a == b, "the same action, log-prob, loc and scale, bit for bit"
    for det in (True, False):
        assert policy.act([0.1, 0, 0, 10, 20], deterministic=det) == policy2.act([0.1, 0, 0, 10, 20],
                                                                                deterministic=det)
    # The next update continues exactly: optimiser moments, schedule position, KL coefficient, shuffle RNG.
    batch = batch_for(policy, seed=5)
    m1, m2 = learner.update(batch), learner2.update(batch)
    assert m1.lr == m2.lr and m1.kl_coeff == m2.kl_coeff
    for p, q in zip(learner.params, learner2.params, strict=True):
        assert torch.equal(p, q)


def test_init_from_takes_weights_only(tmp_path):
    learner, _ = trained()
    path = ckpt.save(tmp_path, ckpt.TrainerState(learner=learner.state_dict(), completed=2))
    fresh = Learner(CFG, seed=5)
    fresh.load_state_dict(ckpt.load(path).learner, weights_only=True)
    assert (fresh.version, fresh.episodes_seen, fresh.kl_coeff) == (0, 0, CFG.ppo.kl_coeff_init)
    obs = [0.05, 0.1, 1.0, 20.0, 30.0]
    a = FastPolicy(CFG, learner.policy_weights()).act(obs, deterministic=True)
    b = FastPolicy(CFG, fresh.policy_weights()).act(obs, deterministic=True)
    assert (a.loc, a.scale) == (b.loc, b.scale)
    weights = ckpt.policy_weights(ckpt.load(path))
    assert weights.version == 2
    assert FastPolicy(CFG, weights).act(obs, deterministic=True).loc == a.loc


def test_write_is_atomic(tmp_path, monkeypatch):
    learner, _ = trained()
    good = ckpt.save(tmp_path, ckpt.TrainerState(learner=learner.state_dict(), completed=3))
    original = good.read_bytes()

    def crash(obj, fh):
        fh.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(ckpt.CheckpointError, match="disk full"):
        ckpt.save(tmp_path, ckpt.TrainerState(learner=learner.state_dict(), completed=3))
    assert good.read_bytes() == original, "the old checkpoint is untouched"
    assert not list(tmp_path.glob("*.tmp")), "no temporary file left behind"
    monkeypatch.undo()
    assert ckpt.load(good).completed == 3


def test_bad_files_are_refused_with_the_reason(tmp_path):
    learner, _ = trained()
    good = ckpt.save(tmp_path, ckpt.TrainerState(learner=learner.state_dict(), completed=1))
    truncated = tmp_path / "ckpt_000009.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(ckpt.CheckpointError, match="cannot read"):
        ckpt.load(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(ckpt.CheckpointError, match="not a sea_agent checkpoint"):
        ckpt.load(foreign)
    newer = tmp_path / "newer.pt"
    payload = torch.load(good, weights_only=False)
    payload["format"] = 99
    torch.save(payload, newer)
    with pytest.raises(ckpt.CheckpointError, match="format 99"):
        ckpt.load(newer)
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint file"):
        ckpt.load(tmp_path / "missing.pt")


def test_resolve_run_folders_and_keep_last(tmp_path):
    learner, _ = trained()
    run = tmp_path / "runs" / "r1"
    folder = run / "checkpoints"
    for completed in (10, 2, 30):
        ckpt.save(folder, ckpt.TrainerState(learner=learner.state_dict(), completed=completed))
    assert ckpt.resolve(run).name == "ckpt_000030.pt"
    assert ckpt.resolve(folder).name == "ckpt_000030.pt"
    assert ckpt.resolve(folder / "ckpt_000002.pt").name == "ckpt_000002.pt"
    assert ckpt.run_folder_of(folder / "ckpt_000002.pt") == run
    assert ckpt.run_folder_of(run) == run and ckpt.run_folder_of(folder) == run
    ckpt.save(folder, ckpt.TrainerState(learner=learner.state_dict(), completed=31), keep_last=2)
    assert [p.name for p in ckpt.list_checkpoints(folder)] == ["ckpt_000030.pt", "ckpt_000031.pt"]
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint"):
        ckpt.resolve(tmp_path / "runs")
    with pytest.raises(ckpt.CheckpointError, match="no such"):
        ckpt.resolve(tmp_path / "nowhere")
