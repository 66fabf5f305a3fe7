/* servovalve_ideal: the spool follows the command at once, xv = sat(u_scale * u). */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

static void update(ModelInstance *m) {
    for (int i = 0; i < N_ACT; i++) xv_[i] = clampd(u_scale_ * u_[i], -1.0, 1.0);
}

int model_initialize(ModelInstance *m) { update(m); return 0; }

int model_do_step(ModelInstance *m, double t, double h) { (void)t; (void)h; update(m); return 0; }
