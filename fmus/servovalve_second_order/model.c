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
    /* all spools substep by substep together: per spool the same arithmetic as one at a time, but the
     * independent chains interleave (the CPU overlaps them) */
    double r[N_ACT], x[N_ACT], v[N_ACT];
    for (int i = 0; i < N_ACT; i++) { r[i] = clampd(u_scale_ * u_[i], -1.0, 1.0); x[i] = xv_[i]; v[i] = vs_[i]; }
    for (long k = 0; k < ns; k++) {
        for (int i = 0; i < N_ACT; i++) {
            double xi = x[i], vi = v[i], ri = r[i];
            double k1x = vi, k1v = accel(xi, vi, ri, wn, z);
            double k2x = vi + 0.5 * dt * k1v, k2v = accel(xi + 0.5 * dt * k1x, k2x, ri, wn, z);
            double k3x = vi + 0.5 * dt * k2v, k3v = accel(xi + 0.5 * dt * k2x, k3x, ri, wn, z);
            double k4x = vi + dt * k3v, k4v = accel(xi + dt * k3x, k4x, ri, wn, z);
            xi += dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x);
            vi += dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v);
            vi = clampd(vi, -vm, vm);
            if (xi > 1.0) { xi = 1.0; if (vi > 0) vi = 0; }
            if (xi < -1.0) { xi = -1.0; if (vi < 0) vi = 0; }
            x[i] = xi; v[i] = vi;
        }
    }
    for (int i = 0; i < N_ACT; i++) { xv_[i] = x[i]; vs_[i] = v[i]; }
    return 0;
}
