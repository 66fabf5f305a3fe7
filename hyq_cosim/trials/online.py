"""Learning on the robot: PI² whose rollouts are stretches of one continuous trot over CAN (issue 24).

    import hyq_cosim
    r = hyq_cosim.learn_on_robot("flat-0.5", robot="rehearse", plant="robot-like", out="runs/online")
    r.summary["robot_time_s"], r.summary["heldout_cot_policy"], r.summary["heldout_cot_start"]

The same code path drives the robot (``robot=`` a bus config TOML) or its rehearsal (``robot="rehearse"``:
simulated boards driving a plant variant, lock-step, faster than real time). The learner and the
controller keep the nominal model; only the co-simulation behind the boards sees the plant.

How a rollout runs (docs/online.md has the reasons):

- The robot trots without stopping. A new policy takes over at a gait-cycle boundary (leg LF's phase 0):
  the RCF's clock jumps to a whole number of the new policy's cycles past its start-up ramp, so the gait's
  phase and the foot trajectories stay continuous (the controller's memory keeps its tick interval).
- The first ``discard_cycles`` after a change are discarded (the seed's acceleration phase); the next
  ``scored_cycles`` are scored with the seed's cost (learning.cost), from what the robot measures: the
  boards' joint state and torques, and an **odometry** input for what the buses do not carry (forward speed,
  centre of pressure, centre of mass). In rehearsal the odometry is the plant's truth; on the robot it is a
  documented input (``[odometry] source = "module:factory"`` in the bus config), and a missing one is an
  error before the run. A reading that stops arriving ends the trot in HOLD (the rollout is not scored).
- Samples stay in an **exploration envelope**: the admissible region intersected with the start policy
  plus or minus ``envelope`` exploration standard deviations per variable.
- Every trot ramps in on the start-up gait (the hand-tuned baseline: it walks on every shipped plant, a
  learned gait may not survive the ramp), then trots the last safe policy for ``warmup_cycles``.
- A rollout that trips the supervisor (HOLD) or falls is scored as a failure (the cost's φ_fail); the next
  trot starts again from the **last safe policy** (the last one that finished its rollout). ``max_trips`` trips
  end the learning in HOLD. On the robot the operator puts the robot back on its feet and confirms.
- The operator types ``p`` (pause: after this rollout, trot the last safe policy without exploring), ``r``
  (resume) or ``s`` (stop at the end of this rollout; the run resumes from its checkpoint) and Enter.
- A checkpoint after every rollout: the same command on the same ``out`` resumes where it was (power loss).
- The start policy defaults to the simulation-learned one (``start="simulation"``: the default learning on
  the nominal model, run first into ``out/simulation-prior`` unless it is there already).
"""
from __future__ import annotations

import json
import logging
import math
import queue
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from controllers.layout import MEMORY
from controllers.rcf import LEARNING_VARIABLES, SEED_GROUPS, GROUPS, Params, params_to_dict
from learning.cost import CostWeights, RolloutSignals, rollout_cost

from hyq_cosim.cosim.scenario import scenario_dict
from hyq_cosim.rundir import RunDirError, append_line, atomic_write, dumps, read_jsonl, write_json
from hyq_cosim.trials.trial import foot_positions_base

log = logging.getLogger(__name__)

CHECKPOINT = "online-checkpoint.json"
CHECKPOINT_FORMAT = "hyq-cosim on-robot learning checkpoint"
CHECKPOINT_VERSION = 1
ROLLOUTS = "rollouts.jsonl"
STEP_FREQUENCY = Params.index("step_frequency")
# telemetry columns (hyq_cosim.trials.trial's rows): q, qd, tau, feet_des, v_world, euler, cop, com
Q, QD, TAU, FEET_DES = slice(1, 13), slice(13, 25), slice(25, 37), slice(49, 61)
V, EULER, COP, COM = slice(61, 64), slice(64, 67), slice(67, 70), slice(70, 73)


class OdometryLost(RuntimeError):
    """The odometry input stopped delivering: the trot ends in HOLD and the rollout is not scored."""


# the plants whose simulated walk bounds the step height from below: every shipped robot variant; not
# ground-soft (a tenth of the contact stiffness is a mat, not a robot: it needs 6 cm, docs/online.md)
ENVELOPE_PLANTS = ("hyq-2017", "payload-5kg", "valve-100hz", "friction-x2", "supply-14mpa", "latency-4ms",
                   "sensor-noise", "floor-1cm", "robot-like")
STEP_HEIGHT = Params.index("step_height")
ENVELOPE = "envelope.json"


