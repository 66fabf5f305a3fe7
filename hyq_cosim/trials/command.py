"""A trot that follows a speed command through a policy library (issue 25, "the controller follows a
command").

Once the start-up ramp is over, at every controller tick the RCF's learning variables are the library's
policy at the commanded speed on the terrain class the robot reads from its own signals
(:class:`controllers.terrain.TerrainClassifier`). Three things keep the change smooth:
- **Rate limit.** The commanded speed moves towards the profile's target by at most ``accel`` per
  second, so that the policy changes by a hair per tick.
- **Terrain blend.** A change of terrain class blends the two classes' policies over ``blend_time``.
- **Phase kept.** A new step frequency rescales the RCF's clock so that every leg's phase f t stays where
  it was (:func:`phase_kept_clock`), past the start-up ramp.

Changed only at gait-cycle boundaries instead (as an on-robot learning changes its rollouts), a speed
step of 0.15 m/s moved the hips' setpoints by more than the supervisor's 0.05 rad slew limit in one tick
(measured: HOLD at LF and LH HFE, 0.2 -> 1.0 m/s with 0.25 m/s^2).

The trot runs through :func:`hyq_cosim.trials.trial.run_trial`; :func:`follow_command` rehearses it
(simulated CAN boards, the supervisor's checks live). A terrain class the library cannot give at the
commanded speed is not blended in (stones at 1.0 m/s, from a library built without them), and a command that
leaves a blended-in class's speeds waits at its edge until the class is blended out.

    from hyq_cosim.tuning.library import PolicyLibrary
    from hyq_cosim.trials.command import follow_command
    summary = follow_command(PolicyLibrary.load("lib.json"), [(0, 0.2), (12, 1.0), (26, 0.5)],
                             duration=40, out="runs/command")
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controllers.layout import MEMORY
from controllers.rcf import Params
from controllers.terrain import TerrainClassifier

STEP_FREQUENCY = Params.index("step_frequency")
# telemetry columns (hyq_cosim.trials.trial's rows): q, stance flags, the IMU's roll and pitch
Q, STANCE, IMU_ROLL, IMU_PITCH = slice(1, 13), slice(73, 77), 80, 81


def phase_kept_clock(ctrl, tau: float, f_old: float, f_new: float, ramp: float) -> float:
    """The RCF's clock for a new step frequency with the gait's phase f t unchanged, whole cycles added
    if that would fall back into the start-up ramp; the controller's memory of its last tick moved with it."""
    phase = f_old * tau
    shifted = phase / f_new
    if shifted < ramp:
        shifted += math.ceil((ramp - shifted) * f_new) / f_new
    ctrl.memory[MEMORY.previous_time] += shifted - tau
    return shifted


def check_profile(profile) -> list[tuple[float, float]]:
    """``[(t, v), ...]``: from time t [s] on, the target speed v [m/s]; times increasing from 0."""
    try:
        steps = [(float(t), float(v)) for t, v in profile]
    except (TypeError, ValueError):
        raise ValueError(f"profile = {profile!r}: give [(t, v), ...], from t [s] on the speed v [m/s]") from None
    if not steps or steps[0][0] != 0.0 or any(b[0] <= a[0] for a, b in zip(steps, steps[1:])):
        raise ValueError(f"profile = {profile!r}: the times must start at 0 and increase")
    return steps


def start_up_ramp(v_max: float) -> float:
    """The RCF's start-up ramp [s] for a trot whose fastest target is ``v_max``."""
    from hyq_cosim.cosim.controller import hyq_rcf
    s = hyq_rcf().settings
    return max(s.ramp_min, v_max / s.ramp_accel)


def shortest_command_trot(profile) -> float:
    """The shortest trot [s] that measures ``profile``: the start-up ramp, SETTLE s to settle, and a second
    of steady trot."""
    return start_up_ramp(max(v for _, v in check_profile(profile))) + SETTLE + 1.0


