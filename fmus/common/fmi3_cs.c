/* fmi3_cs.c: the FMI 3.0 Co-Simulation functions, written once for every hyq-cosim FMU.
 *
 * A model contributes model.c (its equations, see model.h) and vars.h (generated: N_ACT, NV, the
 * variable table VARS[], START[], MODEL_TOKEN). Only Float64 variables exist; the functions of other
 * types and of Model Exchange / Scheduled Execution exist (importers such as fmpy resolve every symbol)
 * and report that they are not supported. No global state: any number of instances per process.
 *
 * The FMI 3.0 state machine is enforced (Instantiated -> Initialization Mode -> Step Mode -> Terminated;
 * a call in the wrong state, getters in Instantiated and setters in Terminated included, or any call that
 * returns fmi3Error, is logged and the instance enters Terminated). Outputs are computed in Initialization Mode on every get, from the parameters and inputs
 * set so far. Non-finite values are refused at fmi3SetFloat64. The log callback is only called while
 * logging is on (loggingOn at instantiation, fmi3SetDebugLogging).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"
#include "vars.h"

#if defined(__SSE2__)
#include <xmmintrin.h>
/* Decaying states (spool velocity, pressure transients at rest) reach subnormal numbers, which are
 * ~100x slower on x86. doStep flushes them to zero and restores the caller's FP mode on return. */
#define FP_FAST_BEGIN unsigned int saved_csr_ = _mm_getcsr(); _mm_setcsr(saved_csr_ | 0x8040);
#define FP_FAST_END _mm_setcsr(saved_csr_);
#else
#define FP_FAST_BEGIN
#define FP_FAST_END
#endif

#define LOG_CATEGORY "logStatusError"   /* the one category of modelDescription.xml's <LogCategories> */

static const char *const PHASE_NAMES[] = {"Instantiated", "Initialization Mode", "Step Mode", "Terminated"};

static void vlog(ModelInstance *m, const char *fmt, va_list ap) {
    char buf[640];
    int n = snprintf(buf, sizeof buf, "%s: ", m->name);
    vsnprintf(buf + n, sizeof buf - (size_t)n, fmt, ap);
    if (m->logging && m->log) m->log(m->env, fmi3Error, LOG_CATEGORY, buf);
}

void model_error(ModelInstance *m, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(m, fmt, ap);
    va_end(ap);
}

/* Log, enter Terminated (FMI 3.0: an fmi3Error return in any state leads there) and return fmi3Error. */
static fmi3Status fail(ModelInstance *m, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(m, fmt, ap);
    va_end(ap);
    m->phase = PHASE_TERMINATED;
    m->failed = 1;
    return fmi3Error;
}

/* 1 if the instance is in one of the states of `allowed` (a bit mask of 1 << PHASE_*), else log and fail. */
static int in_phase(ModelInstance *m, const char *fn, unsigned allowed) {
    if (allowed & (1u << m->phase)) return 1;
    fail(m, "%s must not be called in state %s%s", fn, PHASE_NAMES[m->phase],
         m->failed ? " (entered after an earlier error)" : "");
    return 0;
}
#define BIT(p) (1u << (p))
/* FMI 3.0 Co-Simulation: getters need values to exist (Initialization Mode on; not in Instantiated),
 * setters end with Terminated. */
#define GET_PHASES (BIT(PHASE_INITIALIZATION) | BIT(PHASE_STEP) | BIT(PHASE_TERMINATED))
#define SET_PHASES (BIT(PHASE_INSTANTIATED) | BIT(PHASE_INITIALIZATION) | BIT(PHASE_STEP))

int model_substeps(ModelInstance *m, double h, double dt_sub, long *ns) {
    if (!(isfinite(dt_sub) && dt_sub > 0)) {
        model_error(m, "dt_sub = %g s: the substep must be finite and > 0", dt_sub);
        return 1;
    }
    double n = ceil(h / dt_sub - 1e-9);    /* in double first: h / dt_sub may not fit an integer */
    if (!(n <= (double)MAX_SUBSTEPS)) {
        model_error(m, "a step of h = %g s needs %.3g substeps of dt_sub = %g s, more than the %ld allowed: "
                       "take shorter communication steps or a larger dt_sub", h, n, dt_sub, MAX_SUBSTEPS);
        return 1;
    }
    *ns = n < 1 ? 1 : (long)n;
    return 0;
}