@dataclass(frozen=True)
class OnlineConfig:
    """What an on-robot learning is asked to do (checked on construction; errors name the field)."""
    discard_cycles: int = 2             # gait cycles after a policy change that are not scored
    scored_cycles: int = 6              # gait cycles scored per rollout
    warmup_cycles: int = 2              # on the last safe policy after the start-up, before exploring
    startup: str = "baseline"           # the gait that ramps a trot in: "baseline" (hand-tuned) or "safe"
    max_robot_time: float = 300.0       # [s] of trot (warm-ups included); no rollout starts that would end past it
    max_trips: int = 3                  # supervisor trips or falls that end the learning in HOLD
    envelope: float = 3.0               # exploration envelope: start +- this many sigma per variable
    seed: int = 1
    groups: tuple[str, ...] = SEED_GROUPS
    # the optimiser (pi2, pi2-cma, cma-es) and PI²'s elites (best-ever, reevaluate, none); "auto": what
    # gained most per minute of robot time in study efficiency (ONLINE_METHOD, docs/online.md)
    algorithm: str = "auto"
    elite_handling: str = "auto"
    heldout_terrains: int = 5           # rehearsal: the plant's unseen terrains of the final comparison
    # the step height's floor: the lowest height at which the start policy walks (in simulation) on every
    # envelope plant and seed, plus clearance_margin (docs/online.md); () keeps the admissible bound
    envelope_plants: tuple[str, ...] = ENVELOPE_PLANTS
    envelope_seeds: int = 2
    envelope_duration: float = 12.0     # [s] per simulated rollout of the envelope sweep
    clearance_margin: float = 0.01      # [m] above the lowest height that walked (one exploration sigma)

    def __post_init__(self):
        for name in ("discard_cycles", "scored_cycles", "warmup_cycles", "max_trips"):
            v = getattr(self, name)
            low = 1 if name in ("scored_cycles", "max_trips") else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} = {v!r} must be an integer >= {low}")
        if not (isinstance(self.max_robot_time, (int, float)) and math.isfinite(self.max_robot_time)
                and self.max_robot_time > 0):
            raise ValueError(f"max_robot_time = {self.max_robot_time!r} must be a positive number of seconds")
        if self.startup not in ("baseline", "safe"):
            raise ValueError(f"startup = {self.startup!r}: \"baseline\" (the hand-tuned gait ramps each trot in) "
                             "or \"safe\" (the last safe policy does)")
        if not (isinstance(self.envelope, (int, float)) and self.envelope > 0):
            raise ValueError(f"envelope = {self.envelope!r} must be a positive number of exploration sigmas")
        from hyq_cosim.tuning.run import ALGORITHMS
        if self.algorithm != "auto" and self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm = {self.algorithm!r}: use auto or one of {', '.join(ALGORITHMS)}")
        if self.elite_handling not in ("auto", "best-ever", "reevaluate", "none"):
            raise ValueError(f"elite_handling = {self.elite_handling!r}: use auto, best-ever, reevaluate or none")
        unknown = [g for g in self.groups if g not in GROUPS]
        if unknown or not self.groups:
            raise ValueError(f"groups = {list(self.groups)}: choose from {', '.join(GROUPS)}")
        from hyq_cosim.plants import load_plant
        for name in self.envelope_plants:
            load_plant(name)                          # a clear error now for an unknown plant
        if isinstance(self.envelope_seeds, bool) or not isinstance(self.envelope_seeds, int) or self.envelope_seeds < 1:
            raise ValueError(f"envelope_seeds = {self.envelope_seeds!r} must be an integer >= 1")
        if not (0 <= self.clearance_margin <= 0.1):
            raise ValueError(f"clearance_margin = {self.clearance_margin!r} must be in [0, 0.1] m")
        if isinstance(self.heldout_terrains, bool) or not isinstance(self.heldout_terrains, int) \
                or self.heldout_terrains < 0:
            raise ValueError(f"heldout_terrains = {self.heldout_terrains!r} must be an integer >= 0")


@dataclass
class OnlineResult:
    status: str
    summary: dict
    out: Path

    @property
    def params(self) -> Params:
        return Params(np.array(self.summary["learned_params_vector"]))


# ---- the odometry input ---------------------------------------------------------------------------

class PlantOdometry:
    """Rehearsal: forward speed, CoP and CoM from the simulated robot (its truth, as a motion-capture
    system would give them)."""

    def __call__(self, t: float, row, plant_state):
        if plant_state is None:
            raise OdometryLost("no simulated robot to read")
        v, yaw = np.asarray(row[V]), row[EULER][0]
        return float(v[0] * math.cos(yaw) + v[1] * math.sin(yaw)), np.asarray(row[COP]), np.asarray(row[COM])


def odometry_from_config(bus_config: dict):
    """The hardware trial's odometry: ``[odometry] source = "module:factory"``; ``factory()`` returns a
    callable ``(t, row, None) -> (forward_speed, cop, com)`` that raises :class:`OdometryLost` when its
    input stops. Missing or unloadable: a ValueError before anything moves."""
    spec = (bus_config.get("odometry") or {}).get("source")
    if not spec:
        raise ValueError("on-robot learning needs the forward speed, centre of pressure and centre of mass, which "
                         "the CAN buses do not carry: add [odometry] source = \"module:factory\" to the bus config "
                         "(a motion-capture or state-estimator client; docs/online.md)")
    module, _, factory = str(spec).partition(":")
    try:
        import importlib
        make = getattr(importlib.import_module(module), factory)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"[odometry] source = {spec!r} cannot be loaded ({exc}); give \"module:factory\"") from None
    odometry = make()
    if not callable(odometry):
        raise ValueError(f"[odometry] source = {spec!r}: {factory}() returned {odometry!r}, not a callable")
    return odometry


# ---- the operator ---------------------------------------------------------------------------------

class KeyboardOperator:
    """``p`` pause, ``r`` resume, ``s`` stop (each followed by Enter), read by a daemon thread from a
    terminal's stdin (nothing is read when stdin is not a terminal). On the robot the Enter that confirms
    a new trot comes through the same thread (:meth:`confirm`): a second reader of the terminal would race
    it for every line."""
    COMMANDS = {"p": "pause", "r": "resume", "s": "stop"}

    def __init__(self, stream=None):
        self.queue: queue.Queue[str] = queue.Queue()
        self.lines: queue.Queue[str | None] = queue.Queue()     # every line, for confirm(); None: input closed
        self.awaiting = threading.Event()                       # set while confirm() waits for a new line
        self.thread = None
        stream = stream if stream is not None else sys.stdin
        if stream is not None and (stream is not sys.stdin or stream.isatty()):
            self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True, name="operator-keys")
            self.thread.start()
            print("operator: p + Enter pause, r + Enter resume, s + Enter stop", file=sys.stderr)

    def _read(self, stream) -> None:
        try:
            for line in stream:
                self.lines.put(line)
                cmd = self.COMMANDS.get(line.strip().lower()[:1])
                if cmd:
                    self.queue.put(cmd)
        finally:
            self.lines.put(None)

    def poll(self) -> str | None:
        try:
            return self.queue.get_nowait()
        except queue.Empty:
            return None

    def confirm(self, prompt: str) -> None:
        """Wait for the operator's next line (Enter); a line typed before the prompt does not count."""
        if self.thread is None:
            input(prompt)
            return
        print(prompt, end="", file=sys.stderr, flush=True)
        while True:
            try:
                if self.lines.get_nowait() is None:
                    raise RuntimeError("the operator's input is closed: nobody can confirm the next trot")
            except queue.Empty:
                break
        self.awaiting.set()
        try:
            if self.lines.get() is None:
                raise RuntimeError("the operator's input is closed: nobody can confirm the next trot")
        finally:
            self.awaiting.clear()


class ScriptedOperator:
    """Commands in order, each due once its rollout index has ended (tests and scripted sessions):
    ``[(1, "pause"), (1, "resume"), (3, "stop")]`` pauses after rollout 1, resumes at the next gait cycle,
    stops after rollout 3."""

    def __init__(self, commands):
        self.commands, self.rollout = list(commands), 0

    def poll(self) -> str | None:
        if self.commands and self.commands[0][0] < self.rollout:
            return self.commands.pop(0)[1]
        return None


