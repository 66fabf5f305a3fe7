/* hyq_kernel.c: per-step foot contact, joint-range stops and state readout for HyQ's Exudyn model.
 *
 * Exudyn integrates the kinematic tree with explicit Euler; this kernel computes, once per multibody
 * step, the generalized forces of foot contact and joint stops (see docs/model.md):
 *   - normal force  Fn = max(0, kn*delta + dn*delta_dot)   (never pulls at lift-off)
 *   - friction: an elastic anchor (bristle) per foot, Ft = -kt*s - dt*v_t, capped at mu*Fn; the anchor
 *     slides only when the cap is reached, so a standing foot has true static friction (no creep).
 * The contact law is stiff on the light feet (dn*h/m_foot ~ 1 at h = 0.5 ms), so with the 'implicit'
 * integration the kernel applies, instead of the law's value at the step's start, the linearly
 * implicit (backward Euler) force F+ = F(x + h u+, u+) of the step, with the foot point's end-of-step
 * velocity u+ = u + h (a + L F+) from its exact mobility L = J M^-1 J^T (from the tree's mass matrix)
 * and its free acceleration a: the previous step's, plus the effect J M^-1 of this step's change of the
 * joint and stop torques (the actuators' torques change every communication step). At rest F+ equals
 * the law's static force, so penetration, force balance and static friction are those of the law.
 * Coordinates follow the Exudyn tree: q[0..2] base x,y,z; q[3..5] yaw, pitch, roll (Rz*Ry*Rx);
 * q[6..17] leg joints in the order lf, rf, lh, rh x (haa, hfe, kfe).
 * The kernel holds no global state; all state lives in the HyqKernel struct owned by the caller.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define NLEG 4
#define NJ 12
#define NQ 18
#define NB 13 /* trunk + 12 leg links */

#if defined(_WIN32)
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

typedef struct {
    double R0[NJ][9], o0[NJ][3], axis[NJ][3]; /* joint pre-transform (parent frame) and axis */
    double mass[NB], com[NB][3], inertia[NB][9];
    double foot[NLEG][3], radius, gravity;
    double kn, dn, kt, dt, mu;
    double qlo[NJ], qhi[NJ], kstop, dstop;
    double x0, y0, dx, dy;
    double h;     /* multibody step [s] */
    int implicit; /* 1: linearly implicit contact force over the step; 0: the law at the step's start */
    int nx, ny;
    double *H; /* nx*ny heights, x-major; owned here */
    /* contact state, advanced by committed calls (one per integration step) */
    double anchor[NLEG][3];
    int touching[NLEG];
    int has_history;                       /* the previous step's values below are valid */
    double prev_R[NLEG][9], prev_v[NLEG][3], prev_w[NLEG][3]; /* lower-leg body at the previous step */
    double prev_F[NLEG][3];                /* contact force applied over the previous step */
    double prev_xc[NLEG][3];               /* its point (the foot centre when not touching) */
    double prev_gen[NJ];                   /* joint torques + stop torques applied over the previous step */
    int has_prev_gen;
    /* kinematics scratch, world frame */
    double R[NB][9], o[NB][3], w[NB][3], v[NB][3], jaxis[NJ][3];
    double base_axis[3][3];
    /* mass-matrix blocks (see mass_blocks): legs D[l] (3x3) and Dinv, B[l] = D^-1 M_lb (3x6),
     * the base's Schur complement S = M_bb - sum M_bl B (6x6) as its Cholesky factor */
    double Mbb[6][6], Mlb[NLEG][3][6], D[NLEG][9], Dinv[NLEG][9], B[NLEG][3][6], Schol[6][6];
    int mass_valid;
} HyqKernel;

/* ---- small vector helpers ---- */
static void mv(const double *M, const double *x, double *y) {
    y[0] = M[0] * x[0] + M[1] * x[1] + M[2] * x[2];
    y[1] = M[3] * x[0] + M[4] * x[1] + M[5] * x[2];
    y[2] = M[6] * x[0] + M[7] * x[1] + M[8] * x[2];
}
static void mm(const double *A, const double *B, double *C) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}
static void cross(const double *a, const double *b, double *c) {
    double c0 = a[1] * b[2] - a[2] * b[1], c1 = a[2] * b[0] - a[0] * b[2], c2 = a[0] * b[1] - a[1] * b[0];
    c[0] = c0; c[1] = c1; c[2] = c2;
}
static double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static void axis_rot(const double *a, double t, double *M) {
    double c = cos(t), s = sin(t), C = 1.0 - c, x = a[0], y = a[1], z = a[2];
    M[0] = c + x * x * C; M[1] = x * y * C - z * s; M[2] = x * z * C + y * s;
    M[3] = y * x * C + z * s; M[4] = c + y * y * C; M[5] = y * z * C - x * s;
    M[6] = z * x * C - y * s; M[7] = z * y * C + x * s; M[8] = c + z * z * C;
}

/* ---- parameters: one flat array, layout documented in hyq_cosim/kernel.py ---- */
EXPORT int hyq_kernel_param_count(void) { return NJ * 15 + NB * 13 + NLEG * 3 + 2 + 5 + 2 * NJ + 2 + 4 + 2; }

