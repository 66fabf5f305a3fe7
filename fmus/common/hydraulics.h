/* hydraulics.h: the physics shared by the cylinder and the vane motor (Merritt, Hydraulic Control Systems).
 * A critically centred 4-way valve with turbulent orifices feeds two chambers:
 *   Q = Kv xv g(dp),  g(dp) = sign(dp) sqrt|dp| for |dp| >= dp_lam (turbulent orifice, exact), and
 *   g(dp) = dp / sqrt(dp_lam) (1.25 - 0.25 (dp/dp_lam)^2) below: a C1 laminar region that keeps the
 *   slope at dp = 0 finite (1.25/sqrt(dp_lam)), so the pressure dynamics stay smooth at null.
 *   dpA/dt = beta / VA (QA - dVA/dt - Qleak - Qrelief_A),  dpB/dt = beta / VB (QB - dVB/dt + Qleak - Qrelief_B)
 */
#ifndef HYQ_HYDRAULICS_H
#define HYQ_HYDRAULICS_H
#include <math.h>

typedef struct {
    double Kv, dp_lam, ps, pt, beta, leak, sqrt_lam, p_relief, k_relief;
} Hydraulics;

/* Pressure-relief valve of a chamber to tank: linear above its cracking pressure (impacts on a closed
 * valve would otherwise compress the chamber without bound). */
static inline double relief(const Hydraulics *h, double p) {
    return p > h->p_relief ? h->k_relief * (p - h->p_relief) : 0.0;
}

static inline double orifice(double dp, double dp_lam, double sqrt_lam) {
    double a = fabs(dp);
    if (a >= dp_lam) return dp >= 0 ? sqrt(a) : -sqrt(a);
    double r = dp / dp_lam;
    return dp / sqrt_lam * (1.25 - 0.25 * r * r);
}

/* Flows for spool position xv (normalised, -1..1) and chamber pressures. QA, QB: into the chambers;
 * Qs: out of the supply; Qr: into the tank. Only the two open lands are evaluated. */
static inline void valve_flows(const Hydraulics *h, double xv, double pA, double pB,
                               double *QA, double *QB, double *Qs, double *Qr) {
    if (xv >= 0) { /* P -> A, B -> T */
        double sA = h->Kv * xv * orifice(h->ps - pA, h->dp_lam, h->sqrt_lam), tB = h->Kv * xv * orifice(pB - h->pt, h->dp_lam, h->sqrt_lam);
        *QA = sA; *QB = -tB; *Qs = sA; *Qr = tB;
    } else {       /* P -> B, A -> T */
        double sB = -h->Kv * xv * orifice(h->ps - pB, h->dp_lam, h->sqrt_lam), tA = -h->Kv * xv * orifice(pA - h->pt, h->dp_lam, h->sqrt_lam);
        *QA = -tA; *QB = sB; *Qs = sB; *Qr = tA;
    }
}

/* Pressure derivatives for chamber stiffnesses kA = beta/VA, kB = beta/VB and volume rates dVA, dVB;
 * also the supply and return flows at this state. */
static inline void chamber_rates(const Hydraulics *h, double xv, double pA, double pB, double kA, double kB,
                                 double dVA, double dVB, double *dpA, double *dpB, double *Qs, double *Qr) {
    double QA, QB;
    valve_flows(h, xv, pA, pB, &QA, &QB, Qs, Qr);
    double Ql = h->leak * (pA - pB), RA = relief(h, pA), RB = relief(h, pB);
    *Qr += RA + RB;
    *dpA = kA * (QA - dVA - Ql - RA);
    *dpB = kB * (QB - dVB + Ql - RB);
}

/* One RK4 step of the chamber pressures of N_ACT actuators with their motion (V, dV) held over the
 * step; pressures cannot fall below zero (cavitation). Adds the step's supply and return volumes
 * (RK4-weighted flows times dt) to Vs and Vr. The actuators go stage by stage together: per actuator
 * the arithmetic of one actuator at a time (so the same bits), but N_ACT independent chains that the
 * CPU overlaps instead of waiting on each square root and division in turn (1.8x for the whole set). */
static inline void chamber_rk4(const Hydraulics *h, const double *xv, double *pA, double *pB,
                               const double *VA, const double *VB, const double *dVA, const double *dVB,
                               double dt, double *Vs, double *Vr) {
    double kA[N_ACT], kB[N_ACT], a1[N_ACT], b1[N_ACT], a2[N_ACT], b2[N_ACT], a3[N_ACT], b3[N_ACT], a4[N_ACT], b4[N_ACT];
    double s1[N_ACT], r1[N_ACT], s2[N_ACT], r2[N_ACT], s3[N_ACT], r3[N_ACT], s4[N_ACT], r4[N_ACT];
    for (int i = 0; i < N_ACT; i++) {
        kA[i] = h->beta / VA[i]; kB[i] = h->beta / VB[i];
        chamber_rates(h, xv[i], pA[i], pB[i], kA[i], kB[i], dVA[i], dVB[i], &a1[i], &b1[i], &s1[i], &r1[i]);
    }
    for (int i = 0; i < N_ACT; i++)
        chamber_rates(h, xv[i], pA[i] + 0.5 * dt * a1[i], pB[i] + 0.5 * dt * b1[i], kA[i], kB[i], dVA[i], dVB[i],
                      &a2[i], &b2[i], &s2[i], &r2[i]);
    for (int i = 0; i < N_ACT; i++)
        chamber_rates(h, xv[i], pA[i] + 0.5 * dt * a2[i], pB[i] + 0.5 * dt * b2[i], kA[i], kB[i], dVA[i], dVB[i],
                      &a3[i], &b3[i], &s3[i], &r3[i]);
    for (int i = 0; i < N_ACT; i++)
        chamber_rates(h, xv[i], pA[i] + dt * a3[i], pB[i] + dt * b3[i], kA[i], kB[i], dVA[i], dVB[i],
                      &a4[i], &b4[i], &s4[i], &r4[i]);
    for (int i = 0; i < N_ACT; i++) {
        double pa = pA[i] + dt / 6.0 * (a1[i] + 2 * a2[i] + 2 * a3[i] + a4[i]);
        double pb = pB[i] + dt / 6.0 * (b1[i] + 2 * b2[i] + 2 * b3[i] + b4[i]);
        Vs[i] += dt / 6.0 * (s1[i] + 2 * s2[i] + 2 * s3[i] + s4[i]);
        Vr[i] += dt / 6.0 * (r1[i] + 2 * r2[i] + 2 * r3[i] + r4[i]);
        pA[i] = pa < 0 ? 0 : pa;
        pB[i] = pb < 0 ? 0 : pb;
    }
}

static inline double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

#endif