class CommandSession:
    """The session hooks of :func:`~hyq_cosim.trials.trial.run_trial` (``gait_time``, ``observed``)."""

    def __init__(self, library, profile, period: float, *, terrain: str = "auto", accel: float = 0.25,
                 blend_time: float = 2.0, start_terrain: str = "flat", duration: float = math.inf):
        self.profile = check_profile(profile)
        if not accel > 0:
            raise ValueError(f"accel = {accel!r} m/s^2 must be positive")
        if terrain != "auto" and terrain not in library.terrains:
            raise ValueError(f"terrain = {terrain!r}: auto (read from the robot's signals) or one of the "
                             f"library's {', '.join(library.terrains)}")
        self.terrain = start_terrain if terrain == "auto" else terrain
        self.start_terrain = self.terrain
        self.auto = terrain == "auto"
        for _, v in self.profile:                        # every target the library can give, before the trot
            library.policy(v, self.terrain)
        self.library, self.period, self.accel = library, float(period), float(accel)
        self.v_max = max(v for _, v in self.profile)
        # the RCF's v_des only sets its start-up ramp: the fastest target's, so no later change re-enters it
        self.ramp = start_up_ramp(self.v_max)
        if not blend_time > 0:
            raise ValueError(f"blend_time = {blend_time!r} s must be positive")
        self.blend_time = float(blend_time)
        self.v = self.profile[0][1]
        self.weights = {t: float(t == self.terrain) for t in library.terrains}
        self.params = library.policy(self.v, self.terrain)
        self.tau = -self.period
        self.classifier = TerrainClassifier()
        from hyq_cosim.robot.description import load_hyq
        self.legs = load_hyq().legs                      # the feet from the joint angles (observed)
        self.changes: list[dict] = []      # every 0.1 s after the start-up: time, target, speed, terrain, label
        self.log_every = max(1, int(round(0.1 / period)))
        self.max_cycles = int(math.ceil(duration / period)) if math.isfinite(duration) else 10 ** 9

    def target(self, t: float) -> float:
        return [v for t0, v in self.profile if t0 <= t + 1e-9][-1]

    def covers(self, terrain: str, v: float) -> bool:
        speeds = self.library.speeds(terrain)
        return bool(speeds) and speeds[0] - 1e-9 <= v <= speeds[-1] + 1e-9

    def _policy(self) -> np.ndarray:
        """The library's policy at the current speed, the terrain classes mixed by their weights
        (renormalised)."""
        mix = {t: w for t, w in self.weights.items() if w > 0}        # each covers the speed (gait_time)
        total = sum(mix.values())
        return np.asarray(sum(w / total * self.library.policy(self.v, t) for t, w in mix.items()), float)

    def gait_time(self, k: int, ctrl) -> float:
        if k == 0:
            ctrl.params[:] = self.params
            ctrl.v_des[0] = self.v_max
            self.tau = 0.0
            return self.tau
        tau = self.tau + self.period
        if tau >= self.ramp:                          # past the start-up: follow the command, tick by tick
            target = self.target(k * self.period)
            step = self.accel * self.period
            v = self.v + float(np.clip(target - self.v, -step, step))
            label = self.classifier.label if self.auto else None
            if label in self.library.terrains and label != self.terrain and self.covers(label, self.v) \
                    and self.covers(label, target):       # only a class the library has at these speeds
                self.terrain = label
            if not self.covers(self.terrain, target):      # the command leaves the class: back to the start's
                self.terrain = self.start_terrain
            moved = False
            for t in self.weights:                    # the terrain classes blend over blend_time
                w = self.weights[t]
                goal = 1.0 if t == self.terrain else 0.0
                self.weights[t] = w + float(np.clip(goal - w, -self.period / self.blend_time, self.period / self.blend_time))
                moved |= self.weights[t] != w
            for t, w in self.weights.items():          # the speed leaves a class's range once it is blended out
                if w > 0:
                    speeds = self.library.speeds(t)
                    v = min(max(v, speeds[0]), speeds[-1])
            moved |= v != self.v
            if moved:
                self.v = v
                f_old = float(self.params[STEP_FREQUENCY])
                self.params = self._policy()
                ctrl.params[:] = self.params
                tau = phase_kept_clock(ctrl, tau, f_old, float(self.params[STEP_FREQUENCY]), self.ramp)
            if k % self.log_every == 0:
                self.changes.append({"t": k * self.period, "target": target, "speed": self.v,
                                     "terrain": self.terrain, "label": label,
                                     "step_frequency": float(self.params[STEP_FREQUENCY])})
        self.tau = tau
        return tau

    def observed(self, k: int, row, plant_state) -> None:
        from hyq_cosim.robot.description import leg_forward_kinematics
        q = np.asarray(row[Q], float)

        def feet():           # the legs' kinematics, only on the ticks the classifier measures
            return np.array([leg_forward_kinematics(leg, q[3 * i:3 * i + 3]) for i, leg in enumerate(self.legs)])
        self.classifier.update(k * self.period, np.asarray(row[STANCE]) > 0.5, feet, row[IMU_ROLL], row[IMU_PITCH])


