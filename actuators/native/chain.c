/* chain.c: step a whole actuator set for one communication step in one call.
 *
 * A chain is an ordered list of stages. An FMU stage sets its inputs from buffers, calls doStep and reads
 * its outputs into buffers, through the FMU's own function pointers (FMI 3.0 or FMI 2.0). Two native
 * stages do the robot geometry between FMUs: LINKAGE (joint angle and velocity -> piston position and
 * velocity and the lever dc/dq, HyQ's cylinder triangle), SCALE (out[i] = a[i] * b[i], e.g. joint
 * torque = cylinder force * lever) and GATHER/SCATTER (a group's joints <-> the robot's 12). Python
 * prepares the stages once; the 1 kHz loop makes one call.
 */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#define EXPORT __attribute__((visibility("default")))
#define MAX_PORTS 16

typedef int (*fmi3SetF)(void *, const unsigned *, size_t, const double *, size_t);
typedef int (*fmi3GetF)(void *, const unsigned *, size_t, double *, size_t);
typedef int (*fmi3DoStepF)(void *, double, double, int, int *, int *, int *, double *);
typedef int (*fmi2SetF)(void *, const unsigned *, size_t, const double *);
typedef int (*fmi2GetF)(void *, const unsigned *, size_t, double *);
typedef int (*fmi2DoStepF)(void *, double, double, int);

enum { STAGE_FMI3 = 3, STAGE_FMI2 = 2, STAGE_LINKAGE = 10, STAGE_SCALE = 11, STAGE_GATHER = 12, STAGE_SCATTER = 13 };

typedef struct {
    int type;
    /* FMU stages */
    void *instance, *set, *get, *dostep;
    int n_in, n_out;
    unsigned in_vr[MAX_PORTS], out_vr[MAX_PORTS];
    double *in_buf[MAX_PORTS], *out_buf[MAX_PORTS];
    size_t in_n[MAX_PORTS], out_n[MAX_PORTS];
    double in_scale[MAX_PORTS], out_scale[MAX_PORTS];
    /* native stages: n elements; LINKAGE uses a, b, gamma0, sign (per element) and c0 (offset) */
    int n;
    const double *src0, *src1;
    double *dst0, *dst1, *dst2;
    const double *la, *lb, *lg0, *lsg, *lc0;
    const int *idx;
} Stage;

typedef struct {
    int n_stages;
    Stage *stages;
    int failed_stage, failed_status;
    double scratch[1024];     /* one FMU stage's inputs (or outputs), concatenated */
} Chain;

EXPORT Chain *chain_create(int n_stages) {
    Chain *c = (Chain *)calloc(1, sizeof(Chain));
    if (!c) return NULL;
    c->stages = (Stage *)calloc((size_t)n_stages, sizeof(Stage));
    if (!c->stages) { free(c); return NULL; }
    c->n_stages = n_stages;
    return c;
}

EXPORT void chain_free(Chain *c) {
    if (!c) return;
    free(c->stages);
    free(c);
}

EXPORT int chain_set_fmu(Chain *c, int k, int fmi_version, void *instance, void *set, void *get, void *dostep) {
    if (k < 0 || k >= c->n_stages) return -1;
    Stage *s = &c->stages[k];
    s->type = fmi_version == 3 ? STAGE_FMI3 : STAGE_FMI2;
    s->instance = instance; s->set = set; s->get = get; s->dostep = dostep;
    return 0;
}

#define SCRATCH_VALUES ((int)(sizeof(((Chain *)0)->scratch) / sizeof(double)))

/* The limits behind chain_add_port's error codes, for the caller's error message. */
EXPORT void chain_limits(int *max_ports, int *max_values) { *max_ports = MAX_PORTS; *max_values = SCRATCH_VALUES; }

/* Returns 0, -1 (more than MAX_PORTS inputs or outputs), -2 (a stage's inputs, or its outputs, together
 * hold more values than the scratch buffer)
 * or -3 (k is not an FMU stage set by chain_set_fmu). A port that is not added would silently never be
 * exchanged, so the caller must treat every non-zero code as an error. */