static const VarInfo *find_var(fmi3ValueReference vr) {
    /* the generator numbers the variables 1..NVARS in table order (fmus/registry.py): the direct index
     * answers every call of the 1 kHz loop without a search; the search stays for any other layout */
    if (vr >= 1 && vr <= NVARS && VARS[vr - 1].vr == vr) return &VARS[vr - 1];
    for (size_t i = 0; i < NVARS; i++)
        if (VARS[i].vr == vr) return &VARS[i];
    return NULL;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    ModelInstance *m = (ModelInstance *)instance;
    for (size_t i = 0; i < nCategories; i++)
        if (!categories[i] || strcmp(categories[i], LOG_CATEGORY) != 0) {
            m->logging = 1;   /* say why, even if logging was off */
            return fail(m, "fmi3SetDebugLogging: unknown log category '%s' (this FMU has: " LOG_CATEGORY ")",
                        categories[i] ? categories[i] : "(null)");
        }
    m->logging = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    const char *why = NULL;
    if (!instantiationToken || strcmp(instantiationToken, MODEL_TOKEN) != 0)
        why = "wrong instantiationToken: the binary does not belong to this modelDescription.xml";
    else if (eventModeUsed)
        why = "eventModeUsed = true, but this FMU has no event mode (hasEventMode = false)";
    else if (nRequiredIntermediateVariables > 0)
        why = "intermediate variables requested, but this FMU provides no intermediate update";
    if (why) {
        if (loggingOn && logMessage) logMessage(instanceEnvironment, fmi3Error, LOG_CATEGORY, why);
        return NULL;
    }
    ModelInstance *m = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    if (!m) return NULL;
    m->v = (double *)malloc(NV * sizeof(double));
    m->name = (char *)malloc(strlen(instanceName ? instanceName : "") + 1);
    if (!m->v || !m->name) { free(m->v); free(m->name); free(m); return NULL; }
    strcpy(m->name, instanceName ? instanceName : "");
    memcpy(m->v, START, NV * sizeof(double));
    m->env = instanceEnvironment;
    m->log = logMessage;
    m->logging = loggingOn;
    m->phase = PHASE_INSTANTIATED;
    return m;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)a; (void)b; (void)c; (void)d;
    if (loggingOn && log) log(env, fmi3Error, LOG_CATEGORY, "this FMU implements only Co-Simulation, not Model Exchange");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback log, fmi3ClockUpdateCallback h,
                                               fmi3LockPreemptionCallback i, fmi3UnlockPreemptionCallback j) {
    (void)a; (void)b; (void)c; (void)d; (void)h; (void)i; (void)j;
    if (loggingOn && log) log(env, fmi3Error, LOG_CATEGORY, "this FMU implements only Co-Simulation, not Scheduled Execution");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!m) return;
    free(m->v);
    free(m->name);
    free(m);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance;
    ModelInstance *m = (ModelInstance *)instance;
    if (!in_phase(m, "fmi3EnterInitializationMode", BIT(PHASE_INSTANTIATED))) return fmi3Error;
    if (!isfinite(startTime)) return fail(m, "fmi3EnterInitializationMode: startTime = %g is not finite", startTime);
    if (stopTimeDefined && !(stopTime >= startTime))
        return fail(m, "fmi3EnterInitializationMode: stopTime = %g must be >= startTime = %g", stopTime, startTime);
    m->time = startTime;
    m->stop_time_defined = stopTimeDefined;
    m->stop_time = stopTime;
    m->phase = PHASE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!in_phase(m, "fmi3ExitInitializationMode", BIT(PHASE_INITIALIZATION))) return fmi3Error;
    if (model_initialize(m) != 0) return fail(m, "fmi3ExitInitializationMode: initialisation failed");
    m->phase = PHASE_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return fail((ModelInstance *)instance, "fmi3EnterEventMode: this FMU has no event mode (hasEventMode = false)");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!in_phase(m, "fmi3Terminate", BIT(PHASE_STEP))) return fmi3Error;
    m->phase = PHASE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    memcpy(m->v, START, NV * sizeof(double));
    m->time = 0;
    m->phase = PHASE_INSTANTIATED;
    m->failed = 0;
    m->stop_time_defined = 0;
    return fmi3OK;
}