def follow_command(library, profile, *, duration: float, out, scenario="flat-0.5", terrain: str = "auto",
                   accel: float = 0.25, seed: int | None = None, start_terrain: str | None = None,
                   keep_session: bool = False, stones_x: tuple[float, float] | None = None) -> dict:
    """A rehearsed trot of ``duration`` s on ``scenario``'s ground (a name, a .toml or a Scenario)
    following ``profile`` (see :class:`CommandSession`); the trial's summary plus ``changes`` (every 0.1 s:
    the command and the terrain) and ``segments`` (each target's steady part and its mean speed). The trial
    summary's cycle statistics and cost terms assume one gait at one speed: here they are the first
    policy's. ``start_terrain``: the class the trot starts on (default: the scenario's ground kind if the
    library has it, else flat); ``keep_session``: the session under ``"session"`` in the returned dict;
    ``stones_x``: a mission's stone field, shaded in ``command.png`` where the trunk was over it."""
    from hyq_cosim.cosim.scenario import Scenario, load_scenario
    from hyq_cosim.rundir import write_json
    from hyq_cosim.trials.online import walkway
    from hyq_cosim.trials.trial import run_trial
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} must be a positive number of seconds")
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if start_terrain is None:
        start_terrain = sc.model.terrain.kind if sc.model.terrain.kind in library.terrains else "flat"
    session = CommandSession(library, profile, sc.controller_period, terrain=terrain, accel=accel,
                             start_terrain=start_terrain, duration=duration)
    shortest = shortest_command_trot(session.profile)
    if duration < shortest:             # before anything runs: a shorter trot has no steady part to measure
        raise ValueError(f"duration = {duration:g} s: a command trot needs at least {shortest:.1f} s (the start-up "
                         f"ramp of {session.ramp:.1f} s, {SETTLE:g} s to settle, and a second of steady trot)")
    from dataclasses import replace
    # the ground as long as the profile's fastest target walks in the whole trot
    sc = walkway(replace(sc, desired_speed=max(sc.desired_speed, session.v_max)), duration)
    sc = sc.with_overrides(params=session.params, seed=seed)
    out = Path(out)
    summary = run_trial(sc, duration, out, rehearse=True, session=session,
                        params_info={"params_source": "policy library, following a command"})
    summary = {**{k: v for k, v in summary.items() if k not in ("params", "cost_terms", "cycle", "cot_mech")},
               "profile": session.profile, "changes": session.changes}
    rows = np.genfromtxt(out / "telemetry.csv", delimiter=",", names=True)
    summary["segments"] = steady_segments(rows, session) if rows.size > 1 else []
    write_json(out / "command.json", summary, default=float)
    if rows.size > 1:
        command_figure(out, session, summary["segments"], rows, stones_x=stones_x)
    return {**summary, "session": session} if keep_session else summary


