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

/* One RK4 step of the chamber pressures with the actuator motion (V, dV) held over the step;
 * pressures cannot fall below zero (cavitation). Adds the step's supply and return volumes
 * (RK4-weighted flows times dt) to *Vs and *Vr. */
static inline void chamber_rk4(const Hydraulics *h, double xv, double *pA, double *pB, double VA, double VB,
                               double dVA, double dVB, double dt, double *Vs, double *Vr) {
    double a1, b1, a2, b2, a3, b3, a4, b4, s1, r1, s2, r2, s3, r3, s4, r4;
    double kA = h->beta / VA, kB = h->beta / VB;
    chamber_rates(h, xv, *pA, *pB, kA, kB, dVA, dVB, &a1, &b1, &s1, &r1);
    chamber_rates(h, xv, *pA + 0.5 * dt * a1, *pB + 0.5 * dt * b1, kA, kB, dVA, dVB, &a2, &b2, &s2, &r2);
    chamber_rates(h, xv, *pA + 0.5 * dt * a2, *pB + 0.5 * dt * b2, kA, kB, dVA, dVB, &a3, &b3, &s3, &r3);
    chamber_rates(h, xv, *pA + dt * a3, *pB + dt * b3, kA, kB, dVA, dVB, &a4, &b4, &s4, &r4);
    *pA += dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4);
    *pB += dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4);
    *Vs += dt / 6.0 * (s1 + 2 * s2 + 2 * s3 + s4);
    *Vr += dt / 6.0 * (r1 + 2 * r2 + 2 * r3 + r4);
    if (*pA < 0) *pA = 0;
    if (*pB < 0) *pB = 0;
}

static inline double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

#endif
