/* servovalve_second_order: xv'' = wn^2 (sat(u_scale u) - xv) - 2 zeta wn xv', with the spool velocity
 * limited to v_max and the position to [-1, 1] (hard stops), RK4 over fixed substeps of at most dt_sub. */
#include "model.h"
#include "vars.h"
#include "hydraulics.h"

int model_initialize(ModelInstance *m) {
    if (!(omega_n_ > 0 && zeta_ > 0 && v_max_ > 0 && dt_sub_ > 0)) {
        model_error(m, "servovalve_second_order: omega_n, zeta, v_max and dt_sub must be > 0");
        return 1;
    }
    for (int i = 0; i < N_ACT; i++) xv_[i] = vs_[i] = 0.0;   /* the spool starts centred and at rest */
    return 0;
}

static inline double accel(double x, double v, double r, double wn, double z) {
    return wn * wn * (r - x) - 2.0 * z * wn * v;
}

int model_do_step(ModelInstance *m, double t, double h) {
    (void)t;
    long ns;
    if (model_substeps(m, h, dt_sub_, &ns)) return 1;
    double dt = h / ns, wn = omega_n_, z = zeta_, vm = v_max_;
    for (int i = 0; i < N_ACT; i++) {
        double r = clampd(u_scale_ * u_[i], -1.0, 1.0), x = xv_[i], v = vs_[i];
        for (long k = 0; k < ns; k++) {
            double k1x = v, k1v = accel(x, v, r, wn, z);
            double k2x = v + 0.5 * dt * k1v, k2v = accel(x + 0.5 * dt * k1x, k2x, r, wn, z);
            double k3x = v + 0.5 * dt * k2v, k3v = accel(x + 0.5 * dt * k2x, k3x, r, wn, z);
            double k4x = v + dt * k3v, k4v = accel(x + dt * k3x, k4x, r, wn, z);
            x += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x);
            v += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v);
            v = clampd(v, -vm, vm);
            if (x > 1.0) { x = 1.0; if (v > 0) v = 0; }
            if (x < -1.0) { x = -1.0; if (v < 0) v = 0; }
        }
        xv_[i] = x;
        vs_[i] = v;
    }
    return 0;
}