EXPORT HyqKernel *hyq_kernel_create(const double *p, int np, const double *H, int nx, int ny) {
    if (np != hyq_kernel_param_count()) return NULL;
    HyqKernel *k = (HyqKernel *)calloc(1, sizeof(HyqKernel));
    if (!k) return NULL;
    for (int j = 0; j < NJ; j++) {
        memcpy(k->R0[j], p, 9 * sizeof(double)); p += 9;
        memcpy(k->o0[j], p, 3 * sizeof(double)); p += 3;
        memcpy(k->axis[j], p, 3 * sizeof(double)); p += 3;
    }
    for (int b = 0; b < NB; b++) {
        k->mass[b] = *p++;
        memcpy(k->com[b], p, 3 * sizeof(double)); p += 3;
        memcpy(k->inertia[b], p, 9 * sizeof(double)); p += 9;
    }
    for (int l = 0; l < NLEG; l++) { memcpy(k->foot[l], p, 3 * sizeof(double)); p += 3; }
    k->radius = *p++; k->gravity = *p++;
    k->kn = *p++; k->dn = *p++; k->kt = *p++; k->dt = *p++; k->mu = *p++;
    memcpy(k->qlo, p, NJ * sizeof(double)); p += NJ;
    memcpy(k->qhi, p, NJ * sizeof(double)); p += NJ;
    k->kstop = *p++; k->dstop = *p++;
    k->x0 = *p++; k->y0 = *p++; k->dx = *p++; k->dy = *p++;
    k->h = *p++; k->implicit = *p++ != 0.0;
    if (!(k->h > 0)) { free(k); return NULL; }
    if (nx >= 2 && ny >= 2 && H) {
        k->H = (double *)malloc((size_t)nx * ny * sizeof(double));
        if (!k->H) { free(k); return NULL; }
        memcpy(k->H, H, (size_t)nx * ny * sizeof(double));
        k->nx = nx; k->ny = ny;
    }
    return k;
}

EXPORT void hyq_kernel_free(HyqKernel *k) {
    if (!k) return;
    free(k->H);
    free(k);
}

EXPORT void hyq_kernel_reset_contacts(HyqKernel *k) {
    memset(k->touching, 0, sizeof(k->touching));
    memset(k->prev_F, 0, sizeof(k->prev_F));
    k->has_history = 0;
    k->has_prev_gen = 0;
}

/* Forward kinematics and velocities of all bodies (world frame). */
static void kinematics(HyqKernel *k, const double *q, const double *qd) {
    double cy = cos(q[3]), sy = sin(q[3]), cp = cos(q[4]), sp = sin(q[4]), cr = cos(q[5]), sr = sin(q[5]);
    double *R = k->R[0];
    R[0] = cy * cp; R[1] = cy * sp * sr - sy * cr; R[2] = cy * sp * cr + sy * sr;
    R[3] = sy * cp; R[4] = sy * sp * sr + cy * cr; R[5] = sy * sp * cr - cy * sr;
    R[6] = -sp;     R[7] = cp * sr;                R[8] = cp * cr;
    /* axes of the virtual yaw, pitch, roll joints in world */
    k->base_axis[0][0] = 0; k->base_axis[0][1] = 0; k->base_axis[0][2] = 1;
    k->base_axis[1][0] = -sy; k->base_axis[1][1] = cy; k->base_axis[1][2] = 0;
    k->base_axis[2][0] = R[0]; k->base_axis[2][1] = R[3]; k->base_axis[2][2] = R[6];
    for (int i = 0; i < 3; i++) {
        k->o[0][i] = q[i];
        k->v[0][i] = qd[i];
        k->w[0][i] = k->base_axis[0][i] * qd[3] + k->base_axis[1][i] * qd[4] + k->base_axis[2][i] * qd[5];
    }
    for (int j = 0; j < NJ; j++) {
        int parent = (j % 3 == 0) ? 0 : j; /* body index of the parent: trunk or previous link (j) */
        int b = j + 1;
        double RP0[9], Rq[9], d[3], t[3];
        mm(k->R[parent], k->R0[j], RP0);
        mv(k->R[parent], k->o0[j], d);
        mv(RP0, k->axis[j], k->jaxis[j]);
        axis_rot(k->axis[j], q[6 + j], Rq);
        mm(RP0, Rq, k->R[b]);
        cross(k->w[parent], d, t);
        for (int i = 0; i < 3; i++) {
            k->o[b][i] = k->o[parent][i] + d[i];
            k->v[b][i] = k->v[parent][i] + t[i];
            k->w[b][i] = k->w[parent][i] + k->jaxis[j][i] * qd[6 + j];
        }
    }
}

/* Generalized force of a world force F applied at world point x on body b (b = 0 trunk, else leg link). */
static void add_point_force(HyqKernel *k, int b, const double *x, const double *F, double *f) {
    double r[3], m[3], c[3];
    for (int i = 0; i < 3; i++) { f[i] += F[i]; r[i] = x[i] - k->o[0][i]; }
    cross(r, F, m); /* moment about the base origin */
    for (int a = 0; a < 3; a++) f[3 + a] += dot(k->base_axis[a], m);
    if (b == 0) return;
    int j_last = b - 1, j_first = j_last - (j_last % 3);
    for (int j = j_first; j <= j_last; j++) {
        int bj = j + 1;
        for (int i = 0; i < 3; i++) r[i] = x[i] - k->o[bj][i];
        cross(r, F, c);
        f[6 + j] += dot(k->jaxis[j], c);
    }
}