/* The variables of vr[0..nvr) exist and hold exactly nValues values (FMI 3.0: nValues is their total). */
static int check_refs(ModelInstance *m, const char *fn, const fmi3ValueReference vr[], size_t nvr, size_t nValues,
                      int time_allowed) {
    size_t total = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0 && time_allowed) { total += 1; continue; }
        const VarInfo *info = find_var(vr[i]);
        if (!info) {
            fail(m, "%s: no Float64 variable has value reference %u%s", fn, (unsigned)vr[i],
                 vr[i] == 0 ? " that can be set (0 is the independent variable time)" : "");
            return 0;
        }
        total += info->count;
    }
    if (total != nValues) {
        fail(m, "%s: nValues = %zu, but the %zu variable(s) referenced have %zu value(s) in total", fn, nValues, nvr, total);
        return 0;
    }
    return 1;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!in_phase(m, "fmi3GetFloat64", GET_PHASES)) return fmi3Error;
    if (!check_refs(m, "fmi3GetFloat64", vr, nvr, nValues, 1)) return fmi3Error;
    /* Initialization Mode: outputs and states from the parameters and inputs set so far */
    if (m->phase == PHASE_INITIALIZATION && model_initialize(m) != 0)
        return fail(m, "fmi3GetFloat64: the initial values cannot be computed");
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0) { values[k++] = m->time; continue; }
        const VarInfo *info = find_var(vr[i]);
        memcpy(values + k, m->v + info->offset, info->count * sizeof(double));
        k += info->count;
    }
    return fmi3OK;
}

/* May this variable be set in this state? (FMI 3.0: fixed parameters until Initialization Mode,
 * tunable parameters and inputs also in Step Mode, outputs and calculated locals never.) */
static int settable(const VarInfo *info, int phase) {
    switch (info->kind) {
    case VAR_PARAMETER: return phase <= PHASE_INITIALIZATION;
    case VAR_TUNABLE:
    case VAR_INPUT: return phase <= PHASE_STEP;
    default: return 0;
    }
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!in_phase(m, "fmi3SetFloat64", SET_PHASES)) return fmi3Error;
    if (!check_refs(m, "fmi3SetFloat64", vr, nvr, nValues, 0)) return fmi3Error;
    /* check everything first: a refused call changes nothing */
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        const VarInfo *info = find_var(vr[i]);
        if (!settable(info, m->phase))
            return fail(m, "fmi3SetFloat64: %s (value reference %u, %s) cannot be set in %s", info->name,
                        (unsigned)vr[i], KIND_NAMES[info->kind], PHASE_NAMES[m->phase]);
        for (unsigned e = 0; e < info->count; e++)
            if (!isfinite(values[k + e]))
                return fail(m, "fmi3SetFloat64: %s[%u] = %g is not a finite number", info->name, e, values[k + e]);
        k += info->count;
    }
    k = 0;
    for (size_t i = 0; i < nvr; i++) {
        const VarInfo *info = find_var(vr[i]);
        memcpy(m->v + info->offset, values + k, info->count * sizeof(double));
        k += info->count;
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ModelInstance *m = (ModelInstance *)instance;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = m->time;
    if (!in_phase(m, "fmi3DoStep", BIT(PHASE_STEP))) return fmi3Error;
    if (!(isfinite(h) && h > 0))
        return fail(m, "fmi3DoStep: communicationStepSize = %g s must be finite and > 0", h);
    /* the step must start where the FMU is (up to rounding of the importer's time) */
    double tol = fmin(1e-9 * fmax(1.0, fabs(m->time)), 1e-3 * h);
    if (!(fabs(t - m->time) <= tol))
        return fail(m, "fmi3DoStep: currentCommunicationPoint = %.17g s, but the FMU is at t = %.17g s "
                       "(steps must follow each other; restore a state with fmi3SetFMUState to go back)", t, m->time);
    if (m->stop_time_defined && t + h > m->stop_time + tol)
        return fail(m, "fmi3DoStep: t + h = %.17g s is past stopTime = %.17g s", t + h, m->stop_time);
    FP_FAST_BEGIN
    int rc = model_do_step(m, t, h);
    FP_FAST_END
    if (rc != 0) return fail(m, "fmi3DoStep failed in [%g, %g] s", t, t + h);
    m->time = t + h;
    if (lastSuccessfulTime) *lastSuccessfulTime = m->time;
    return fmi3OK;
}

