/* The co-simulation master's per-step work outside Exudyn, in one call before and one after each
 * multibody solve (hyq_cosim/cosim/native_loop.py drives it; master.py has the same loop in Python,
 * which this replaces step for step):
 *
 *   glue_pre:  on a controller tick the state copy into the compiled RCF, its call, the finiteness
 *              check of its outputs, the memory feedback and the setpoints to the actuator set; then the
 *              actuator chain from the joint state; then the contact kernel's step (generalized forces).
 *   glue_post: the kernel's readout of the new state into the snapshot, the recorded row, and on the
 *              controller's rate the failure criteria (robot spec).
 *
 * Only copies, comparisons and the terrain interpolation are computed here, each as the Python loop
 * computes it, so a run is bit for bit the Python loop's (tests/test_native_loop.py). Compiled with
 * -std=c99 (no floating-point contraction). Return codes: 0 ok, else GLUE_* below (details in the
 * struct's fail_* fields) so that Python words every message as before. */
#define _POSIX_C_SOURCE 199309L      /* clock_gettime under -std=c99 */
#ifdef __FAST_MATH__
#error "cosim_glue.c must round as Python does: build it without -ffast-math / -Ofast"
#endif
#include <math.h>
#include <string.h>
#include <time.h>
#pragma STDC FP_CONTRACT OFF       /* no fused multiply-adds (also -ffp-contract=off: gcc ignores the pragma) */

#if defined(_WIN32)
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

enum {
    GLUE_OK = 0,
    GLUE_CONTROLLER_ERROR = 1,      /* the RCF returned non-zero */
    GLUE_CONTROLLER_NONFINITE = 2,  /* non-finite RCF outputs */
    GLUE_ACTUATOR_FAILED = 3,       /* chain_step's code in fail_index */
    GLUE_KERNEL_NONFINITE = 4,      /* the kernel's step refused a non-finite state */
    GLUE_READOUT_NONFINITE = 5,     /* the readout refused a non-finite state */
    GLUE_FELL_HEIGHT = 6, GLUE_FELL_TILT = 7, GLUE_JOINT_RANGE = 8, GLUE_KNEE = 9, GLUE_SLIP = 10
};

typedef int (*rcf_fn)(const double **arg, double **res, long long *iw, double *w, int mem);
typedef int (*chain_fn)(void *chain, double t, double h);
typedef int (*kstep_fn)(void *k, const double *q, const double *qd, const double *tau, double *f);
typedef int (*kread_fn)(void *k, const double *q, const double *qd, double *out);

/* Mirrored field by field by native_loop.Glue (ctypes): keep both in the same order. */
typedef struct {
    long long i;                 /* the actuator step glue_pre runs next (glue_post: the one just run) */
    long long step_offset;       /* i at the model's last reset: its clock counts steps since then */
    long long ratio;             /* actuator steps per controller tick */
    long long record;            /* write a row per step */
    long long sensed;            /* a plant's sensor model fills the controller's state (Python, per tick) */
    double h;                    /* the actuator step = the multibody step [s] */
    double act_time;             /* the actuator set's clock */
    /* multibody: the kernel, Exudyn's live coordinates, the force and torque buffers, the snapshot */
    void *kernel; kstep_fn kernel_step; kread_fn kernel_readout;
    const double *q, *qd;
    double *f, *tau, *snap;
    long long off_time, off_torques, off_joint_angles, off_joint_velocities, off_roll, off_pitch, off_omega,
              off_base, off_contact, off_feet;
    /* controller: the compiled RCF's call and buffers */
    rcf_fn rcf; const double **arg; double **res; long long *iw; double *w;
    double *c_state, *c_t, *c_out; long long c_out_n;
    double *memory; const double *memory_next; long long memory_n;
    long long st_roll, st_pitch, st_omega, st_q, st_qd, st_tau;
    const double *sp_src[5]; double *sp_dst[5];         /* q_d, qd_d, tau_ff, kp, kd: 12 each */
    /* actuators */
    chain_fn chain_step; void *chain; double *act_q, *act_qd; const double *act_tau;
    /* recording: rows of the recorder's arrays */
    double *rec_robot; long long snap_n;
    double *rec_act; const double *sig_block; long long sig_n, rec_act_stride;
    double *rec_ctrl; const double *feet_des, *stance;
    /* failure criteria (hyq_cosim.robot.spec.FailureMonitor) */
    double min_height, max_tilt, max_slip2;
    const double *lower, *upper;
    long long knee_index[4]; double knee_sign[4];
    double anchor[4][2]; long long anchored[4];
    /* terrain (nx = 0: flat) */
    double tx0, ty0, tdx, tdy; const double *H; long long nx, ny;
    /* wall time of the parts [s], as the Python loop's timing dict splits it */
    double t_controller, t_actuators, t_glue, t_kernel;
    /* what ended the run */
    long long fail_index; double fail_value;
} Glue;

EXPORT long long glue_struct_size(void) { return (long long)sizeof(Glue); }

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

EXPORT void glue_reset(Glue *g) {
    g->i = 0;
    g->step_offset = 0;
    for (int k = 0; k < 4; k++) g->anchored[k] = 0;
    g->t_controller = g->t_actuators = g->t_glue = g->t_kernel = 0.0;
    g->fail_index = 0;
    g->fail_value = 0.0;
}

