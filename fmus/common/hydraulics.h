/* hydraulics.h: the physics shared by the cylinder and the vane motor (Merritt, Hydraulic Control Systems).
 * A critically centred 4-way valve with turbulent orifices feeds two chambers:
 *   Q = Kv xv g(dp),  g(dp) = dp / (dp^2 + dp_lam^2)^(1/4)  (~ sign(dp) sqrt|dp|; laminar near dp = 0)
 *   dpA/dt = beta / VA (QA - dVA/dt - Qleak),  dpB/dt = beta / VB (QB - dVB/dt + Qleak)
 */
#ifndef HYQ_HYDRAULICS_H
#define HYQ_HYDRAULICS_H
#include <math.h>

typedef struct {
    double Kv, dp_lam, ps, pt, beta, leak;
} Hydraulics;

static inline double orifice(double dp, double dp_lam) {
    return dp / sqrt(sqrt(dp * dp + dp_lam * dp_lam));
}

/* Flows for spool position xv (normalised, -1..1) and chamber pressures. QA, QB: into the chambers;
 * Qs: out of the supply; Qr: into the tank. */
static inline void valve_flows(const Hydraulics *h, double xv, double pA, double pB,
                               double *QA, double *QB, double *Qs, double *Qr) {
    double xp = xv > 0 ? xv : 0, xn = xv < 0 ? -xv : 0;
    double sA = h->Kv * xp * orifice(h->ps - pA, h->dp_lam), tA = h->Kv * xn * orifice(pA - h->pt, h->dp_lam);
    double sB = h->Kv * xn * orifice(h->ps - pB, h->dp_lam), tB = h->Kv * xp * orifice(pB - h->pt, h->dp_lam);
    *QA = sA - tA;
    *QB = sB - tB;
    *Qs = sA + sB;
    *Qr = tA + tB;
}

/* Pressure derivatives for chamber volumes VA, VB and volume rates dVA, dVB. */
static inline void chamber_rates(const Hydraulics *h, double xv, double pA, double pB, double VA, double VB,
                                 double dVA, double dVB, double *dpA, double *dpB) {
    double QA, QB, Qs, Qr;
    valve_flows(h, xv, pA, pB, &QA, &QB, &Qs, &Qr);
    double Ql = h->leak * (pA - pB);
    *dpA = h->beta / VA * (QA - dVA - Ql);
    *dpB = h->beta / VB * (QB - dVB + Ql);
}

/* One RK4 step of the chamber pressures with the actuator motion (V, dV) held over the step;
 * pressures cannot fall below zero (cavitation). */
static inline void chamber_rk4(const Hydraulics *h, double xv, double *pA, double *pB, double VA, double VB,
                               double dVA, double dVB, double dt) {
    double a1, b1, a2, b2, a3, b3, a4, b4;
    chamber_rates(h, xv, *pA, *pB, VA, VB, dVA, dVB, &a1, &b1);
    chamber_rates(h, xv, *pA + 0.5 * dt * a1, *pB + 0.5 * dt * b1, VA, VB, dVA, dVB, &a2, &b2);
    chamber_rates(h, xv, *pA + 0.5 * dt * a2, *pB + 0.5 * dt * b2, VA, VB, dVA, dVB, &a3, &b3);
    chamber_rates(h, xv, *pA + dt * a3, *pB + dt * b3, VA, VB, dVA, dVB, &a4, &b4);
    *pA += dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4);
    *pB += dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4);
    if (*pA < 0) *pA = 0;
    if (*pB < 0) *pB = 0;
}

static inline double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

#endif
