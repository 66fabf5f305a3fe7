/* fmi3_cs.c: the FMI 3.0 Co-Simulation functions, written once for every hyq-cosim FMU.
 *
 * A model contributes model.c (its equations, see model.h) and vars.h (generated: N_ACT, NV, the
 * variable table VARS[], START[], MODEL_TOKEN). Only Float64 variables exist; the functions of other
 * types and of Model Exchange / Scheduled Execution exist (importers such as fmpy resolve every symbol)
 * and report that they are not supported. No global state: any number of instances per process.
 */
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

void model_error(ModelInstance *m, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    if (m->log) m->log(m->env, fmi3Error, "logStatusError", buf);
}

static const VarInfo *find_var(fmi3ValueReference vr) {
    for (size_t i = 0; i < NVARS; i++)
        if (VARS[i].vr == vr) return &VARS[i];
    return NULL;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    ((ModelInstance *)instance)->logging = loggingOn;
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
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (instantiationToken && strcmp(instantiationToken, MODEL_TOKEN) != 0) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "wrong instantiationToken");
        return NULL;
    }
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "event mode is not supported");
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
    return m;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d, fmi3Boolean e,
                                          fmi3InstanceEnvironment f, fmi3LogMessageCallback g) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g;
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String a, fmi3String b, fmi3String c, fmi3Boolean d,
                                               fmi3Boolean e, fmi3InstanceEnvironment f, fmi3LogMessageCallback g,
                                               fmi3ClockUpdateCallback h, fmi3LockPreemptionCallback i,
                                               fmi3UnlockPreemptionCallback j) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; (void)g; (void)h; (void)i; (void)j;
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
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    ModelInstance *m = (ModelInstance *)instance;
    m->time = startTime;
    m->phase = 1;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    if (model_initialize(m) != 0) { m->phase = 4; return fmi3Error; }
    m->phase = 2;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { (void)instance; return fmi3Error; }

fmi3Status fmi3Terminate(fmi3Instance instance) { ((ModelInstance *)instance)->phase = 3; return fmi3OK; }

fmi3Status fmi3Reset(fmi3Instance instance) {
    ModelInstance *m = (ModelInstance *)instance;
    memcpy(m->v, START, NV * sizeof(double));
    m->time = 0;
    m->phase = 0;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    ModelInstance *m = (ModelInstance *)instance;
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0) { /* time */
            if (k + 1 > nValues) return fmi3Error;
            values[k++] = m->time;
            continue;
        }
        const VarInfo *info = find_var(vr[i]);
        if (!info || k + info->count > nValues) {
            model_error(m, "fmi3GetFloat64: unknown value reference %u or too few values", (unsigned)vr[i]);
            return fmi3Error;
        }
        memcpy(values + k, m->v + info->offset, info->count * sizeof(double));
        k += info->count;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    ModelInstance *m = (ModelInstance *)instance;
    size_t k = 0;
    for (size_t i = 0; i < nvr; i++) {
        const VarInfo *info = find_var(vr[i]);
        if (!info || k + info->count > nValues) {
            model_error(m, "fmi3SetFloat64: unknown value reference %u or too few values", (unsigned)vr[i]);
            return fmi3Error;
        }
        /* inputs always; parameters only before the step mode; tunable parameters always */
        if (info->kind == VAR_OUTPUT || info->kind == VAR_LOCAL ||
            (info->kind == VAR_PARAMETER && m->phase >= 2)) {
            model_error(m, "fmi3SetFloat64: variable %u cannot be set now", (unsigned)vr[i]);
            return fmi3Error;
        }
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
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (m->phase != 2) { model_error(m, "fmi3DoStep called outside step mode"); return fmi3Error; }
    if (!(communicationStepSize > 0)) { model_error(m, "fmi3DoStep: step size must be > 0"); return fmi3Error; }
    FP_FAST_BEGIN
    int rc = model_do_step(m, currentCommunicationPoint, communicationStepSize);
    FP_FAST_END
    if (rc != 0) {
        m->phase = 4;
        if (lastSuccessfulTime) *lastSuccessfulTime = m->time;
        return fmi3Error;
    }
    m->time = currentCommunicationPoint + communicationStepSize;
    if (lastSuccessfulTime) *lastSuccessfulTime = m->time;
    return fmi3OK;
}

/* ---- FMU state: a copy of v and the time ---- */
typedef struct { double time; int phase; double v[NV]; } SavedState;

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    ModelInstance *m = (ModelInstance *)instance;
    SavedState *s = (SavedState *)(*FMUState ? *FMUState : malloc(sizeof(SavedState)));
    if (!s) return fmi3Error;
    s->time = m->time;
    s->phase = m->phase;
    memcpy(s->v, m->v, NV * sizeof(double));
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    ModelInstance *m = (ModelInstance *)instance;
    const SavedState *s = (const SavedState *)FMUState;
    if (!s) return fmi3Error;
    m->time = s->time;
    m->phase = s->phase;
    memcpy(m->v, s->v, NV * sizeof(double));
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)instance;
    if (FMUState && *FMUState) { free(*FMUState); *FMUState = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)instance; (void)FMUState;
    *size = sizeof(SavedState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    (void)instance;
    if (size < sizeof(SavedState)) return fmi3Error;
    memcpy(serializedState, FMUState, sizeof(SavedState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    (void)instance;
    if (size < sizeof(SavedState)) return fmi3Error;
    SavedState *s = (SavedState *)(*FMUState ? *FMUState : malloc(sizeof(SavedState)));
    if (!s) return fmi3Error;
    memcpy(s, serializedState, sizeof(SavedState));
    *FMUState = s;
    return fmi3OK;
}

/* ---- everything this FMU does not support ---- */
#define NO_VARS_GET(Name, T)                                                                                   \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[],     \
                             size_t nValues) {                                                                 \
        (void)instance; (void)vr; (void)values; (void)nValues;                                                 \
        return nvr ? fmi3Error : fmi3OK;                                                                       \
    }
#define NO_VARS_SET(Name, T)                                                                                   \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], \
                             size_t nValues) {                                                                 \
        (void)instance; (void)vr; (void)values; (void)nValues;                                                 \
        return nvr ? fmi3Error : fmi3OK;                                                                       \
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
    (void)instance; (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return nvr ? fmi3Error : fmi3OK;
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)instance; (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return nvr ? fmi3Error : fmi3OK;
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)instance; (void)vr; (void)values;
    return nvr ? fmi3Error : fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)instance; (void)vr; (void)values;
    return nvr ? fmi3Error : fmi3OK;
}

#define UNSUPPORTED(decl) decl { return fmi3Error; }
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
UNSUPPORTED(fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies))
UNSUPPORTED(fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies))
UNSUPPORTED(fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED(fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity))
UNSUPPORTED(fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance))
UNSUPPORTED(fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance))
UNSUPPORTED(fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]))
UNSUPPORTED(fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]))
UNSUPPORTED(fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]))
UNSUPPORTED(fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]))
UNSUPPORTED(fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))
UNSUPPORTED(fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance))
UNSUPPORTED(fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime))
UNSUPPORTED(fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance))
UNSUPPORTED(fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation))
UNSUPPORTED(fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time))
UNSUPPORTED(fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates))
UNSUPPORTED(fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates))
UNSUPPORTED(fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators))
UNSUPPORTED(fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates))
UNSUPPORTED(fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates))
UNSUPPORTED(fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators))
UNSUPPORTED(fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates))
UNSUPPORTED(fmi3Status fmi3EnterStepMode(fmi3Instance instance))
UNSUPPORTED(fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues))
UNSUPPORTED(fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime))
#pragma GCC diagnostic pop