# ---- the learner ----------------------------------------------------------------------------------

# what "auto" picks, by ground (study efficiency, docs/learning.md § Sample efficiency): on flat ground
# the seed's PI² gained most within 4 min of robot time; on cobblestones, where a rollout's cost carries
# its terrain's luck, CMA-ES (8 fresh samples a generation, nothing re-scored)
ONLINE_METHOD = {False: ("pi2", "auto"), True: ("cma-es", "auto")}


def online_method(config: OnlineConfig, stochastic: bool) -> tuple[str, str]:
    """The optimiser and elite handling of an on-robot learning: the config's, "auto" resolved by ground."""
    algorithm, elite_handling = ONLINE_METHOD[bool(stochastic)]
    if config.algorithm != "auto":
        algorithm, elite_handling = config.algorithm, "auto"
    if config.elite_handling != "auto":
        elite_handling = config.elite_handling
    return algorithm, elite_handling


class OnlineLearner:
    """The simulation learning's optimiser (:func:`online_method`: PI² or CMA-ES) over the exploration
    envelope; one vector at a time, the state saved after every rollout."""

    def __init__(self, scenario, config: OnlineConfig, start: np.ndarray, out: Path, floor: float = 0.0):
        from hyq_cosim.tuning.run import LearnConfig, LearningRun, _optimiser, learning_bounds, sigma_for
        self.scenario, self.config, self.out = scenario, config, out
        algorithm, elite_handling = online_method(config, scenario.model.terrain.stochastic)
        self.run = LearningRun(scenario.with_overrides(params=start), LearnConfig(
            algorithm=algorithm, elite_handling=elite_handling, groups=tuple(config.groups), seed=config.seed), out)
        run = self.run
        run.fixed = np.array(start, float)
        free = run.free
        lo, hi = learning_bounds(scenario, run.config)
        sigma = np.array([sigma_for(v) for v in LEARNING_VARIABLES])
        self.lower = np.maximum(lo, start - config.envelope * sigma)
        self.lower[STEP_HEIGHT] = max(self.lower[STEP_HEIGHT], floor)        # what simulation showed safe
        self.upper = np.minimum(hi, start + config.envelope * sigma)
        outside = [v.name for v, x, a, b, f in zip(LEARNING_VARIABLES, start, lo, hi, free) if f and not a <= x <= b]
        if outside:
            raise ValueError(f"the start policy's {', '.join(outside)} lies outside the admissible region "
                             f"(bounds {lo[free].round(4).tolist()} .. {hi[free].round(4).tolist()})")
        self.opt = _optimiser(run.config, start, free, self.lower, self.upper)
        self.start = np.array(start, float)
        self.batch_costs: list[float] = []
        self.rollouts = 0
        self.fail_penalty = CostWeights().fail_penalty

    def full(self, x_free) -> np.ndarray:
        """A vector of PI²'s (the free variables) made whole: the gait kept speed-consistent as in
        simulation, but with the step length and frequency projected inside the envelope (the simulation's
        projection only knows the variables' bounds and moved samples up to 1.3 sigma past it), and the
        envelope enforced where the speed constraint cannot be met inside it."""
        p = self.run.fixed.copy()
        p[self.run.free] = x_free
        return np.clip(self.run.speed_consistent(p, (self.lower, self.upper)), self.lower, self.upper)

    def next_params(self) -> np.ndarray:
        batch = self.opt.ask()
        return self.full(batch[len(self.batch_costs)])

    def tell(self, cost: float) -> bool:
        """The cost of the vector :meth:`next_params` gave; True when it completed an update."""
        self.batch_costs.append(float(cost) if math.isfinite(cost) else self.fail_penalty)
        self.rollouts += 1
        batch = self.opt.ask()
        if len(self.batch_costs) < len(batch):
            return False
        self.opt.tell(batch, self.batch_costs)
        self.batch_costs = []
        return True

    @property
    def policy(self) -> np.ndarray:
        return self.full(self.opt.mean)

    def state(self) -> dict:
        return {"opt": self.opt.state_dict(), "batch_costs": self.batch_costs, "rollouts": self.rollouts}

    def restore(self, state: dict) -> None:
        self.opt = type(self.opt).from_state(state["opt"])
        self.batch_costs = [float(c) for c in state["batch_costs"]]
        self.rollouts = int(state["rollouts"])


# ---- one trot: the policy schedule the trial's loop calls -----------------------------------------

def cycle_wrapped(tau_before: float, tau: float, f: float) -> float | None:
    """The time since leg LF's phase wrapped (a gait-cycle boundary) between two ticks of the RCF's clock
    at step frequency ``f``, or None when it did not."""
    if math.floor(f * tau + 1e-9) > math.floor(f * tau_before + 1e-9):
        return tau - math.floor(f * tau + 1e-9) / f
    return None


def boundary_clock(ctrl, tau: float, f_new: float, past: float, ramp: float) -> float:
    """The RCF's clock after a policy change at a boundary ``past`` s ago: whole cycles of the new gait
    past the start-up ``ramp`` (no second ramp) plus ``past`` (the phase kept), the controller's memory of
    its last tick moved with it (its tick interval kept)."""
    n = math.ceil((ramp + 1e-6) * f_new)
    shifted = n / f_new + past
    ctrl.memory[MEMORY.previous_time] += shifted - tau
    return shifted


