/* servovalve_first_order: tau dxv/dt = sat(u_scale u) - xv, solved exactly for a command held over the step. */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

int model_initialize(ModelInstance *m) {
    if (!(tau_ > 0)) { model_error(m, "servovalve_first_order: tau = %g must be > 0 s", tau_); return 1; }
    for (int i = 0; i < N_ACT; i++) xv_[i] = 0.0;   /* the spool starts centred */
    return 0;
}

int model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    double a = 1.0 - exp(-h / tau_);
    for (int i = 0; i < N_ACT; i++) xv_[i] += a * (clampd(u_scale_ * u_[i], -1.0, 1.0) - xv_[i]);
    return 0;
}