/* Closest point on triangle abc to p (Ericson, Real-Time Collision Detection, 5.1.5). */
static void closest_on_triangle(const double *p, const double *a, const double *b, const double *c, double *out) {
    double ab[3], ac[3], ap[3], bp[3], cp[3];
    for (int i = 0; i < 3; i++) { ab[i] = b[i] - a[i]; ac[i] = c[i] - a[i]; ap[i] = p[i] - a[i]; }
    double d1 = dot(ab, ap), d2 = dot(ac, ap);
    if (d1 <= 0 && d2 <= 0) { memcpy(out, a, 3 * sizeof(double)); return; }
    for (int i = 0; i < 3; i++) bp[i] = p[i] - b[i];
    double d3 = dot(ab, bp), d4 = dot(ac, bp);
    if (d3 >= 0 && d4 <= d3) { memcpy(out, b, 3 * sizeof(double)); return; }
    double vc = d1 * d4 - d3 * d2;
    if (vc <= 0 && d1 >= 0 && d3 <= 0) {
        double v = d1 / (d1 - d3);
        for (int i = 0; i < 3; i++) out[i] = a[i] + v * ab[i];
        return;
    }
    for (int i = 0; i < 3; i++) cp[i] = p[i] - c[i];
    double d5 = dot(ab, cp), d6 = dot(ac, cp);
    if (d6 >= 0 && d5 <= d6) { memcpy(out, c, 3 * sizeof(double)); return; }
    double vb = d5 * d2 - d1 * d6;
    if (vb <= 0 && d2 >= 0 && d6 <= 0) {
        double w = d2 / (d2 - d6);
        for (int i = 0; i < 3; i++) out[i] = a[i] + w * ac[i];
        return;
    }
    double va = d3 * d6 - d5 * d4;
    if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
        double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        for (int i = 0; i < 3; i++) out[i] = b[i] + w * (c[i] - b[i]);
        return;
    }
    double denom = 1.0 / (va + vb + vc), v = vb * denom, w = vc * denom;
    for (int i = 0; i < 3; i++) out[i] = a[i] + ab[i] * v + ac[i] * w;
}

/* Signed distance from p to the terrain and the contact normal (unit, pointing out of the ground). */
static double terrain_distance(const HyqKernel *k, const double *p, double r, double *normal) {
    double best = p[2], n[3] = {0, 0, 1}; /* plane z = 0 outside the height field */
    int inside = 0;
    if (k->nx >= 2) {
        int i0 = (int)floor((p[0] - r - k->x0) / k->dx), i1 = (int)floor((p[0] + r - k->x0) / k->dx);
        int j0 = (int)floor((p[1] - r - k->y0) / k->dy), j1 = (int)floor((p[1] + r - k->y0) / k->dy);
        if (i1 >= 0 && j1 >= 0 && i0 < k->nx - 1 && j0 < k->ny - 1) {
            double bestd2 = INFINITY, bc[3] = {0, 0, 0}, bn[3] = {0, 0, 1};
            inside = i0 >= 0 && j0 >= 0 && i1 < k->nx - 1 && j1 < k->ny - 1;
            if (i0 < 0) i0 = 0;
            if (j0 < 0) j0 = 0;
            if (i1 > k->nx - 2) i1 = k->nx - 2;
            if (j1 > k->ny - 2) j1 = k->ny - 2;
            for (int i = i0; i <= i1; i++)
                for (int j = j0; j <= j1; j++) {
                    double v00[3] = {k->x0 + i * k->dx, k->y0 + j * k->dy, k->H[i * k->ny + j]};
                    double v10[3] = {v00[0] + k->dx, v00[1], k->H[(i + 1) * k->ny + j]};
                    double v11[3] = {v00[0] + k->dx, v00[1] + k->dy, k->H[(i + 1) * k->ny + j + 1]};
                    double v01[3] = {v00[0], v00[1] + k->dy, k->H[i * k->ny + j + 1]};
                    const double *tri[2][3] = {{v00, v10, v11}, {v00, v11, v01}};
                    for (int t = 0; t < 2; t++) {
                        double c[3], e1[3], e2[3], tn[3], d[3];
                        closest_on_triangle(p, tri[t][0], tri[t][1], tri[t][2], c);
                        for (int a = 0; a < 3; a++) d[a] = p[a] - c[a];
                        double d2 = dot(d, d);
                        if (d2 < bestd2) {
                            bestd2 = d2;
                            memcpy(bc, c, sizeof(bc));
                            for (int a = 0; a < 3; a++) { e1[a] = tri[t][1][a] - tri[t][0][a]; e2[a] = tri[t][2][a] - tri[t][0][a]; }
                            cross(e1, e2, tn);
                            double tl = sqrt(dot(tn, tn));
                            for (int a = 0; a < 3; a++) bn[a] = tn[a] / tl;
                        }
                    }
                }
            double dist = sqrt(bestd2), d[3] = {p[0] - bc[0], p[1] - bc[1], p[2] - bc[2]};
            double side = dot(d, bn);
            if (dist > 1e-9 && side > 0) {
                for (int a = 0; a < 3; a++) n[a] = d[a] / dist;
            } else { /* centre below the surface: push out along the face normal */
                memcpy(n, bn, sizeof(n));
                dist = -fabs(side);
            }
            if (inside || dist < best) best = dist;
            else memcpy(n, (double[3]){0, 0, 1}, sizeof(n));
        }
    }
    memcpy(normal, n, 3 * sizeof(double));
    return best;
}

/* ---- the tree's mass matrix in blocks, from composite inertias about the base origin o0 ----
 * A body's spatial inertia about o0 is (m, hm = m (c - o0), J = Ic + m (|r|^2 I - r r^T)), additive
 * over bodies. A coordinate's unit twist is (omega, v) with v the velocity of the point at o0; the
 * momentum of a composite under it is p = m v + omega x hm, L = J omega + hm x v, and the mass-matrix
 * entry of coordinates i, k is  omega_i . L_K(s_k) + v_i . p_K(s_k), K the subtree moved by both. */
