"""The project's FMUs against the FMI 3.0 standard: state machine, values, logging, FMU state, model
structure, build description, schema, and a second importer (ecospy).

Each test drives the FMU through fmpy's low-level ``FMU3Slave`` (what any importer does) and checks the
status the FMU returns and what it logs, so a test names the rule of the standard it guards.
"""
import math
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

import fmpy
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave

from fmus.registry import build_fmu, load_spec, model_names

SCHEMA = Path(fmpy.__file__).parent / "schema" / "fmi3"


def status_of(call, *args, **kwargs) -> int:
    """The fmi3Status a call returned (fmpy raises for Error and Fatal)."""
    try:
        call(*args, **kwargs)
        return 0
    except FMICallException as exc:
        return exc.status


class Raw:
    """One instance of a built FMU through fmpy's FMU3Slave, recording every logMessage call."""

    def __init__(self, name: str, n: int = 1, logging: bool = True, path: Path | None = None):
        self.path = Path(path or build_fmu(name, n))
        self.md = read_model_description(str(self.path))
        self.dir = extract(str(self.path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.size = {v.name: (int(v.dimensions[0].start) if v.dimensions else 1) for v in self.md.modelVariables}
        self.messages: list[str] = []
        self.slave = FMU3Slave(guid=self.md.guid, unzipDirectory=self.dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="raw")
        self.slave.instantiate(loggingOn=logging, logMessage=self._log)

    def _log(self, env, status, category, message):
        self.messages.append(message.decode())

    def set(self, name, value):
        values = np.broadcast_to(np.asarray(value, float), (self.size[name],)).tolist()
        return status_of(self.slave.setFloat64, [self.vr[name]], values)

    def get(self, name):
        return np.array(self.slave.getFloat64([self.vr[name]], nValues=self.size[name]))

    def to_step_mode(self):
        self.slave.enterInitializationMode(startTime=0.0)
        self.slave.exitInitializationMode()

    def close(self):
        if self.slave is not None:
            self.slave.freeInstance()
            self.slave = None
            shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def raw():
    made = []

    def make(*args, **kwargs):
        r = Raw(*args, **kwargs)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


# ---- Initialization Mode ---------------------------------------------------------------------

def test_outputs_and_initial_unknowns_are_computed_in_initialization_mode(raw):
    c = raw("cylinder_hydraulic", 2)
    c.slave.enterInitializationMode(startTime=0.0)
    assert c.set("x", [0.01, 0.05]) == 0
    assert c.set("p_A_init", 6e6) == 0
    pA, pB, F = c.get("p_A"), c.get("p_B"), c.get("F")
    assert np.all(pA == 6e6) and np.all(pB == 8.208e6)
    aa, ab = 2.011e-4, 1.225e-4
    assert F == pytest.approx(6e6 * aa - 8.208e6 * ab, rel=1e-12)     # at rest, inside the stroke
    t = raw("actuator_ideal_torque", 3)
    t.slave.enterInitializationMode(startTime=0.0)
    t.set("tau_ref", [10.0, -200.0, 30.0])
    assert list(t.get("tau")) == [10.0, -150.0, 30.0]


# ---- logging -----------------------------------------------------------------------------------

def test_no_log_calls_while_logging_is_off_and_reasons_while_it_is_on(raw):
    quiet = raw("servovalve_ideal", 1, logging=False)
    assert quiet.set("u", math.nan) == 3
    assert status_of(quiet.slave.exitInitializationMode) == 3
    assert quiet.messages == []
    loud = raw("servovalve_ideal", 1, logging=True)
    assert loud.set("u", math.nan) == 3
    assert any("u[0] = nan is not a finite number" in m for m in loud.messages), loud.messages
    quiet2 = raw("servovalve_ideal", 1, logging=False)
    quiet2.slave.setDebugLogging(True, [])                          # switched on later
    assert quiet2.set("u", math.inf) == 3 and quiet2.messages


# ---- the state machine -------------------------------------------------------------------------

def test_state_machine_is_enforced(raw):
    a = raw("servovalve_first_order")
    assert status_of(a.slave.exitInitializationMode) == 3               # without enterInitializationMode
    assert "fmi3ExitInitializationMode must not be called in state Instantiated" in a.messages[-1]
    b = raw("servovalve_first_order")
    b.to_step_mode()
    assert status_of(b.slave.enterInitializationMode, startTime=0.0) == 3
    assert "fmi3EnterInitializationMode must not be called in state Step Mode" in b.messages[-1]
    c = raw("servovalve_first_order")
    c.to_step_mode()
    c.slave.terminate()
    assert c.set("u", 0.3) == 3
    assert "fmi3SetFloat64 must not be called in state Terminated" in c.messages[-1]
    assert c.get("xv")[0] == 0.0                                        # getting is allowed there
    d = raw("servovalve_first_order")
    assert status_of(d.slave.doStep, 0.0, 1e-3) == 3                    # no step before initialisation
    d2 = raw("servovalve_first_order")
    d2.to_step_mode()
    assert d2.set("tau", 1e-3) == 3                                     # a fixed parameter in Step Mode
    assert "tau (value reference" in d2.messages[-1] and "fixed parameter" in d2.messages[-1]
    e = raw("servovalve_first_order")                                   # an error enters Terminated ...
    e.to_step_mode()
    assert e.set("u", math.nan) == 3
    assert status_of(e.slave.doStep, 0.0, 1e-3) == 3
    assert "Terminated (entered after an earlier error)" in e.messages[-1]
    e.slave.reset()                                                     # ... which fmi3Reset leaves
    e.to_step_mode()
    assert status_of(e.slave.doStep, 0.0, 1e-3) == 0


def _every_fmu():
    """(name, path) of every model with arrays of 2, the controller (generated C) included."""
    from hyq_cosim.cosim.controller import build_controller_fmu
    return [(name, build_fmu(name, 2)) for name in model_names()] + [("controller_rcf", build_controller_fmu())]


def test_getters_before_initialization_mode_are_refused_by_every_fmu(raw):
    """FMI 3.0 Co-Simulation: fmi3Get{VariableType} is not allowed in Instantiated (values exist from
    Initialization Mode on); the refusal returns fmi3Error and logs why, for every FMU. Catches a getter
    that answers zeros with fmi3OK before initialisation."""
    from fmpy.fmi3 import fmi3Float32, fmi3ValueReference
    for name, path in _every_fmu():
        r = raw(name, path=path)
        output = next(v for v in r.md.modelVariables if v.causality == "output")
        assert status_of(r.slave.getFloat64, [output.valueReference], nValues=r.size[output.name]) == 3, name
        assert f"fmi3GetFloat64 must not be called in state Instantiated" in r.messages[-1], (name, r.messages)
        t = raw(name, path=path)                                         # time too, and the typed getters
        assert status_of(t.slave.getFloat64, [0], nValues=1) == 3, name
        u = raw(name, path=path)
        assert status_of(u.slave.fmi3GetFloat32, u.slave.component, (fmi3ValueReference * 0)(), 0,
                         (fmi3Float32 * 0)(), 0) == 3, name
        assert "fmi3GetFloat32 must not be called in state Instantiated" in u.messages[-1], (name, u.messages)
        ok = raw(name, path=path)                                        # from Initialization Mode on: allowed
        ok.slave.enterInitializationMode(startTime=0.0)
        assert np.all(np.isfinite(ok.get(output.name))), name
        ok.slave.exitInitializationMode()
        ok.get(output.name)
        ok.slave.terminate()
        ok.get(output.name)


def test_setters_of_any_type_are_refused_after_terminate(raw):
    """FMI 3.0: no fmi3Set{VariableType} in Terminated, even for no variables of a type the FMU lacks."""
    from fmpy.fmi3 import fmi3Int32, fmi3ValueReference
    r = raw("servovalve_ideal")
    r.to_step_mode()
    r.slave.terminate()
    assert status_of(r.slave.fmi3SetInt32, r.slave.component, (fmi3ValueReference * 0)(), 0, (fmi3Int32 * 0)(), 0) == 3
    assert "fmi3SetInt32 must not be called in state Terminated" in r.messages[-1]
    s = raw("servovalve_ideal")                                         # in Step Mode the empty call is fine
    s.to_step_mode()
    assert status_of(s.slave.fmi3SetInt32, s.slave.component, (fmi3ValueReference * 0)(), 0, (fmi3Int32 * 0)(), 0) == 0


def test_nvalues_must_be_exactly_the_number_of_values(raw):
    v = raw("servovalve_ideal", 3)
    v.to_step_mode()
    vr = v.vr["u"]
    assert status_of(v.slave.fmi3SetFloat64, v.slave.component, (fmpy.fmi3.fmi3ValueReference * 1)(vr), 1,
                     (fmpy.fmi3.fmi3Float64 * 4)(0.1, 0.2, 0.3, 0.4), 4) == 3
    assert "nValues = 4, but the 1 variable(s) referenced have 3 value(s)" in v.messages[-1]
    w = raw("servovalve_ideal", 3)
    w.to_step_mode()                                     # getters are allowed from Initialization Mode on
    assert status_of(w.slave.getFloat64, [w.vr["xv"]], nValues=2) == 3
    assert "nValues = 2, but the 1 variable(s) referenced have 3 value(s)" in w.messages[-1]
    x = raw("servovalve_ideal", 3)
    x.to_step_mode()
    assert status_of(x.slave.getFloat64, [x.vr["xv"]], nValues=4) == 3
    exact = raw("servovalve_ideal", 3)
    exact.to_step_mode()
    assert np.array_equal(exact.get("xv"), np.zeros(3))   # the exact count works


def test_unsupported_functions_return_error_and_log_why(raw):
    from fmpy.fmi3 import fmi3Int32, fmi3ValueReference
    v = raw("servovalve_ideal")
    v.to_step_mode()                                     # a getter's state is allowed: the type is not
    assert status_of(v.slave.fmi3GetInt32, v.slave.component, (fmi3ValueReference * 1)(1), 1,
                     (fmi3Int32 * 1)(), 1) == 3
    assert "fmi3GetInt32 is not supported: every variable of this FMU is Float64" in v.messages[-1]
    w = raw("servovalve_ideal")
    assert status_of(w.slave.fmi3EnterEventMode, w.slave.component) == 3
    assert "no event mode" in w.messages[-1]
    x = raw("servovalve_ideal")
    assert status_of(x.slave.fmi3GetNumberOfContinuousStates, x.slave.component, fmpy.fmi3.byref(fmpy.fmi3.c_size_t())) == 3
    assert "fmi3GetNumberOfContinuousStates is not supported: Model Exchange only" in x.messages[-1]


# ---- values ------------------------------------------------------------------------------------

def _settable(spec):
    return [v.name for v in spec.variables if v.causality in ("parameter", "tunable", "input")]


@pytest.mark.parametrize("name", model_names())
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_and_parameters_are_refused_with_a_message(raw, name, bad):
    spec = load_spec(name)
    for var in _settable(spec):
        r = raw(name, 2)
        if spec.variable(var).causality == "parameter":
            assert r.set(var, bad) == 3, var                           # before initialisation
        else:
            r.to_step_mode()
            assert r.set(var, [0.0, bad]) == 3, var                    # a step-mode input, one element bad
        assert re.search(rf"{var}\[\d\] = -?(nan|inf) is not a finite number", r.messages[-1]), r.messages
        r.close()


@pytest.mark.parametrize("name,h,dt_sub,why", [
    ("cylinder_hydraulic", math.inf, None, "communicationStepSize = inf s must be finite"),
    ("cylinder_hydraulic", 1e6, None, "needs 2e\\+10 substeps"),
    ("cylinder_hydraulic", 1e-3, 1e-300, "needs 1e\\+297 substeps"),
    ("vane_motor_hydraulic", 1e6, None, "needs 2e\\+10 substeps"),
    ("servovalve_second_order", 1e-3, 1e-300, "substeps"),
    ("servovalve_first_order", math.nan, None, "must be finite and > 0"),
])
def test_steps_that_cannot_be_integrated_are_refused(raw, name, h, dt_sub, why):
    r = raw(name)
    if dt_sub is not None:
        assert r.set("dt_sub", dt_sub) == 0
    r.to_step_mode()
    assert status_of(r.slave.doStep, 0.0, h) == 3
    assert re.search(why, " | ".join(r.messages)), r.messages


def test_infinite_dt_sub_is_refused(raw):
    r = raw("cylinder_hydraulic")
    assert r.set("dt_sub", math.inf) == 3


@pytest.mark.parametrize("dt_sub", [0.0, -1e-5])
def test_a_substep_that_is_not_positive_is_refused_at_the_step(raw, dt_sub):
    """dt_sub <= 0 is a finite value (so fmi3SetFloat64 takes it), but no step can be cut into such
    substeps: leaving Initialization Mode refuses it and says why, before any step could loop or divide
    by zero."""
    r = raw("cylinder_hydraulic")
    assert r.set("dt_sub", dt_sub) == 0
    r.slave.enterInitializationMode(startTime=0.0)
    assert status_of(r.slave.exitInitializationMode) == 3
    assert any("dt_sub must be > 0" in m for m in r.messages), r.messages
    g = raw("cylinder_hydraulic")                     # a get in Initialization Mode computes them: refused too
    assert g.set("dt_sub", dt_sub) == 0
    g.slave.enterInitializationMode(startTime=0.0)
    assert status_of(g.slave.getFloat64, [g.vr["p_A"]], nValues=1) == 3
    assert "fmi3GetFloat64: the initial values cannot be computed" in g.messages[-1], g.messages


def test_the_fmu_reports_fmi_version_3():
    import ctypes
    md, unzip = _loaded()
    dll = ctypes.CDLL(str(Path(unzip) / "binaries" / "x86_64-linux" / f"{md.coSimulation.modelIdentifier}.so"))
    dll.fmi3GetVersion.restype = ctypes.c_char_p
    assert dll.fmi3GetVersion() == b"3.0"
    shutil.rmtree(unzip, ignore_errors=True)


def test_do_step_at_a_time_other_than_the_fmus_own_is_refused(raw):
    r = raw("servovalve_first_order")
    r.to_step_mode()
    r.slave.doStep(0.0, 1e-3)
    assert status_of(r.slave.doStep, 0.5, 1e-3) == 3
    assert "currentCommunicationPoint = 0.5 s, but the FMU is at t = 0.001" in r.messages[-1]
    ok = raw("servovalve_first_order")
    ok.to_step_mode()
    for k in range(1000):                          # k * h and a running sum differ in the last bits: fine
        ok.slave.doStep(k * 1e-3, 1e-3)


def test_foreign_or_garbage_fmu_states_are_refused(raw):
    c = raw("cylinder_hydraulic")
    c.to_step_mode()
    blob = c.slave.serializeFMUState(c.slave.getFMUState())
    same = raw("cylinder_hydraulic")
    same.slave.setFMUState(same.slave.deserializeFMUState(blob))   # its own kind is accepted
    assert same.get("p_A")[0] == 5e6
    other = raw("servovalve_ideal")
    assert status_of(other.slave.deserializeFMUState, blob) == 3
    assert "a state of this FMU has" in other.messages[-1]
    wider = raw("cylinder_hydraulic", 2)                          # same model, another build (n = 2)
    big = wider.slave.serializeFMUState(wider.slave.getFMUState())
    c12 = raw("cylinder_hydraulic", 1)
    assert status_of(c12.slave.deserializeFMUState, big[:len(blob)]) == 3
    assert "another model or build" in c12.messages[-1]
    g = raw("cylinder_hydraulic")
    garbage = bytes(np.random.default_rng(0).integers(0, 256, len(blob), dtype=np.uint8))
    assert status_of(g.slave.deserializeFMUState, garbage) == 3
    assert "not an FMU state of a hyq-cosim FMU" in g.messages[-1]


def _state_blob(r):
    state = r.slave.getFMUState()
    blob = bytearray(r.slave.serializeFMUState(state))
    r.slave.freeFMUState(state)
    return blob


def test_a_deserialized_state_with_a_nan_is_refused_at_deserialize(raw):
    """A serialised state whose values hold a NaN or inf (corrupted in storage or transport) is refused by
    fmi3DeserializeFMUState, naming the variable, instead of being accepted and failing the next doStep."""
    import struct
    c = raw("cylinder_hydraulic", 2)
    c.to_step_mode()
    c.slave.doStep(0.0, 1e-3)
    blob = _state_blob(c)
    p_a = struct.pack("<2d", *c.get("p_A"))
    assert blob.count(p_a) == 1
    at = blob.index(p_a) + 8                                  # p_A[1] in the serialised values
    for bad in (math.nan, math.inf):
        corrupt = bytearray(blob)
        corrupt[at:at + 8] = struct.pack("<d", bad)
        r = raw("cylinder_hydraulic", 2)
        assert status_of(r.slave.deserializeFMUState, bytes(corrupt)) == 3
        assert re.search(r"the state is corrupt: p_A\[1\] = -?(nan|inf) is not a finite number", r.messages[-1]), r.messages
    good = raw("cylinder_hydraulic", 2)                       # the intact state is accepted and steps on
    good.slave.setFMUState(good.slave.deserializeFMUState(bytes(blob)))
    assert np.array_equal(good.get("p_A"), c.get("p_A"))
    good.slave.doStep(1e-3, 1e-3)


# ---- refusals of the C layer: each one returns fmi3Error (or NULL) and logs why ---------------------

def _loaded(name="servovalve_ideal"):
    path = build_fmu(name, 1)
    md = read_model_description(str(path))
    return md, extract(str(path))


@pytest.mark.parametrize("kwargs,guid,why", [
    ({}, "{00000000-0000-0000-0000-000000000000}", "wrong instantiationToken: the binary does not belong"),
    ({"eventModeUsed": True}, None, "eventModeUsed = true, but this FMU has no event mode"),
    ({"requiredIntermediateVariables": [1]}, None, "intermediate variables requested, but this FMU provides no"),
])
def test_instantiation_refuses_what_the_fmu_cannot_do_and_says_why(kwargs, guid, why):
    """fmi3InstantiateCoSimulation returns NULL for a foreign token, event mode or intermediate
    variables, logging the reason when logging is on and staying silent when it is off."""
    md, unzip = _loaded()
    for logging in (True, False):
        messages = []
        slave = FMU3Slave(guid=guid or md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName="refused")
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate(loggingOn=logging, logMessage=lambda env, st, cat, msg: messages.append(msg.decode()),
                              **kwargs)
        assert (any(why in m for m in messages) if logging else messages == []), messages
        slave.freeLibrary()
    shutil.rmtree(unzip, ignore_errors=True)


def test_model_exchange_and_scheduled_execution_instantiation_are_refused():
    from fmpy.fmi3 import FMU3Model, FMU3ScheduledExecution
    md, unzip = _loaded()
    for cls, why in ((FMU3Model, "not Model Exchange"), (FMU3ScheduledExecution, "not Scheduled Execution")):
        messages = []
        fmu = cls(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="refused")
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate(loggingOn=True, logMessage=lambda env, st, cat, msg: messages.append(msg.decode()))
        assert any(f"this FMU implements only Co-Simulation, {why}" in m for m in messages), messages
        fmu.freeLibrary()
    shutil.rmtree(unzip, ignore_errors=True)


def test_start_and_stop_time_are_checked_and_kept(raw):
    """stopTime before startTime and a non-finite startTime are refused; a step past stopTime is refused
    while the steps up to it run (FMI 3.0 fmi3EnterInitializationMode / fmi3DoStep)."""
    early = raw("servovalve_first_order")
    assert status_of(early.slave.enterInitializationMode, startTime=0.0, stopTime=-1.0) == 3
    assert "stopTime = -1 must be >= startTime = 0" in early.messages[-1]
    nan_start = raw("servovalve_first_order")
    assert status_of(nan_start.slave.enterInitializationMode, startTime=math.nan) == 3
    assert "startTime = nan is not finite" in nan_start.messages[-1]
    r = raw("servovalve_first_order")
    r.slave.enterInitializationMode(startTime=1.0, stopTime=1.0025)
    r.slave.exitInitializationMode()
    assert r.slave.getFloat64([0], nValues=1) == [1.0]                 # time starts at startTime
    r.slave.doStep(1.0, 1e-3)
    r.slave.doStep(1.001, 1e-3)
    assert status_of(r.slave.doStep, 1.002, 1e-3) == 3
    assert re.search(r"t \+ h = 1\.00(3|29+)\d* s is past stopTime = 1\.0024999", r.messages[-1]), r.messages


def test_unknown_value_references_and_setting_time_are_refused(raw):
    r = raw("servovalve_ideal")
    r.to_step_mode()
    assert status_of(r.slave.getFloat64, [999], nValues=1) == 3
    assert "fmi3GetFloat64: no Float64 variable has value reference 999" in r.messages[-1]
    t = raw("servovalve_ideal")
    t.to_step_mode()
    assert status_of(t.slave.setFloat64, [0], [1.0]) == 3
    assert "no Float64 variable has value reference 0 that can be set (0 is the independent variable time)" \
        in t.messages[-1]
    u = raw("servovalve_ideal")
    u.to_step_mode()
    assert status_of(u.slave.setFloat64, [u.vr["xv"]], [0.5]) == 3   # an output
    assert "xv (value reference 3, an output) cannot be set in Step Mode" in u.messages[-1], u.messages


def test_debug_logging_with_an_unknown_category_is_refused_and_said_even_when_logging_is_off(raw):
    r = raw("servovalve_ideal", logging=False)
    assert status_of(r.slave.setDebugLogging, True, ["logEverything"]) == 3
    assert "unknown log category 'logEverything' (this FMU has: logStatusError)" in r.messages[-1]
    ok = raw("servovalve_ideal", logging=False)
    assert status_of(ok.slave.setDebugLogging, True, ["logStatusError"]) == 0


SAVED_STATE_PHASE, SAVED_STATE_FAILED, SAVED_STATE_TIME = 60, 64, 72    # offsets in fmi3_cs.c's SavedState


def test_corrupt_states_and_a_too_small_buffer_are_refused(raw):
    """A state whose header is intact but whose phase, flags or time are impossible is refused at
    deserialize; serialising into a buffer smaller than the state is refused; so are null states and
    getting a state into a buffer that is not one of this FMU's states."""
    import ctypes
    import struct
    from fmpy.fmi3 import fmi3Byte, fmi3FMUState
    c = raw("servovalve_first_order")
    c.to_step_mode()
    state = c.slave.getFMUState()
    blob = bytearray(c.slave.serializeFMUState(state))
    assert struct.unpack_from("<i", blob, SAVED_STATE_PHASE)[0] == 2                # Step Mode
    assert struct.unpack_from("<d", blob, SAVED_STATE_TIME)[0] == 0.0
    for offset, fmt, value, why in ((SAVED_STATE_PHASE, "<i", 7, r"the state is corrupt \(state 7, time 0\)"),
                                    (SAVED_STATE_TIME, "<d", math.nan, r"the state is corrupt \(state 2, time nan\)"),
                                    (SAVED_STATE_FAILED, "<i", 2, r"the state is corrupt \(flags 2, 0")):
        bad = bytearray(blob)
        struct.pack_into(fmt, bad, offset, value)
        r = raw("servovalve_first_order")
        assert status_of(r.slave.deserializeFMUState, bytes(bad)) == 3
        assert re.search(why, r.messages[-1]), r.messages
    small = (fmi3Byte * (len(blob) - 1))()
    assert status_of(c.slave.fmi3SerializeFMUState, c.slave.component, state,
                     ctypes.cast(small, ctypes.POINTER(fmi3Byte)), len(blob) - 1) == 3
    assert f"buffer of {len(blob) - 1} bytes, the state needs {len(blob)}" in c.messages[-1]
    n = raw("servovalve_first_order")
    assert status_of(n.slave.fmi3SetFMUState, n.slave.component, fmi3FMUState()) == 3
    assert "fmi3SetFMUState: FMUState is a null pointer" in n.messages[-1]
    foreign = (ctypes.c_char * len(blob))(*b"x" * len(blob))
    g = raw("servovalve_first_order")
    handle = fmi3FMUState(ctypes.addressof(foreign))
    assert status_of(g.slave.fmi3GetFMUState, g.slave.component, ctypes.byref(handle)) == 3
    assert "not an FMU state of a hyq-cosim FMU" in g.messages[-1]
    assert bytes(foreign) == b"x" * len(blob)                        # never written
    size = raw("servovalve_first_order")
    assert status_of(size.slave.fmi3SerializedFMUStateSize, size.slave.component, fmi3FMUState(),
                     ctypes.byref(ctypes.c_size_t())) == 3
    c.slave.freeFMUState(state)


UNSUPPORTED = ["fmi3GetNumberOfVariableDependencies", "fmi3GetVariableDependencies", "fmi3GetDirectionalDerivative",
               "fmi3GetAdjointDerivative", "fmi3EnterConfigurationMode", "fmi3ExitConfigurationMode",
               "fmi3GetIntervalDecimal", "fmi3GetIntervalFraction", "fmi3GetShiftDecimal", "fmi3GetShiftFraction",
               "fmi3SetIntervalDecimal", "fmi3SetIntervalFraction", "fmi3SetShiftDecimal", "fmi3SetShiftFraction",
               "fmi3EvaluateDiscreteStates", "fmi3UpdateDiscreteStates", "fmi3EnterContinuousTimeMode",
               "fmi3CompletedIntegratorStep", "fmi3SetTime", "fmi3SetContinuousStates",
               "fmi3GetContinuousStateDerivatives", "fmi3GetEventIndicators", "fmi3GetContinuousStates",
               "fmi3GetNominalsOfContinuousStates", "fmi3GetNumberOfEventIndicators", "fmi3GetNumberOfContinuousStates",
               "fmi3EnterStepMode", "fmi3GetOutputDerivatives", "fmi3ActivateModelPartition"]
TYPED = ["Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64", "Boolean", "String",
         "Binary", "Clock"]


def test_every_function_the_fmu_does_not_implement_returns_error_and_says_why(raw):
    """Model Exchange, clocks, dependencies, derivatives, configuration: each such function returns
    fmi3Error and logs "<function> is not supported: <why>"; getters and setters of the types the FMUs
    lack do the same for one variable (and accept none). Arguments are null: none is read."""
    import ctypes
    r = raw("servovalve_ideal")
    r.to_step_mode()
    dll = ctypes.CDLL(str(Path(r.dir) / "binaries" / "x86_64-linux" / "servovalve_ideal.so"))  # no argtypes
    for name in UNSUPPORTED:
        f = getattr(dll, name)
        assert f(ctypes_instance(r), *[None] * 9) == 3, name
        assert f"{name} is not supported: " in r.messages[-1], (name, r.messages[-1])
    for kind in TYPED:
        for verb in ("Get", "Set"):
            name = f"fmi3{verb}{kind}"
            empty = raw("servovalve_ideal")
            empty.to_step_mode()
            f = getattr(dll, name)
            assert f(ctypes_instance(empty), None, 0, None, None, 0) == 0, name      # no variables: fine
            assert f(ctypes_instance(empty), None, 1, None, None, 1) == 3, name
            assert f"{name} is not supported: " in empty.messages[-1], (name, empty.messages[-1])
            empty.close()


def ctypes_instance(r):
    import ctypes
    return ctypes.c_void_p(r.slave.component)


# ---- model description -------------------------------------------------------------------------

@pytest.mark.parametrize("name", model_names())
def test_what_is_declared_settable_can_be_set_and_nothing_else(raw, name):
    """FMI 3.0, state Instantiated: fmi3Set is allowed exactly for variables with initial exact or approx
    (parameters and inputs included); locals that the FMU computes must say initial="calculated"."""
    md = read_model_description(str(build_fmu(name, 1)))
    for v in md.modelVariables:
        if v.causality == "independent":
            continue
        initial = v.initial or {"parameter": "exact", "input": None, "output": "calculated"}.get(v.causality)
        declared_settable = v.causality in ("parameter", "input") or initial in ("exact", "approx")
        r = raw(name, 1)
        value = float(v.start.split()[0]) if v.start else 0.0
        assert (r.set(v.name, value) == 0) == declared_settable, (v.name, v.causality, initial, r.messages)
        r.close()


@pytest.mark.parametrize("name", model_names())
def test_model_structure_declares_dependencies_and_the_fmu_keeps_them(raw, name):
    md = read_model_description(str(build_fmu(name, 1)))
    spec = load_spec(name)
    by_vr = {v.valueReference: v.name for v in md.modelVariables}
    outputs = [v.name for v in spec.variables if v.causality == "output"]
    assert [by_vr[u.variable.valueReference] for u in md.outputs] == outputs
    for u in md.outputs:                               # no output depends on an input at a communication point
        assert u.dependencies == [], u.variable.name
    inputs = [v.name for v in spec.variables if v.causality == "input"]
    r = raw(name, 1)
    r.to_step_mode()
    r.slave.doStep(0.0, 1e-3)
    before = {o: r.get(o) for o in outputs}
    for i in inputs:
        r.set(i, float(r.get(i)[0]) * 1.3 + 0.1)
    assert all(np.array_equal(r.get(o), before[o]) for o in outputs)
    # Initialization Mode: an initial unknown changes with no known it does not list
    knowns = _settable(spec)
    for u in md.initialUnknowns:
        out = u.variable.name
        assert u.dependencies is not None, f"{name}.{out} declares no dependencies"
        listed = {d.name for d in u.dependencies}
        changed = set()
        for k in knowns:
            r = raw(name, 1)
            r.slave.enterInitializationMode(startTime=0.0)
            base = r.get(out)
            if r.set(k, float(r.get(k)[0]) * 1.1 + 0.01) != 0:
                continue
            try:
                if not np.array_equal(r.get(out), base):
                    changed.add(k)
            except FMICallException:
                pass                                   # the perturbed value is inadmissible: no evidence
            r.close()
        assert changed <= listed, f"{name}.{out} depends on {sorted(changed - listed)} but does not declare it"
        assert not listed or changed, f"{name}.{out}: no declared dependency has any effect"


@pytest.mark.parametrize("name", model_names())
def test_an_fmu_that_declares_variable_steps_takes_them_and_one_that_refuses_them_says_so(raw, name):
    """canHandleVariableCommunicationStepSize is a promise to the importer (FMI 3.0 section 4.2.1): an FMU
    declaring it accepts a step of another size than the last, and one that refuses it (the learned
    actuator's history taps count steps) declares false. Catches the flag written true for every model."""
    r = raw(name, 1)
    r.to_step_mode()
    assert status_of(r.slave.doStep, 0.0, 1e-3) == 0
    takes_another_step = status_of(r.slave.doStep, 1e-3, 5e-4) == 0
    assert takes_another_step == r.md.coSimulation.canHandleVariableCommunicationStepSize, r.messages[-1:]


def _all_fmus():
    return [(name, build_fmu(name, n)) for name in model_names() for n in (1, 12)]


def test_every_fmu_passes_fmpy_validation_and_the_fmi3_schema():
    from hyq_cosim.cosim.controller import build_controller_fmu
    md_schema = etree.XMLSchema(file=str(SCHEMA / "fmi3ModelDescription.xsd"))
    bd_schema = etree.XMLSchema(file=str(SCHEMA / "fmi3BuildDescription.xsd"))
    for name, path in _all_fmus() + [("controller_rcf", build_controller_fmu())]:
        assert fmpy.validation.validate_fmu(str(path)) == [], name
        with zipfile.ZipFile(path) as z:
            for doc, schema in (("modelDescription.xml", md_schema), ("sources/buildDescription.xml", bd_schema)):
                root = etree.fromstring(z.read(doc))
                assert schema.validate(root), (name, doc, [str(e) for e in schema.error_log])


def _simulate(fmu_dir_or_file):
    return fmpy.simulate_fmu(str(fmu_dir_or_file), stop_time=0.01, output_interval=1e-3, fmi_type="CoSimulation")


def test_a_source_build_from_the_build_description_alone_loads_and_matches():
    """fmpy builds each FMU from sources/ and buildDescription.xml (CMake, nothing else) and the rebuilt
    binary gives the shipped binary's results."""
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not installed (fmpy's source build uses it): apt-get install cmake")
    from fmpy.build import build_platform_binary
    from hyq_cosim.cosim.controller import build_controller_fmu
    for name, path in [(n, build_fmu(n, 12)) for n in model_names()] + [("controller_rcf", build_controller_fmu())]:
        with tempfile.TemporaryDirectory() as tmp:
            extract(str(path), tmp)
            shutil.rmtree(Path(tmp) / "binaries")
            (Path(tmp) / "build").mkdir()
            build_platform_binary(tmp, build_dir=Path(tmp) / "build")
            rebuilt, shipped = _simulate(tmp), _simulate(path)
            for col in shipped.dtype.names:
                assert np.allclose(rebuilt[col], shipped[col], rtol=1e-12, atol=0), (name, col)


# ---- a second importer ---------------------------------------------------------------------------

def _ecospy():
    try:
        import ecospy
        return ecospy
    except ImportError as exc:
        pytest.skip(f"ecospy (second FMI importer) is not installed: pip install ecospy ({exc})")
    except OSError as exc:        # its native library needs Intel TBB
        pytest.skip(f"ecospy cannot load its native library ({exc}): apt-get install libtbb12")


# typical magnitude of an input by unit, for input histories that exercise each model
INPUT_SCALE = {"rad": 0.3, "rad/s": 1.0, "N.m": 20.0, "N.m/rad": 200.0, "N.m.s/rad": 5.0, "Pa": 4e6, "m": 0.01,
               "m/s": 0.05, "1": 0.5}


def _input_history(spec, steps):
    """Input values per step: start + scale * sin(...) (pressures about 8 MPa), distinct per input."""
    inputs = [v for v in spec.variables if v.causality == "input"]
    return [{v.name: (8e6 if v.unit == "Pa" else v.start) + INPUT_SCALE[v.unit] * math.sin(0.9 * k + 1.3 * i)
             for i, v in enumerate(inputs)} for k in range(steps)]


@pytest.mark.parametrize("name", model_names())
def test_every_fmu_steps_in_a_second_importer(name, raw):
    """ecospy (another FMI 3.0 importer, with its own loader, instantiation and step loop) gives the outputs
    fmpy gives for the same input history, step by step, and the parameters' start values. Its arrays are
    limited to one element, so the n = 1 builds are compared. Catches results that depend on the importer
    (call order, time passed to doStep, values set or read in the wrong state)."""
    eco = _ecospy()
    spec = load_spec(name)
    steps, h = 20, 1e-3
    history = _input_history(spec, steps)
    outputs = [v.name for v in spec.variables if v.causality == "output"]
    structure = eco.EcosSimulationStructure()
    structure.add_model("m", str(build_fmu(name, 1)))
    by_ecospy = []
    with eco.EcosSimulation(structure=structure, step_size=h) as sim:
        assert sim.init()
        for v in spec.variables:
            if v.causality == "parameter" and not v.array:
                assert sim.get_real(f"m::{v.name}") == v.start, v.name
        for values in history:
            for var, value in values.items():
                sim.set_real(f"m::{var}", value)
            sim.step(1)
            by_ecospy.append([sim.get_real(f"m::{o}") for o in outputs])
        sim.terminate()
    f = raw(name, 1)
    f.to_step_mode()
    by_fmpy = []
    for k, values in enumerate(history):
        for var, value in values.items():
            assert f.set(var, value) == 0
        f.slave.doStep(k * h, h)
        by_fmpy.append([f.get(o)[0] for o in outputs])
    by_ecospy, by_fmpy = np.array(by_ecospy), np.array(by_fmpy)
    assert np.all(np.isfinite(by_fmpy))
    assert np.any(np.ptp(by_fmpy, axis=0) > 0), "the input history must move some output"
    np.testing.assert_allclose(by_ecospy, by_fmpy, rtol=1e-12, atol=1e-300, err_msg=f"{name}: {outputs}")
