"""Domain randomisation: plant parameters, command latency and encoder offset drawn from ranges (no ROS).

A range mapping (YAML-friendly) names what varies and how::

    {"pendulum_mass_kg": [18.0, 27.0],             # absolute: uniform in [low, high]
     "belt_stiffness_n_per_m": {"scale": [0.5, 2.0]},  # relative: base value x a log-uniform factor
     "command_latency_s": [0.0, 0.003],            # not plant fields: what the environment applies
     "encoder_offset_rad": [-0.1, 0.1]}

``ParamRanges.from_mapping(mapping, base)`` checks it against PlantParams' declared ranges;
``draw(rng)`` gives one stand (``Draw``); every field not named keeps its base value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sea_sim.plant import PlantParams

__all__ = ["MAX_COMMAND_LATENCY_S", "STAND_RANGES", "Draw", "ParamRanges", "RandomiseError"]

# The formulation's 100 Hz control period (sea_task's dt_s; sea_sim does not import sea_task): the
# previous command can hold for less than one period.
MAX_COMMAND_LATENCY_S = 0.01

_SPECS = {s["name"]: s for s in PlantParams.field_specs()}
_FLOAT_FIELDS = [name for name, s in _SPECS.items() if not isinstance(s["default"], bool)]
# One integration step for a whole batch (SeaPlant.set_element_params).
_NOT_DRAWABLE = {"integration_step_s": "not drawable: every element of a batch shares one integration step"}
# An offset beyond the plant's own largest declared encoder offset is not a stand's.
_ENCODER_OFFSET_LIMIT_RAD = float(_SPECS["encoder_slip_max_offset_rad"]["high"])

# "A stand we have not seen": ranges around config/sim.yaml's values (docs/sea_sim.md gives their origin).
STAND_RANGES: dict[str, Any] = {
    # Another stand's end mass, within a factor 1.3 either way (-23 %/+30 %): plates added or left off.
    "pendulum_mass_kg": {"scale": [0.77, 1.3]},
    # Rod-end position +-2 cm around 0.18 m (not in the paper). At the lightest mass and the longest
    # lever a 50 N sine at 0.35 Hz still needs only ~0.22 rad, inside the 0.25 rad boundary.
    "lever_arm_m": [0.16, 0.20],
    # Lumped rotor-to-nut stiffness, estimated from part classes: known to a factor 2.
    "belt_stiffness_n_per_m": {"scale": [0.5, 2.0]},
    # Load cell, push rod and clevis in series, each a datasheet class: a factor 2.
    "chain_stiffness_n_per_m": {"scale": [0.5, 2.0]},
    # The series elasticity, 3EI/L^3: +-7 % on the clamped length of the beam is about +-20 %.
    "beam_stiffness_n_per_m": {"scale": [0.8, 1.25]},
    # Nut preload drag and seals differ from nut to nut and with grease temperature: a factor 1.4.
    # Coulomb's highest (56 N) meets stiction's lowest (56 N): every draw keeps stiction >= Coulomb.
    "friction_coulomb_n": {"scale": [0.7, 1.4]},
    "friction_stiction_n": {"scale": [0.7, 1.4]},
    # Grease viscosity about halves or doubles over 20 K.
    "friction_viscous_n_s_per_m": {"scale": [0.5, 2.0]},
    # Belt play 0.1-0.3 mm of tooth clearance on the ~7 mm motor pulley (belt tension, wear).
    "belt_backlash_rad": [0.015, 0.045],
    # Ball-nut play: a preloaded nut (none) to a worn precision nut (10 um).
    "nut_backlash_m": [0.0, 1.0e-5],
    # Rod-end/clevis clearance: a tight fit (2 um) to a worn one (30 um).
    "joint_backlash_m": [2.0e-6, 3.0e-5],
    # Torque constant: catalogue tolerance and magnet temperature, +-10 %.
    "torque_constant_nm_per_a": {"scale": [0.9, 1.1]},
    # Current loop of a drive tuned for 150-600 Hz bandwidth (0.25-1 ms as a first-order lag).
    "current_time_constant_s": [2.5e-4, 1.0e-3],
    # Command path: none to 3 ms, sim.yaml's 1 ms plus up to one more LLC cycle (2.5 ms).
    "command_latency_s": [0.0, 0.003],
    # Force noise 0.02-0.2 % of the 2 kN cell's full scale (amplifier, cabling, grounding).
    "force_noise_std_n": [0.5, 4.0],
    # Motor vibration reaching the force sensor: mounting and balance, a factor 2.
    "vibration_gain_n_per_rad_s": {"scale": [0.5, 2.0]},
    # Current measurement 2-15 mA (the drive's converter and filter).
    "current_noise_std_a": [0.002, 0.015],
    # Joint-encoder offset at the start, up to the paper's largest observed slip (0.1 rad) either way.
    "encoder_offset_rad": [-0.1, 0.1],
}


class RandomiseError(ValueError):
    """A range mapping is invalid; the message names the key."""


@dataclass(frozen=True)
class Draw:
    """One drawn stand: its plant parameters and the environment's two quantities (None: not randomised)."""

    params: PlantParams
    command_latency_s: float | None = None  # a multiple of params.integration_step_s in [0, 0.01)
    encoder_offset_rad: float | None = None

    @property
    def command_latency_steps(self) -> int | None:
        """command_latency_s in internal steps (SeaPlant.step_delayed's delay_steps)."""
        if self.command_latency_s is None:
            return None
        return round(self.command_latency_s / self.params.integration_step_s)