class TrotSession:
    """One continuous trot (a trial's segment): the start-up gait's ramp, ``warmup_cycles`` on the last safe
    policy, then rollout after rollout.
    ``gait_time`` and ``observed`` are the hooks :func:`hyq_cosim.trials.trial.run_trial` calls."""

    def __init__(self, learning: "OnlineLearning", period: float, ramp: float):
        self.L, self.period, self.ramp = learning, period, ramp
        # a backstop only: the budget ends the trot at a boundary (learning.done) before this
        self.max_cycles = int(math.ceil(max(learning.budget_left(), 0.0) / period)) + 2
        self.tau = -period             # the RCF's clock at the last tick
        self.params = learning.startup.copy()
        self.mode = "startup"          # startup | warmup | rollout | paused
        self.cycle = 0                 # gait cycles since the last change
        self.rows: list = []           # scored samples of the current rollout
        self.rollout_params = None
        self.rollout_t0 = 0.0
        self.end_reason = ""
        self.k_last = 0                # the last cycle scored
        self.policies: list[dict] = []  # every change: cycle time, what it starts, the parameters

    # the RCF's clock of cycle k; a boundary may switch the policy
    def gait_time(self, k: int, ctrl) -> float:
        if k == 0:
            ctrl.params[:] = self.params
            self.tau = 0.0
            self.policies.append({"t": 0.0, "mode": self.mode, "params": params_to_dict(self.params)})
            return self.tau
        f = float(self.params[STEP_FREQUENCY])
        tau = self.tau + self.period
        past = cycle_wrapped(self.tau, tau, f)
        if past is not None:
            new = self._boundary(k)
            if new is not None:
                self.params = new
                ctrl.params[:] = new
                self.policies.append({"t": k * self.period, "mode": self.mode, "params": params_to_dict(new)})
                tau = boundary_clock(ctrl, tau, float(new[STEP_FREQUENCY]), past, self.ramp)
        self.tau = tau
        return tau

    def _boundary(self, k: int):
        """A gait-cycle boundary at cycle k: what the trot does next (new parameters, or None)."""
        L = self.L
        self.cycle += 1
        if self.mode == "startup":                    # the start-up gait ramps the trot in, then one cycle more
            if self.tau < self.ramp or self.cycle < 1 + math.ceil(self.ramp * float(self.params[STEP_FREQUENCY])):
                return None
            self.mode, self.cycle = "warmup", 0
            return L.safe.copy()
        if self.mode == "warmup":                     # the last safe policy, before exploring again
            if self.cycle < L.config.warmup_cycles:
                return None
            return self._start_rollout(k)
        if self.mode == "paused":
            if L.done():                              # a pause trots on robot time too
                self._end(L.stop_reason)
            cmd = L.operator.poll()
            if cmd == "stop":
                self._end("stopped by the operator")
            if cmd == "resume":
                print("operator: resumed", file=sys.stderr)
                return self._start_rollout(k)
            return None
        if self.cycle == L.config.discard_cycles:
            self.rows = []
            self.rollout_t0 = k * self.period
            return None
        if self.cycle < L.config.discard_cycles + L.config.scored_cycles:
            return None
        L.safe = self.rollout_params.copy()              # the policy was safe (before the checkpoint holds it)
        L.finish_rollout(self, k, failed=False)          # scores, checkpoints
        if L.done():
            self._end(L.stop_reason)
        L.operator_rollout_done()
        cmd = L.operator.poll()
        if cmd == "stop":
            self._end("stopped by the operator")
        if cmd == "pause":
            print("operator: paused (trotting the last safe policy; r + Enter resumes)", file=sys.stderr)
            self.mode, self.cycle, self.rollout_params = "paused", 0, None
            return L.safe.copy()
        return self._start_rollout(k)

    def _start_rollout(self, k: int):
        if self.L.done():            # after a pause, or a warm-up the budget left no rollout room for
            self._end(self.L.stop_reason)
        self.mode, self.cycle, self.rows = "rollout", 0, []
        self.rollout_params = self.L.learner.next_params()
        self.rollout_t0 = k * self.period
        return self.rollout_params.copy()

    def _end(self, reason: str):
        from hyq_cosim.trials.trial import SessionDone
        self.end_reason = reason
        raise SessionDone(reason)

    def observed(self, k: int, row, plant_state) -> None:
        L = self.L
        L.robot_time += self.period
        if self.mode != "rollout" or self.cycle < L.config.discard_cycles:
            return
        try:
            speed, cop, com = L.odometry(k * self.period, row, plant_state)
            if not (np.isfinite(speed) and np.isfinite(com).all()):    # the CoP is NaN with no foot down
                raise OdometryLost(f"a non-finite reading (forward speed {speed}, centre of mass {com})")
        except OdometryLost as exc:
            L.odometry_lost = f"odometry lost at t = {k * self.period:.3f} s of trot {L.segments}: {exc}"
            self._end(L.odometry_lost)
        self.k_last = k
        self.rows.append((k * self.period, speed, row[QD], row[TAU], row[Q], row[FEET_DES], cop, com))


# ---- the learning ---------------------------------------------------------------------------------