typedef struct { double m, hm[3], J[9]; } Composite;

static void twist_of(const HyqKernel *k, int coord, double *omega, double *vel) {
    memset(omega, 0, 3 * sizeof(double));
    memset(vel, 0, 3 * sizeof(double));
    if (coord < 3) { vel[coord] = 1.0; return; }
    if (coord < 6) { memcpy(omega, k->base_axis[coord - 3], 3 * sizeof(double)); return; }
    int j = coord - 6;
    double d[3];
    for (int i = 0; i < 3; i++) d[i] = k->o[0][i] - k->o[j + 1][i];
    memcpy(omega, k->jaxis[j], 3 * sizeof(double));
    cross(k->jaxis[j], d, vel);
}

static void momentum(const Composite *c, const double *omega, const double *vel, double *L, double *p) {
    double t[3];
    cross(omega, c->hm, t);
    for (int i = 0; i < 3; i++) p[i] = c->m * vel[i] + t[i];
    mv(c->J, omega, L);
    cross(c->hm, vel, t);
    for (int i = 0; i < 3; i++) L[i] += t[i];
}

static void body_composite(const HyqKernel *k, int b, Composite *c) {
    double r[3], RI[9], RT[9];
    mv(k->R[b], k->com[b], r);
    for (int i = 0; i < 3; i++) r[i] += k->o[b][i] - k->o[0][i];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) RT[3 * i + j] = k->R[b][3 * j + i];
    mm(k->R[b], k->inertia[b], RI);
    mm(RI, RT, c->J);
    double m = k->mass[b], rr = dot(r, r);
    for (int i = 0; i < 3; i++) {
        c->hm[i] = m * r[i];
        for (int j = 0; j < 3; j++) c->J[3 * i + j] += m * ((i == j ? rr : 0.0) - r[i] * r[j]);
    }
    c->m = m;
}

static void composite_add(Composite *a, const Composite *b) {
    a->m += b->m;
    for (int i = 0; i < 3; i++) a->hm[i] += b->hm[i];
    for (int i = 0; i < 9; i++) a->J[i] += b->J[i];
}

static int inverse3_sym(const double *A, double *Ai) {
    double c00 = A[4] * A[8] - A[5] * A[7], c01 = A[5] * A[6] - A[3] * A[8], c02 = A[3] * A[7] - A[4] * A[6];
    double det = A[0] * c00 + A[1] * c01 + A[2] * c02;
    if (!(fabs(det) > 0)) return 0;
    double id = 1.0 / det;
    Ai[0] = c00 * id; Ai[1] = (A[2] * A[7] - A[1] * A[8]) * id; Ai[2] = (A[1] * A[5] - A[2] * A[4]) * id;
    Ai[3] = c01 * id; Ai[4] = (A[0] * A[8] - A[2] * A[6]) * id; Ai[5] = (A[2] * A[3] - A[0] * A[5]) * id;
    Ai[6] = c02 * id; Ai[7] = (A[1] * A[6] - A[0] * A[7]) * id; Ai[8] = (A[0] * A[4] - A[1] * A[3]) * id;
    return 1;
}

/* Mass-matrix blocks at the current kinematics (call kinematics() first). Returns 0 if singular. */
static int mass_blocks(HyqKernel *k) {
    Composite all, leg[NLEG][3];
    body_composite(k, 0, &all);
    for (int l = 0; l < NLEG; l++) {
        for (int s = 2; s >= 0; s--) { /* subtree of leg joint s: links s..2 */
            body_composite(k, 3 * l + s + 1, &leg[l][s]);
            if (s < 2) composite_add(&leg[l][s], &leg[l][s + 1]);
        }
        composite_add(&all, &leg[l][0]);
    }
    double om[6][3], ve[6][3], L[3], p[3];
    for (int a = 0; a < 6; a++) twist_of(k, a, om[a], ve[a]);
    for (int a = 0; a < 6; a++) {
        momentum(&all, om[a], ve[a], L, p);
        for (int b = 0; b < 6; b++) k->Mbb[b][a] = dot(om[b], L) + dot(ve[b], p);
    }
    for (int l = 0; l < NLEG; l++) {
        double oj[3][3], vj[3][3];
        for (int s = 0; s < 3; s++) twist_of(k, 6 + 3 * l + s, oj[s], vj[s]);
        for (int s = 0; s < 3; s++) {
            momentum(&leg[l][s], oj[s], vj[s], L, p);
            for (int a = 0; a < 6; a++) k->Mlb[l][s][a] = dot(om[a], L) + dot(ve[a], p);
            for (int i = 0; i <= s; i++) k->D[l][3 * i + s] = k->D[l][3 * s + i] = dot(oj[i], L) + dot(vj[i], p);
        }
        if (!inverse3_sym(k->D[l], k->Dinv[l])) return 0;
        for (int r = 0; r < 3; r++)
            for (int a = 0; a < 6; a++)
                k->B[l][r][a] = k->Dinv[l][3 * r] * k->Mlb[l][0][a] + k->Dinv[l][3 * r + 1] * k->Mlb[l][1][a]
                                + k->Dinv[l][3 * r + 2] * k->Mlb[l][2][a];
    }
    double S[6][6];
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 6; b++) {
            double x = k->Mbb[a][b];
            for (int l = 0; l < NLEG; l++)
                for (int r = 0; r < 3; r++) x -= k->Mlb[l][r][a] * k->B[l][r][b];
            S[a][b] = x;
        }
    for (int i = 0; i < 6; i++) /* Cholesky S = C C^T, C lower */
        for (int j = 0; j <= i; j++) {
            double x = S[i][j];
            for (int m = 0; m < j; m++) x -= k->Schol[i][m] * k->Schol[j][m];
            if (i == j) {
                if (!(x > 0)) return 0;
                k->Schol[i][i] = sqrt(x);
            } else {
                k->Schol[i][j] = x / k->Schol[j][j];
            }
        }
    k->mass_valid = 1;
    return 1;
}

