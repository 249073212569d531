"""Typed, documented configuration of the learning problem and of PPO, loaded from config/agent.yaml.

API (what the trainer, evaluate and pid nodes call):

- ``AgentConfig`` = ``FormulationConfig`` (the paper's learning problem) + ``PPOConfig`` (the
  algorithm) + ``PruneConfig`` (the paper's pruning heuristic). Frozen dataclasses; every field
  carries ``metadata["doc"]``: one line saying what it is and where the value comes from.
  Derived values are read-only properties whose docstring starts with "Derived".
- ``PPOConfig.paper()`` / ``PPOConfig.torchrl()``: the two presets (``PRESETS`` maps name -> factory).
- ``param_specs(preset="paper")``: ``sea_driver.node_params.ParamSpec`` list for every field, with flat
  dotted names (``formulation.control_rate_hz``, ``ppo.clip_epsilon``, ``prune.enabled``) and the
  preset's defaults. ``preset_spec()`` is the ``ppo.preset`` spec alone: a node declares it first,
  then ``param_specs(value)``, so the defaults of the other ``ppo.*`` keys follow the chosen preset.
- ``from_ros_parameters(values)``: flat ``{name: value}`` (as ``declare_parameters`` returns) ->
  validated ``AgentConfig``; keys outside ``formulation.``/``ppo.``/``prune.`` (node plumbing such as
  topics) are ignored, unknown keys inside them are an error (typos must not pass silently).
- ``load_agent_config(path=None, node_name="trainer")``: the same from the YAML file
  (``node_name: ros__parameters:`` layout, nested or flat dotted keys).
- ``to_flat_dict(cfg)`` / ``to_yaml_dict(cfg)``: the exact config of a run, for its run folder.

Validation errors are ``sea_driver.node_params.ParameterError`` naming the parameter. ``sea_driver``
(and with it rclpy) is imported lazily, so the learner process never pays for it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover - typing only
    from sea_driver.node_params import ParamSpec

SECTIONS = ("formulation", "ppo", "prune")


def _p(default: Any, doc: str, unit: str = "", low: float | None = None, high: float | None = None,
       choices: tuple[str, ...] | None = None) -> Any:
    """A config field: default plus its one-line doc (with source), unit and valid range."""
    return field(default=default, metadata={"doc": doc, "unit": unit, "low": low, "high": high,
                                            "choices": choices})


@dataclass(frozen=True)
class FormulationConfig:
    """The learning problem, exactly the paper's (Sec. II-D and IV); each number a parameter."""

    control_rate_hz: float = _p(100.0, "Policy query rate; paper Sec. IV: the policy is queried at 100 Hz",
                                "Hz", 1.0, 1000.0)
    episode_seconds: float = _p(60.0, "Episode length; paper Sec. IV: an episode lasts one minute",
                                "s", 0.05, 3600.0)
    force_amplitude_n: float = _p(50.0, "Amplitude of the desired force F_d; paper Sec. IV: 50 N",
                                  "N", 0.0, 1500.0)
    freq_min_hz: float = _p(0.05, "Lowest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz",
                            "Hz", 0.001, 10.0)
    freq_max_hz: float = _p(0.35, "Highest training frequency of F_d; paper Sec. IV: 0.05-0.35 Hz",
                            "Hz", 0.001, 10.0)
    trajectory: str = _p("random_sine", "Training F_d: random_sine (paper: frequency drawn uniformly per "
                         "episode), sine (fixed sine_frequency_hz) or chirp", "",
                         choices=("random_sine", "sine", "chirp"))
    sine_frequency_hz: float = _p(0.1, "Frequency for trajectory=sine; paper Fig. 5a evaluates 0.1 Hz",
                                  "Hz", 0.001, 10.0)
    chirp_start_hz: float = _p(0.05, "Chirp start frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz",
                               "Hz", 0.001, 10.0)
    chirp_end_hz: float = _p(0.35, "Chirp end frequency; paper Fig. 5b: linear chirp 0.05 -> 0.35 Hz",
                             "Hz", 0.001, 10.0)
    reward_divisor: float = _p(1e6, "D in r = -(F_d - F)^2 / D; paper eq. (2): D = 1e6 (episode reward "
                               "in [-30, 0])", "N^2", 1e-6, 1e15)
    current_limit_a: float = _p(0.75, "Saturation of the commanded current; paper Sec. II-D: +-0.75 A",
                                "A", 0.01, 1.5)
    obs_q_limit_rad: float = _p(0.25, "q is saturated to +-this in the observation; paper Sec. II-D: "
                                "+-0.25 rad", "rad", 0.01, 3.2)
    seed: int = _p(0, "Run seed: network init, action sampling, per-episode trajectory draws (ours)",
                   "", 0, 2**31 - 1)

    @property
    def steps_per_episode(self) -> int:
        """Derived: control steps per episode, round(episode_seconds x control_rate_hz)."""
        return max(1, round(self.episode_seconds * self.control_rate_hz))

    @property
    def dt_s(self) -> float:
        """Derived: control period, 1 / control_rate_hz [s]."""
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters. Defaults = the "paper" preset: the paper's table, else RLlib's PPO defaults.

    The paper (Table I) set networks, gamma, train batch, batch mode and the lr schedule and left
    every other value at RLlib's PPO default; those are listed here with "RLlib default".
    """

    preset: str = _p("paper", "Which preset the defaults come from: paper (RLlib PPO as the paper ran it) "
                     "or torchrl (TorchRL sota-implementations/ppo mujoco)", "", choices=("paper", "torchrl"))
    gamma: float = _p(0.99, "Discount factor; paper Table I: 0.99", "", 0.0, 1.0)
    gae_lambda: float = _p(1.0, "GAE lambda; RLlib default lambda_=1.0", "", 0.0, 1.0)
    clip_epsilon: float = _p(0.3, "Surrogate clip range; RLlib default clip_param=0.3", "", 0.0, 10.0)
    use_kl_penalty: bool = _p(True, "Adaptive KL penalty term in the loss; RLlib default (kl_coeff > 0)")
    kl_coeff_init: float = _p(0.2, "Initial KL coefficient; RLlib default kl_coeff=0.2", "", 0.0, 100.0)
    kl_target: float = _p(0.01, "KL target of the adaptation; RLlib default kl_target=0.01", "",
                          1e-6, 10.0)
    kl_raise_above: float = _p(2.0, "Raise the coefficient when KL > this x kl_target; RLlib update_kl",
                               "", 1.0, 100.0)
    kl_raise_factor: float = _p(1.5, "Factor applied on a raise; RLlib update_kl: x1.5", "", 1.0, 100.0)
    kl_lower_below: float = _p(0.5, "Lower the coefficient when KL < this x kl_target; RLlib update_kl",
                               "", 0.0, 1.0)
    kl_lower_factor: float = _p(0.5, "Factor applied on a lowering; RLlib update_kl: x0.5", "", 0.0, 1.0)
    num_epochs: int = _p(30, "SGD passes over each train batch; RLlib default num_sgd_iter=30", "", 1, 1000)
    minibatch_size: int = _p(128, "SGD minibatch; RLlib default sgd_minibatch_size=128", "steps", 1, 1 << 20)
    train_batch_size: int = _p(512, "Min steps per update, in complete episodes; paper Table I: 512 with "
                               "batch mode complete episodes (one update per 60 s episode)", "steps",
                               1, 1 << 24)
    value_clip_mode: str = _p("rllib", "Value clipping: rllib (clamp the squared error at value_clip, RLlib "
                              "vf_clip_param), ppo2 (clip V around the old V, TorchRL clip_value) or none",
                              "", choices=("rllib", "ppo2", "none"))
    value_clip: float = _p(10.0, "Value clip threshold; RLlib default vf_clip_param=10.0", "", 1e-6, 1e9)
    value_loss_coeff: float = _p(1.0, "Value loss weight; RLlib default vf_loss_coeff=1.0", "", 0.0, 1e3)
    value_loss_type: str = _p("l2", "Value distance (TorchRL loss_critic_type); RLlib: squared error",
                              "", choices=("l2", "smooth_l1", "l1"))
    entropy_coeff: float = _p(0.0, "Entropy bonus weight; RLlib default entropy_coeff=0.0", "", 0.0, 10.0)
    max_grad_norm: float = _p(0.0, "Gradient-norm clip, 0 = none; RLlib default grad_clip=None", "",
                              0.0, 1e6)
    advantage_norm: str = _p("batch", "Advantage standardisation: batch (over each train batch, RLlib PPO "
                             "standardize_fields=['advantages']), minibatch (TorchRL ClipPPOLoss "
                             "normalize_advantage) or none", "", choices=("batch", "minibatch", "none"))
    gae_every_epoch: bool = _p(False, "Recompute GAE with the current critic before every epoch (TorchRL "
                               "sota) instead of once per batch (RLlib postprocessing)")
    hidden_layers: int = _p(2, "Hidden layers of each net; paper Table I: [256, 256]", "", 1, 8)
    hidden_units: int = _p(256, "Units per hidden layer; paper Table I: [256, 256]", "", 1, 4096)
    activation: str = _p("tanh", "Hidden activation; paper Table I: tanh", "",
                         choices=("tanh", "relu", "elu"))
    init: str = _p("normc", "Weight init: normc (RLlib: normc 1.0 hidden, 0.01 outputs) or orthogonal "
                   "(TorchRL sota)", "", choices=("normc", "orthogonal"))
    init_log_std: float = _p(0.0, "Initial log-std (bias of the log-std output); RLlib: 0 (zero bias, normc "
                             "0.01 weights: std ~ 1 = one full current limit)", "", -10.0, 2.0)
    log_std_min: float = _p(-10.0, "Lower bound of the state-dependent log-std (ours: numerical safety; "
                            "RLlib leaves it unbounded)", "", -30.0, 5.0)
    log_std_max: float = _p(2.0, "Upper bound of the state-dependent log-std (ours, see log_std_min)", "",
                            -30.0, 10.0)
    lr_start: float = _p(5e-5, "Learning rate at episode 0; paper Table I: 5e-5", "", 0.0, 1.0)
    lr_mid: float = _p(5e-6, "Learning rate at lr_mid_episode; paper Table I: 5e-6 at 1280", "", 0.0, 1.0)
    lr_mid_episode: int = _p(1280, "Episode of lr_mid (linear from lr_start); paper Table I: 1280", "",
                             1, 1 << 30)
    lr_end: float = _p(1e-7, "Learning rate at lr_end_episode and after; paper Table I: 1e-7 by 2048", "",
                       0.0, 1.0)
    lr_end_episode: int = _p(2048, "Episode of lr_end (linear from lr_mid); paper Table I: 2048", "",
                             1, 1 << 30)
    lr_decay_start_episode: int = _p(0, "Hold lr_start until this episode, then the decay above shifted by "
                                     "it; paper Sec. V: lr_beta delays the decay until episode 500 (0: "
                                     "lr_alpha, Table I)", "", 0, 1 << 30)
    adam_eps: float = _p(1e-8, "Adam epsilon; RLlib: torch.optim.Adam default 1e-8", "", 1e-12, 1.0)
    obs_norm: str = _p("running", "Observation normalisation: running (mean/std over all past episodes, "
                       "frozen during one, like RLlib's MeanStdFilter) or none (RLlib's default NoFilter)",
                       "", choices=("running", "none"))
    obs_norm_clip: float = _p(10.0, "Clip of the normalised observation; RLlib MeanStdFilter clip=10", "",
                              0.1, 1e6)
    override_handling: str = _p("mask", "Steps where safety changed the action: mask (out of the policy "
                                "loss, kept for the value target) or keep (learn as if sampled) (ours)",
                                "", choices=("mask", "keep"))
    bootstrap_timeout: bool = _p(True, "An episode cut at the time limit bootstraps from V(next obs) (ours, "
                                 "TorchRL truncated); false: it ends as terminated, as RLlib's ExternalEnv ran "
                                 "the paper")
    shuffle_minibatches: bool = _p(True, "Reshuffle the minibatches every epoch (ours, TorchRL); false: fixed "
                                   "unshuffled slices in batch order, as RLlib ran the paper")
    learner_num_threads: int = _p(1, "torch threads in the learner process (ours: 2 cores also run the "
                                  "100 Hz graph)", "", 1, 64)
    learner_nice: int = _p(10, "Nice increment of the learner process, so the 100 Hz graph wins the CPU "
                           "(ours)", "", 0, 19)

    @classmethod
    def paper(cls) -> PPOConfig:
        """The paper preset: Table I plus RLlib's PPO defaults it left unchanged (the field defaults)."""
        return cls()

    @classmethod
    def torchrl(cls) -> PPOConfig:
        """TorchRL's preset: sota-implementations/ppo config_mujoco.yaml and utils_mujoco.py.

        Loss: clip 0.2, GAE lambda 0.95 recomputed every epoch, 10 epochs of minibatch 64, critic
        coefficient 0.25 with an l2 loss, no value clip, entropy 0.01, no KL term, advantages
        standardised per minibatch; Adam lr 3e-4 annealed (here linearly to about 0 over 2048
        episodes), eps 1e-5, no grad clip, orthogonal init. Networks and formulation stay the paper's.
        """
        return cls(preset="torchrl", gae_lambda=0.95, clip_epsilon=0.2, use_kl_penalty=False,
                   num_epochs=10, minibatch_size=64, value_clip_mode="none", value_loss_coeff=0.25,
                   entropy_coeff=0.01, advantage_norm="minibatch", gae_every_epoch=True, init="orthogonal",
                   lr_start=3e-4, lr_mid=1.5e-4, lr_mid_episode=1024, lr_end=1e-7, lr_end_episode=2048,
                   adam_eps=1e-5)

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        """Derived: hidden layer sizes, (hidden_units,) x hidden_layers."""
        return (self.hidden_units,) * self.hidden_layers


