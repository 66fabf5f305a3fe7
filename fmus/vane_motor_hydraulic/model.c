/* vane_motor_hydraulic: rotary vane motor (HAA) fed by a critically centred 4-way valve (hydraulics.h).
 * Chambers VA = VA0 + D (theta - theta_min), VB = VB0 + D (theta_max - theta); internal leakage; torque
 * tau = D (pA - pB) - b theta_dot - Tc tanh(theta_dot / w_c) + end stops. Same integration as the cylinder. */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

static double torque(ModelInstance *m, int i) {
    double th = theta_[i], w = theta_dot_[i];
    double T = D_ * (p_A_[i] - p_B_[i]) - b_visc_ * w - T_coulomb_ * tanh(w / w_coulomb_);
    if (th < theta_min_) T += -k_stop_ * (th - theta_min_) - (w < 0 ? d_stop_ * w : 0);
    if (th > theta_max_) T += -k_stop_ * (th - theta_max_) - (w > 0 ? d_stop_ * w : 0);
    return T;
}

int model_initialize(ModelInstance *m) {
    if (!(D_ > 0 && theta_max_ > theta_min_ && V_A0_ > 0 && V_B0_ > 0 && beta_ > 0 && Q_rated_ > 0 &&
          dp_rated_ > 0 && dp_lam_ > 0 && dt_sub_ > 0 && w_coulomb_ > 0)) {
        model_error(m, "vane_motor_hydraulic: D, dead volumes, beta, rated flow and pressure drop, dp_lam, "
                       "w_coulomb, dt_sub must be > 0 and theta_max > theta_min");
        return 1;
    }
    for (int i = 0; i < N_ACT; i++) {
        p_A_[i] = p_A_init_;
        p_B_[i] = p_B_init_;
        tau_[i] = torque(m, i);
        Q_s_[i] = Q_r_[i] = 0;
    }
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    Hydraulics hy = {Q_rated_ / sqrt(dp_rated_), dp_lam_, p_s_, p_t_, beta_, leakage_, sqrt(dp_lam_), p_relief_, k_relief_};
    long ns;
    if (model_substeps(m, h, dt_sub_, &ns)) return 1;
    double dt = h / ns;
    /* all actuators substep by substep together, as in the cylinder */
    double pA[N_ACT], pB[N_ACT], qs[N_ACT], qr[N_ACT], VA[N_ACT], VB[N_ACT], dVA[N_ACT], dVB[N_ACT];
    for (int i = 0; i < N_ACT; i++) {
        pA[i] = p_A_[i]; pB[i] = p_B_[i]; qs[i] = qr[i] = 0;
        dVA[i] = D_ * theta_dot_[i]; dVB[i] = -D_ * theta_dot_[i];
    }
    for (long k = 0; k < ns; k++) {
        for (int i = 0; i < N_ACT; i++) {
            double th = clampd(theta_[i] + theta_dot_[i] * (k + 0.5) * dt, theta_min_, theta_max_);
            VA[i] = V_A0_ + D_ * (th - theta_min_); VB[i] = V_B0_ + D_ * (theta_max_ - th);
        }
        chamber_rk4(&hy, xv_, pA, pB, VA, VB, dVA, dVB, dt, qs, qr);
    }
    for (int i = 0; i < N_ACT; i++) {
        if (!(isfinite(pA[i]) && isfinite(pB[i]))) {
            model_error(m, "vane_motor_hydraulic %s: pressure of actuator %d is not finite at t = %g s", m->name, i, t);
            return 1;
        }
        p_A_[i] = pA[i];
        p_B_[i] = pB[i];
        Q_s_[i] = qs[i] / h;
        Q_r_[i] = qr[i] / h;
        tau_[i] = torque(m, i);
    }
    return 0;
}
