"""An excitation trial (``trial --excite``): the robot on a stand, every joint swept by a chirp.

A trot's log identifies little of the actuators (docs/calibration.md): the joints move through a narrow band
of speeds and loads, the same in every cycle. On a stand, with the feet in the air, each joint follows
q_d(t) = q_0 + A e(t) sin(phi(t)) about the pose it started in, phi a linear chirp from ``f_start`` to
``f_end`` Hz over the sweep and e(t) a smooth ramp in and out (no jump at the start or the end). The
sweep crosses each leg's resonance on its PD gains, so velocities, pressures and flows cover a wide
band, and friction and leakage show where the motion reverses.

Safe by construction, checked before anything is enabled (:meth:`Excitation.check`): the largest desired
velocity A (2 pi f_end + pi / (2 ramp)) is below the supervisor's velocity limit and, times the 4 ms
cycle, below its slew limit, the gains within its gain limits, no feed-forward,
and A is cut per joint so that q_0 +- A stays inside the joint's range less its soft margin. On hardware
the operator puts the robot on the stand; in rehearsal the simulated trunk is bolted to one
(:meth:`hyq_cosim.multibody.model.HyQModel.hold_base`)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

STAND_LIFT = 0.25           # m: the stand lifts the trunk this far above its standing height (feet clear)
KINDS = ("haa", "hfe", "kfe")


@dataclass(frozen=True)
class Excitation:
    duration: float = 12.0                  # s of sweep
    f_start: float = 0.5                    # Hz
    f_end: float = 6.0                      # Hz
    ramp: float = 1.0                       # s of ramp in and out
    amplitude: dict = field(default_factory=lambda: {"haa": 0.08, "hfe": 0.15, "kfe": 0.15})    # rad
    kp: dict = field(default_factory=lambda: {"haa": 200.0, "hfe": 200.0, "kfe": 200.0})       # N m/rad
    kd: dict = field(default_factory=lambda: {"haa": 6.0, "hfe": 6.0, "kfe": 6.0})             # N m s/rad

    def to_dict(self) -> dict:
        return asdict(self)

    def check(self, limits, period: float) -> None:
        """A clear error, before any board is enabled, for a sequence the supervisor would stop."""
        if not (self.duration > 2 * self.ramp > 0 and 0 < self.f_start <= self.f_end):
            raise ValueError(f"excitation: need duration > 2 ramp > 0 and 0 < f_start <= f_end; got duration "
                             f"{self.duration} s, ramp {self.ramp} s, f {self.f_start}..{self.f_end} Hz")
        for name in ("amplitude", "kp", "kd"):
            if set(getattr(self, name)) != set(KINDS):
                raise ValueError(f"excitation.{name}: give one value per joint kind {KINDS}")
        a = max(self.amplitude.values())
        slew = self.peak_velocity(a) * period
        if slew >= limits.slew:
            raise ValueError(f"excitation: {slew:.3f} rad of q_d per {period * 1e3:g} ms cycle at {self.f_end} Hz "
                             f"and {a} rad reaches the supervisor's slew limit {limits.slew} rad: lower f_end or "
                             "the amplitude")
        velocity = self.peak_velocity(a)
        if velocity >= limits.velocity:
            raise ValueError(f"excitation: a desired velocity of {velocity:.2f} rad/s reaches the supervisor's "
                             f"{limits.velocity} rad/s: lower f_end or the amplitude")
        for kind in KINDS:
            if not (0 <= self.kp[kind] <= limits.kp_max and 0 <= self.kd[kind] <= limits.kd_max):
                raise ValueError(f"excitation: the {kind} gains kp {self.kp[kind]}, kd {self.kd[kind]} must be within "
                                 f"the supervisor's [0, {limits.kp_max}] and [0, {limits.kd_max}]")

    def peak_velocity(self, a: float) -> float:
        return a * (2 * math.pi * self.f_end + math.pi / (2 * self.ramp))

    def amplitudes(self, q0: np.ndarray, kinds: list[str], lower, upper, margin: float) -> np.ndarray:
        """Per joint: the kind's amplitude, cut so that q0 +- A stays within the range less ``margin``."""
        room = np.minimum(q0 - (np.asarray(lower) + margin), (np.asarray(upper) - margin) - q0)
        a = np.array([self.amplitude[k] for k in kinds])
        return np.clip(np.minimum(a, 0.9 * room), 0.0, None)

    def gains(self, kinds: list[str]) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.kp[k] for k in kinds]), np.array([self.kd[k] for k in kinds])

    def envelope(self, t: float) -> tuple[float, float]:
        """The ramp e(t) and its rate: a smoothstep in, 1, a smoothstep out, 0 after the sweep."""
        def smooth(s):
            s = min(max(s, 0.0), 1.0)
            return 3 * s * s - 2 * s ** 3, 6 * s * (1 - s)
        if t <= self.ramp:
            e, de = smooth(t / self.ramp)
            return e, de / self.ramp
        if t >= self.duration - self.ramp:
            e, de = smooth((self.duration - t) / self.ramp)
            return e, -de / self.ramp
        return 1.0, 0.0

    def reference(self, t: float, q0: np.ndarray, amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q_d and qd_d at time t of the sweep (q0 after it)."""
        if t >= self.duration:
            return q0.copy(), np.zeros_like(q0)
        rate = (self.f_end - self.f_start) / self.duration
        phase = 2 * math.pi * (self.f_start * t + 0.5 * rate * t * t)
        dphase = 2 * math.pi * (self.f_start + rate * t)
        e, de = self.envelope(t)
        q_d = q0 + amplitude * e * math.sin(phase)
        qd_d = amplitude * (de * math.sin(phase) + e * dphase * math.cos(phase))
        return q_d, qd_d