class OnlineLearning:
    """Trots until the robot-time budget, a stop or the trip budget; checkpointed after every rollout."""

    def __init__(self, scenario, trot_scenario, config: OnlineConfig, start: np.ndarray, out: Path, robot, plant,
                 odometry, operator, inject=None, floor: float = 0.0):
        from hyq_cosim.robot.description import load_hyq
        self.scenario, self.config, self.out, self.robot, self.plant = scenario, config, out, robot, plant
        self.trot_scenario = trot_scenario          # the scenario with the plant (what the rehearsal drives)
        self.floor = floor                          # the envelope's step-height floor
        self.prior = start                          # the start policy before the envelope raised it
        self.learner = OnlineLearner(scenario, config, start, out, floor)
        self.odometry, self.operator, self.inject = odometry, operator, inject
        self.model = load_hyq()                     # the learner's model: the cost's limits and mass
        self.safe = self.learner.start.copy()
        self.robot_time = self.exploration_time = 0.0
        self.trips = self.falls = self.segments = 0
        self.stop_reason = ""
        self.start_source = ""
        self.odometry_lost = ""
        self.trip_log: list[dict] = []
        self.weights = CostWeights(discard_time=0.0)

    @property
    def startup(self) -> np.ndarray:
        """The gait that ramps every trot in from standing: the hand-tuned baseline walks on every shipped
        plant, where a learned gait may not survive the ramp (docs/online.md); or the safe policy itself."""
        return self.scenario.baseline if self.config.startup == "baseline" else self.safe

    # --- budget
    def budget_left(self) -> float:
        return self.config.max_robot_time - self.robot_time

    def rollout_time(self, params) -> float:
        """Robot time a rollout of ``params`` takes: its discarded and scored gait cycles, and one tick (a
        boundary is seen at the first tick past it)."""
        cycles = self.config.discard_cycles + self.config.scored_cycles
        return cycles / float(params[STEP_FREQUENCY]) + self.scenario.controller_period

    def trot_start_time(self, ramp: float) -> float:
        """Robot time a new trot takes before its first rollout: the start-up gait's ramp and one cycle more
        (TrotSession._boundary), then ``warmup_cycles`` on the safe policy, a tick of slack each."""
        f0, fs = float(self.startup[STEP_FREQUENCY]), float(self.safe[STEP_FREQUENCY])
        return ((1 + math.ceil(ramp * f0)) / f0 + self.config.warmup_cycles / fs
                + 2 * self.scenario.controller_period)

    def done(self, trot_start: float = 0.0) -> bool:
        """True when the learning must stop (``stop_reason`` says why): the trip budget, or a robot-time
        budget that no longer holds the next rollout (after ``trot_start`` s of a new trot's start-up), so
        the learning never runs past ``max_robot_time``."""
        if self.tripped():        # also on a resume: the same command must not start a trot past the budget
            self.stop_reason = f"{self.trips} trips (the budget): the learning ends in HOLD"
        else:
            need = trot_start + self.rollout_time(self.learner.next_params())
            if self.budget_left() < need:
                self.stop_reason = (f"robot-time budget of {self.config.max_robot_time:g} s used: "
                                    f"{self.robot_time:.1f} s trotted, the next rollout needs {need:.1f} s more")
        return bool(self.stop_reason)

    def tripped(self) -> bool:
        return self.trips >= self.config.max_trips

    def operator_rollout_done(self) -> None:
        if hasattr(self.operator, "rollout"):            # a scripted operator counts the finished rollouts
            self.operator.rollout = self.learner.rollouts

    # --- a rollout's end
    def finish_rollout(self, session: TrotSession, k: int, failed: bool, status: str = "ok") -> None:
        """Score the rollout that ended at cycle ``k`` of this trot (a failure: the fail penalty), tell the
        learner, checkpoint, then log it."""
        params = session.rollout_params
        n = len(session.rows)
        if n and not failed:
            t, v, qd, tau, q, fdes, cop, com = (np.array(c, float) for c in zip(*session.rows))
            feet = np.stack([foot_positions_base(self.model, qi) for qi in q])
            sig = RolloutSignals(t, v, qd, tau, q, feet, fdes.reshape(-1, 4, 3), cop, com, self.model.joint_lower,
                                 self.model.joint_upper, self.model.joint_effort, self.model.total_mass,
                                 self.scenario.desired_speed)
            terms, scale = scored_cost(sig, self.weights, self.scenario.duration - self.scenario.discard_time,
                                       self.scenario.controller_period)
            cost, speed = terms.total, float(v.mean())
            work = float(np.abs(qd * tau).sum() * self.scenario.controller_period)
            dist = float(v.sum() * self.scenario.controller_period)
            cot = work / (self.model.total_mass * self.scenario.model.gravity * dist) if dist > 1e-3 else math.inf
            terms = {**terms.as_dict(), "running_scale": scale}
        else:
            cost, speed, cot, terms = self.learner.fail_penalty, None, None, {}
        duration = k * session.period - session.rollout_t0 if not failed else None
        index, update = self.learner.rollouts, self.learner.opt.updates
        self.learner.tell(cost)
        self.exploration_time += (k * session.period - session.rollout_t0) if n else 0.0
        # the log line first: a power loss before the checkpoint leaves a line that restore() drops and
        # the rollout is run again; the other order would leave a checkpoint counting a line never written
        append_line(self.out / ROLLOUTS, dumps({
            "rollout": index, "update": update, "trot": self.segments, "status": status, "cost": cost,
            "cot_mech": cot, "speed_mps": speed, "scored_s": duration, "robot_time_s": self.robot_time,
            "terms": terms, "params": params_to_dict(params)}, default=float))
        self.save()
        log.info("rollout %d (update %d): %s cost %.2f", index, update, status, cost)
        if self.progress:
            print(f"rollout {index:3d}  update {update:2d}  {status:6s}  cost {cost:8.2f}  "
                  f"robot time {self.robot_time:6.1f} / {self.config.max_robot_time:g} s", file=sys.stderr)

    progress = True

    # --- checkpoint
    def state(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "scenario": self.scenario.name,
                "robot": self.robot if isinstance(self.robot, str) else "hardware",
                "plant": None if self.plant is None else self.plant.name,
                "config": {**asdict(self.config), "groups": list(self.config.groups)},
                "start": self.learner.start.tolist(), "learner": self.learner.state(), "safe": self.safe.tolist(),
                "start_source": self.start_source, "prior": np.asarray(self.prior, float).tolist(),
                "floor": self.floor, "robot_time_s": self.robot_time, "exploration_time_s": self.exploration_time,
                "trips": self.trips, "falls": self.falls, "trots": self.segments, "trip_log": self.trip_log}

    def save(self) -> None:
        atomic_write(self.out / CHECKPOINT, dumps(self.state(), indent=1, default=float))

    def restore(self, data: dict) -> None:
        self.learner.restore(data["learner"])
        self.safe = np.array(data["safe"], float)
        self.robot_time, self.exploration_time = float(data["robot_time_s"]), float(data["exploration_time_s"])
        self.trips, self.falls, self.segments = int(data["trips"]), int(data["falls"]), int(data["trots"])
        self.trip_log = list(data["trip_log"])
        rows = read_jsonl(self.out / ROLLOUTS) if (self.out / ROLLOUTS).exists() else []
        atomic_write(self.out / ROLLOUTS, "".join(dumps(r, default=float) + "\n"
                                                  for r in rows[:self.learner.rollouts]))

    # --- the trots
    def run(self) -> str:
        from hw.realtime import Terminated
        from hyq_cosim.trials.trial import run_trial
        from hyq_cosim.cosim.controller import hyq_rcf
        s = hyq_rcf().settings
        ramp = max(s.ramp_min, self.scenario.desired_speed / s.ramp_accel)
        if not self.robot_time and self.done(self.trot_start_time(ramp)) and not self.tripped():
            raise ValueError(f"max_robot_time = {self.config.max_robot_time:g} s holds no rollout: a trot's "
                             f"start-up and one rollout need {self.trot_start_time(ramp) + self.rollout_time(self.learner.next_params()):.1f} s; "
                             "give a larger --robot-time (the envelope and the start policy are kept in the run directory)")
        while not self.done(self.trot_start_time(ramp)):
            self.segments += 1
            trot_dir = self.out / f"trot-{self.segments:02d}"
            if (trot_dir / "frames.blf").exists():       # a trot the power loss interrupted: its log is kept
                trot_dir = self.out / f"trot-{self.segments:02d}-{int(time.time())}"
            session = TrotSession(self, self.scenario.controller_period, ramp)
            sc = self.trot_scenario.with_overrides(params=self.startup)
            try:
                if self.robot == "rehearse":
                    sc = sc.with_overrides(seed=int(self.config.seed) * 1_000_003 + 700_000 + self.segments)
                    summary = run_trial(sc, 0.0, trot_dir, rehearse=True, inject=self.inject, session=session,
                                        params_info={"params_source": "on-robot learning"})
                else:
                    self._confirm_on_robot()
                    summary = run_trial(sc, 0.0, trot_dir, rehearse=False, bus_config=self.robot, session=session,
                                        params_info={"params_source": "on-robot learning"})
            except (KeyboardInterrupt, Terminated):
                # Ctrl-C or SIGTERM (delivered between cycles, never inside a rollout's writes): the robot
                # time trotted since the last rollout counts too
                self.save()
                raise
            status = summary["status"]
            (trot_dir / "policies.jsonl").write_text("".join(dumps(p, default=float) + "\n" for p in session.policies))
            if self.odometry_lost:
                self.save()
                return "odometry lost"
            if session.end_reason.startswith("stopped"):
                self.stop_reason = session.end_reason
                break
            if status == "ok":
                continue                                  # the budget ended the trot
            if status.startswith("startup failed"):
                raise RuntimeError(f"trot {self.segments}: {status}")
            # a trip or a fall: the rollout under way is a failure, the next trot starts from the safe policy
            fell = status in ("fell", "failed")
            self.trips += 1
            self.falls += int(fell)
            self.trip_log.append({"trot": self.segments, "status": status, "cause": summary.get("cause", ""),
                                  "rollout": self.learner.rollouts if session.mode == "rollout" else None,
                                  "robot_time_s": self.robot_time})
            if session.mode == "rollout":
                self.finish_rollout(session, session.k_last, failed=True, status="fell" if fell else "hold")
            self.save()
        self.save()
        if self.tripped():
            return "tripped"
        return "stopped" if self.stop_reason.startswith("stopped") else "ok"

    def _confirm_on_robot(self) -> None:
        if self.segments > 1:
            prompt = f"trot {self.segments}: put the robot back on its feet, clear the area, then press Enter "
            confirm = getattr(self.operator, "confirm", None)
            confirm(prompt) if confirm is not None else input(prompt)


