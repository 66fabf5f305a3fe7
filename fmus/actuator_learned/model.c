/* actuator_learned: a data-driven joint actuator, tau = tau_scale * weights . phi(history).
 *
 * In the style of Hwangbo et al. (Science Robotics 2019, the "actuator net"): the torque is a function of
 * the command's and the joint velocity's recent history only, never of its own past output, so no weight
 * vector can make the model unstable. The features (variables.toml has the list) are taken at H taps
 * (LAGS, in tap periods), the newest being the input of this step; the taps reach back into ring
 * buffers of the inputs of every step. Before the buffers hold that much history, the oldest input stands
 * in for the older taps (the actuator at rest at its first input). hyq_cosim.calibration.learned fits the
 * weights and computes the same prediction in numpy. */
#include "model.h"
#include "vars.h"

#define H 12                     /* taps per input */
#define BUF 64                   /* per_joint of hist_tau_ref / hist_qd in variables.toml */
#define NW (2 * H + 6)           /* size of weights in variables.toml */
/* tap j lies LAGS[j] tap periods before the newest input: dense where the torque loop is fast, sparse
 * further back (hyq_cosim.calibration.learned.LAGS) */
static const int LAGS[H] = {0, 1, 2, 3, 4, 6, 8, 12, 16, 20, 24, 28};

/* the input of joint i, `back` steps before the newest of the n pushed (the oldest if fewer) */
static double tap(const double *hist, int i, long n, long back) {
    if (back > n - 1) back = n - 1;
    return hist[i * BUF + (n - 1 - back) % BUF];
}

/* tau of every joint from the buffers (n > 0) or, in Initialization Mode (n == 0), from the inputs alone */
static void predict(ModelInstance *m, long n, long spacing) {
    for (int i = 0; i < N_ACT; i++) {
        double phi[NW];
        phi[0] = 1.0;
        for (int j = 0; j < H; j++) {
            phi[1 + j] = (n ? tap(hist_tau_ref_, i, n, LAGS[j] * spacing) : tau_ref_[i]) / tau_scale_;
            phi[1 + H + j] = (n ? tap(hist_qd_, i, n, LAGS[j] * spacing) : qd_[i]) / qd_scale_;
        }
        double r0 = phi[1], v0 = phi[1 + H], qd0 = v0 * qd_scale_;
        phi[1 + 2 * H] = v0 * fabs(v0);
        phi[2 + 2 * H] = tanh(qd0 / eps_v_);
        phi[3 + 2 * H] = r0 * fabs(v0);
        phi[4 + 2 * H] = r0 * fabs(r0);
        phi[5 + 2 * H] = r0 * v0;
        double s = 0.0;
        for (int k = 0; k < NW; k++) s += weights_[k] * phi[k];
        tau_[i] = tau_scale_ * s;
    }
}

int model_initialize(ModelInstance *m) {
    if (!(tau_scale_ > 0 && qd_scale_ > 0 && eps_v_ > 0 && tap_period_ > 0)) {
        model_error(m, "actuator_learned: tau_scale, qd_scale, eps_v and tap_period must be > 0");
        return 1;
    }
    steps_ = 0;
    step_size_ = 0;
    for (int k = 0; k < BUF * N_ACT; k++) hist_tau_ref_[k] = hist_qd_[k] = 0;
    predict(m, 0, 1);
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    if (step_size_ == 0) step_size_ = h;
    else if (fabs(h - step_size_) > 1e-9 * step_size_) {
        model_error(m, "actuator_learned: communication step %g s differs from the first one, %g s: the history "
                    "taps count steps, so every step must be the same", h, step_size_);
        return 1;
    }
    double ratio = tap_period_ / h;
    long spacing = lround(ratio);
    if (spacing < 1 || fabs(ratio - spacing) > 1e-6 * ratio || LAGS[H - 1] * spacing + 1 > BUF) {
        model_error(m, "actuator_learned: tap_period = %g s must be an integer multiple of the step %g s, at "
                    "most %d steps (the ring buffers hold %d)", tap_period_, h, (BUF - 1) / LAGS[H - 1], BUF);
        return 1;
    }
    long n = (long)steps_;
    for (int i = 0; i < N_ACT; i++) {
        hist_tau_ref_[i * BUF + n % BUF] = tau_ref_[i];
        hist_qd_[i * BUF + n % BUF] = qd_[i];
    }
    steps_ = (double)(n + 1);
    predict(m, n + 1, spacing);
    return 0;
}