/* Mobility (inverse effective mass, 3x3) of world point x on leg l's lower leg: J M^-1 J^T =
 * Jl D^-1 Jl^T + W S^-1 W^T with W = Jb - Jl B (block inverse of M with the base eliminated last). */
static void point_mobility_jw(const HyqKernel *k, int l, const double *x, double *Lmob, double Jl[3][3],
                              double W[3][6]) {
    double Jb[3][6], Y[3][6];
    for (int s = 0; s < 3; s++) {
        int j = 3 * l + s;
        double r[3], c[3];
        for (int i = 0; i < 3; i++) r[i] = x[i] - k->o[j + 1][i];
        cross(k->jaxis[j], r, c);
        for (int i = 0; i < 3; i++) Jl[i][s] = c[i];
    }
    double r0[3];
    for (int i = 0; i < 3; i++) r0[i] = x[i] - k->o[0][i];
    for (int a = 0; a < 3; a++) {
        double c[3];
        cross(k->base_axis[a], r0, c);
        for (int i = 0; i < 3; i++) { Jb[i][a] = (i == a); Jb[i][3 + a] = c[i]; }
    }
    for (int i = 0; i < 3; i++)
        for (int a = 0; a < 6; a++)
            W[i][a] = Jb[i][a] - Jl[i][0] * k->B[l][0][a] - Jl[i][1] * k->B[l][1][a] - Jl[i][2] * k->B[l][2][a];
    for (int i = 0; i < 3; i++) { /* Y = C^-1 W^T (rows i): forward substitution */
        for (int a = 0; a < 6; a++) {
            double y = W[i][a];
            for (int m = 0; m < a; m++) y -= k->Schol[a][m] * Y[i][m];
            Y[i][a] = y / k->Schol[a][a];
        }
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double x2 = 0;
            for (int a = 0; a < 6; a++) x2 += Y[i][a] * Y[j][a];
            for (int s = 0; s < 3; s++)
                for (int t = 0; t < 3; t++) x2 += Jl[i][s] * k->Dinv[l][3 * s + t] * Jl[j][t];
            Lmob[3 * i + j] = x2;
        }
}

static void point_mobility(const HyqKernel *k, int l, const double *x, double *Lmob) {
    double Jl[3][3], W[3][6];
    point_mobility_jw(k, l, x, Lmob, Jl, W);
}

/* z = S^-1 y with the Cholesky factor of S */
static void schur_solve(const HyqKernel *k, const double *y, double *z) {
    double w[6];
    for (int a = 0; a < 6; a++) {
        double x = y[a];
        for (int m = 0; m < a; m++) x -= k->Schol[a][m] * w[m];
        w[a] = x / k->Schol[a][a];
    }
    for (int a = 5; a >= 0; a--) {
        double x = w[a];
        for (int m = a + 1; m < 6; m++) x -= k->Schol[m][a] * z[m];
        z[a] = x / k->Schol[a][a];
    }
}

static int solve3(const double *A, const double *b, double *x) {
    double c00 = A[4] * A[8] - A[5] * A[7], c01 = A[5] * A[6] - A[3] * A[8], c02 = A[3] * A[7] - A[4] * A[6];
    double det = A[0] * c00 + A[1] * c01 + A[2] * c02;
    if (!(fabs(det) > 0)) return 0;
    double id = 1.0 / det;
    x[0] = (c00 * b[0] + (A[2] * A[7] - A[1] * A[8]) * b[1] + (A[1] * A[5] - A[2] * A[4]) * b[2]) * id;
    x[1] = (c01 * b[0] + (A[0] * A[8] - A[2] * A[6]) * b[1] + (A[2] * A[3] - A[0] * A[5]) * b[2]) * id;
    x[2] = (c02 * b[0] + (A[1] * A[6] - A[0] * A[7]) * b[1] + (A[0] * A[4] - A[1] * A[3]) * b[2]) * id;
    return 1;
}

/* Contact and stops -> generalized forces f[18] (actuator torques not included).
 * commit != 0 advances the contact state (anchors, the previous step's values): call it exactly once
 * per integration step, at the step's start; commit == 0 only reads. Per-foot outputs (world, may be
 * NULL): foot centre pos/vel [12]/[12], contact force [12], contact point [12], touching flag [4].
 * Returns the number of feet touching. */
