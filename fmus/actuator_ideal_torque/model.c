/* actuator_ideal_torque: tau = sat(tau_ref), optionally through a first-order lag (exact for a held input). */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

int model_initialize(ModelInstance *m) {
    if (!(tau_max_ > 0 && lag_ >= 0)) { model_error(m, "actuator_ideal_torque: tau_max > 0 and lag >= 0 required"); return 1; }
    for (int i = 0; i < N_ACT; i++) tau_[i] = lag_ > 0 ? 0.0 : clampd(tau_ref_[i], -tau_max_, tau_max_);
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    double a = lag_ > 0 ? 1.0 - exp(-h / lag_) : 1.0;
    for (int i = 0; i < N_ACT; i++) tau_[i] += a * (clampd(tau_ref_[i], -tau_max_, tau_max_) - tau_[i]);
    return 0;
}
