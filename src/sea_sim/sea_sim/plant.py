"""Batched physical model of the linear SEA driving a weighted pendulum (numpy + numba, no ROS).

Drive train, from the power supply to the pendulum (docs/sea_sim.md derives every number)::

    supply (current limit, bus voltage) -> current loop (first-order lag) -> motor rotor
      -> timing belt (stiffness, backlash, tooth skip) -> ball screw + nut (stiction, Coulomb,
      load-dependent and viscous friction) -> ball-nut play -> force sensor, push rod and
      joint connection (stiff, lossy contact; joint play) -> pendulum (arm, end mass, gravity).
    The SEA body (housing) rests on a cantilevered elastic beam: the series compliance.

Degrees of freedom per batch element: pendulum angle, housing (beam deflection), rotor and nut
(both in nut-equivalent linear coordinates relative to the housing), their velocities, and the motor
current: ninth order. Integration is semi-implicit Euler with a fixed internal step; the nut's
stick-slip is Karnopp's model, so stiction holds exactly and stays stable with the stiff springs.

Each element has its own row of packed parameters (``set_element_params``; all share the
integration step), so a batch can hold differently built stands.

Every random event (sensor noise, encoder slip, belt tooth skip) comes from a per-element
xorshift64* stream seeded from ``numpy.random.SeedSequence(seed, spawn_key=(b,))``: the same seed
and the same commands give the same arrays bit for bit, whatever the batch size.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from sea_sim.plant_params import PlantError, PlantParams, default_config_path, load_plant_params

__all__ = [
    "Measurement",
    "PlantError",
    "PlantParams",
    "SeaPlant",
    "Truth",
    "default_config_path",
    "load_plant_params",
]


# ---------------------------------------------------------------------------------------
# Derived constants, packed for the kernel: one row per element (indices are compile-time constants for numba)
# ---------------------------------------------------------------------------------------

(P_DT, P_G, P_MR, P_MS, P_JP, P_TG, P_R, P_BP, P_KF, P_BR, P_ALPHA, P_ILIM, P_VBUS, P_RW, P_KE,
 P_KBELT, P_CBELT, P_HBELT, P_PITCH, P_FSLIP, P_PSLIP, P_FC, P_FS, P_VS, P_BV, P_VSTICK, P_LOAD,
 P_HLINK, P_KCH, P_CCH, P_MH, P_KBEAM, P_CBEAM, P_SIGF, P_VIB, P_VORD, P_SIGI, P_QQ, P_QM, P_PENC,
 P_ENCSTEP, P_ENCMAX, P_BEMF, P_NP) = range(44)

# State columns of one batch element.
(S_Q, S_QD, S_XR, S_VR, S_XN, S_VN, S_XH, S_VH, S_I, S_BOFF, S_EOFF, S_NSLIP_GEAR, S_NSLIP_ENC,
 S_F, S_IT, S_ENC_NEXT, S_NS) = range(17)

# Measurement columns.
M_Q, M_QM, M_F, M_I, M_NM = range(5)


def _pack(p: PlantParams) -> np.ndarray:
    """Derived constants in the kernel's units (nut-equivalent linear coordinates for the drive)."""
    dt = p.integration_step_s
    g_rad_per_m = 2.0 * math.pi * p.belt_ratio / p.screw_lead_m  # motor angle per nut travel
    screw_rad_per_m = 2.0 * math.pi / p.screw_lead_m
    v = np.zeros(P_NP)
    v[P_DT] = dt
    v[P_G] = g_rad_per_m
    v[P_MR] = p.rotor_inertia_kgm2 * g_rad_per_m**2
    v[P_MS] = p.screw_inertia_kgm2 * screw_rad_per_m**2 + p.nut_mass_kg
    # End mass as a point, arm as a uniform bar about the pivot.
    v[P_JP] = (p.pendulum_mass_kg + p.pendulum_arm_mass_kg / 3.0) * p.pendulum_length_m**2
    v[P_TG] = (p.pendulum_mass_kg + 0.5 * p.pendulum_arm_mass_kg) * p.gravity_m_s2 * p.pendulum_length_m
    v[P_R] = p.lever_arm_m
    v[P_BP] = p.pivot_damping_nm_s_per_rad
    v[P_KF] = p.torque_constant_nm_per_a * g_rad_per_m
    v[P_BR] = p.rotor_damping_nm_s_per_rad * g_rad_per_m**2
    v[P_ALPHA] = 1.0 - math.exp(-dt / p.current_time_constant_s)
    v[P_ILIM] = p.supply_current_limit_a
    v[P_VBUS] = p.supply_voltage_v
    v[P_RW] = p.winding_resistance_ohm
    v[P_KE] = p.torque_constant_nm_per_a  # SI: back-EMF constant [V s/rad] equals k_t [N m/A]
    v[P_KBELT] = p.belt_stiffness_n_per_m
    v[P_CBELT] = p.belt_damping_n_s_per_m
    v[P_HBELT] = 0.5 * p.belt_backlash_rad / g_rad_per_m if p.belt_backlash_enabled else 0.0
    v[P_PITCH] = (2.0 * math.pi / p.motor_pulley_teeth) / g_rad_per_m
    v[P_FSLIP] = p.gear_slip_force_n
    v[P_PSLIP] = p.gear_slip_rate_hz * dt if p.gear_slip_enabled else 0.0
    v[P_FC] = p.friction_coulomb_n if p.coulomb_friction_enabled else 0.0
    stiction = p.friction_stiction_n if p.stiction_enabled else p.friction_coulomb_n
    v[P_FS] = stiction if p.coulomb_friction_enabled else 0.0
    v[P_VS] = p.friction_stribeck_velocity_m_s
    v[P_BV] = p.friction_viscous_n_s_per_m if p.viscous_friction_enabled else 0.0
    v[P_VSTICK] = p.stick_velocity_m_s
    v[P_LOAD] = (1.0 / p.screw_efficiency - 1.0) if p.coulomb_friction_enabled else 0.0
    half_gap = 0.0
    if p.nut_backlash_enabled:
        half_gap += 0.5 * p.nut_backlash_m
    if p.joint_backlash_enabled:
        half_gap += 0.5 * p.joint_backlash_m
    v[P_HLINK] = half_gap
    v[P_KCH] = p.chain_stiffness_n_per_m
    v[P_CCH] = p.chain_damping_n_s_per_m
    v[P_MH] = p.housing_mass_kg
    v[P_KBEAM] = p.beam_stiffness_n_per_m
    v[P_CBEAM] = p.beam_damping_n_s_per_m
    v[P_SIGF] = p.force_noise_std_n if p.force_noise_enabled else 0.0
    v[P_VIB] = p.vibration_gain_n_per_rad_s if p.motor_vibration_enabled else 0.0
    v[P_VORD] = p.vibration_order
    v[P_SIGI] = p.current_noise_std_a if p.current_noise_enabled else 0.0
    v[P_QQ] = 2.0 * math.pi / p.joint_encoder_counts if p.encoder_quantization_enabled else 0.0
    v[P_QM] = 2.0 * math.pi / p.motor_encoder_counts if p.encoder_quantization_enabled else 0.0
    v[P_PENC] = p.encoder_slip_rate_hz * dt if p.encoder_slip_enabled else 0.0
    v[P_ENCSTEP] = p.encoder_slip_max_step_rad
    v[P_ENCMAX] = p.encoder_slip_max_offset_rad
    v[P_BEMF] = 1.0 if p.back_emf_limit_enabled else 0.0
    return v