static int contact_forces(HyqKernel *k, const double *q, const double *qd, const double *tau, double *f,
                          int commit, double *foot_pos, double *foot_vel, double *foot_force,
                          double *contact_point, double *touching) {
    kinematics(k, q, qd);
    memset(f, 0, NQ * sizeof(double));
    k->mass_valid = 0;
    int count = 0;
    double ts[NJ], dgen[NJ], zb[6];
    int use_dgen = 0;
    for (int j = 0; j < NJ; j++) { /* one-sided range stops: push back, never pull */
        double x = q[6 + j], xd = qd[6 + j], t = 0;
        if (x > k->qhi[j]) { t = -k->kstop * (x - k->qhi[j]) - k->dstop * xd; if (t > 0) t = 0; }
        else if (x < k->qlo[j]) { t = -k->kstop * (x - k->qlo[j]) - k->dstop * xd; if (t < 0) t = 0; }
        ts[j] = t;
        dgen[j] = (tau ? tau[j] : 0.0) + t - k->prev_gen[j];
    }
    use_dgen = k->implicit && tau && k->has_prev_gen;
    for (int l = 0; l < NLEG; l++) {
        int b = 3 * l + 3; /* lower leg body */
        double p[3], r[3], vp[3], n[3], t[3];
        mv(k->R[b], k->foot[l], r);
        for (int i = 0; i < 3; i++) p[i] = k->o[b][i] + r[i];
        cross(k->w[b], r, t);
        for (int i = 0; i < 3; i++) vp[i] = k->v[b][i] + t[i];
        double F[3] = {0, 0, 0}, xc[3] = {p[0], p[1], p[2]};
        double dist = terrain_distance(k, p, k->radius, n);
        double delta = k->radius - dist;
        int touch = 0;
        if (delta > 0) {
            double rc[3], vc[3];
            for (int i = 0; i < 3; i++) { xc[i] = p[i] - k->radius * n[i]; rc[i] = xc[i] - k->o[b][i]; }
            cross(k->w[b], rc, t);
            for (int i = 0; i < 3; i++) vc[i] = k->v[b][i] + t[i];
            double vn = dot(vc, n);
            double *anc = k->anchor[l], anchor_new[3];
            if (!k->touching[l]) memcpy(anchor_new, xc, sizeof(anchor_new));
            else memcpy(anchor_new, anc, sizeof(anchor_new));
            double s[3], vt[3];
            for (int i = 0; i < 3; i++) s[i] = xc[i] - anchor_new[i];
            double sn = dot(s, n);
            for (int i = 0; i < 3; i++) { s[i] -= sn * n[i]; vt[i] = vc[i] - vn * n[i]; }
            /* the law, linear in (delta, s, vc): F0 = (kn delta - dn vn) n - kt s - dt vt */
            for (int i = 0; i < 3; i++) F[i] = (k->kn * delta - k->dn * vn) * n[i] - k->kt * s[i] - k->dt * vt[i];
            if (k->implicit && (k->mass_valid || mass_blocks(k))) {
                /* backward Euler: F+ = F0 - h K u+ - C (u+ - u), u+ = u + h (a + Lmob F+), G = h K + C:
                 * (I + h G Lmob) F+ = F0 - h K u - h G a */
                double Lmob[9], a[3], LF[3], gn = k->h * k->kn + k->dn, gt = k->h * k->kt + k->dt;
                double Jl[3][3], W[3][6];
                point_mobility_jw(k, l, xc, Lmob, Jl, W);
                if (use_dgen == 1) { /* the base's share of the change of the non-contact forces, once */
                    double y[6] = {0, 0, 0, 0, 0, 0};
                    for (int m = 0; m < NLEG; m++)
                        for (int r = 0; r < 3; r++)
                            for (int c = 0; c < 6; c++) y[c] += k->B[m][r][c] * dgen[3 * m + r];
                    schur_solve(k, y, zb);
                    use_dgen = 2;
                }
                if (k->has_history) { /* a = (u - u_prev) / h - Lmob F_prev, u_prev at the same material point:
                                       * the previous step's free acceleration */
                    double rl[3], rp[3], up[3];
                    for (int i = 0; i < 3; i++) /* rc in body coordinates, then in the previous world frame */
                        rl[i] = k->R[b][i] * rc[0] + k->R[b][3 + i] * rc[1] + k->R[b][6 + i] * rc[2];
                    mv(k->prev_R[l], rl, rp);
                    cross(k->prev_w[l], rp, up);
                    mv(Lmob, k->prev_F[l], LF);
                    for (int i = 0; i < 3; i++) a[i] = (vc[i] - k->prev_v[l][i] - up[i]) / k->h - LF[i];
                } else {
                    a[0] = 0; a[1] = 0; a[2] = -k->gravity;
                }
                if (use_dgen && k->has_history) { /* this step's change of joint + stop torques: J M^-1 [0; dgen] */
                    double Dd[3];
                    mv(k->Dinv[l], dgen + 3 * l, Dd);
                    for (int i = 0; i < 3; i++)
                        a[i] += Jl[i][0] * Dd[0] + Jl[i][1] * Dd[1] + Jl[i][2] * Dd[2]
                                - (W[i][0] * zb[0] + W[i][1] * zb[1] + W[i][2] * zb[2] + W[i][3] * zb[3]
                                   + W[i][4] * zb[4] + W[i][5] * zb[5]);
                }
                double an = dot(a, n), rhs[3], A[9], Fi[3];
                for (int i = 0; i < 3; i++) {
                    double Ku = k->kn * vn * n[i] + k->kt * vt[i];
                    double Ga = gn * an * n[i] + gt * (a[i] - an * n[i]);
                    rhs[i] = F[i] - k->h * Ku - k->h * Ga;
                }
                for (int j = 0; j < 3; j++) { /* A = I + h G Lmob, G = gn n n^T + gt (I - n n^T) */
                    double nL = n[0] * Lmob[j] + n[1] * Lmob[3 + j] + n[2] * Lmob[6 + j];
                    for (int i = 0; i < 3; i++)
                        A[3 * i + j] = (i == j) + k->h * (gn * n[i] * nL + gt * (Lmob[3 * i + j] - n[i] * nL));
                }
                if (solve3(A, rhs, Fi)) memcpy(F, Fi, sizeof(F));
            }
            double Fn = dot(F, n), Ft[3];
            if (Fn < 0) Fn = 0; /* never pull */
            for (int i = 0; i < 3; i++) Ft[i] = F[i] - dot(F, n) * n[i];
            double ftn = sqrt(dot(Ft, Ft)), cap = k->mu * Fn;
            if (ftn > cap) { /* sliding: cap the force, move the anchor so the spring alone gives it */
                double scale = ftn > 0 ? cap / ftn : 0;
                for (int i = 0; i < 3; i++) { Ft[i] *= scale; anchor_new[i] = xc[i] + Ft[i] / k->kt; }
            }
            for (int i = 0; i < 3; i++) F[i] = Fn * n[i] + Ft[i];
            if (commit) { memcpy(anc, anchor_new, sizeof(anchor_new)); k->touching[l] = 1; }
            add_point_force(k, b, xc, F, f);
            touch = 1;
            count++;
        } else if (commit) {
            k->touching[l] = 0;
        }
        if (commit) {
            memcpy(k->prev_F[l], F, sizeof(F));
            memcpy(k->prev_xc[l], xc, sizeof(xc));
            memcpy(k->prev_R[l], k->R[b], 9 * sizeof(double));
            memcpy(k->prev_v[l], k->v[b], 3 * sizeof(double));
            memcpy(k->prev_w[l], k->w[b], 3 * sizeof(double));
        }
        if (foot_pos) memcpy(foot_pos + 3 * l, p, 3 * sizeof(double));
        if (foot_vel) memcpy(foot_vel + 3 * l, vp, 3 * sizeof(double));
        if (foot_force) memcpy(foot_force + 3 * l, F, 3 * sizeof(double));
        if (contact_point) memcpy(contact_point + 3 * l, xc, 3 * sizeof(double));
        if (touching) touching[l] = touch;
    }
    if (commit) {
        k->has_history = 1;
        if (tau) {
            for (int j = 0; j < NJ; j++) k->prev_gen[j] = tau[j] + ts[j];
            k->has_prev_gen = 1;
        } else {
            k->has_prev_gen = 0;
        }
    }
    for (int j = 0; j < NJ; j++) f[6 + j] += ts[j];
    return count;
}