RUNNING_TERMS = ("r_s", "r_e", "r_lim", "r_tau", "r_ft")


def scored_cost(sig: RolloutSignals, weights: CostWeights, scored_duration: float, period: float):
    """The seed's cost of a rollout scored over whole gait cycles, its running terms (sums over the
    samples) taken over ``scored_duration``, the simulation rollout's scored part. A fixed number of cycles
    is fewer samples at a higher step frequency: a plain sum would reward the frequency itself (about 5 %
    of the running cost per exploration sigma of f) and weigh phi_tm against the running terms otherwise
    than the simulation learner does. Returns the terms and the factor the running ones were scaled by."""
    terms = rollout_cost(sig, weights)
    scale = scored_duration / (terms.samples * period)
    for name in RUNNING_TERMS:
        setattr(terms, name, getattr(terms, name) * scale)
    return terms, scale


# ---- the entry point -----------------------------------------------------------------------------

def step_height_floor(scenario, policy: np.ndarray, config: OnlineConfig, workers=None, progress: bool = True) -> dict:
    """The exploration envelope's step-height floor, from simulation: the start ``policy`` with its step
    height set from the learner's lower bound up in 1 cm steps until it walks (no fall, no failure) on every
    envelope plant and seed; the floor is that height plus ``clearance_margin``. (A walk at a height is
    taken to imply one at every greater height: so on flat ground; on robot-like's stones a walk fails by
    the stones' luck at any height, docs/online.md.)
    Returns the sweep (per height and plant: the statuses) and ``floor``."""
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.tuning.runner import RolloutRunner, local_workers
    from hyq_cosim.tuning.run import LearnConfig, learning_bounds
    # from the learner's own floor up (on stochastic ground the clearance over the stones)
    lo, hi = learning_bounds(scenario, LearnConfig().resolved(scenario.model.terrain.stochastic))
    heights = [round(float(h), 4) for h in np.arange(lo[STEP_HEIGHT], hi[STEP_HEIGHT] + 1e-9, 0.01)]
    seeds = [int(config.seed) * 1_000_003 + 800_000 + i for i in range(config.envelope_seeds)]
    sc = scenario.with_overrides(duration=config.envelope_duration)
    sweep, walked = [], None
    if not config.envelope_plants:
        return {"floor": float(lo[STEP_HEIGHT]), "sweep": [], "plants": [], "seeds": []}
    with RolloutRunner(evaluate_rollout, local_workers(workers)) as runner:
        for h in heights:
            p = np.array(policy, float)
            p[STEP_HEIGHT] = h
            jobs = [(sc, p, seed, math.inf, CostWeights(), plant) for plant in config.envelope_plants for seed in seeds]
            results = runner.run(jobs)
            statuses = {plant: [r["status"] for r in results[i * len(seeds):(i + 1) * len(seeds)]]
                        for i, plant in enumerate(config.envelope_plants)}
            sweep.append({"step_height": float(h), "statuses": statuses})
            bad = [plant for plant, st in statuses.items() if any(x != "ok" for x in st)]
            if progress:
                print(f"envelope: step height {100 * h:.1f} cm: " + ("walks on every plant" if not bad else
                      f"fails on {', '.join(bad)}"), file=sys.stderr)
            if not bad:
                walked = float(h)
                break
    if walked is None:
        raise RuntimeError(f"the start policy does not walk on {', '.join(bad)} at any step height up to "
                           f"{hi[STEP_HEIGHT]} m in simulation: it is no start for a robot like these")
    floor = min(walked + config.clearance_margin, float(hi[STEP_HEIGHT]))
    return {"floor": float(floor), "lowest_walking": walked, "sweep": sweep, "plants": list(config.envelope_plants),
            "seeds": seeds, "duration_s": config.envelope_duration}


def _start_policy(scenario, start, out: Path, workers, progress: bool) -> tuple[np.ndarray, str]:
    from hyq_cosim.cosim.run import resolve_params
    if isinstance(start, str) and start == "baseline":
        return scenario.baseline.copy(), "baseline"
    if isinstance(start, str) and start == "simulation":
        prior = out / "simulation-prior"
        from hyq_cosim.tuning.run import learn, resume
        if not (prior / "learned_params.toml").exists():            # not finished yet: resume, or start it
            if (prior / "checkpoint.json").exists():
                resume(prior, workers=workers, progress=progress)
            else:
                print(f"the simulation prior: learning {scenario.name} on the nominal model into {prior}",
                      file=sys.stderr)
                learn(scenario, out=prior, workers=workers, progress=progress)
        return resolve_params(scenario, prior), f"simulation ({prior})"
    return resolve_params(scenario, start), str(start)