SETTLE = 2.0    # [s] after the command first holds a target, before its steady part


def steady_segments(rows, session: CommandSession, settle: float = SETTLE) -> list[dict]:
    """Per target of the profile, its steady part: from ``settle`` s after the command (the session's
    log) first held the target, never before the start-up ramp plus ``settle``, to the next target; the
    target and the trunk's mean forward speed along its heading there (NaN where the command never got
    there)."""
    t = rows["t"]
    heading = rows["yaw"]
    forward = rows["vx"] * np.cos(heading) + rows["vy"] * np.sin(heading)
    profile = session.profile
    ends = [t0 for t0, _ in profile[1:]] + [float(t[-1]) + session.period]
    out = []
    for (t0, v), t1 in zip(profile, ends):
        held = [c["t"] for c in session.changes if t0 - 1e-9 <= c["t"] < t1 and abs(c["speed"] - v) < 1e-9]
        start = max(held[0], session.ramp) + settle if held else math.inf
        keep = (t >= start) & (t < t1)
        mean = float(forward[keep].mean()) if keep.any() else math.nan
        out.append({"target": v, "from_s": start if held else None, "to_s": t1, "mean_speed_mps": mean,
                    "speed_error": mean / v - 1 if keep.any() else math.nan})
    return out


def _spans(t, mask):
    """The (start, end) times of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(t[a], t[min(b, len(t) - 1)]) for a, b in zip(edges[::2], edges[1::2])]


def command_figure(out: Path, session: CommandSession, segments: list[dict], rows,
                   stones_x: tuple[float, float] | None = None) -> Path:
    """``command.png``: the profile's target, the rate-limited command and the trunk's forward speed
    (mean over each gait cycle), and the terrain class the robot read; with ``stones_x`` (a mission) the
    time the trunk was over the stones shaded, and a band along the top where the robot read stones."""
    from hyq_cosim.figures.canvas import save_figure, subplots
    t, vx = rows["t"], rows["vx"]
    window = max(1, int(round(1.0 / (1.7 * session.period))))
    smooth = np.convolve(vx, np.ones(window) / window, mode="same")
    smooth[:window // 2], smooth[len(smooth) - window // 2:] = np.nan, np.nan     # no mean over the edges
    fig, ax = subplots(figsize=(8, 3.6))
    ch = session.changes
    ax.step([0.0] + [t0 for t0, _ in session.profile[1:]] + [t[-1]],
            [v for _, v in session.profile] + [session.profile[-1][1]], where="post", color="0.5", ls="--",
            label="target")
    ax.plot([c["t"] for c in ch], [c["speed"] for c in ch], color="C1", label="command (rate-limited)")
    ax.plot(t, smooth, color="C0", lw=1, label="trunk forward speed (1-cycle mean)")
    for seg in segments:
        if math.isfinite(seg["mean_speed_mps"]):
            ax.hlines(seg["mean_speed_mps"], seg["from_s"], seg["to_s"], color="C2", lw=2)
    if stones_x is not None:
        x = rows["com_x"]
        over = np.isfinite(x) & (x >= stones_x[0]) & (x <= stones_x[1])
        for k, (a, b) in enumerate(_spans(t, over)):
            ax.axvspan(a, b, color="0.5", alpha=0.15, lw=0, label="trunk over the stones" if k == 0 else None)
        tc = np.array([c["t"] for c in ch])
        for k, (a, b) in enumerate(_spans(tc, np.array([c["label"] == "cobblestones" for c in ch]))):
            ax.axvspan(a, b, ymin=0.96, ymax=1.0, color="C3", lw=0, label="read: stones" if k == 0 else None)
    labels = sorted({c["terrain"] for c in ch})
    ax.set(xlabel="time [s]", ylabel="speed [m/s]",
           title=f"following a command through the library (terrain read: {', '.join(labels)})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    return save_figure(fig, out / "command.png")
