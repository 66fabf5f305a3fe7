/* lagvalve.c: a scalar FMI 2.0 Co-Simulation FMU "from another tool", for the port-map test.
 * A first-order valve with its own names: input "cmd", output "spool", parameter "T" (time constant),
 * spool = lag of sat(cmd), exact for a held input. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct { double cmd, spool, T, time; } Lag;

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
                              const fmi2CallbackFunctions *f, fmi2Boolean vis, fmi2Boolean log) {
    (void)name; (void)guid; (void)loc; (void)f; (void)vis; (void)log;
    if (type != fmi2CoSimulation) return NULL;
    Lag *l = (Lag *)calloc(1, sizeof(Lag));
    l->T = 6.366e-4;
    return l;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e) { (void)a; (void)b; (void)d; (void)e; ((Lag *)c)->time = t0; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return ((Lag *)c)->T > 0 ? fmi2OK : fmi2Error; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { Lag *l = (Lag *)c; l->cmd = l->spool = 0; l->T = 6.366e-4; return fmi2OK; }
static double *slot(Lag *l, fmi2ValueReference vr) { return vr == 0 ? &l->cmd : vr == 1 ? &l->spool : vr == 2 ? &l->T : NULL; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) { double *s = slot((Lag *)c, vr[i]); if (!s) return fmi2Error; v[i] = *s; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) { double *s = slot((Lag *)c, vr[i]); if (!s || vr[i] == 1) return fmi2Error; *s = v[i]; }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    (void)noSet;
    Lag *l = (Lag *)c;
    double u = l->cmd > 1 ? 1 : (l->cmd < -1 ? -1 : l->cmd);
    l->spool += (1 - exp(-h / l->T)) * (u - l->spool);
    l->time = t + h;
    return fmi2OK;
}
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { if (!*s) *s = malloc(sizeof(Lag)); memcpy(*s, c, sizeof(Lag)); return fmi2OK; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { memcpy(c, s, sizeof(Lag)); return fmi2OK; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; free(*s); *s = NULL; return fmi2OK; }
#define NOPE(...) { return fmi2Error; }
#pragma GCC diagnostic ignored "-Wunused-parameter"
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) NOPE()
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) NOPE()
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) NOPE()
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) NOPE()
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) NOPE()
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) NOPE()
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) NOPE()
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size) NOPE()
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s) NOPE()
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dz[], fmi2Real du[]) NOPE()
fmi2Status fmi2EnterEventMode(fmi2Component c) NOPE()
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) NOPE()
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) NOPE()
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean n, fmi2Boolean *e, fmi2Boolean *t) NOPE()
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) NOPE()
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) NOPE()
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real d[], size_t n) NOPE()
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real e[], size_t n) NOPE()
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) NOPE()
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) NOPE()
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) NOPE()
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) NOPE()
fmi2Status fmi2CancelStep(fmi2Component c) NOPE()
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) NOPE()
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) NOPE()
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) NOPE()
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) NOPE()
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) NOPE()