def walkway(scenario, robot_time: float):
    """The scenario's ground made long and wide enough for a trot of ``robot_time`` s (each trot starts
    at the origin): a scenario's field is a rollout's 16.5 m, beyond which the ground is the plane z = 0.
    The stones (and a plant's floor plates) are drawn from the trot's seed over the whole walkway, so
    they are not the 16.5 m field a rollout of that seed has: the robot walks on ground nobody chose."""
    from dataclasses import replace
    tc = scenario.model.terrain
    length = 1.3 * scenario.desired_speed * (robot_time + 60.0) + 5.0     # 30 % beyond the desired speed
    x_range = (tc.x_range[0], max(tc.x_range[1], tc.x_range[0] + length))
    y_range = (min(tc.y_range[0], -WALKWAY_HALF_WIDTH), max(tc.y_range[1], WALKWAY_HALF_WIDTH))
    return replace(scenario, model=replace(scenario.model, terrain=replace(tc, x_range=x_range, y_range=y_range)))


WALKWAY_HALF_WIDTH = 3.0   # [m]: a trot without heading feedback drifts sideways


def learn_on_robot(scenario=None, *, robot="rehearse", plant=None, start="simulation", out=None,
                   config: OnlineConfig | None = None, workers: int | None = None, progress: bool = True,
                   operator=None, odometry=None, inject=None) -> OnlineResult:
    """Learn on the robot (``robot``: a bus config TOML path or dict) or in its rehearsal
    (``robot="rehearse"``, on ``plant``). ``start``: ``"simulation"`` (default), ``"baseline"``, a learning
    run's directory or a params file. ``scenario`` None: the one a ``start`` run directory (or its
    ``learned_params.toml``) was learned on, else flat-0.5. ``out`` holding this learning's checkpoint
    resumes it. Returns the learned policy and the summary (``robot_time_s``, ``falls``, ``trips``, the held-out comparison)."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.plants import load_plant
    from hyq_cosim.processes import refuse_in_worker_bootstrap
    from hyq_cosim.rundir import RunLock, claim_run_dir
    from hyq_cosim.trials.trial import load_bus_config
    refuse_in_worker_bootstrap("hyq_cosim.learn_on_robot")
    config = config or OnlineConfig()
    if out is None:
        raise ValueError("out: give the learning's directory (the same one resumes it)")
    out = Path(out)
    rehearse = isinstance(robot, str) and robot == "rehearse"
    if scenario is None:
        from hyq_cosim.cosim.run import scenario_for_params
        named = isinstance(start, (str, Path)) and str(start) not in ("simulation", "baseline")
        scenario = scenario_for_params(None, start if named else None)
        if named and progress and not isinstance(scenario, str):
            print(f"scenario {scenario.name}: the one the start policy was learned on", file=sys.stderr)
    s = prepare(scenario)                 # the learner's: the nominal model (it never sees the plant)
    if rehearse:
        plant = load_plant(plant if plant is not None else "nominal")
        odometry = odometry or PlantOdometry()
    else:
        if plant is not None:
            raise ValueError("plant: only a rehearsal drives a plant variant; the robot is the plant")
        bus = robot if isinstance(robot, dict) else load_bus_config(robot, s.controller_period)
        odometry = odometry or odometry_from_config(bus)
        robot = bus
    trots = walkway(prepare(scenario, plant=plant), config.max_robot_time) if rehearse else s
    resuming = (out / CHECKPOINT).exists()
    if resuming:
        data = json.loads((out / CHECKPOINT).read_text())
        if data.get("format") != CHECKPOINT_FORMAT or data.get("version") != CHECKPOINT_VERSION:
            raise RunDirError(f"{out / CHECKPOINT} is not a version-{CHECKPOINT_VERSION} on-robot learning checkpoint")
        # the budgets (robot time, trips) may change on resume; what defines the learning may not
        budgets = ("max_robot_time", "max_trips")
        # a checkpoint from before the choice of optimiser learned with the simulation learning's PI²
        stored = {"algorithm": "pi2", "elite_handling": "auto", **data["config"]}
        if config.algorithm == "auto" and config.elite_handling == "auto":     # "auto" continues as it began
            config = replace(config, algorithm=stored["algorithm"], elite_handling=stored["elite_handling"])
        mine = json.loads(dumps({"scenario": s.name, "plant": None if plant is None else plant.name,
                                 **{k: v for k, v in asdict(config).items() if k not in budgets}}))
        theirs = {"scenario": data["scenario"], "plant": data["plant"],
                  **{k: v for k, v in stored.items() if k not in budgets}}
        diff = [k for k in mine if mine[k] != theirs.get(k)]
        if diff:
            raise RunDirError(f"{out} holds an on-robot learning with other settings: "
                              + "; ".join(f"{k} {theirs.get(k)!r} there, {mine[k]!r} now" for k in diff)
                              + "; give the same ones to resume, or a new --out")
        start_vec, start_source = np.array(data["start"], float), data.get("start_source", "checkpoint")
    else:
        algorithm, elite_handling = online_method(config, s.model.terrain.stochastic)
        config = replace(config, algorithm=algorithm, elite_handling=elite_handling)   # the checkpoint says which
        if not (isinstance(start, str) and start in ("simulation", "baseline")):
            from hyq_cosim.cosim.run import resolve_params
            resolve_params(s, start)                   # a start that cannot be read: refused before out is made
        claim_run_dir(out, "online-learning")
    with RunLock(out):
        if resuming:
            prior, floor = np.array(data["prior"], float), float(data["floor"])
        else:
            prior, start_source = _start_policy(s, start, out, workers, progress)
            floor = _envelope(s, prior, config, out, workers, progress)["floor"]
            start_vec = prior.copy()
            start_vec[STEP_HEIGHT] = max(prior[STEP_HEIGHT], floor)      # the start, inside the envelope
        learning = OnlineLearning(s, trots, config, start_vec, out, robot if not rehearse else "rehearse",
                                  plant, odometry, operator or KeyboardOperator(), inject, floor=floor)
        learning.progress, learning.start_source, learning.prior = progress, start_source, prior
        if resuming:
            learning.restore(data)
            print(f"resuming {out}: {learning.learner.rollouts} rollouts, {learning.robot_time:.1f} s of robot "
                  "time", file=sys.stderr)
        t0 = time.time()
        status = learning.run()
        summary = _finish(learning, status, start_source, time.time() - t0, rehearse, workers)
    return OnlineResult(status, summary, out)


def _finish(L: OnlineLearning, status: str, start_source: str, wall: float, rehearse: bool, workers) -> dict:
    from hyq_cosim.cosim.scenario import write_params
    policy = L.learner.policy
    write_params(L.out / "learned_params.toml", policy,
                 f"on-robot learning of {L.scenario.name}, {L.learner.rollouts} rollouts, "
                 f"{L.robot_time:.1f} s of robot time")
    # the scenario by name, and as it ran (params_scenario takes it from here for a copy-and-edit scenario)
    summary = {"mode": "rehearsal" if rehearse else "hardware", "scenario": L.scenario.name,
               "scenario_record": scenario_dict(L.scenario), "status": status,
               "stop_reason": L.stop_reason or L.odometry_lost, "plant": None if L.plant is None else L.plant.name,
               "start": start_source, "rollouts": L.learner.rollouts, "updates": L.learner.opt.updates,
               "robot_time_s": L.robot_time, "exploration_time_s": L.exploration_time, "falls": L.falls,
               "trips": L.trips, "trots": L.segments, "trip_log": L.trip_log, "wall_s_this_session": wall,
               "learned_params": params_to_dict(policy), "learned_params_vector": policy.tolist(),
               "start_params": params_to_dict(L.learner.start), "prior_params": params_to_dict(L.prior),
               "step_height_floor": L.floor,
               "envelope": {"lower": L.learner.lower.tolist(), "upper": L.learner.upper.tolist()}}
    if rehearse and L.config.heldout_terrains and status in ("ok", "stopped"):
        policies = {"policy": policy, "start": L.learner.start, "baseline": L.scenario.baseline}
        if not np.array_equal(L.prior, L.learner.start):    # the start policy before the envelope raised it
            policies["simulation"] = L.prior
        summary.update(heldout_comparison(L.scenario, policies, L.plant, L.config, workers))
    write_json(L.out / "summary.json", summary, default=float)
    _figure(L.out)
    return summary


def _envelope(scenario, start, config: OnlineConfig, out: Path, workers, progress: bool) -> dict:
    """``out/envelope.json`` (computed once; a restarted run reuses it if it was made for this start)."""
    path = out / ENVELOPE
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("start") == np.asarray(start, float).tolist() and data.get("plants") == list(config.envelope_plants):
            return data
    data = {**step_height_floor(scenario, start, config, workers, progress), "start": np.asarray(start, float).tolist()}
    write_json(path, data, default=float)
    return data


def heldout_comparison(scenario, policies: dict, plant, config: OnlineConfig, workers=None) -> dict:
    """Each named policy on the plant's ``heldout_terrains`` unseen seeds (co-simulated directly, paired
    terrains): ``heldout_cot_NAME`` (mean over the terrains it walked), its standard error, the statuses
    and ``heldout_falls_NAME``; and the learned ``policy`` against the ``start``: the paired relative
    change of CoT, ``heldout_cot_change`` +- ``heldout_cot_change_stderr``."""
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.tuning.run import HELDOUT_SEEDS
    from hyq_cosim.tuning.runner import RolloutRunner, local_workers
    seeds = [int(config.seed) * 1_000_003 + HELDOUT_SEEDS + i for i in range(config.heldout_terrains)]
    names = list(policies)
    jobs = [(scenario, policies[name], seed, math.inf, CostWeights(), plant) for name in names for seed in seeds]
    with RolloutRunner(evaluate_rollout, local_workers(workers)) as runner:
        results = runner.run(jobs)
    res = {name: results[k * len(seeds):(k + 1) * len(seeds)] for k, name in enumerate(names)}
    out: dict = {"heldout_seeds": seeds}
    cots = {}
    for name, rs in res.items():
        cot = np.array([r.get("cot_mech", math.nan) if r["status"] == "ok" else math.nan for r in rs], float)
        walked = cot[np.isfinite(cot)]
        cots[name] = cot
        out[f"heldout_cot_{name}"] = float(walked.mean()) if walked.size else None
        out[f"heldout_cot_{name}_stderr"] = (float(walked.std(ddof=1) / math.sqrt(walked.size))
                                             if walked.size > 1 else None)
        out[f"heldout_{name}_statuses"] = [r["status"] for r in rs]
        out[f"heldout_falls_{name}"] = int(sum(r["status"] in ("fell", "failed") for r in rs))
    if "policy" in cots and "start" in cots:
        d = (cots["policy"] - cots["start"]) / cots["start"]
        d = d[np.isfinite(d)]
        out["heldout_cot_change"] = float(d.mean()) if d.size else None
        out["heldout_cot_change_stderr"] = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else None
    return out


def _figure(out: Path) -> None:
    """The rollouts' cost and CoT over robot time (trips and falls marked), the trots' starts as lines."""
    rows = read_jsonl(out / ROLLOUTS) if (out / ROLLOUTS).exists() else []
    if not rows:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = np.array([r["robot_time_s"] for r in rows]) / 60
    ok = np.array([r["status"] == "ok" for r in rows])
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for ax, key, label in ((axes[0], "cost", "rollout cost"), (axes[1], "cot_mech", "rollout CoT (mechanical)")):
        v = np.array([r[key] if r[key] is not None else np.nan for r in rows], float)
        ax.plot(t[ok], v[ok], "o", ms=3, label="rollout")
        if (~ok).any():
            top = np.nanmax(v[ok]) if ok.any() else 1.0
            ax.plot(t[~ok], np.full((~ok).sum(), top), "rx", label="trip / fall (scored phi_fail)")
        for trot in sorted({r["trot"] for r in rows})[1:]:
            first = next(i for i, r in enumerate(rows) if r["trot"] == trot)
            ax.axvline(t[first], color="0.7", lw=0.8)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    axes[0].set_title("on-robot learning (grey lines: a new trot after a trip)")
    axes[1].set_xlabel("robot time [min]")
    fig.tight_layout()
    fig.savefig(out / "learning_curve.png", dpi=120)
    plt.close(fig)