EXPORT int glue_pre(Glue *g) {
    double t0 = now();
    const double *s = g->snap;
    if (g->i % g->ratio == 0) {
        double *c = g->c_state;
        if (!g->sensed) {         /* the true state (with a sensor model Python has filled it) */
            c[g->st_roll] = s[g->off_roll];
            c[g->st_pitch] = s[g->off_pitch];
            memcpy(c + g->st_omega, s + g->off_omega, 3 * sizeof(double));
            memcpy(c + g->st_q, s + g->off_joint_angles, 12 * sizeof(double));
            memcpy(c + g->st_qd, s + g->off_joint_velocities, 12 * sizeof(double));
            memcpy(c + g->st_tau, s + g->off_torques, 12 * sizeof(double));
        }
        g->c_t[0] = s[g->off_time];
        if (g->rcf(g->arg, g->res, g->iw, g->w, 0) != 0) return GLUE_CONTROLLER_ERROR;
        for (long long k = 0; k < g->c_out_n; k++)
            if (!isfinite(g->c_out[k])) return GLUE_CONTROLLER_NONFINITE;
        memcpy(g->memory, g->memory_next, (size_t)g->memory_n * sizeof(double));
        for (int k = 0; k < 5; k++) memcpy(g->sp_dst[k], g->sp_src[k], 12 * sizeof(double));
    }
    double t1 = now();
    memcpy(g->act_q, s + g->off_joint_angles, 12 * sizeof(double));
    memcpy(g->act_qd, s + g->off_joint_velocities, 12 * sizeof(double));
    int rc = g->chain_step(g->chain, g->act_time, g->h);
    if (rc) { g->fail_index = rc; return GLUE_ACTUATOR_FAILED; }
    g->act_time += g->h;
    double t2 = now();
    memcpy(g->tau, g->act_tau, 12 * sizeof(double));
    if (g->kernel_step(g->kernel, g->q, g->qd, g->tau, g->f)) return GLUE_KERNEL_NONFINITE;
    double t3 = now();
    g->t_controller += t1 - t0;
    g->t_actuators += t2 - t1;
    g->t_kernel += t3 - t2;
    return GLUE_OK;
}

/* FailureMonitor.check's terrain: HeightField.height_at, the same operations in the same order */
static double height_at(const Glue *g, double x, double y) {
    if (g->nx == 0) return 0.0;
    double u = (x - g->tx0) / g->tdx, v = (y - g->ty0) / g->tdy;
    double fi = floor(u), fj = floor(v);
    if (!(fi >= 0 && fi < (double)(g->nx - 1) && fj >= 0 && fj < (double)(g->ny - 1))) return 0.0;
    long long i = (long long)fi, j = (long long)fj;
    double fu = u - (double)i, fv = v - (double)j;
    const double *H = g->H;
    long long ny = g->ny;
    double h00 = H[i * ny + j], h10 = H[(i + 1) * ny + j], h11 = H[(i + 1) * ny + j + 1], h01 = H[i * ny + j + 1];
    if (fu >= fv) return h00 + fu * (h10 - h00) + fv * (h11 - h10);
    return h00 + fv * (h01 - h00) + fu * (h11 - h01);
}

/* libm's pow, as Python's ** calls it (the compiler would fold pow(x, 2) into x * x, which libm's pow
 * need not equal in the last bit) */
static double (*volatile libm_pow)(double, double) = pow;

static int failure(Glue *g) {
    const double *s = g->snap, *base = s + g->off_base;
    double z = base[2] - height_at(g, base[0], base[1]);
    if (z < g->min_height) { g->fail_value = z; return GLUE_FELL_HEIGHT; }
    double pitch = s[g->off_pitch], roll = s[g->off_roll];
    if (fabs(pitch) > g->max_tilt || fabs(roll) > g->max_tilt) return GLUE_FELL_TILT;
    const double *q = s + g->off_joint_angles;
    for (int j = 0; j < 12; j++)
        if (q[j] < g->lower[j] || q[j] > g->upper[j]) { g->fail_index = j; return GLUE_JOINT_RANGE; }
    for (int k = 0; k < 4; k++)
        if (q[g->knee_index[k]] * g->knee_sign[k] < 0) { g->fail_index = k; return GLUE_KNEE; }
    const double *contact = s + g->off_contact, *feet = s + g->off_feet;
    for (int k = 0; k < 4; k++) {
        if (contact[k] <= 0.5) { g->anchored[k] = 0; continue; }
        if (!g->anchored[k]) {
            g->anchored[k] = 1;
            g->anchor[k][0] = feet[3 * k];
            g->anchor[k][1] = feet[3 * k + 1];
            continue;
        }
        double d2 = libm_pow(feet[3 * k] - g->anchor[k][0], 2.0) + libm_pow(feet[3 * k + 1] - g->anchor[k][1], 2.0);
        if (d2 > g->max_slip2) { g->fail_index = k; g->fail_value = d2; return GLUE_SLIP; }
    }
    return GLUE_OK;
}

EXPORT int glue_post(Glue *g) {
    double t0 = now();
    if (g->kernel_readout(g->kernel, g->q, g->qd, g->snap)) return GLUE_READOUT_NONFINITE;
    double *s = g->snap;
    s[g->off_time] = (double)(g->i + 1 - g->step_offset) * g->h;      /* model._steps * step_size */
    memcpy(s + g->off_torques, g->tau, 12 * sizeof(double));
    double t1 = now();
    if (g->record) {
        long long i = g->i;
        memcpy(g->rec_robot + i * g->snap_n, s, (size_t)g->snap_n * sizeof(double));
        memcpy(g->rec_act + i * g->rec_act_stride, g->sig_block, (size_t)g->sig_n * sizeof(double));
        memcpy(g->rec_ctrl + i * 16, g->feet_des, 12 * sizeof(double));
        memcpy(g->rec_ctrl + i * 16 + 12, g->stance, 4 * sizeof(double));
    }
    g->i += 1;
    int rc = g->i % g->ratio == 0 ? failure(g) : GLUE_OK;
    double t2 = now();
    g->t_kernel += t1 - t0;
    g->t_glue += t2 - t1;
    return rc;
}
