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

typedef struct {
    double *v;            /* all variables, NV doubles */
    double time;
    int phase;            /* 0 instantiated, 1 initialization mode, 2 step mode, 3 terminated, 4 error */
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int logging;
} ModelInstance;

/* Log an error through the importer's callback (category "logStatusError"). */
void model_error(ModelInstance *m, const char *fmt, ...);

/* Provided by each model's model.c: */
int model_initialize(ModelInstance *m);                 /* outputs at the start time; 0 = ok */
int model_do_step(ModelInstance *m, double t, double h); /* advance [t, t+h]; 0 = ok */

#endif
