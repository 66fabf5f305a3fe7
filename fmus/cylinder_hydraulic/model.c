/* cylinder_hydraulic: double-acting cylinder fed by a critically centred 4-way valve (hydraulics.h).
 * Chambers VA = VA0 + AA x, VB = VB0 + AB (stroke - x); internal leakage; force
 * F = pA AA - pB AB - b xdot - Fc tanh(xdot / v_c) + end stops. The piston motion (x, xdot) is an input,
 * moved linearly over the step; pressures integrate with RK4 substeps of at most dt_sub. Q_s and Q_r are
 * the step's mean supply and return flows, so p_s Q_s - p_t Q_r is the mean hydraulic power drawn. */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

static Hydraulics params(ModelInstance *m) {
    Hydraulics h = {Q_rated_ / sqrt(dp_rated_), dp_lam_, p_s_, p_t_, beta_, leakage_, sqrt(dp_lam_), p_relief_, k_relief_};
    return h;
}

static double force(ModelInstance *m, int i) {
    double x = x_[i], v = xdot_[i];
    double F = p_A_[i] * A_A_ - p_B_[i] * A_B_ - b_visc_ * v - F_coulomb_ * tanh(v / v_coulomb_);
    if (x < 0) F += -k_stop_ * x - (v < 0 ? d_stop_ * v : 0);
    if (x > stroke_) F += -k_stop_ * (x - stroke_) - (v > 0 ? d_stop_ * v : 0);
    return F;
}

int model_initialize(ModelInstance *m) {
    if (!(A_A_ > 0 && A_B_ > 0 && stroke_ > 0 && V_A0_ > 0 && V_B0_ > 0 && beta_ > 0 && Q_rated_ > 0 &&
          dp_rated_ > 0 && dp_lam_ > 0 && dt_sub_ > 0 && v_coulomb_ > 0)) {
        model_error(m, "cylinder_hydraulic: areas, stroke, dead volumes, beta, rated flow and pressure drop, "
                       "dp_lam, v_coulomb and dt_sub must be > 0");
        return 1;
    }
    for (int i = 0; i < N_ACT; i++) {
        p_A_[i] = p_A_init_;
        p_B_[i] = p_B_init_;
        F_[i] = force(m, i);
        Q_s_[i] = Q_r_[i] = 0;
    }
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    Hydraulics hy = params(m);
    long ns;
    if (model_substeps(m, h, dt_sub_, &ns)) return 1;
    double dt = h / ns;
    /* all actuators advance substep by substep together (chamber_rk4); per actuator the same
     * arithmetic as one actuator at a time */
    double pA[N_ACT], pB[N_ACT], qs[N_ACT], qr[N_ACT], VA[N_ACT], VB[N_ACT], dVA[N_ACT], dVB[N_ACT];
    for (int i = 0; i < N_ACT; i++) {
        pA[i] = p_A_[i]; pB[i] = p_B_[i]; qs[i] = qr[i] = 0;
        dVA[i] = A_A_ * xdot_[i]; dVB[i] = -A_B_ * xdot_[i];
    }
    for (long k = 0; k < ns; k++) {
        for (int i = 0; i < N_ACT; i++) {
            double x = x_[i] + xdot_[i] * (k + 0.5) * dt; /* mid-substep position */
            VA[i] = V_A0_ + A_A_ * clampd(x, 0, stroke_); VB[i] = V_B0_ + A_B_ * (stroke_ - clampd(x, 0, stroke_));
        }
        chamber_rk4(&hy, xv_, pA, pB, VA, VB, dVA, dVB, dt, qs, qr);
    }
    for (int i = 0; i < N_ACT; i++) {
        if (!(isfinite(pA[i]) && isfinite(pB[i]))) {
            model_error(m, "cylinder_hydraulic %s: pressure of actuator %d is not finite at t = %g s", m->name, i, t);
            return 1;
        }
        p_A_[i] = pA[i];
        p_B_[i] = pB[i];
        Q_s_[i] = qs[i] / h;
        Q_r_[i] = qr[i] / h;
        F_[i] = force(m, i);
    }
    return 0;
}
