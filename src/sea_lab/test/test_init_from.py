"""Fine-tuning from a pretrained study run: weights, observation statistics, critic warm-up, lr."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from sea_agent.config import AgentConfig
from sea_agent.ppo.init_from import FineTune, FineTuneError, fine_tune_config, init_learner, read_run
from sea_agent.ppo.learner import Learner
from sea_agent.ppo.schedule import LrSchedule
from sea_agent.sim.env import EnvConfig
from sea_agent.sim.inprocess import InProcessTrainer
from sea_lab.experiment import main as experiment
from sea_sim.plant import PlantParams

SMALL = {"ppo.hidden_units": 32, "ppo.num_epochs": 2, "ppo.minibatch_size": 64, "ppo.train_batch_size": 150}


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory) -> Path:
    """A randomised two-variant study of 2 episodes of 2 s, one seed: scratch-s1 and residual-s1."""
    folder = tmp_path_factory.mktemp("pretrain")
    spec = folder / "study.yaml"
    spec.write_text(yaml.safe_dump({
        "study": "tiny-pretrain", "seeds": 1, "episodes": 2, "episode_seconds": 2.0, "progress_every": 1,
        "checkpoint_every": 1, "env": {"randomise": "stand"}, "base": SMALL,
        "variants": {"scratch": {}, "residual": {"formulation.residual_base": "tuned-pid",
                                                  "ppo.init_log_std": -1.6}}}))
    assert experiment([str(spec), "--out", str(folder / "out")]) == 0
    return folder / "out"


def stand_cfg(seed: int = 7) -> AgentConfig:
    return AgentConfig().replace(formulation={"seed": seed, "episode_seconds": 2.0})


@pytest.mark.parametrize("variant", ["scratch", "residual"])
def test_a_learner_starts_from_the_runs_weights_and_statistics(pretrained, variant):
    run = read_run(pretrained / f"{variant}-s1")
    assert run.episodes_done == 2 and run.cfg.formulation.residual == (variant == "residual")
    ft = FineTune(run.run_dir)
    cfg = fine_tune_config(stand_cfg(), run, ft)
    assert cfg.formulation.seed == 7 and cfg.ppo.hidden_units == 32
    assert cfg.formulation.residual_base == run.cfg.formulation.residual_base
    learner = Learner(cfg)
    init_learner(learner, run, ft)
    for key, value in run.learner["policy"].items():
        assert torch.equal(learner.models.policy_net.state_dict()[key], value), key
    assert torch.equal(learner.models.obs_norm.count, run.obs_norm["count"]) and float(run.obs_norm["count"]) > 0
    assert learner.version == 0 and learner.episodes_seen == 0  # a new run: fresh counters and optimiser
    assert learner.critic_warmup_left == 1


def test_restarted_statistics_keep_their_values_and_weigh_as_fewer_steps(pretrained):
    run = read_run(pretrained / "scratch-s1")
    assert float(run.obs_norm["count"]) == 400  # two 2 s episodes
    ft = FineTune(run.run_dir, obs_stats="restart", critic_warmup_updates=0, obs_weight_steps=100)
    cfg = fine_tune_config(stand_cfg(), run, ft)
    stand = PlantParams(pendulum_mass_kg=30.0, lever_arm_m=0.22)
    with InProcessTrainer(cfg, EnvConfig(plant=stand)) as trainer:
        init_learner(trainer.learner, run, ft)
        norm = trainer.learner.models.obs_norm
        assert float(norm.count) == 100 and torch.equal(norm.loc, run.obs_norm["loc"])
        assert torch.allclose(norm.m2 / 99, run.obs_norm["m2"] / 399 * (100 / 99) * (399 / 400), rtol=1e-9)
        trainer.policy.load(trainer.learner.policy_weights())
        trainer.train(1)
    assert float(norm.count) == 300  # 100 + the stand's 200 steps: the stand weighs twice the pretraining
    assert not torch.equal(norm.loc, run.obs_norm["loc"])
    kept = FineTune(run.run_dir, critic_warmup_updates=0)
    learner = Learner(cfg)
    init_learner(learner, run, kept)
    assert float(learner.models.obs_norm.count) == 400


def test_the_critic_warms_up_before_the_policy_moves(pretrained):
    run = read_run(pretrained / "residual-s1")
    ft = FineTune(run.run_dir, critic_warmup_updates=1, lr=2e-4)
    cfg = fine_tune_config(stand_cfg(), run, ft)
    assert LrSchedule.from_config(cfg.ppo)(0) == LrSchedule.from_config(cfg.ppo)(5000) == 2e-4
    with InProcessTrainer(cfg, EnvConfig(plant=PlantParams())) as trainer:
        init_learner(trainer.learner, run, ft)
        policy0 = {k: v.clone() for k, v in trainer.learner.models.policy_net.state_dict().items()}
        value0 = [p.clone() for p in trainer.learner.models.value_net.parameters()]
        trainer.policy.load(trainer.learner.policy_weights())
        (first,) = trainer.train(1)
        body = {k: v for k, v in trainer.learner.models.policy_net.state_dict().items() if "obs_norm" not in k}
        assert all(torch.equal(v, policy0[k]) for k, v in body.items())  # warm-up: the policy stays
        assert not all(torch.equal(a, b) for a, b in zip(value0, trainer.learner.models.value_net.parameters(),
                                                          strict=True))
        assert first.update is not None and first.update.kl != first.update.kl  # no KL measured
        trainer.train(1)
        body = {k: v for k, v in trainer.learner.models.policy_net.state_dict().items() if "obs_norm" not in k}
        assert not all(torch.equal(v, policy0[k]) for k, v in body.items())  # then it learns
        assert trainer.learner.critic_warmup_left == 0


def test_after_the_warm_up_adam_starts_afresh(pretrained):
    """The first policy-moving update must have Adam's start-up correction (step 1), not the warm-up's count."""
    run = read_run(pretrained / "scratch-s1")
    ft = FineTune(run.run_dir, critic_warmup_updates=1)
    with InProcessTrainer(fine_tune_config(stand_cfg(), run, ft), EnvConfig(plant=PlantParams())) as trainer:
        init_learner(trainer.learner, run, ft)
        trainer.train(1)
        assert not trainer.learner.optimizer.state  # fresh: what a new run's Adam is
        trainer.train(1)
        steps = {float(s["step"]) for s in trainer.learner.optimizer.state.values()}
    assert len(steps) == 1 and steps.pop() > 0


def test_unusable_runs_and_options_are_named(tmp_path, pretrained):
    with pytest.raises(FineTuneError, match="not a study run"):
        read_run(tmp_path)
    with pytest.raises(FineTuneError, match="obs_stats"):
        FineTune(tmp_path, obs_stats="forget")
    with pytest.raises(FineTuneError, match="lr"):
        FineTune(tmp_path, lr=0.0)
    run = read_run(pretrained / "residual-s1")
    plain = Learner(stand_cfg().replace(ppo={"hidden_units": 32}))  # 5 inputs, the run has 6
    with pytest.raises(FineTuneError, match="do not fit"):
        init_learner(plain, run, FineTune(run.run_dir))