def _pair(key: str, value: Any) -> tuple[float, float]:
    """[low, high] as two finite floats with low <= high."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or len(value) != 2:
        raise RandomiseError(f"'{key}': expected [low, high], got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise RandomiseError(f"'{key}': bounds must be numbers, got {value!r}")
        if not math.isfinite(v):
            raise RandomiseError(f"'{key}': bounds must be finite, got {value!r}")
        out.append(float(v))
    if out[0] > out[1]:
        raise RandomiseError(f"'{key}': low {out[0]} is above high {out[1]}")
    return out[0], out[1]


@dataclass(frozen=True)
class ParamRanges:
    """Where each randomised quantity is drawn from (build with ``from_mapping``; the constructor checks too).

    Attributes:
        base: values of every field not randomised, and the reference of the relative ranges.
        absolute: field -> (low, high), drawn uniformly.
        scale: field -> (low, high) of a factor on the base value, drawn log-uniformly.
        command_latency_s: (low, high); drawn uniformly over the multiples of base.integration_step_s
            in it (each equally likely), below MAX_COMMAND_LATENCY_S.
        encoder_offset_rad: (low, high), drawn uniformly.
    """

    base: PlantParams = field(default_factory=PlantParams)
    absolute: dict[str, tuple[float, float]] = field(default_factory=dict)
    scale: dict[str, tuple[float, float]] = field(default_factory=dict)
    command_latency_s: tuple[float, float] | None = None
    encoder_offset_rad: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.base, PlantParams):
            raise RandomiseError(f"base must be a PlantParams, got {type(self.base).__name__}")
        for name in [*self.absolute, *self.scale]:
            self._check_field(name)
        absolute = {k: _pair(k, v) for k, v in self.absolute.items()}
        scale = {k: _pair(k, v) for k, v in self.scale.items()}
        both = sorted(absolute.keys() & scale.keys())
        if both:
            raise RandomiseError(f"'{both[0]}': given both as [low, high] and as a scale")
        for name, (low, high) in absolute.items():
            self._check_inside(name, low, high, name)
        for name, (low, high) in scale.items():
            base_value = getattr(self.base, name)
            if low <= 0.0:
                raise RandomiseError(f"'{name}': scale bounds must be positive (log-uniform), got [{low}, {high}]")
            if base_value == 0.0:
                raise RandomiseError(f"'{name}': the base value is 0, a scale draws nothing; give [low, high]")
            self._check_inside(name, base_value * low, base_value * high, f"{name} (base {base_value} x scale)")
        object.__setattr__(self, "absolute", {k: absolute[k] for k in _FLOAT_FIELDS if k in absolute})
        object.__setattr__(self, "scale", {k: scale[k] for k in _FLOAT_FIELDS if k in scale})
        self._check_friction()
        if self.command_latency_s is not None:
            low, high = _pair("command_latency_s", self.command_latency_s)
            if low < 0.0 or high >= MAX_COMMAND_LATENCY_S:
                raise RandomiseError(
                    f"'command_latency_s': [{low}, {high}] s must lie in [0, {MAX_COMMAND_LATENCY_S}) "
                    "(less than one control period)"
                )
            object.__setattr__(self, "command_latency_s", (low, high))
            first, last = self._latency_steps()
            if first > last:
                raise RandomiseError(
                    f"'command_latency_s': [{low}, {high}] s holds no multiple of the "
                    f"{self.base.integration_step_s} s integration step"
                )
        if self.encoder_offset_rad is not None:
            low, high = _pair("encoder_offset_rad", self.encoder_offset_rad)
            if max(abs(low), abs(high)) > _ENCODER_OFFSET_LIMIT_RAD:
                raise RandomiseError(
                    f"'encoder_offset_rad': [{low}, {high}] rad is outside +-{_ENCODER_OFFSET_LIMIT_RAD} rad "
                    "(the plant's largest declared encoder offset)"
                )
            object.__setattr__(self, "encoder_offset_rad", (low, high))

    @staticmethod
    def _check_field(name: str) -> None:
        if name in _NOT_DRAWABLE:
            raise RandomiseError(f"'{name}': {_NOT_DRAWABLE[name]}")
        if name not in _SPECS:
            raise RandomiseError(
                f"'{name}': unknown (a float field of PlantParams, command_latency_s or encoder_offset_rad)"
            )
        if isinstance(_SPECS[name]["default"], bool):
            raise RandomiseError(f"'{name}': a switch (true/false) is not drawn from a range")

    @staticmethod
    def _check_inside(name: str, low: float, high: float, what: str) -> None:
        spec = _SPECS[name]
        if low < spec["low"] or high > spec["high"]:
            raise RandomiseError(
                f"'{name}': {what} range [{low}, {high}] {spec['unit']} is outside the parameter's "
                f"valid [{spec['low']}, {spec['high']}]"
            )

    def _bounds(self, name: str) -> tuple[float, float]:
        """The lowest and highest value a draw can give the field (clipped to exactly these)."""
        if name in self.absolute:
            return self.absolute[name]
        value = getattr(self.base, name)
        if name in self.scale:
            low, high = self.scale[name]
            return value * low, value * high
        return value, value

    def _check_friction(self) -> None:
        # PlantParams needs stiction >= Coulomb; ranges that could draw otherwise are refused here.
        stiction_low = self._bounds("friction_stiction_n")[0]
        coulomb_high = self._bounds("friction_coulomb_n")[1]
        if stiction_low < coulomb_high:
            raise RandomiseError(
                f"'friction_stiction_n': its lowest draw {stiction_low} N is below friction_coulomb_n's highest "
                f"{coulomb_high} N; every draw must keep stiction >= Coulomb"
            )

    def _latency_steps(self) -> tuple[int, int]:
        """First and last multiple of the integration step that command_latency_s allows."""
        assert self.command_latency_s is not None
        dt = self.base.integration_step_s
        low, high = self.command_latency_s
        last_below_max = math.ceil(MAX_COMMAND_LATENCY_S / dt - 1e-9) - 1
        return math.ceil(low / dt - 1e-9), min(math.floor(high / dt + 1e-9), last_below_max)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], base: PlantParams | None = None) -> ParamRanges:
        """Ranges from ``{key: [low, high]}`` or ``{field: {"scale": [low, high]}}`` (see the module docstring).

        Args:
            mapping: float fields of PlantParams, plus command_latency_s and encoder_offset_rad
                (absolute form only).
            base: values of the fields not named; None: PlantParams() (config/sim.yaml's values).

        Raises:
            RandomiseError (a ValueError) naming the key: unknown, a switch, integration_step_s, not
            [low, high], low > high, not finite, or outside the field's valid range.
        """
        if not isinstance(mapping, Mapping):
            raise RandomiseError(f"ranges must be a mapping of key -> [low, high], got {type(mapping).__name__}")
        absolute: dict[str, tuple[float, float]] = {}
        scale: dict[str, tuple[float, float]] = {}
        extra: dict[str, tuple[float, float]] = {}
        for key, value in mapping.items():
            if key in ("command_latency_s", "encoder_offset_rad"):
                extra[key] = _pair(key, value)
                continue
            cls._check_field(str(key))
            if isinstance(value, Mapping):
                if set(value) != {"scale"}:
                    raise RandomiseError(f"'{key}': a relative range is {{scale: [low, high]}}, got {dict(value)!r}")
                scale[key] = _pair(key, value["scale"])
            else:
                absolute[key] = _pair(key, value)
        return cls(base if base is not None else PlantParams(), absolute, scale,
                   extra.get("command_latency_s"), extra.get("encoder_offset_rad"))

    def to_mapping(self) -> dict[str, Any]:
        """The mapping form (``from_mapping(r.to_mapping(), r.base) == r``)."""
        out: dict[str, Any] = {}
        for name in _FLOAT_FIELDS:
            if name in self.absolute:
                out[name] = list(self.absolute[name])
            elif name in self.scale:
                out[name] = {"scale": list(self.scale[name])}
        if self.command_latency_s is not None:
            out["command_latency_s"] = list(self.command_latency_s)
        if self.encoder_offset_rad is not None:
            out["encoder_offset_rad"] = list(self.encoder_offset_rad)
        return out

    def draw(self, rng: np.random.Generator) -> Draw:
        """One stand. The same generator state gives the same draw (fields in PlantParams' order, then
        command_latency_s, then encoder_offset_rad)."""
        if not isinstance(rng, np.random.Generator):
            raise RandomiseError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        values: dict[str, float] = {}
        for name in _FLOAT_FIELDS:
            if name in self.absolute:
                value = rng.uniform(*self.absolute[name])
            elif name in self.scale:
                low, high = self.scale[name]
                value = getattr(self.base, name) * math.exp(rng.uniform(math.log(low), math.log(high)))
            else:
                continue
            low, high = self._bounds(name)
            values[name] = min(max(float(value), low), high)  # rounding never leaves the checked bounds
        params = replace(self.base, **values)  # PlantParams checks the draw once more
        latency = None
        if self.command_latency_s is not None:
            first, last = self._latency_steps()
            latency = int(rng.integers(first, last + 1)) * self.base.integration_step_s
        offset = None
        if self.encoder_offset_rad is not None:
            low, high = self.encoder_offset_rad
            offset = min(max(float(rng.uniform(low, high)), low), high)
        return Draw(params, latency, offset)
