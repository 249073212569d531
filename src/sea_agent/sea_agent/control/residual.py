"""The residual formulation's base controllers (``formulation.residual_base``), batched.

- ``tuned-pid``: config/pid_tuned.yaml's PID (``PidBatch``); the residual is added to its output.
- ``dob``: config/pid_dob.yaml's DOB + PID (``DobBatch``). The residual is added to the DOB's output,
  after the disturbance compensation, and the observer is told the total current applied, so the
  residual is a known input of the nominal model and is not estimated as a disturbance and cancelled.

Both take ``step(desired_n, measured_n, mask) -> base command [A] (B,)``, ``applied(applied_a,
residual_a)`` after each tick, ``reset(mask)`` and per-element state for checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from sea_agent.control.dob import DobBatch, DobSettings
from sea_agent.control.pid import PidBatch, PidGains

RESIDUAL_BASES = ("tuned-pid", "dob")


@dataclass(frozen=True)
class ResidualBaseSpec:
    """A base controller: its name, its PID gains and, for ``dob``, the DOB's settings."""

    name: str
    gains: PidGains
    dob: DobSettings | None = None

    def batch(self, batch_size: int) -> PidBatch | DobBatch:
        if self.name == "dob":
            assert self.dob is not None
            return DobBatch(self.gains, self.dob, batch_size)
        return PidBatch(self.gains, batch_size)


def residual_base(name: str, current_limit_a: float, dt_s: float, gains: PidGains | None = None,
                  dob: DobSettings | None = None) -> ResidualBaseSpec:
    """The named base at the formulation's current limit and rate; gains/dob default to the config files."""
    from sea_agent.control.baselines import load_dob, load_tuned_gains

    if name == "tuned-pid":
        g = gains or load_tuned_gains()
    elif name == "dob":
        if gains is None or dob is None:
            file_gains, file_dob = load_dob()
            gains, dob = gains or file_gains, dob or file_dob
        g = gains
    else:
        raise ValueError(f"unknown residual base {name!r}: use one of {', '.join(RESIDUAL_BASES)}")
    return ResidualBaseSpec(name, replace(g, output_limit_a=current_limit_a, dt_s=dt_s), dob)
