"""The stand's physical parameters (``PlantParams``) and the parameter file they are read from.

``PlantParams`` has every physical parameter with its unit in its name and a switch per nonlinearity; its
defaults equal config/sim.yaml (a test keeps them equal). ``load_plant_params(path)`` reads the ``plant.*``
keys of a file in config/sim.yaml's layout. ``sea_sim.plant`` re-exports all of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sea_common.params import param, param_specs

__all__ = ["PlantError", "PlantParams", "default_config_path", "load_plant_params"]


class PlantError(ValueError):
    """A plant parameter or call argument is invalid; the message names it."""


def _param(default: float | bool, unit: str, doc: str, low: float | None = None,
           high: float | None = None) -> Any:
    """A PlantParams field (sea_common.params.param, the graph's one parameter field) in the unit-first order."""
    return param(default, doc, unit, low, high)


@dataclass(frozen=True)
class PlantParams:
    """Every physical parameter of the stand, with its unit in its name, and a switch per nonlinearity.

    The defaults equal the values in config/sim.yaml (a test keeps them equal); where each value
    comes from is written there and in docs/sea_sim.md.
    """

    # ---- pendulum -------------------------------------------------------------
    pendulum_mass_kg: float = _param(22.6, "kg", "mass at the end of the arm", 0.1, 200.0)
    pendulum_length_m: float = _param(0.3, "m", "pivot to the centre of the end mass", 0.05, 2.0)
    pendulum_arm_mass_kg: float = _param(1.5, "kg", "arm and clamp, as a uniform bar", 0.0, 50.0)
    lever_arm_m: float = _param(0.18, "m", "pivot to the actuator's rod-end joint on the arm", 0.02, 2.0)
    pivot_damping_nm_s_per_rad: float = _param(
        0.2, "N m s/rad", "viscous loss of the pivot bearings", 0.0, 100.0
    )
    gravity_m_s2: float = _param(9.81, "m/s^2", "gravitational acceleration", 0.0, 20.0)
    # ---- motor and current loop ----------------------------------------------------
    torque_constant_nm_per_a: float = _param(0.11, "N m/A", "motor torque constant", 1e-3, 2.0)
    rotor_inertia_kgm2: float = _param(1.5e-5, "kg m^2", "rotor plus motor pulley", 1e-8, 1e-2)
    rotor_damping_nm_s_per_rad: float = _param(
        2.0e-6, "N m s/rad", "motor bearing and iron losses", 0.0, 1e-2
    )
    current_time_constant_s: float = _param(
        5.0e-4, "s", "closed current loop as a first-order lag", 1e-5, 0.1
    )
    supply_current_limit_a: float = _param(
        1.5, "A", "DC supply's current limit (safety mechanism 3)", 0.01, 20.0
    )
    supply_voltage_v: float = _param(60.0, "V", "DC bus voltage", 1.0, 400.0)
    winding_resistance_ohm: float = _param(3.0, "ohm", "terminal resistance of the winding", 0.01, 100.0)
    # ---- belt and gear transmission -------------------------------------------------
    belt_ratio: float = _param(2.0, "1", "screw-to-motor speed reduction of the belt stage", 0.1, 50.0)
    belt_stiffness_n_per_m: float = _param(2.0e7, "N/m", "belt stretch, nut-equivalent", 1e3, 1e8)
    belt_damping_n_s_per_m: float = _param(5.0e3, "N s/m", "belt damping, nut-equivalent", 0.0, 1e6)
    belt_backlash_rad: float = _param(0.03, "rad", "total belt/gear play at the motor shaft", 0.0, 1.0)
    motor_pulley_teeth: float = _param(
        20.0, "1", "teeth of the motor pulley (a tooth skip moves one pitch)", 4.0, 200.0
    )
    gear_slip_force_n: float = _param(
        1100.0, "N", "belt load (nut-equivalent) above which a tooth may skip", 1.0, 1e5
    )
    gear_slip_rate_hz: float = _param(20.0, "1/s", "tooth-skip rate while the belt is overloaded", 0.0, 1e4)
    # ---- ball screw and nut -----------------------------------------------------
    screw_lead_m: float = _param(0.002, "m", "ball screw lead (travel per screw turn)", 1e-4, 0.1)
    screw_inertia_kgm2: float = _param(4.0e-6, "kg m^2", "screw plus screw pulley", 1e-9, 1e-2)
    nut_mass_kg: float = _param(0.4, "kg", "nut, push rod and half the force sensor", 0.0, 50.0)
    screw_efficiency: float = _param(
        0.9, "1", "forward efficiency: load-proportional friction 1/eta - 1", 0.3, 1.0
    )
    friction_coulomb_n: float = _param(40.0, "N", "preload Coulomb friction at the nut", 0.0, 1e4)
    friction_stiction_n: float = _param(80.0, "N", "breakaway (static) friction at the nut", 0.0, 1e4)
    friction_stribeck_velocity_m_s: float = _param(
        0.002, "m/s", "Stribeck velocity of the friction curve", 1e-6, 1.0
    )
    friction_viscous_n_s_per_m: float = _param(800.0, "N s/m", "viscous friction at the nut", 0.0, 1e6)
    stick_velocity_m_s: float = _param(
        2.0e-5, "m/s", "Karnopp window: below it the nut can stick", 1e-9, 1e-2
    )
    nut_backlash_m: float = _param(5.0e-6, "m", "total axial play of the ball nut", 0.0, 0.01)
    # ---- compliance and joint connection ------------------------------------------------
    joint_backlash_m: float = _param(1.0e-5, "m", "total play of the rod-end/clevis at the arm", 0.0, 0.01)
    chain_stiffness_n_per_m: float = _param(
        3.0e7, "N/m", "force sensor, push rod and clevis in series", 1e4, 1e9
    )
    chain_damping_n_s_per_m: float = _param(
        4000.0, "N s/m", "contact loss in the chain (impact restitution)", 0.0, 1e6
    )
    housing_mass_kg: float = _param(
        3.0, "kg", "SEA body on the beam: motor, gear housing, screw, nut", 0.1, 100.0
    )
    beam_stiffness_n_per_m: float = _param(
        4.0e6, "N/m", "cantilevered beam (the series elasticity)", 1e3, 1e9
    )
    beam_damping_n_s_per_m: float = _param(300.0, "N s/m", "structural damping of the beam", 0.0, 1e6)
    # ---- sensors ----------------------------------------------------------------
    force_noise_std_n: float = _param(1.5, "N", "force sensor and amplifier noise (1 sigma)", 0.0, 1e3)
    vibration_gain_n_per_rad_s: float = _param(
        0.02, "N s/rad", "motor vibration on the force signal per motor speed", 0.0, 10.0
    )
    vibration_order: float = _param(8.0, "1", "vibration cycles per motor revolution", 1.0, 100.0)
    current_noise_std_a: float = _param(0.005, "A", "current measurement noise (1 sigma)", 0.0, 1.0)
    joint_encoder_counts: float = _param(
        16384.0, "1", "absolute joint encoder counts per turn (14 bit)", 16.0, 2.0**30
    )
    motor_encoder_counts: float = _param(4096.0, "1", "motor quadrature counts per turn", 4.0, 2.0**30)
    encoder_slip_rate_hz: float = _param(2.0e-4, "1/s", "mean rate of joint-encoder slip events", 0.0, 100.0)
    encoder_slip_max_step_rad: float = _param(
        0.03, "rad", "largest offset change of one slip event", 0.0, 1.0
    )
    encoder_slip_max_offset_rad: float = _param(0.1, "rad", "largest accumulated encoder offset", 0.0, 1.0)
    # ---- integration ---------------------------------------------------------------
    integration_step_s: float = _param(
        5.0e-5, "s", "fixed internal step (20 kHz: 50 per LLC cycle)", 1e-6, 1e-3
    )
    # ---- switches, one per nonlinearity ------------------------------------------------
    stiction_enabled: bool = _param(True, "", "breakaway friction above Coulomb (start-stop motion)")
    coulomb_friction_enabled: bool = _param(True, "", "Coulomb and load-dependent friction on the screw")
    viscous_friction_enabled: bool = _param(True, "", "viscous friction on the screw")
    nut_backlash_enabled: bool = _param(True, "", "ball-nut play")
    joint_backlash_enabled: bool = _param(True, "", "joint-connection play")
    belt_backlash_enabled: bool = _param(True, "", "belt/gear play")
    gear_slip_enabled: bool = _param(True, "", "belt tooth skips under overload")
    force_noise_enabled: bool = _param(True, "", "force sensor noise")
    motor_vibration_enabled: bool = _param(True, "", "motor vibration on the force signal")
    current_noise_enabled: bool = _param(True, "", "current measurement noise")
    encoder_quantization_enabled: bool = _param(True, "", "quantization of both encoders")
    encoder_slip_enabled: bool = _param(True, "", "random joint-encoder slip events")
    back_emf_limit_enabled: bool = _param(True, "", "bus voltage limits the current at high motor speed")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(f.default, bool):
                if not isinstance(value, (bool, np.bool_)):
                    raise PlantError(f"plant parameter '{f.name}': expected true/false, got {value!r}")
                object.__setattr__(self, f.name, bool(value))
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise PlantError(f"plant parameter '{f.name}': expected a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise PlantError(f"plant parameter '{f.name}': must be finite, got {value!r}")
            low, high, unit = f.metadata["low"], f.metadata["high"], f.metadata["unit"]
            if (low is not None and value < low) or (high is not None and value > high):
                raise PlantError(
                    f"plant parameter '{f.name}': {value!r} {unit} is outside [{low}, {high}]"
                )
            object.__setattr__(self, f.name, value)
        if self.friction_stiction_n < self.friction_coulomb_n:
            raise PlantError(
                "plant parameter 'friction_stiction_n': must be at least friction_coulomb_n "
                f"({self.friction_stiction_n} < {self.friction_coulomb_n})"
            )

    @classmethod
    def from_dict(cls, d: Mapping[str, float | bool]) -> PlantParams:
        """Build from a mapping of field names (a ``plant.`` prefix is accepted); unknown keys are errors.

        Raises:
            PlantError (a ValueError) naming the first unknown or invalid key.
        """
        known = {f.name for f in fields(cls)}
        values: dict[str, Any] = {}
        for key, value in d.items():
            name = key[len("plant."):] if key.startswith("plant.") else key
            if name not in known:
                raise PlantError(f"plant parameter '{key}': unknown (see PlantParams in sea_sim/plant.py)")
            values[name] = value
        return cls(**values)

    @classmethod
    def field_specs(cls) -> list[dict[str, Any]]:
        """Name, default, unit, range and description of every field (the sim node declares them from them)."""
        return [{"name": s.name, "default": s.default, "doc": s.description, "unit": s.unit, "low": s.low,
                 "high": s.high} for s in param_specs(cls)]


# ---------------------------------------------------------------------------------------
# Configuration file
# ---------------------------------------------------------------------------------------


def default_config_path() -> Path:
    """config/sim.yaml, found as every parameter file is (sea_common.packages.config_file)."""
    from sea_common.packages import config_file

    return config_file("sim.yaml")


def load_plant_params(path: str | Path | None = None) -> PlantParams:
    """Read the ``plant.*`` keys under ``sea_sim: ros__parameters:`` of a parameter file.

    Args:
        path: the YAML file; None reads the repository's (or the installed) config/sim.yaml.

    Raises:
        PlantError: a key is unknown or a value invalid (the message names it).
        FileNotFoundError: the file does not exist.
    """
    import yaml

    file = Path(path) if path is not None else default_config_path()
    data = yaml.safe_load(file.read_text()) or {}
    try:
        params = data["sea_sim"]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise PlantError(f"{file}: no 'sea_sim: ros__parameters:' section") from exc
    plant: dict[str, Any] = {}
    nested = params.get("plant", {})
    if not isinstance(nested, Mapping):
        raise PlantError(f"{file}: 'plant' must be a mapping of plant parameters")
    plant.update(nested)
    plant.update({k[len("plant."):]: v for k, v in params.items() if k.startswith("plant.")})
    return PlantParams.from_dict(plant)