# ---------------------------------------------------------------------------------------
# Kernel
# ---------------------------------------------------------------------------------------

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


@njit(cache=True)
def _uniform(rng: np.ndarray, b: int) -> float:
    """Next uniform [0, 1) of element b's xorshift64* stream (53 random bits)."""
    x = rng[b]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[b] = x
    out = x * np.uint64(0x2545F4914F6CDD1D)
    return float(out >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _normal(rng: np.ndarray, b: int) -> float:
    """Standard normal by Box-Muller (one of the pair; simple and branch-free)."""
    u1 = _uniform(rng, b)
    u2 = _uniform(rng, b)
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def _contact(gap: float, gap_rate: float, half_gap: float, k: float, c: float) -> float:
    """Spring-damper through a dead band of +-half_gap; never pulls across the gap (no sticky contact)."""
    if half_gap <= 0.0:
        return k * gap + c * gap_rate
    if gap > half_gap:
        f = k * (gap - half_gap) + c * gap_rate
        return f if f > 0.0 else 0.0
    if gap < -half_gap:
        f = k * (gap + half_gap) + c * gap_rate
        return f if f < 0.0 else 0.0
    return 0.0


@njit(cache=True)
def _link_force(x: np.ndarray, b: int, p: np.ndarray) -> float:
    """Force in the nut-sensor-joint chain [N], positive in compression (pushing the pendulum to +q)."""
    q = x[b, S_Q]
    xp = p[b, P_R] * math.sin(q)
    vp = p[b, P_R] * math.cos(q) * x[b, S_QD]
    gap = x[b, S_XH] + x[b, S_XN] - xp
    gap_rate = x[b, S_VH] + x[b, S_VN] - vp
    return _contact(gap, gap_rate, p[b, P_HLINK], p[b, P_KCH], p[b, P_CCH])


@njit(cache=True)
def _measure(x: np.ndarray, rng: np.ndarray, p: np.ndarray, meas: np.ndarray, b: int) -> None:
    """Sample the sensors of element b into meas[b] (noise is drawn here, once per step call)."""
    q_enc = x[b, S_Q] + x[b, S_EOFF]
    if p[b, P_QQ] > 0.0:
        q_enc = math.floor(q_enc / p[b, P_QQ] + 0.5) * p[b, P_QQ]
    theta_m = x[b, S_XR] * p[b, P_G]
    q_mot = theta_m
    if p[b, P_QM] > 0.0:
        q_mot = math.floor(q_mot / p[b, P_QM] + 0.5) * p[b, P_QM]
    force = x[b, S_F]
    if p[b, P_SIGF] > 0.0:
        force += p[b, P_SIGF] * _normal(rng, b)
    if p[b, P_VIB] > 0.0:
        # Structure-borne vibration of the motor (torque ripple, commutation) reaching the sensor:
        # amplitude grows with motor speed, frequency is vibration_order x the shaft rotation.
        omega_m = x[b, S_VR] * p[b, P_G]
        force += p[b, P_VIB] * abs(omega_m) * math.sin(p[b, P_VORD] * theta_m)
    current = x[b, S_I]
    if p[b, P_SIGI] > 0.0:
        current += p[b, P_SIGI] * _normal(rng, b)
    meas[b, M_Q] = q_enc
    meas[b, M_QM] = q_mot
    meas[b, M_F] = force
    meas[b, M_I] = current


@njit(cache=True)
def _next_slip_steps(rng: np.ndarray, b: int, p_per_step: float) -> float:
    """Internal steps until the next encoder slip: exponential inter-arrival of a Poisson process."""
    if p_per_step <= 0.0:
        return math.inf
    return -math.log(1.0 - _uniform(rng, b)) / p_per_step


@njit(cache=True)
def _advance(x: np.ndarray, rng: np.ndarray, p: np.ndarray, b: int, cmd_a: float, en: bool, n_sub: int,
             meas: np.ndarray) -> None:
    """Advance element b n_sub internal steps holding the setpoint cmd_a, then sample its sensors."""
    # Element b's constants into locals once: inside the loop LLVM cannot prove p does not alias x.
    dt, G = p[b, P_DT], p[b, P_G]
    inv_mr, inv_ms, inv_jp, inv_mh = 1.0 / p[b, P_MR], 1.0 / p[b, P_MS], 1.0 / p[b, P_JP], 1.0 / p[b, P_MH]
    r, tg, bp, kf, br = p[b, P_R], p[b, P_TG], p[b, P_BP], p[b, P_KF], p[b, P_BR]
    alpha, ilim, vbus, rw = p[b, P_ALPHA], p[b, P_ILIM], p[b, P_VBUS], p[b, P_RW]
    ke, bemf = p[b, P_KE], p[b, P_BEMF] > 0.0
    kbelt, cbelt, hbelt, pitch = p[b, P_KBELT], p[b, P_CBELT], p[b, P_HBELT], p[b, P_PITCH]
    fslip, pslip = p[b, P_FSLIP], p[b, P_PSLIP]
    fc0, fs0, vs, bv, vstick, kload = p[b, P_FC], p[b, P_FS], p[b, P_VS], p[b, P_BV], p[b, P_VSTICK], p[b, P_LOAD]
    hlink, kch, cch, kbeam, cbeam = p[b, P_HLINK], p[b, P_KCH], p[b, P_CCH], p[b, P_KBEAM], p[b, P_CBEAM]
    penc, encstep, encmax = p[b, P_PENC], p[b, P_ENCSTEP], p[b, P_ENCMAX]
    q, qd = x[b, S_Q], x[b, S_QD]
    xr, vr = x[b, S_XR], x[b, S_VR]
    xn, vn = x[b, S_XN], x[b, S_VN]
    xh, vh = x[b, S_XH], x[b, S_VH]
    i = x[b, S_I]
    boff, eoff = x[b, S_BOFF], x[b, S_EOFF]
    enc_next = x[b, S_ENC_NEXT]
    gear_slips, enc_slips = x[b, S_NSLIP_GEAR], x[b, S_NSLIP_ENC]
    # The supply's current limit acts on the setpoint; the power stage off means no current.
    i_set = min(max(cmd_a, -ilim), ilim) if en else 0.0
    for _ in range(n_sub):
        # -- current loop: first-order lag to the setpoint, bounded by the bus voltage
        i_target = i_set
        if bemf and en:
            emf = ke * vr * G
            i_target = min(max(i_target, (-vbus - emf) / rw), (vbus - emf) / rw)
        i += alpha * (i_target - i)
        # -- forces at the present state
        f_belt = _contact(xr - xn - boff, vr - vn, hbelt, kbelt, cbelt)
        sq = math.sin(q)
        cq = math.cos(q)
        f_link = _contact(xh + xn - r * sq, vh + vn - r * cq * qd, hlink, kch, cch)
        # -- housing on the beam: the chain's reaction pushes it back against the beam
        ah = (-kbeam * xh - cbeam * vh - f_link) * inv_mh
        # -- rotor (nut-equivalent coordinates)
        ar = (kf * i - f_belt - br * vr) * inv_mr
        # -- nut: Karnopp stick-slip with Stribeck, Coulomb, load-dependent and viscous friction
        f_ext = f_belt - f_link
        load = kload * abs(f_link)
        fc = fc0 + load
        fs = fs0 + load
        if abs(vn) < vstick:
            if abs(f_ext) <= fs:
                an = 0.0
                vn = 0.0
            else:
                an = (f_ext - math.copysign(fs, f_ext)) * inv_ms
        else:
            sv = vn / vs
            f_fric = math.copysign(fc + (fs - fc) * math.exp(-sv * sv), vn) + bv * vn
            an = (f_ext - f_fric) * inv_ms
        # -- pendulum: actuator torque, gravity, pivot damping
        aq = (f_link * r * cq - tg * sq - bp * qd) * inv_jp
        # -- semi-implicit Euler: velocities first, positions with the new velocities
        vr += ar * dt
        vn_new = vn + an * dt
        if vn != 0.0 and vn_new * vn < 0.0:
            vn_new = 0.0  # friction stops the nut; it does not reverse it within a step
        vn = vn_new
        qd += aq * dt
        vh += ah * dt
        xr += vr * dt
        xn += vn * dt
        xh += vh * dt
        q += qd * dt
        # -- belt tooth skip: an overloaded belt jumps one tooth, relieving its stretch
        if pslip > 0.0 and abs(f_belt) > fslip and _uniform(rng, b) < pslip:
            boff += math.copysign(pitch, f_belt)
            gear_slips += 1.0
        # -- joint encoder slip: the reading jumps, the true angle does not
        enc_next -= 1.0
        if enc_next <= 0.0:
            eoff = min(max(eoff + (2.0 * _uniform(rng, b) - 1.0) * encstep, -encmax), encmax)
            enc_slips += 1.0
            enc_next = _next_slip_steps(rng, b, penc)
    x[b, S_Q], x[b, S_QD] = q, qd
    x[b, S_XR], x[b, S_VR] = xr, vr
    x[b, S_XN], x[b, S_VN] = xn, vn
    x[b, S_XH], x[b, S_VH] = xh, vh
    x[b, S_I] = i
    x[b, S_BOFF], x[b, S_EOFF] = boff, eoff
    x[b, S_ENC_NEXT] = enc_next
    x[b, S_NSLIP_GEAR], x[b, S_NSLIP_ENC] = gear_slips, enc_slips
    x[b, S_F] = _link_force(x, b, p)
    x[b, S_IT] = i_set
    _measure(x, rng, p, meas, b)


@njit(cache=True)
def _step_kernel(x: np.ndarray, rng: np.ndarray, p: np.ndarray, cmd_a: np.ndarray, enabled: np.ndarray,
                 n_sub: int, meas: np.ndarray) -> None:
    """Advance every element n_sub internal steps holding its setpoint, then sample its sensors."""
    for b in range(x.shape[0]):
        _advance(x, rng, p, b, cmd_a[b], enabled[b], n_sub, meas)


# _step_delayed_kernel's answers: all valid, or which argument is not (nothing was stepped then).
_DELAYED_OK, _DELAYED_BAD_PREV, _DELAYED_BAD_CMD, _DELAYED_BAD_DELAY = range(4)


@njit(cache=True)
def _step_delayed_kernel(x: np.ndarray, rng: np.ndarray, p: np.ndarray, prev_a: np.ndarray, cmd_a: np.ndarray,
                         delay: np.ndarray, enabled: np.ndarray, n_sub: int, meas: np.ndarray) -> int:
    """Element b holds prev_a[b] for delay[b] internal steps, then cmd_a[b] for the rest of n_sub.

    Each part is sampled at its end, as two step calls would be: the sample between them draws
    its noise from the element's stream, so the two forms stay equal bit for bit. The arguments
    are checked first (here, as a Python check would cost more than the step): a non-finite
    setpoint or a delay outside [0, n_sub] returns its code before anything moves.
    """
    for b in range(x.shape[0]):
        if not math.isfinite(prev_a[b]):
            return _DELAYED_BAD_PREV
        if not math.isfinite(cmd_a[b]):
            return _DELAYED_BAD_CMD
        if delay[b] < 0 or delay[b] > n_sub:
            return _DELAYED_BAD_DELAY
    for b in range(x.shape[0]):
        d = delay[b]
        if d > 0:
            _advance(x, rng, p, b, prev_a[b], enabled[b], d, meas)
        if n_sub > d:
            _advance(x, rng, p, b, cmd_a[b], enabled[b], n_sub - d, meas)
    return _DELAYED_OK


@njit(cache=True)
def _reset_kernel(x: np.ndarray, rng: np.ndarray, p: np.ndarray, mask: np.ndarray, q0: np.ndarray,
                  clear_offset: bool, meas: np.ndarray) -> None:
    """Put masked elements at rest at q0 with a relaxed chain and belt, zero current."""
    for b in range(x.shape[0]):
        if not mask[b]:
            continue
        xp = p[b, P_R] * math.sin(q0[b])
        x[b, S_Q] = q0[b]
        x[b, S_QD] = 0.0
        x[b, S_XR] = xp
        x[b, S_VR] = 0.0
        x[b, S_XN] = xp
        x[b, S_VN] = 0.0
        x[b, S_XH] = 0.0
        x[b, S_VH] = 0.0
        x[b, S_I] = 0.0
        x[b, S_BOFF] = 0.0
        x[b, S_NSLIP_GEAR] = 0.0
        if clear_offset:
            x[b, S_EOFF] = 0.0
            x[b, S_NSLIP_ENC] = 0.0
        x[b, S_ENC_NEXT] = _next_slip_steps(rng, b, p[b, P_PENC])
        x[b, S_IT] = 0.0
        x[b, S_F] = _link_force(x, b, p)
        _measure(x, rng, p, meas, b)


# ---------------------------------------------------------------------------------------
# Public interface
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Measurement:
    """What the LLC's sensors report, arrays of shape (B,)."""

    q_joint_rad: np.ndarray  # absolute joint encoder: quantized, plus the accumulated slip offset
    q_motor_rad: np.ndarray  # motor encoder (relative, zero at reset), quantized
    force_n: np.ndarray  # inline force sensor: true force + noise + motor vibration
    current_a: np.ndarray  # measured motor current


@dataclass(frozen=True)
class Truth:
    """The plant's true state, arrays of shape (B,) (for tests and analysis only)."""

    q_true_rad: np.ndarray
    q_dot_true_rad_s: np.ndarray
    force_true_n: np.ndarray  # force in the chain at the sensor, without noise
    motor_current_a: np.ndarray  # current flowing in the winding
    motor_pos_rad: np.ndarray  # rotor angle
    encoder_offset_rad: np.ndarray  # accumulated joint-encoder slip
    motor_vel_rad_s: np.ndarray
    nut_pos_m: np.ndarray  # nut travel from its position at q = 0
    current_setpoint_a: np.ndarray  # setpoint after the supply's limit (0 while disabled)
    gear_slips: np.ndarray  # belt tooth skips since the last reset
    encoder_slips: np.ndarray  # encoder slip events since the last offset clearing


class SeaPlant:
    """A batch of independent SEA + pendulum plants advanced together with a fixed internal step.

    Args:
        params: the physical parameters every element starts with (``set_element_params`` changes
            an element's).
        batch_size: number of independent plants B.
        seed: seeds every element's random stream (element b uses spawn key (b,)).
    """

    def __init__(self, params: PlantParams, batch_size: int = 1, seed: int = 0) -> None:
        if not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise PlantError(f"batch_size must be a positive integer, got {batch_size!r}")
        if not isinstance(params, PlantParams):
            raise PlantError(f"params must be a PlantParams, got {type(params).__name__}")
        self._params = params
        self._b = int(batch_size)
        self._p = np.tile(_pack(params), (self._b, 1))  # row b: element b's constants
        self._element_params = [params] * self._b
        self._x = np.zeros((self._b, S_NS))
        self._meas = np.zeros((self._b, M_NM))
        self._rng = np.empty(self._b, dtype=np.uint64)
        for b in range(self._b):
            word = np.random.SeedSequence(int(seed), spawn_key=(b,)).generate_state(1, dtype=np.uint64)[0]
            self._rng[b] = word if word != 0 else np.uint64(0x9E3779B97F4A7C15)  # xorshift needs non-zero
        self._cmd = np.zeros(self._b)
        self._enabled = np.ones(self._b, dtype=np.bool_)
        self._all = np.ones(self._b, dtype=np.bool_)
        self._q0 = np.zeros(self._b)
        self._time_s = 0.0
        self._dt = params.integration_step_s
        self.reset()

    @property
    def params(self) -> PlantParams:
        """The construction parameters (an element's own: ``element_params``)."""
        return self._params

    @property
    def batch_size(self) -> int:
        return self._b

    @property
    def time_s(self) -> float:
        """Simulated time since construction [s] (resets do not rewind it)."""
        return self._time_s

    @property
    def integration_step_s(self) -> float:
        return self._dt

    def reset(self, mask: np.ndarray | None = None, q0_rad: float | np.ndarray = 0.0,
              clear_encoder_offset: bool = True) -> None:
        """Put the masked elements (all if None) at rest at q0_rad with zero current.

        Args:
            mask: bool array (B,), True = reset this element.
            q0_rad: true initial joint angle, scalar or (B,).
            clear_encoder_offset: False keeps the accumulated encoder slip (a reset is not a
                recalibration).
        """
        m = self._all if mask is None else np.asarray(mask, dtype=np.bool_).reshape(-1)
        if m.shape != (self._b,):
            raise PlantError(f"reset mask must have shape ({self._b},), got {np.shape(mask)}")
        q0 = np.broadcast_to(np.asarray(q0_rad, dtype=np.float64), (self._b,)).copy()
        if not np.all(np.isfinite(q0)) or np.any(np.abs(q0) > 1.5):
            raise PlantError(f"q0_rad must be finite and within +-1.5 rad, got {q0_rad!r}")
        _reset_kernel(self._x, self._rng, self._p, m, q0, bool(clear_encoder_offset), self._meas)
        self._cmd[m] = 0.0

    def recalibrate_encoder(self, mask: np.ndarray | None = None) -> None:
        """Zero the joint encoder's slip offset (the operator's recalibration)."""
        m = self._all if mask is None else np.asarray(mask, dtype=np.bool_).reshape(-1)
        self._x[m, S_EOFF] = 0.0
        self._x[m, S_NSLIP_ENC] = 0.0

    def set_encoder_offset(self, offset_rad: float, mask: np.ndarray | None = None) -> None:
        """Put a fixed joint-encoder offset on the masked elements (an evaluation's simulated slip)."""
        m = self._all if mask is None else np.asarray(mask, dtype=np.bool_).reshape(-1)
        if not math.isfinite(offset_rad):
            raise PlantError(f"encoder offset must be finite, got {offset_rad!r}")
        self._x[m, S_EOFF] = float(offset_rad)

    def step(self, current_cmd_a: np.ndarray | float, duration_s: float,
             motor_enabled: np.ndarray | bool = True) -> None:
        """Hold the current setpoint for duration_s (a whole number of internal steps), then sample.

        Args:
            current_cmd_a: current setpoint [A], scalar or (B,); the supply clips it to its limit.
            duration_s: how long to hold it; must be a multiple of integration_step_s.
            motor_enabled: power stage on, scalar or (B,); off means no current (the lag decays it).

        Raises:
            PlantError: a non-finite setpoint, or a duration that is not a whole number of steps.
        """
        n_sub = self._substeps(duration_s)
        if isinstance(current_cmd_a, float | int):
            if not math.isfinite(current_cmd_a):
                raise PlantError(f"current_cmd_a must be finite, got {current_cmd_a!r}")
            self._cmd.fill(current_cmd_a)
        else:
            cmd = np.asarray(current_cmd_a, dtype=np.float64)
            if not np.all(np.isfinite(cmd)):
                raise PlantError("current_cmd_a must be finite")
            self._cmd[:] = cmd
        if isinstance(motor_enabled, bool | np.bool_):
            self._enabled.fill(bool(motor_enabled))
        else:
            self._enabled[:] = np.asarray(motor_enabled, dtype=np.bool_)
        if n_sub == 0:
            return
        _step_kernel(self._x, self._rng, self._p, self._cmd, self._enabled, n_sub, self._meas)
        self._time_s += n_sub * self._dt

    def step_delayed(self, prev_cmd_a: np.ndarray | float, cmd_a: np.ndarray | float,
                     delay_steps: np.ndarray | int, duration_s: float,
                     motor_enabled: np.ndarray | bool = True) -> None:
        """Per-element command latency: element b holds prev_cmd_a[b] for delay_steps[b] internal steps,
        then cmd_a[b] for the rest of duration_s, then samples (one kernel call for the batch).

        For each element this is ``step(prev, d * dt); step(cmd, duration_s - d * dt)`` bit for bit,
        the sample between the two parts included (it draws noise).

        Args:
            prev_cmd_a: setpoint in force until the delay has passed [A], scalar or (B,).
            cmd_a: the new setpoint [A], scalar or (B,).
            delay_steps: integer internal steps of delay, scalar or (B,), each in [0, n_sub] where
                n_sub = duration_s / integration_step_s.
            duration_s: the whole duration; a multiple of integration_step_s.
            motor_enabled: power stage on, scalar or (B,), for the whole duration.

        Raises:
            PlantError: naming the argument that is non-finite, of the wrong shape or type, or out of range.
        """
        n_sub = self._substeps(duration_s)
        prev = self._per_element("prev_cmd_a", prev_cmd_a, np.float64)
        cmd = self._per_element("cmd_a", cmd_a, np.float64)
        if np.asarray(delay_steps).dtype.kind not in "iu":
            raise PlantError(f"delay_steps must be integers (internal steps), got {delay_steps!r}")
        delay = self._per_element("delay_steps", delay_steps, np.int64)
        if np.asarray(motor_enabled).dtype.kind != "b":
            raise PlantError(f"motor_enabled must be true/false, got {motor_enabled!r}")
        enabled = self._per_element("motor_enabled", motor_enabled, np.bool_)
        code = _step_delayed_kernel(self._x, self._rng, self._p, prev, cmd, delay, enabled, n_sub, self._meas)
        if code == _DELAYED_BAD_PREV:
            raise PlantError("prev_cmd_a must be finite")
        if code == _DELAYED_BAD_CMD:
            raise PlantError("cmd_a must be finite")
        if code == _DELAYED_BAD_DELAY:
            raise PlantError(
                f"delay_steps must be in [0, {n_sub}] (the internal steps of duration_s), got {delay_steps!r}"
            )
        # What two step calls leave behind: the new setpoint is the one in force.
        self._cmd[:] = cmd
        self._enabled[:] = enabled
        self._time_s += n_sub * self._dt

    def set_element_params(self, mask_or_index: np.ndarray | int, params: PlantParams) -> None:
        """The chosen elements run with params from their next step or reset; their state is kept.

        Args:
            mask_or_index: a bool mask (B,), an element index, or an integer array of indices.
            params: the new parameters; integration_step_s must equal the plant's (one step for all).

        Raises:
            PlantError: params is not a PlantParams, has another integration_step_s, or the
                elements are out of range.
        """
        if not isinstance(params, PlantParams):
            raise PlantError(f"params must be a PlantParams, got {type(params).__name__}")
        if params.integration_step_s != self._dt:
            raise PlantError(
                f"plant parameter 'integration_step_s': every element steps with the plant's {self._dt} s, "
                f"got {params.integration_step_s} s"
            )
        chosen = self._elements(mask_or_index)
        self._p[chosen] = _pack(params)
        for b in chosen.tolist():
            self._element_params[b] = params

    def element_params(self, b: int) -> PlantParams:
        """The parameters element b runs with."""
        if isinstance(b, bool) or not isinstance(b, int | np.integer) or not 0 <= b < self._b:
            raise PlantError(f"element index must be an integer in [0, {self._b}), got {b!r}")
        return self._element_params[int(b)]

    def _substeps(self, duration_s: float) -> int:
        """Internal steps in duration_s, which must be a whole, non-negative number of them."""
        n_float = duration_s / self._dt if math.isfinite(duration_s) else -1.0
        n_sub = round(n_float)
        if not (n_sub >= 0 and abs(n_float - n_sub) < 1e-6):
            raise PlantError(
                f"duration_s={duration_s!r} is not a non-negative multiple of the "
                f"{self._dt} s integration step"
            )
        return n_sub

    def _per_element(self, name: str, value: Any, dtype: type) -> np.ndarray:
        """A scalar or (B,) argument as a contiguous (B,) array of dtype (the argument itself if it is one)."""
        try:
            arr = np.ascontiguousarray(value, dtype=dtype)  # a scalar comes back as shape (1,)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"{name} must be a number or an array of shape ({self._b},), got {value!r}") from exc
        if arr.shape == (self._b,):
            return arr
        if arr.shape == (1,):
            return np.full(self._b, arr[0], dtype=dtype)
        raise PlantError(f"{name} must be a scalar or of shape ({self._b},), got shape {np.shape(value)}")

    def _elements(self, mask_or_index: Any) -> np.ndarray:
        """Indices of the elements a bool mask (B,), an index or an index array names."""
        arr = np.asarray(mask_or_index)
        if arr.dtype.kind == "b":
            if arr.shape != (self._b,):
                raise PlantError(f"element mask must have shape ({self._b},), got {arr.shape}")
            return np.flatnonzero(arr)
        if arr.dtype.kind not in "iu" or arr.ndim > 1:
            raise PlantError(f"elements must be a bool mask ({self._b},) or integer indices, got {mask_or_index!r}")
        idx = arr.reshape(-1).astype(np.int64)
        if np.any(idx < 0) or np.any(idx >= self._b):
            raise PlantError(f"element index out of range [0, {self._b}): {mask_or_index!r}")
        return idx

    def seed_element(self, b: int, seed: int, spawn: int = 0) -> None:
        """Give element b the random stream element ``spawn`` of ``SeaPlant(params, n, seed)`` would have."""
        word = np.random.SeedSequence(int(seed), spawn_key=(int(spawn),)).generate_state(1, dtype=np.uint64)[0]
        self._rng[b] = word if word != 0 else np.uint64(0x9E3779B97F4A7C15)

    def element_state(self, b: int) -> dict[str, np.ndarray]:
        """A copy of what stepping changes in element b (state, last sample, random stream, command)."""
        return {"x": self._x[b].copy(), "meas": self._meas[b].copy(), "rng": self._rng[b].copy(),
                "cmd": self._cmd[b].copy(), "enabled": self._enabled[b].copy()}

    def set_element_state(self, b: int, state: Mapping[str, np.ndarray]) -> None:
        """Put element b back to an ``element_state`` (the others are untouched)."""
        self._x[b] = state["x"]
        self._meas[b] = state["meas"]
        self._rng[b] = state["rng"]
        self._cmd[b] = state["cmd"]
        self._enabled[b] = state["enabled"]

    def measure(self) -> Measurement:
        """The sensor sample taken at the end of the last step (or reset); copies."""
        m = self._meas
        return Measurement(m[:, M_Q].copy(), m[:, M_QM].copy(), m[:, M_F].copy(), m[:, M_I].copy())

    def sample(self, b: int = 0) -> tuple[float, float, float, float]:
        """Element b's sensors as floats (q_joint_rad, q_motor_rad, force_n, current_a): the LLC's fast path."""
        row = self._meas[b]
        return float(row[M_Q]), float(row[M_QM]), float(row[M_F]), float(row[M_I])

    def force_true_n(self) -> np.ndarray:
        """The true chain force [N], (B,): a cheap subset of truth()."""
        return self._x[:, S_F].copy()

    def truth(self) -> Truth:
        """The true state now; copies."""
        x = self._x
        g = self._p[:, P_G]
        return Truth(
            q_true_rad=x[:, S_Q].copy(),
            q_dot_true_rad_s=x[:, S_QD].copy(),
            force_true_n=x[:, S_F].copy(),
            motor_current_a=x[:, S_I].copy(),
            motor_pos_rad=x[:, S_XR] * g,
            encoder_offset_rad=x[:, S_EOFF].copy(),
            motor_vel_rad_s=x[:, S_VR] * g,
            nut_pos_m=x[:, S_XN].copy(),
            current_setpoint_a=x[:, S_IT].copy(),
            gear_slips=x[:, S_NSLIP_GEAR].astype(np.int64),
            encoder_slips=x[:, S_NSLIP_ENC].astype(np.int64),
        )

    def state_array(self) -> np.ndarray:
        """A copy of the raw state (B, n) for checkpointing or determinism checks."""
        return self._x.copy()

    def rng_state(self) -> np.ndarray:
        """A copy of the per-element random stream states."""
        return self._rng.copy()
