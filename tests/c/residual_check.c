/* Checks that the C path's lazy residual (js_residual) equals the residual
 * evaluated in full, as ranges._residual writes it (tests/test_native.py).
 *
 * Includes the generated source, so that its static functions are visible.
 * Reads records (records.h) from stdin. For each record and side (upper, then the mirrored
 * lower) it evaluates both residuals at GRID setpoints evenly spaced over the
 * side's jerk-feasible [bottom, top], and writes one line
 * "evaluations mismatches bound_skips return_skips": how many setpoints, how
 * many gave a different double, and how many took each of js_residual's two
 * shortcuts.
 */
#include <stdio.h>
#include <string.h>

#include "jaxsafe.c"
#include "records.h"

#define GRID 33

/* ranges._residual, every term evaluated. */
static double residual_full(const jaxsafe_side *s, double dt, double pos, double vel, double acc,
                            double x) {
    double ext_pos_max, ext_vel_max, pos1, vel1;
    js_interval_max(pos, vel, acc, x, dt, &ext_pos_max, &ext_vel_max, &pos1, &vel1);
    double v_peak = js_max(ext_vel_max, js_velocity_certificate_peak(s, dt, pos1, vel1, x));
    double r_vel = (v_peak - s->v_lim) / s->v_scale;
    double r_pos = -1.0;
    if (s->p_finite != 0.0) {
        double p_cert = js_min(js_position_certificate_peak(s, dt, pos1, vel1, x),
                               js_return_certificate_peak(s, dt, pos1, vel1, x));
        r_pos = (js_max(ext_pos_max, p_cert) - s->p_lim) / s->p_scale;
    }
    return js_max(r_vel, r_pos);
}

/* Which shortcut js_residual takes at x: 1 the bound, 2 the return certificate
 * skipped, 0 none (the same tests, in the same order). */
static int shortcut(const jaxsafe_side *s, double dt, double pos, double vel, double acc,
                    double x) {
    if (s->p_finite == 0.0) return 0;
    double ext_pos_max, ext_vel_max, pos1, vel1;
    js_interval_max(pos, vel, acc, x, dt, &ext_pos_max, &ext_vel_max, &pos1, &vel1);
    double v_peak = js_max(ext_vel_max, js_velocity_certificate_peak(s, dt, pos1, vel1, x));
    double r_vel = (v_peak - s->v_lim) / s->v_scale;
    double b = s->brake;
    if (b > 0 && x >= -b) {
        double p_bound = js_position_peak_bound(s, dt, pos1, v_peak, x);
        if ((js_max(ext_pos_max, p_bound) - s->p_lim) / s->p_scale + JS_CLEAR_MARGIN <= r_vel) {
            return 1;
        }
    }
    double p_pos = js_position_certificate_peak(s, dt, pos1, vel1, x);
    return (js_max(ext_pos_max, p_pos) - s->p_lim) / s->p_scale <= r_vel ? 2 : 0;
}

int main(void) {
    check_record r;
    while (next_record(&r)) {
        const jaxsafe_prepared p = r.prep;
        double dt = r.dt, pos = r.pos, vel = r.vel, acc = r.acc;
        const jaxsafe_side *sides[2] = {&p.upper, &p.lower};
        for (int k = 0; k < 2; ++k) {
            const jaxsafe_side *s = sides[k];
            double sg = k == 0 ? 1.0 : -1.0, ps = sg * pos, vs = sg * vel, as = sg * acc;
            double top = js_min(as + s->j_up, s->a_max);
            double bottom = js_min(js_max(as - s->j_dn, s->a_min), top);
            int mismatches = 0, skips[3] = {0, 0, 0};
            for (int g = 0; g < GRID; ++g) {
                double x = bottom + (top - bottom) * g / (GRID - 1.0);
                double lazy = js_residual(s, dt, ps, vs, as, x);
                double full = residual_full(s, dt, ps, vs, as, x);
                /* memcmp: the same double, infinities included. */
                if (memcmp(&lazy, &full, sizeof(double)) != 0) ++mismatches;
                ++skips[shortcut(s, dt, ps, vs, as, x)];
            }
            printf("%d %d %d %d\n", GRID, mismatches, skips[1], skips[2]);
        }
    }
    return 0;
}