/* Contact, stops and actuator torques -> generalized forces f[18]; see contact_forces for the rest. */
EXPORT int hyq_kernel_forces(HyqKernel *k, const double *q, const double *qd, const double *tau, double *f,
                             int commit, double *foot_pos, double *foot_vel, double *foot_force,
                             double *contact_point, double *touching) {
    int count = contact_forces(k, q, qd, tau, f, commit, foot_pos, foot_vel, foot_force, contact_point, touching);
    for (int j = 0; j < NJ; j++) f[6 + j] += tau[j];
    return count;
}

/* The tree's 18x18 mass matrix (row-major) at q, from the kernel's own inertias (for tests). */
EXPORT int hyq_kernel_mass_matrix(HyqKernel *k, const double *q, double *M) {
    double qd[NQ] = {0};
    kinematics(k, q, qd);
    if (!mass_blocks(k)) return 0;
    memset(M, 0, NQ * NQ * sizeof(double));
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 6; b++) M[NQ * a + b] = k->Mbb[a][b];
    for (int l = 0; l < NLEG; l++)
        for (int r = 0; r < 3; r++) {
            int j = 6 + 3 * l + r;
            for (int a = 0; a < 6; a++) M[NQ * j + a] = M[NQ * a + j] = k->Mlb[l][r][a];
            for (int c = 0; c < 3; c++) M[NQ * j + 6 + 3 * l + c] = k->D[l][3 * r + c];
        }
    return 1;
}

/* Mobility J M^-1 J^T (3x3, row-major) of world point x carried by leg l's lower leg, at q (for tests). */
EXPORT int hyq_kernel_point_mobility(HyqKernel *k, const double *q, int leg, const double *x, double *out) {
    double qd[NQ] = {0};
    if (leg < 0 || leg >= NLEG) return 0;
    kinematics(k, q, qd);
    if (!mass_blocks(k)) return 0;
    point_mobility(k, leg, x, out);
    return 1;
}

/* Whole-body state from the current kinematics: out[0] kinetic energy, out[1] potential energy (z = 0
 * reference), out[2..4] centre of mass, out[5..7] its velocity, out[8..10] trunk angular velocity
 * (world), out[11..19] trunk rotation matrix (row-major, base -> world). */
static void body_state(const HyqKernel *k, double *out) {
    double ke = 0, pe = 0, M = 0, c[3] = {0, 0, 0}, vc[3] = {0, 0, 0};
    for (int b = 0; b < NB; b++) {
        double m = k->mass[b], r[3], t[3], pc[3], vcom[3], Iw[9], tmp[9], RT[9], Iwv[3];
        mv(k->R[b], k->com[b], r);
        cross(k->w[b], r, t);
        for (int i = 0; i < 3; i++) { pc[i] = k->o[b][i] + r[i]; vcom[i] = k->v[b][i] + t[i]; }
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) RT[3 * i + j] = k->R[b][3 * j + i];
        mm(k->R[b], k->inertia[b], tmp);
        mm(tmp, RT, Iw);
        mv(Iw, k->w[b], Iwv);
        ke += 0.5 * m * dot(vcom, vcom) + 0.5 * dot(k->w[b], Iwv);
        pe += m * k->gravity * pc[2];
        M += m;
        for (int i = 0; i < 3; i++) { c[i] += m * pc[i]; vc[i] += m * vcom[i]; }
    }
    out[0] = ke; out[1] = pe;
    for (int i = 0; i < 3; i++) { out[2 + i] = c[i] / M; out[5 + i] = vc[i] / M; out[8 + i] = k->w[0][i]; }
    memcpy(out + 11, k->R[0], 9 * sizeof(double));
}