/* ---- FMU state: a copy of v and the time, with a header that names the model and build ---- */
#define STATE_MAGIC "hyqFMUs"
typedef struct {
    char magic[8];
    char token[48];       /* MODEL_TOKEN: the model, its variables and array size */
    unsigned nv;
    int phase, failed, stop_time_defined;
    double time, stop_time;
    double v[NV];
} SavedState;

/* 1 if s is a state of this model and build, else log why and fail. */
static int check_state(ModelInstance *m, const char *fn, const SavedState *s) {
    if (!s) { fail(m, "%s: FMUState is a null pointer", fn); return 0; }
    if (memcmp(s->magic, STATE_MAGIC, sizeof s->magic) != 0) {
        fail(m, "%s: not an FMU state of a hyq-cosim FMU (garbage or another tool's state)", fn);
        return 0;
    }
    if (strncmp(s->token, MODEL_TOKEN, sizeof s->token) != 0 || s->nv != NV) {
        fail(m, "%s: the state belongs to another model or build (token %.40s, this FMU is %s)", fn, s->token, MODEL_TOKEN);
        return 0;
    }
    if (s->phase < PHASE_INSTANTIATED || s->phase > PHASE_TERMINATED || !isfinite(s->time)) {
        fail(m, "%s: the state is corrupt (state %d, time %g)", fn, s->phase, s->time);
        return 0;
    }
    return 1;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    ModelInstance *m = (ModelInstance *)instance;
    SavedState *s = (SavedState *)*FMUState;
    if (s && !check_state(m, "fmi3GetFMUState", s)) return fmi3Error;   /* never overwrite a foreign buffer */
    if (!s && !(s = (SavedState *)calloc(1, sizeof(SavedState)))) return fail(m, "fmi3GetFMUState: out of memory");
    memcpy(s->magic, STATE_MAGIC, sizeof s->magic);
    strncpy(s->token, MODEL_TOKEN, sizeof s->token - 1);
    s->nv = NV;
    s->time = m->time;
    s->phase = m->phase;
    s->failed = m->failed;
    s->stop_time_defined = m->stop_time_defined;
    s->stop_time = m->stop_time;
    memcpy(s->v, m->v, NV * sizeof(double));
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    ModelInstance *m = (ModelInstance *)instance;
    const SavedState *s = (const SavedState *)FMUState;
    if (!check_state(m, "fmi3SetFMUState", s)) return fmi3Error;
    m->time = s->time;
    m->phase = s->phase;
    m->failed = s->failed;
    m->stop_time_defined = s->stop_time_defined;
    m->stop_time = s->stop_time;
    memcpy(m->v, s->v, NV * sizeof(double));
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)instance;
    if (FMUState && *FMUState) { free(*FMUState); *FMUState = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!check_state(m, "fmi3SerializedFMUStateSize", (const SavedState *)FMUState)) return fmi3Error;
    *size = sizeof(SavedState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    ModelInstance *m = (ModelInstance *)instance;
    if (!check_state(m, "fmi3SerializeFMUState", (const SavedState *)FMUState)) return fmi3Error;
    if (size < sizeof(SavedState))
        return fail(m, "fmi3SerializeFMUState: buffer of %zu bytes, the state needs %zu", size, sizeof(SavedState));
    memcpy(serializedState, FMUState, sizeof(SavedState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    ModelInstance *m = (ModelInstance *)instance;
    if (size != sizeof(SavedState))
        return fail(m, "fmi3DeserializeFMUState: %zu bytes, but a state of this FMU has %zu "
                       "(a state of another model or build, or not a state)", size, sizeof(SavedState));
    SavedState tmp;
    memcpy(&tmp, serializedState, sizeof tmp);
    if (!check_state(m, "fmi3DeserializeFMUState", &tmp)) return fmi3Error;
    /* every value a state can hold is finite (fmi3SetFloat64 refuses others, a model step that produces
     * one fails): a NaN or inf here is a corrupt state, refused now rather than at the next doStep */
    if (tmp.failed != (tmp.failed != 0) || tmp.stop_time_defined != (tmp.stop_time_defined != 0) ||
        (tmp.stop_time_defined && !isfinite(tmp.stop_time)))
        return fail(m, "fmi3DeserializeFMUState: the state is corrupt (flags %d, %d, stopTime %g)", tmp.failed,
                    tmp.stop_time_defined, tmp.stop_time);
    for (unsigned k = 0; k < NV; k++)
        if (!isfinite(tmp.v[k])) {
            const VarInfo *info = VARS;
            while (k >= info->offset + info->count) info++;
            return fail(m, "fmi3DeserializeFMUState: the state is corrupt: %s[%u] = %g is not a finite number",
                        info->name, k - info->offset, tmp.v[k]);
        }
    SavedState *s = (SavedState *)*FMUState;
    if (s && !check_state(m, "fmi3DeserializeFMUState (target FMUState)", s)) return fmi3Error;
    if (!s && !(s = (SavedState *)malloc(sizeof(SavedState)))) return fail(m, "fmi3DeserializeFMUState: out of memory");
    memcpy(s, &tmp, sizeof tmp);
    *FMUState = s;
    return fmi3OK;
}

/* ---- everything this FMU does not support: fmi3Error with the reason logged ---- */
static fmi3Status unsupported(fmi3Instance instance, const char *fn, const char *why) {
    return fail((ModelInstance *)instance, "%s is not supported: %s", fn, why);
}
/* A getter or setter of a type this FMU has no variables of: OK for no variables, if its state allows it. */
static fmi3Status no_vars(fmi3Instance instance, const char *fn, unsigned allowed, size_t nvr, const char *why) {
    if (!in_phase((ModelInstance *)instance, fn, allowed)) return fmi3Error;
    return nvr ? unsupported(instance, fn, why) : fmi3OK;
}
#define NOT_FLOAT64 "every variable of this FMU is Float64"
#define NO_VARS_GET(Name, T)                                                                                   \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[],     \
                             size_t nValues) {                                                                 \
        (void)vr; (void)values; (void)nValues;                                                                 \
        return no_vars(instance, __func__, GET_PHASES, nvr, NOT_FLOAT64);                                      \
    }
#define NO_VARS_SET(Name, T)                                                                                   \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], \
                             size_t nValues) {                                                                 \
        (void)vr; (void)values; (void)nValues;                                                                 \
        return no_vars(instance, __func__, SET_PHASES, nvr, NOT_FLOAT64);                                      \
    }