PRESETS: dict[str, Callable[[], PPOConfig]] = {"paper": PPOConfig.paper, "torchrl": PPOConfig.torchrl}


@dataclass(frozen=True)
class PruneConfig:
    """The paper's pruning heuristic (Sec. IV-A): a run that will not converge shows early."""

    enabled: bool = _p(False, "Stop a run that trips the heuristic (paper Sec. IV-A used it by hand)")
    window_minutes: float = _p(90.0, "Only the first N minutes of training are judged; paper: 90 min",
                               "min", 0.0, 1e6)
    kl_threshold: float = _p(0.02, "KL spike threshold; paper: KL beyond 0.02", "", 0.0, 10.0)
    kl_max_spikes: int = _p(3, "Prune after this many KL spikes in the window; paper: 'multiple times'",
                            "", 1, 1_000_000)
    entropy_rise_episodes: int = _p(30, "Prune when entropy rose over this many consecutive-episode "
                                    "windows; paper: 'entropy consistently increased' (count is ours)",
                                    "episodes", 2, 1_000_000)


@dataclass(frozen=True)
class AgentConfig:
    """Everything the learning core needs: formulation, PPO and pruning settings."""

    formulation: FormulationConfig = field(default_factory=FormulationConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    prune: PruneConfig = field(default_factory=PruneConfig)

    def __post_init__(self) -> None:
        check_consistency(self)

    def replace(self, **sections: Any) -> AgentConfig:
        """A copy with some fields changed: ``cfg.replace(ppo={"num_epochs": 5})``."""
        out = {}
        for name in SECTIONS:
            section = getattr(self, name)
            changes = sections.pop(name, None)
            out[name] = dataclasses.replace(section, **changes) if changes else section
        if sections:
            raise TypeError(f"unknown config section(s): {', '.join(sections)}")
        return AgentConfig(**out)


_SECTION_TYPES: dict[str, type] = {"formulation": FormulationConfig, "ppo": PPOConfig, "prune": PruneConfig}


def check_consistency(cfg: AgentConfig) -> None:
    """Cross-field checks a per-field range cannot express; raises ParameterError."""
    f, p = cfg.formulation, cfg.ppo
    problems = []
    if f.freq_min_hz > f.freq_max_hz:
        problems.append(("formulation.freq_min_hz", f"{f.freq_min_hz} > formulation.freq_max_hz "
                         f"{f.freq_max_hz}"))
    if p.log_std_min >= p.log_std_max:
        problems.append(("ppo.log_std_min", f"{p.log_std_min} >= ppo.log_std_max {p.log_std_max}"))
    if p.lr_mid_episode >= p.lr_end_episode:
        problems.append(("ppo.lr_mid_episode", f"{p.lr_mid_episode} >= ppo.lr_end_episode "
                         f"{p.lr_end_episode}"))
    for name, value in (("ppo.lr_start", p.lr_start), ("ppo.lr_mid", p.lr_mid), ("ppo.lr_end", p.lr_end)):
        if not math.isfinite(value):
            problems.append((name, f"must be finite, got {value!r}"))
    if problems:
        from sea_driver.node_params import ParameterError

        name, what = problems[0]
        raise ParameterError(f"parameter '{name}': {what}")


# ---- ROS parameter mapping -------------------------------------------------------------------

def _spec(prefix: str, f: dataclasses.Field, default: Any) -> ParamSpec:
    from sea_driver.node_params import ParamSpec

    meta = f.metadata
    return ParamSpec(name=f"{prefix}.{f.name}", default=default, description=meta["doc"],
                     unit=meta["unit"], low=meta["low"], high=meta["high"], choices=meta["choices"])


def preset_spec() -> ParamSpec:
    """The ``ppo.preset`` parameter alone (declare it first; see ``param_specs``)."""
    (f,) = [f for f in dataclasses.fields(PPOConfig) if f.name == "preset"]
    return _spec("ppo", f, "paper")


def param_specs(preset: str = "paper") -> list[ParamSpec]:
    """ParamSpecs of every formulation/ppo/prune field, defaults taken from the given PPO preset."""
    if preset not in PRESETS:
        from sea_driver.node_params import ParameterError

        raise ParameterError(f"parameter 'ppo.preset': {preset!r} is not one of {', '.join(PRESETS)}")
    defaults = AgentConfig(ppo=PRESETS[preset]())
    specs = []
    for section in SECTIONS:
        obj = getattr(defaults, section)
        for f in dataclasses.fields(obj):
            specs.append(_spec(section, f, getattr(obj, f.name)))
    return specs


def from_ros_parameters(values: Mapping[str, Any]) -> AgentConfig:
    """Validated AgentConfig from flat dotted parameters; other sections' keys are ignored.

    The PPO preset is read first (``ppo.preset``, default "paper") and gives the defaults of
    every ``ppo.*`` key not in ``values``.
    """
    from sea_driver.node_params import ParameterError, validate_values

    ours = {k: v for k, v in values.items() if k.split(".", 1)[0] in SECTIONS}
    preset = ours.get("ppo.preset", "paper")
    preset = preset_spec().validate(preset)
    specs = param_specs(preset)
    checked = validate_values(specs, ours)
    sections: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for name, value in checked.items():
        section, key = name.split(".", 1)
        sections[section][key] = value
    try:
        return AgentConfig(**{s: _SECTION_TYPES[s](**kw) for s, kw in sections.items()})
    except TypeError as exc:  # pragma: no cover - specs and dataclasses are generated from each other
        raise ParameterError(str(exc)) from exc


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML mapping -> flat dotted names (ROS 2 does the same with nested parameter YAML)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def default_config_path() -> Path:
    """config/agent.yaml: the installed share copy if present, else the workspace's."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory("sea_agent")) / "config" / "agent.yaml"
        if path.is_file():
            return path
    except Exception:  # no ament index (plain pytest): fall back to the source tree
        pass
    return Path(__file__).resolve().parents[3] / "config" / "agent.yaml"


def read_node_parameters(path: str | Path | None = None, node_name: str = "trainer") -> dict[str, Any]:
    """Flat ``{name: value}`` of ``node_name: ros__parameters:`` in a parameter YAML file."""
    import yaml

    from sea_driver.node_params import ParameterError

    path = Path(path) if path is not None else default_config_path()
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc}") from exc
    node = doc.get(node_name) or doc.get(f"/{node_name}") or doc.get("/**") or {}
    params = node.get("ros__parameters", {}) if isinstance(node, Mapping) else {}
    if not isinstance(params, Mapping):
        raise ParameterError(f"{path}: {node_name}.ros__parameters must be a mapping")
    return flatten(params)


def load_agent_config(path: str | Path | None = None, node_name: str = "trainer",
                      overrides: Mapping[str, Any] | None = None) -> AgentConfig:
    """AgentConfig from a parameter YAML file (default config/agent.yaml), with optional overrides."""
    values = read_node_parameters(path, node_name)
    if overrides:
        values.update(overrides)
    return from_ros_parameters(values)


def to_flat_dict(cfg: AgentConfig) -> dict[str, Any]:
    """Flat dotted ``{name: value}`` of every field (the inverse of ``from_ros_parameters``)."""
    out: dict[str, Any] = {}
    for section in SECTIONS:
        obj = getattr(cfg, section)
        for f in dataclasses.fields(obj):
            out[f"{section}.{f.name}"] = getattr(obj, f.name)
    return out


def to_yaml_dict(cfg: AgentConfig, node_name: str = "trainer") -> dict[str, Any]:
    """``{node_name: {ros__parameters: {...}}}``, ready for yaml.safe_dump into a run folder."""
    return {node_name: {"ros__parameters": to_flat_dict(cfg)}}