EXPORT void hyq_kernel_body_state(HyqKernel *k, const double *q, const double *qd, double *out) {
    kinematics(k, q, qd);
    body_state(k, out);
}

/* The rest of the snapshot once the per-foot block (out[30..41], [54..65], [66..77], [78..89],
 * [90..93]) is filled and kinematics() is current. */
static void fill_readout(const HyqKernel *k, const double *q, const double *qd, double *out) {
    body_state(k, out);
    const double *R = out + 11;
    /* quaternion (w, x, y, z) from the rotation matrix (Shepperd's method) */
    double tr = R[0] + R[4] + R[8], *qt = out + 20;
    if (tr > 0) {
        double s = sqrt(tr + 1.0) * 2;
        qt[0] = 0.25 * s; qt[1] = (R[7] - R[5]) / s; qt[2] = (R[2] - R[6]) / s; qt[3] = (R[3] - R[1]) / s;
    } else if (R[0] > R[4] && R[0] > R[8]) {
        double s = sqrt(1.0 + R[0] - R[4] - R[8]) * 2;
        qt[0] = (R[7] - R[5]) / s; qt[1] = 0.25 * s; qt[2] = (R[1] + R[3]) / s; qt[3] = (R[2] + R[6]) / s;
    } else if (R[4] > R[8]) {
        double s = sqrt(1.0 + R[4] - R[0] - R[8]) * 2;
        qt[0] = (R[2] - R[6]) / s; qt[1] = (R[1] + R[3]) / s; qt[2] = 0.25 * s; qt[3] = (R[5] + R[7]) / s;
    } else {
        double s = sqrt(1.0 + R[8] - R[0] - R[4]) * 2;
        qt[0] = (R[3] - R[1]) / s; qt[1] = (R[2] + R[6]) / s; qt[2] = (R[5] + R[7]) / s; qt[3] = 0.25 * s;
    }
    /* base-frame quantities: x_base = R^T x_world */
    for (int i = 0; i < 3; i++) {
        out[24 + i] = R[i] * qd[0] + R[3 + i] * qd[1] + R[6 + i] * qd[2];
        out[27 + i] = R[i] * out[8] + R[3 + i] * out[9] + R[6 + i] * out[10];
    }
    double fz = 0, cop[3] = {0, 0, 0};
    for (int l = 0; l < NLEG; l++) {
        double d[3] = {out[30 + 3 * l] - q[0], out[31 + 3 * l] - q[1], out[32 + 3 * l] - q[2]};
        for (int i = 0; i < 3; i++) out[42 + 3 * l + i] = R[i] * d[0] + R[3 + i] * d[1] + R[6 + i] * d[2];
        double fl = out[68 + 3 * l];
        if (fl > 0) {
            fz += fl;
            for (int i = 0; i < 3; i++) cop[i] += fl * out[78 + 3 * l + i];
        }
    }
    for (int i = 0; i < 3; i++) out[94 + i] = fz > 0 ? cop[i] / fz : NAN;
    out[97] = fz;
    memcpy(out + 98, q, NQ * sizeof(double));
    memcpy(out + 98 + NQ, qd, NQ * sizeof(double));
}

/* Complete state snapshot into one flat buffer (layout in multibody/kernel.py, READOUT_LAYOUT): the
 * state (q, qd) after a step, with the contact forces, points and flags applied over that step (like the
 * joint torques: what acted over the step just taken; zero before the first step).
 * Returns 0, or -1 if q or qd is not finite (out is then not set). */
EXPORT int hyq_kernel_readout(HyqKernel *k, const double *q, const double *qd, double *out) {
    for (int i = 0; i < NQ; i++)
        if (!isfinite(q[i]) || !isfinite(qd[i])) return -1;
    kinematics(k, q, qd);
    for (int l = 0; l < NLEG; l++) {
        int b = 3 * l + 3;
        double r[3], t[3], *p = out + 30 + 3 * l, *vp = out + 54 + 3 * l;
        mv(k->R[b], k->foot[l], r);
        cross(k->w[b], r, t);
        for (int i = 0; i < 3; i++) { p[i] = k->o[b][i] + r[i]; vp[i] = k->v[b][i] + t[i]; }
        if (k->has_history) {
            memcpy(out + 66 + 3 * l, k->prev_F[l], 3 * sizeof(double));
            memcpy(out + 78 + 3 * l, k->touching[l] ? k->prev_xc[l] : p, 3 * sizeof(double));
        } else {
            memset(out + 66 + 3 * l, 0, 3 * sizeof(double));
            memcpy(out + 78 + 3 * l, p, 3 * sizeof(double));
        }
        out[90 + l] = k->has_history && k->touching[l];
    }
    fill_readout(k, q, qd, out);
    return 0;
}

/* One integration step's start: the generalized forces f[18] the step applies (contact, stops and, if
 * tau != NULL, the joint torques tau[12] held over the step), committing the contact state. Call exactly
 * once per step, with the step's torques. Returns 0, or -1 if q or qd is not finite (f is then not set). */
EXPORT int hyq_kernel_step(HyqKernel *k, const double *q, const double *qd, const double *tau, double *f) {
    for (int i = 0; i < NQ; i++)
        if (!isfinite(q[i]) || !isfinite(qd[i])) return -1;
    contact_forces(k, q, qd, tau, f, 1, NULL, NULL, NULL, NULL, NULL);
    if (tau)
        for (int j = 0; j < NJ; j++) f[6 + j] += tau[j];
    return 0;
}
