/* model.h: the interface between the shared FMI 3.0 wrapper (fmi3_cs.c) and one model's equations.
 *
 * Every variable of a model is a Float64 scalar or an array of N_ACT elements, stored in one flat array
 * `v` (layout generated from the model's variables.toml into vars.h). Parameters, inputs, outputs and
 * internal states all live there, so getting or setting the FMU state is a copy of `v` and the time.
 */
#ifndef HYQ_MODEL_H
#define HYQ_MODEL_H

#include <stddef.h>
#include "fmi3Functions.h"

/* The FMI 3.0 Co-Simulation states this FMU implements (an fmi3Error return enters Terminated). */
enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEP, PHASE_TERMINATED };

/* Most RK4 substeps one doStep may take: beyond it (a huge step or a tiny dt_sub) the step is refused
 * instead of running for minutes or overflowing the substep count. */
#define MAX_SUBSTEPS 1000000L

typedef struct {
    double *v;            /* all variables, NV doubles */
    double time;
    int phase;            /* PHASE_* */
    int failed;           /* 1 once a call returned fmi3Error (the reason is logged) */
    int stop_time_defined;
    double stop_time;
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int logging;          /* loggingOn / fmi3SetDebugLogging: no logMessage call while 0 */
} ModelInstance;

/* Log an error through the importer's callback (category "logStatusError"), only if logging is on. */
void model_error(ModelInstance *m, const char *fmt, ...);

/* The number of equal substeps of at most dt_sub that cover h, in *ns. Returns 0, or 1 after logging
 * why h cannot be integrated (dt_sub not finite and > 0, or more than MAX_SUBSTEPS substeps). */
int model_substeps(ModelInstance *m, double h, double dt_sub, long *ns);

/* Provided by each model's model.c: */
int model_initialize(ModelInstance *m);                 /* states and outputs at the start time; 0 = ok */
int model_do_step(ModelInstance *m, double t, double h); /* advance [t, t+h]; 0 = ok */

#endif