#define NO_VARS(Name, T) NO_VARS_GET(Name, T) NO_VARS_SET(Name, T)
NO_VARS(Float32, fmi3Float32)
NO_VARS(Int8, fmi3Int8)
NO_VARS(UInt8, fmi3UInt8)
NO_VARS(Int16, fmi3Int16)
NO_VARS(UInt16, fmi3UInt16)
NO_VARS(Int32, fmi3Int32)
NO_VARS(UInt32, fmi3UInt32)
NO_VARS(Int64, fmi3Int64)
NO_VARS(UInt64, fmi3UInt64)
NO_VARS(Boolean, fmi3Boolean)
NO_VARS(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return no_vars(instance, __func__, GET_PHASES, nvr, NOT_FLOAT64);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return no_vars(instance, __func__, SET_PHASES, nvr, NOT_FLOAT64);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr; (void)values;
    return nvr ? unsupported(instance, __func__, "this FMU has no clocks") : fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr; (void)values;
    return nvr ? unsupported(instance, __func__, "this FMU has no clocks") : fmi3OK;
}

#define UNSUPPORTED(why, decl) decl { return unsupported(instance, __func__, why); }
#define ME_ONLY "Model Exchange only; this FMU implements Co-Simulation"
#define NO_CLOCKS "this FMU has no clocks"
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
UNSUPPORTED("the dependencies are declared in modelDescription.xml's ModelStructure (no per-element dependencies)", fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies))
UNSUPPORTED("the dependencies are declared in modelDescription.xml's ModelStructure (no per-element dependencies)", fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies))
UNSUPPORTED("this FMU provides no directional derivatives", fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED("this FMU provides no adjoint derivatives", fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED("this FMU has no structural parameters", fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance))
UNSUPPORTED("this FMU has no structural parameters", fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]))
UNSUPPORTED(NO_CLOCKS, fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED("this FMU has no event mode", fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance))
UNSUPPORTED("this FMU has no event mode", fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators))
UNSUPPORTED(ME_ONLY, fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates))
UNSUPPORTED("this FMU has no event mode", fmi3Status fmi3EnterStepMode(fmi3Instance instance))
UNSUPPORTED("this FMU provides no output derivatives (maxOutputDerivativeOrder = 0)", fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues))
UNSUPPORTED("this FMU implements only Co-Simulation", fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime))
#pragma GCC diagnostic pop
