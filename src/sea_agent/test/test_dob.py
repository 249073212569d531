"""DOB + PID: the Q-filter's response, disturbance rejection on the nominal plant, refused settings."""

from __future__ import annotations

import numpy as np
import pytest

from sea_agent.control.dob import DobController, DobError, DobSettings, IirFilter, NominalModel, butterworth_lowpass
from sea_agent.control.pid import PidController, PidGains

DT = 0.01
MODEL = NominalModel((-1.5, 0.6), (20.0, 10.0))  # poles 0.75 +- 0.19j, zero at -0.5: minimum phase


def response(b: np.ndarray, a: np.ndarray, f_hz: float) -> float:
    z = np.exp(-1j * 2 * np.pi * f_hz * DT * np.arange(len(a)))
    return float(abs(np.dot(b, z) / np.dot(a, z)))


@pytest.mark.parametrize("order", [1, 2, 3])
def test_butterworth_has_unity_dc_gain_and_minus_3_db_at_its_cutoff(order: int) -> None:
    b, a = butterworth_lowpass(order, 5.0, DT)
    assert response(b, a, 0.0) == pytest.approx(1.0, abs=1e-9)
    assert response(b, a, 5.0) == pytest.approx(2 ** -0.5, rel=1e-6)
    assert response(b, a, 40.0) < 0.2 ** order
    assert np.all(np.abs(np.roots(a)) < 1.0)
    f = IirFilter(b, a)  # the step response settles at 1
    assert [f.step(1.0) for _ in range(300)][-1] == pytest.approx(1.0, abs=1e-6)


def plant_run(control, disturbance_a: float, steps: int = 600) -> np.ndarray:
    """The nominal ARX plant with a constant input disturbance; F_d = 30 N from tick 0."""
    f = np.zeros(steps)
    u = np.zeros(steps)
    for k in range(2, steps):
        f[k] = (-MODEL.a[0] * f[k - 1] - MODEL.a[1] * f[k - 2] + MODEL.b[0] * (u[k - 1] + disturbance_a)
                + MODEL.b[1] * (u[k - 2] + disturbance_a))
        u[k] = control(30.0, f[k])
    return 30.0 - f


def test_dob_makes_the_disturbed_plant_look_nominal_to_the_pid() -> None:
    gains = PidGains(kp_a_per_n=0.01, ki_a_per_n_s=0.0, error_filter_hz=0.0)
    err_p = plant_run(PidController(gains).step, disturbance_a=-0.2)
    err_nominal = plant_run(PidController(gains).step, disturbance_a=0.0)
    dob = DobController(gains, DobSettings(MODEL, q_cutoff_hz=3.0, q_order=2))
    err_dob = plant_run(dob.step, disturbance_a=-0.2)
    assert err_p[-1] == pytest.approx(22.5, abs=0.1), "P alone: 30 N - 300 N/A (0.01 e - 0.2 A)"
    # With the disturbance estimated and cancelled, P sees the nominal plant: its own 7.5 N offset only.
    assert err_dob[-1] == pytest.approx(err_nominal[-1], abs=0.1)
    assert dob.disturbance_a == pytest.approx(-0.2, abs=0.005), "the estimate is the injected disturbance"


def test_dob_refuses_non_minimum_phase_models_and_a_q_below_the_relative_degree() -> None:
    with pytest.raises(DobError, match="unit circle"):
        DobSettings(NominalModel((-0.9,), (1.0, 2.0)))
    with pytest.raises(DobError, match="relative degree"):
        DobSettings(MODEL, q_order=0)
    with pytest.raises(DobError, match="b_1"):
        NominalModel((-0.9,), (0.0, 1.0))
    with pytest.raises(DobError, match="cut-off"):
        DobSettings(MODEL, q_cutoff_hz=80.0)


def test_model_round_trip_and_simulation() -> None:
    again = NominalModel.from_mapping(MODEL.as_dict())
    assert again == MODEL
    y = MODEL.simulate(np.ones(400))
    assert y[-1] == pytest.approx(MODEL.dc_gain_n_per_a, rel=1e-6)
