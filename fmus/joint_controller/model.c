/* joint_controller: the firmware of an actuator board, run once per communication step (1 kHz).
 * Impedance law  tau_ref = sat(tau_ff + kp (q_d* - q) + kd (qd_d - qd), tau_max), where q_d* is the last
 * setpoint held, or extrapolated with its desired velocity since it arrived (extrapolate = 1).
 * Hydraulic force loop in the style of Boaventura et al. (ICRA 2012): F_ref = tau_ref / lever (lever = dc/dq
 * of the linkage, 1 for a vane motor whose "areas" are its displacement), F = pA AA - pB AB from the
 * chamber pressures, u = sat(kp_f e + ki_f int(e) + k_vc u_vc) with the load-velocity compensation
 * u_vc = A v / (Kv sqrt(p_s - p_fill)), the spool opening that lets the piston velocity v through. */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

int model_initialize(ModelInstance *m) {
    if (!(tau_max_ > 0 && A_A_ > 0 && A_B_ > 0 && Q_rated_ > 0 && dp_rated_ > 0)) {
        model_error(m, "joint_controller: tau_max, areas, rated flow and pressure drop must be > 0");
        return 1;
    }
    for (int i = 0; i < N_ACT; i++) {
        q_d_last_[i] = q_d_[i];
        t_update_[i] = m->time;
        integral_[i] = 0;
        tau_ref_[i] = F_ref_[i] = u_[i] = 0;
    }
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    double Kv = Q_rated_ / sqrt(dp_rated_);
    for (int i = 0; i < N_ACT; i++) {
        if (q_d_[i] != q_d_last_[i]) { q_d_last_[i] = q_d_[i]; t_update_[i] = t; }
        double qd_star = q_d_[i] + (extrapolate_ > 0.5 ? qd_d_[i] * (t - t_update_[i]) : 0.0);
        double tau = clampd(tau_ff_[i] + kp_[i] * (qd_star - q_[i]) + kd_[i] * (qd_d_[i] - qd_[i]), -tau_max_, tau_max_);
        double lever = lever_[i];
        if (fabs(lever) < 1e-4) {
            model_error(m, "joint_controller %s: lever of joint %d is %g m/rad (|lever| must be >= 1e-4)", m->name, i, lever);
            return 1;
        }
        double F_ref = tau / lever, F = p_A_[i] * A_A_ - p_B_[i] * A_B_, e = F_ref - F;
        double v = lever * qd_[i], u_vc;
        if (v >= 0) u_vc = A_A_ * v / (Kv * sqrt(fmax(p_s_ - p_A_[i], 1e5)));
        else u_vc = A_B_ * v / (Kv * sqrt(fmax(p_s_ - p_B_[i], 1e5)));
        double u_unsat = kp_f_ * e + ki_f_ * integral_[i] + k_vc_ * u_vc;
        double u = clampd(u_unsat, -1.0, 1.0);
        if (u == u_unsat) integral_[i] += e * h; /* anti-windup: integrate only while not saturated */
        tau_ref_[i] = tau;
        F_ref_[i] = F_ref;
        u_[i] = u;
    }
    return 0;
}