EXPORT int chain_add_port(Chain *c, int k, int is_output, unsigned vr, double *buf, size_t count, double scale) {
    if (k < 0 || k >= c->n_stages) return -3;
    Stage *s = &c->stages[k];
    if (s->type != STAGE_FMI3 && s->type != STAGE_FMI2) return -3;
    /* an FMI 3.0 stage exchanges all its ports through the scratch; count is checked on its own first so
     * that a huge count cannot wrap the sum around */
    if (count > (size_t)SCRATCH_VALUES) return -2;
    size_t total = count;
    for (int p = 0; p < (is_output ? s->n_out : s->n_in); p++) total += is_output ? s->out_n[p] : s->in_n[p];
    if (total > (size_t)SCRATCH_VALUES) return -2;
    if (is_output) {
        if (s->n_out >= MAX_PORTS) return -1;
        s->out_vr[s->n_out] = vr; s->out_buf[s->n_out] = buf; s->out_n[s->n_out] = count;
        s->out_scale[s->n_out++] = scale;
    } else {
        if (s->n_in >= MAX_PORTS) return -1;
        s->in_vr[s->n_in] = vr; s->in_buf[s->n_in] = buf; s->in_n[s->n_in] = count;
        s->in_scale[s->n_in++] = scale;
    }
    return 0;
}

/* LINKAGE: from angle (src0) and velocity (src1) to piston position (dst0, measured from c0), piston
 * velocity (dst1) and lever dc/dq (dst2). Per element: c = sqrt(a^2 + b^2 - 2ab cos(g0 + sg*q)). */
EXPORT int chain_set_linkage(Chain *c, int k, int n, const double *q, const double *qd, double *x, double *xd,
                             double *lever, const double *a, const double *b, const double *g0, const double *sg,
                             const double *c0) {
    Stage *s = &c->stages[k];
    s->type = STAGE_LINKAGE; s->n = n; s->src0 = q; s->src1 = qd; s->dst0 = x; s->dst1 = xd; s->dst2 = lever;
    s->la = a; s->lb = b; s->lg0 = g0; s->lsg = sg; s->lc0 = c0;
    return 0;
}

EXPORT int chain_set_scale(Chain *c, int k, int n, const double *a, const double *b, double *out) {
    Stage *s = &c->stages[k];
    s->type = STAGE_SCALE; s->n = n; s->src0 = a; s->src1 = b; s->dst0 = out;
    return 0;
}

/* GATHER: out[i] = src[idx[i]]; SCATTER: out[idx[i]] = src[i] (joint subsets of a group <-> all joints). */
EXPORT int chain_set_index_copy(Chain *c, int k, int scatter, int n, const double *src, double *out, const int *idx) {
    Stage *s = &c->stages[k];
    s->type = scatter ? STAGE_SCATTER : STAGE_GATHER; s->n = n; s->src0 = src; s->dst0 = out; s->idx = idx;
    return 0;
}

/* An FMI 3.0 stage sets all its inputs in one fmi3SetFloat64 and reads all its outputs in one
 * fmi3GetFloat64 (the standard takes several value references per call): the values go through the
 * scratch buffer, concatenated in port order. */
static int fmu3_stage(Chain *c, Stage *s, double t, double h) {
    double *tmp = c->scratch;
    size_t k = 0;
    for (int p = 0; p < s->n_in; p++) {
        const double *src = s->in_buf[p];
        double scale = s->in_scale[p];
        if (scale != 1.0)
            for (size_t i = 0; i < s->in_n[p]; i++) tmp[k + i] = src[i] * scale;
        else
            memcpy(tmp + k, src, s->in_n[p] * sizeof(double));
        k += s->in_n[p];
    }
    int st = 0;
    if (s->n_in) {
        st = ((fmi3SetF)s->set)(s->instance, s->in_vr, (size_t)s->n_in, tmp, k);
        if (st > 1) return st;
    }
    int evt, term, early;
    double last;
    st = ((fmi3DoStepF)s->dostep)(s->instance, t, h, 1, &evt, &term, &early, &last);
    if (st > 1) return st;
    if (!s->n_out) return 0;
    k = 0;
    for (int p = 0; p < s->n_out; p++) k += s->out_n[p];
    st = ((fmi3GetF)s->get)(s->instance, s->out_vr, (size_t)s->n_out, tmp, k);
    if (st > 1) return st;
    k = 0;
    for (int p = 0; p < s->n_out; p++) {
        double *dst = s->out_buf[p], scale = s->out_scale[p];
        if (scale != 1.0)
            for (size_t i = 0; i < s->out_n[p]; i++) dst[i] = tmp[k + i] * scale;
        else
            memcpy(dst, tmp + k, s->out_n[p] * sizeof(double));
        k += s->out_n[p];
    }
    return 0;
}

