/* Checks the C path's quick test js_top_is_clear (tests/test_native.py).
 *
 * Includes the generated source, so that its static functions are visible.
 * Reads records (records.h) from stdin and writes, per record and side (upper, then the
 * mirrored lower), one line "clear r_top r_edge":
 *   clear:  1 if js_top_is_clear accepts the side's top setpoint;
 *   r_top:  the residual (certificates.residual) of that top;
 *   r_edge: the residual of the top at the edge of the clear region along the
 *           ray from rest at the middle of the position limits to the state
 *           (the largest scale found by bisection that is still clear; NAN if
 *           even the middle at rest is not clear), where the bound is tightest.
 */
#include <stdio.h>

#include "jaxsafe.c"
#include "records.h"

#define EDGE_BISECTIONS 60

static int side_clear(const jaxsafe_side *s, double dt, double pos, double vel, double acc,
                      double *r_top) {
    double top = js_min(acc + s->j_up, s->a_max);
    double parts[4];
    *r_top = js_residual_parts(s, dt, pos, vel, acc, top, parts);
    return js_top_is_clear(s, dt, pos, vel, acc, top);
}

/* The state at scale k of the ray from (mid, 0, 0) to (pos, vel, acc). */
static double edge_residual(const jaxsafe_side *s, double dt, double mid, double pos, double vel,
                            double acc) {
    double r;
    if (!side_clear(s, dt, mid, 0.0, 0.0, &r)) return NAN;
    if (side_clear(s, dt, pos, vel, acc, &r)) return r; /* the whole ray is clear */
    double lo = 0.0, hi = 1.0;
    for (int k = 0; k < EDGE_BISECTIONS; ++k) {
        double m = 0.5 * (lo + hi);
        if (side_clear(s, dt, mid + m * (pos - mid), m * vel, m * acc, &r)) {
            lo = m;
        } else {
            hi = m;
        }
    }
    side_clear(s, dt, mid + lo * (pos - mid), lo * vel, lo * acc, &r);
    return r;
}

int main(void) {
    check_record r;
    while (next_record(&r)) {
        const jaxsafe_limits lim = r.lim;
        const jaxsafe_prepared p = r.prep;
        double dt = r.dt, pos = r.pos, vel = r.vel, acc = r.acc;
        double mid = isfinite(lim.pos_min + lim.pos_max) ? 0.5 * (lim.pos_min + lim.pos_max) : pos;
        const jaxsafe_side *sides[2] = {&p.upper, &p.lower};
        for (int k = 0; k < 2; ++k) {
            double sg = k == 0 ? 1.0 : -1.0, r_top;
            int clear = side_clear(sides[k], dt, sg * pos, sg * vel, sg * acc, &r_top);
            double r_edge = edge_residual(sides[k], dt, sg * mid, sg * pos, sg * vel, sg * acc);
            printf("%d %.17g %.17g\n", clear, r_top, r_edge);
        }
    }
    return 0;
}
