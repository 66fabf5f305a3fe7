"""The Reactive Controller Framework (RCF) of the seed paper as one CasADi function.

``rcf(state, t, params, v_des) -> q_d, qd_d, tau_ff, kp, kd, feet_des, stance`` where

- ``state`` (29): roll, pitch, angular velocity in the base frame (3), joint angles (12), joint velocities (12);
- ``t``: time since the start [s]; ``params``: the learning variables (:data:`LEARNING_VARIABLES`);
- ``v_des``: desired forward speed [m/s], which sets the length of the smooth start-up ramp.

Motion generation (per foot a phase oscillator, trot offsets LF/RH 0, RF/LH 1/2): stance while the phase
is below the duty factor D, the foot moving straight back along the ground from +Ls/2 to -Ls/2 (speed
Ls f / D); swing along the upper half of an ellipse of half-length Ls/2 and height Hs. Step length and
height ramp in smoothly over the start-up (the acceleration phase the cost discards). Inverse kinematics
gives q_d; CasADi differentiates it in time for qd_d and qdd_d.

Motion control, eq. (1) of the seed: tau = InvDyn(q_d, qd_d, qdd_d) + K_P (q_d - q) + K_D (qd_d - qd).
InvDyn is each leg's recursive Newton-Euler minus J^T f, with f the ground force that the stance feet
share: the robot's weight plus the trunk controller's roll and pitch moments (PD), distributed by
weighted least squares over the stance feet. The foot's Cartesian stiffness is a mixture of 10 von Mises
basis functions over the swing phase (lift-off to touch-down), a constant in stance, with critical
damping D = 2 sqrt(k) Lambda^(1/2) from the leg's operational-space inertia Lambda; joint gains
Kp = J^T K J, Kd = J^T D J (positive semi-definite). The actuator boards take the diagonal; the full
matrices come from :meth:`RCF.gain_matrices`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .kinematics import LegKinematics, robot_kinematics

N_BASIS = 10
TROT_OFFSETS = (0.0, 0.5, 0.5, 0.0)     # LF, RF, LH, RH
STATE_SIZE = 29


@dataclass(frozen=True)
class Variable:
    name: str
    group: str
    default: float
    lower: float
    upper: float
    unit: str


def _learning_variables() -> tuple[Variable, ...]:
    v = [Variable("step_height", "gait", 0.08, 0.02, 0.15, "m"),
         Variable("step_length", "gait", 0.16, 0.0, 0.30, "m"),
         Variable("step_frequency", "gait", 1.7, 0.8, 3.0, "Hz"),
         Variable("duty_factor", "gait", 0.6, 0.5, 0.9, "-")]
    v += [Variable(f"swing_stiffness_{k}", "impedance", 1500.0, 100.0, 6000.0, "N/m") for k in range(N_BASIS)]
    v += [Variable("kp_roll", "trunk", 1000.0, 0.0, 3000.0, "N m/rad"),
          Variable("kd_roll", "trunk", 150.0, 0.0, 600.0, "N m s/rad"),
          Variable("kp_pitch", "trunk", 1000.0, 0.0, 3000.0, "N m/rad"),
          Variable("kd_pitch", "trunk", 150.0, 0.0, 600.0, "N m s/rad")]
    return tuple(v)


# Defaults: gait and trunk gains from HYQ_FACTS' controller defaults and a feasible trot; the swing
# stiffness gives joint gains of the order of the RCF's 150-250 N m/rad. Bounds: the admissible region.
LEARNING_VARIABLES = _learning_variables()
GROUPS = ("gait", "impedance", "trunk")


def group_slice(group: str) -> slice:
    idx = [i for i, v in enumerate(LEARNING_VARIABLES) if v.group == group]
    if not idx:
        raise KeyError(f"unknown group {group!r}; groups: {', '.join(GROUPS)}")
    return slice(idx[0], idx[-1] + 1)


def default_params() -> np.ndarray:
    return np.array([v.default for v in LEARNING_VARIABLES])


def bounds() -> tuple[np.ndarray, np.ndarray]:
    return (np.array([v.lower for v in LEARNING_VARIABLES]), np.array([v.upper for v in LEARNING_VARIABLES]))


def params_to_dict(params) -> dict[str, float]:
    return {v.name: float(x) for v, x in zip(LEARNING_VARIABLES, params)}


def params_from_dict(values: dict[str, float], base: np.ndarray | None = None) -> np.ndarray:
    p = default_params() if base is None else np.array(base, float)
    names = [v.name for v in LEARNING_VARIABLES]
    for k, x in values.items():
        if k not in names:
            raise ValueError(f"unknown learning variable {k!r}; known: {', '.join(names)}")
        p[names.index(k)] = float(x)
    return p


class ParameterError(ValueError):
    """Learning variables outside their admissible region, or a gait the legs cannot reach."""


@dataclass(frozen=True)
class RCFSettings:
    """Fixed settings of the controller (not learned)."""
    nominal_feet: tuple = ((0.375, 0.28, -0.60), (0.375, -0.28, -0.60),
                           (-0.375, 0.28, -0.60), (-0.375, -0.28, -0.60))   # [C HYQ_FACTS: RCF options]
    stance_stiffness: float = 3000.0     # N/m, the constant stance impedance
    transition: float = 0.05             # phase window of the stance-weight ramps at TD and LO
    basis_margin: float = 0.05           # the von Mises centres cover [LO - margin, TD + margin]
    ramp_min: float = 1.0                # s, shortest start-up ramp
    ramp_accel: float = 0.5              # m/s^2: ramp length v_des / ramp_accel if longer
    gravity: float = 9.81
    force_regularisation: float = 1e-4
    inertia_regularisation: float = 1e-3  # 1/kg: caps the operational-space inertia near singularities


def _smoothstep(x):
    x = ca.fmin(ca.fmax(x, 0), 1)
    return x * x * (3 - 2 * x)


def _sqrtm_spd(A, iterations: int = 10):
    """Principal square root of a symmetric positive definite 3x3 matrix (Denman-Beavers, scaled; 10
    iterations reach 1e-14 relative over the legs' workspace, including near-singular poses)."""
    s = ca.trace(A) / 3
    Y, Z = A / s, ca.SX.eye(3)
    for _ in range(iterations):
        Y, Z = 0.5 * (Y + ca.inv(Z)), 0.5 * (Z + ca.inv(Y))
    return Y * ca.sqrt(s)


def von_mises_basis(phase, duty, settings: RCFSettings = RCFSettings()):
    """The N_BASIS normalised von Mises activations over the swing phase (phase in [0, 1))."""
    lo, hi = duty - settings.basis_margin, 1.0 + settings.basis_margin
    spacing = (hi - lo) / (N_BASIS - 1)
    kappa = 1.0 / (2 * math.pi * spacing) ** 2
    psi = [ca.exp(kappa * (ca.cos(2 * math.pi * (phase - (lo + k * spacing))) - 1)) for k in range(N_BASIS)]
    total = sum(psi)
    return [p / total for p in psi]


def stance_weight(phase, duty, settings: RCFSettings = RCFSettings()):
    """1 in stance, 0 in swing, linear ramps of width `transition` after touch-down and before lift-off."""
    d = settings.transition
    return ca.fmin(ca.fmax(ca.fmin(phase / d, (duty - phase) / d), 0), 1)


class RCF:
    """Builds the controller function for a quadruped description (legs in the order LF, RF, LH, RH)."""

    def __init__(self, robot, settings: RCFSettings = RCFSettings()):
        self.robot, self.settings = robot, settings
        self.legs: list[LegKinematics] = robot_kinematics(robot)
        self.mass = float(robot.total_mass)
        self.trunk_com = np.array(robot.trunk.inertial.com, float)
        self.function = self._build()

    # ---- pieces --------------------------------------------------------------------------------
    def foot_reference(self, t, params, v_des):
        """Desired foot positions (base frame), one SX 3-vector per leg, and the phases."""
        s = self.settings
        hs, ls, f, duty = params[0], params[1], params[2], params[3]
        ramp_time = ca.fmax(s.ramp_min, v_des / s.ramp_accel)
        a = _smoothstep(t / ramp_time)
        feet, phases = [], []
        for k in range(4):
            phase = ca.fmod(f * t + TROT_OFFSETS[k], 1.0)
            in_stance = phase < duty
            sw = (phase - duty) / (1 - duty)
            x = ca.if_else(in_stance, a * ls * (0.5 - phase / duty), -a * ls / 2 * ca.cos(math.pi * sw))
            z = ca.if_else(in_stance, 0.0, a * hs * ca.sin(math.pi * sw))
            feet.append(ca.DM(s.nominal_feet[k]) + ca.vertcat(x, 0, z))
            phases.append(phase)
        return feet, phases

    def _build(self) -> ca.Function:
        s = self.settings
        state, t, params, v_des = ca.SX.sym("state", STATE_SIZE), ca.SX.sym("t"), \
            ca.SX.sym("params", len(LEARNING_VARIABLES)), ca.SX.sym("v_des")
        roll, pitch, omega = state[0], state[1], state[2:5]
        q, qd = state[5:17], state[17:29]
        duty = params[3]
        weights = params[group_slice("impedance")]
        kp_r, kd_r, kp_p, kd_p = (params[i] for i in range(group_slice("trunk").start, group_slice("trunk").stop))
        feet, phases = self.foot_reference(t, params, v_des)
        # gravity and world vertical in the base frame (R = Rz Ry(pitch) Rx(roll); yaw does not matter)
        cr, sr, cp, sp = ca.cos(roll), ca.sin(roll), ca.cos(pitch), ca.sin(pitch)
        up = ca.vertcat(-sp, cp * sr, cp * cr)
        g_base = -s.gravity * up
        # stance feet share the weight and the trunk controller's moments (weighted least squares)
        c = [stance_weight(phases[k], duty, s) for k in range(4)]
        feet_now = [leg.fk(q[3 * k:3 * k + 3]) for k, leg in enumerate(self.legs)]
        moment_roll = kp_r * (0 - roll) - kd_r * omega[0]
        moment_pitch = kp_p * (0 - pitch) - kd_p * omega[1]
        A = ca.horzcat(*[c[k] * ca.vertcat(1, feet_now[k][1] - self.trunk_com[1],
                                          -(feet_now[k][0] - self.trunk_com[0])) for k in range(4)])
        b = ca.vertcat(self.mass * s.gravity, moment_roll, moment_pitch)
        gvec = A.T @ ca.solve(A @ A.T + s.force_regularisation * ca.SX.eye(3), b)
        outs = {k: [] for k in ("q_d", "qd_d", "tau_ff", "kp", "kd")}
        full_kp, full_kd = [], []
        for k, leg in enumerate(self.legs):
            qk, qdk = q[3 * k:3 * k + 3], qd[3 * k:3 * k + 3]
            q_des = leg.ik(feet[k])
            qd_des = ca.jacobian(q_des, t)
            qdd_des = ca.jacobian(qd_des, t)
            f_ground = c[k] * gvec[k] * up
            J = leg.jacobian(qk)
            tau_id = leg.rnea(q_des, qd_des, qdd_des, g_base, ca.DM.zeros(3)) - J.T @ f_ground
            # Cartesian impedance: swing profile from the von Mises mixture, constant in stance
            basis = von_mises_basis(phases[k], duty, s)
            k_swing = sum(w * phi for w, phi in zip(ca.vertsplit(weights), basis))
            stiff = c[k] * s.stance_stiffness + (1 - c[k]) * k_swing
            M = leg.mass_matrix(qk)
            # damped inverse: bounded effective mass at kinematic singularities (a straight leg)
            Lam = ca.inv(J @ ca.solve(M, J.T) + s.inertia_regularisation * ca.SX.eye(3))
            Lam = 0.5 * (Lam + Lam.T)
            Dc = 2 * ca.sqrt(stiff) * _sqrtm_spd(Lam)
            Kp = stiff * (J.T @ J)
            Kd = J.T @ Dc @ J
            outs["q_d"].append(q_des)
            outs["qd_d"].append(qd_des)
            outs["tau_ff"].append(tau_id)
            outs["kp"].append(ca.diag(Kp))
            outs["kd"].append(ca.diag(Kd))
            full_kp.append(ca.reshape(Kp, 9, 1))
            full_kd.append(ca.reshape(Kd, 9, 1))
        res = [ca.vertcat(*outs[k]) for k in ("q_d", "qd_d", "tau_ff", "kp", "kd")]
        res += [ca.vertcat(*feet), ca.vertcat(*c)]
        names_in = ["state", "t", "params", "v_des"]
        names_out = ["q_d", "qd_d", "tau_ff", "kp", "kd", "feet_des", "stance"]
        self.gains_function = ca.Function("rcf_gains", [state, t, params, v_des],
                                          [ca.vertcat(*full_kp), ca.vertcat(*full_kd)], names_in, ["Kp", "Kd"])
        # common-subexpression elimination merges the kinematics the leg functions recompute (-15 %)
        return ca.Function("rcf", [state, t, params, v_des], res, names_in, names_out, {"cse": True})

    # ---- numeric helpers -----------------------------------------------------------------------
    def __call__(self, state, t, params, v_des):
        out = self.function(state, t, params, v_des)
        return {name: np.array(o).ravel() for name, o in zip(self.function.name_out(), out)}

    def gain_matrices(self, state, t, params, v_des):
        Kp, Kd = self.gains_function(state, t, params, v_des)
        return np.array(Kp).reshape(4, 3, 3), np.array(Kd).reshape(4, 3, 3)

    def check_params(self, params) -> np.ndarray:
        """The learning variables checked against the admissible region and the legs' reach."""
        p = np.asarray(params, float)
        if p.shape != (len(LEARNING_VARIABLES),):
            raise ParameterError(f"params must have {len(LEARNING_VARIABLES)} values, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            bad = [v.name for v, x in zip(LEARNING_VARIABLES, p) if not math.isfinite(x)]
            raise ParameterError(f"learning variable(s) {bad} are not finite")
        problems = [f"{v.name} = {x:g} {v.unit} outside [{v.lower:g}, {v.upper:g}]"
                    for v, x in zip(LEARNING_VARIABLES, p) if not v.lower <= x <= v.upper]
        if not 0 < p[3] < 1:
            problems.append(f"duty_factor = {p[3]:g} must be in (0, 1)")
        if problems:
            raise ParameterError("learning variables outside the admissible region: " + "; ".join(problems))
        hs, ls = p[0], p[1]
        for k, leg in enumerate(self.legs):
            for dx, dz in ((ls / 2, 0.0), (-ls / 2, 0.0), (0.0, hs), (ls / 2 * 0.7, hs * 0.7)):
                target = np.array(self.settings.nominal_feet[k]) + np.array([dx, 0.0, dz])
                qk = leg.ik(target)
                reach = np.array(leg.fk(qk)).ravel()
                if np.abs(reach - target).max() > 1e-6 or np.any(qk < leg.lower - 1e-9) or np.any(qk > leg.upper + 1e-9):
                    raise ParameterError(
                        f"step_length = {ls:g} m, step_height = {hs:g} m: leg {leg.name} cannot reach the foot "
                        f"position {np.round(target, 3).tolist()} within its joint ranges")
        return p