static int fmu_stage(Chain *c, Stage *s, double t, double h) {
    if (s->type == STAGE_FMI3) return fmu3_stage(c, s, t, h);
    double *tmp = c->scratch;
    int st = 0;
    for (int p = 0; p < s->n_in; p++) {
        const double *src = s->in_buf[p];
        if (s->in_scale[p] != 1.0) {
            for (size_t i = 0; i < s->in_n[p]; i++) tmp[i] = src[i] * s->in_scale[p];
            src = tmp;
        }
        st = s->type == STAGE_FMI3 ? ((fmi3SetF)s->set)(s->instance, &s->in_vr[p], 1, src, s->in_n[p])
                                   : ((fmi2SetF)s->set)(s->instance, &s->in_vr[p], 1, src);
        if (st > 1) return st;
    }
    if (s->type == STAGE_FMI3) {
        int evt, term, early;
        double last;
        st = ((fmi3DoStepF)s->dostep)(s->instance, t, h, 1, &evt, &term, &early, &last);
    } else {
        st = ((fmi2DoStepF)s->dostep)(s->instance, t, h, 1);
    }
    if (st > 1) return st;
    for (int p = 0; p < s->n_out; p++) {
        st = s->type == STAGE_FMI3 ? ((fmi3GetF)s->get)(s->instance, &s->out_vr[p], 1, s->out_buf[p], s->out_n[p])
                                   : ((fmi2GetF)s->get)(s->instance, &s->out_vr[p], 1, s->out_buf[p]);
        if (st > 1) return st;
        if (s->out_scale[p] != 1.0)
            for (size_t i = 0; i < s->out_n[p]; i++) s->out_buf[p][i] *= s->out_scale[p];
    }
    return 0;
}

/* Run all stages for [t, t+h]. Returns 0, or 1 + the index of the failing stage (status in failed_status). */
EXPORT int chain_step(Chain *c, double t, double h) {
    for (int k = 0; k < c->n_stages; k++) {
        Stage *s = &c->stages[k];
        if (s->type == STAGE_FMI3 || s->type == STAGE_FMI2) {
            int st = fmu_stage(c, s, t, h);
            if (st) { c->failed_stage = k; c->failed_status = st; return k + 1; }
        } else if (s->type == STAGE_LINKAGE) {
            for (int i = 0; i < s->n; i++) {
                double g = s->lg0[i] + s->lsg[i] * s->src0[i];
                double len = sqrt(s->la[i] * s->la[i] + s->lb[i] * s->lb[i] - 2 * s->la[i] * s->lb[i] * cos(g));
                double lever = s->la[i] * s->lb[i] * sin(g) / len * s->lsg[i];
                s->dst0[i] = len - s->lc0[i];
                s->dst1[i] = lever * s->src1[i];
                s->dst2[i] = lever;
            }
        } else if (s->type == STAGE_SCALE) {
            for (int i = 0; i < s->n; i++) s->dst0[i] = s->src0[i] * s->src1[i];
        } else if (s->type == STAGE_GATHER) {
            for (int i = 0; i < s->n; i++) s->dst0[i] = s->src0[s->idx[i]];
        } else if (s->type == STAGE_SCATTER) {
            for (int i = 0; i < s->n; i++) s->dst0[s->idx[i]] = s->src0[i];
        }
    }
    return 0;
}

EXPORT int chain_failed_status(const Chain *c) { return c->failed_status; }
