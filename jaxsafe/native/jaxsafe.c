/* GENERATED FILE by `python -m codegen`: do not edit by hand.
 *
 * The expression functions (jsg_*) are printed by codegen/emit_c.py from the
 * SymPy derivation in codegen/derive.py; the case logic is the hand-written
 * port of jaxsafe/{certificates,search,ranges}.py in codegen/native_template.c; the
 * solver constants come from jaxsafe/{search,certificates,tolerances}.py.
 * Change those and re-run codegen.
 */
#include "jaxsafe.h"

#include <float.h>
#include <math.h>

/* Solver constants of jaxsafe/{search,certificates,tolerances}.py (float64),
 * see the comments there. */
#define JS_SOLVER_ITERATIONS 10
#define JS_AB_MIN_DIVISOR 1.4916681462400413e-154
#define JS_BRAKE_SCALE_ITERATIONS 40
#define JS_FEASIBILITY_TOL 1.4210854715202004e-14
#define JS_SEARCH_MARGIN 0.25
#define JS_CLOSED_FORM_RTOL 1e-13
#define JS_CLOSED_FORM_ULPS 4.0
#define JS_RESIDUAL_RESOLUTION 2.220446049250313e-16

/* ------------------------------------------------------------------------
 * Generated closed-form pieces (codegen/derive.py PROFILES, printed by
 * codegen/emit_c.py with the same common-subexpression elimination as the
 * JAX module, so every operation happens in the same order).
 * ------------------------------------------------------------------------ */
/* Position, velocity, acceleration at fraction s of an interval a0 -> a1. */
static inline void jsg_interval_state(double p0, double v0, double a0, double a1, double dt, double s, double *out_pos, double *out_vel, double *out_acc) {
    const double _t0 = (dt*dt);
    const double _t1 = _t0*a0;
    const double _t2 = (1.0/2.0)*(s*s);
    const double _t3 = (1.0/6.0)*(s*(s*s));
    const double _t4 = a0*s;
    const double _t5 = _t2*dt;
    *out_pos = _t0*_t3*a1 + _t1*_t2 - _t1*_t3 + dt*s*v0 + p0;
    *out_vel = _t4*dt - _t5*a0 + _t5*a1 + v0;
    *out_acc = -_t4 + a0 + a1*s;
}

/* Position and velocity at the end of an interval a0 -> a1 (the step map). */
static inline void jsg_interval_end(double p0, double v0, double a0, double a1, double dt, double *out_pos, double *out_vel) {
    const double _t0 = (dt*dt);
    const double _t1 = (1.0/2.0)*dt;
    *out_pos = (1.0/3.0)*_t0*a0 + (1.0/6.0)*_t0*a1 + dt*v0 + p0;
    *out_vel = _t1*a0 + _t1*a1 + v0;
}

/* Coefficients (c2, c1, c0) of the velocity v(s) = c2 s^2 + c1 s + c0. */
static inline void jsg_interval_velocity_coeffs(double v0, double a0, double a1, double dt, double *out_c2, double *out_c1, double *out_c0) {
    *out_c2 = (1.0/2.0)*dt*(-a0 + a1);
    *out_c1 = a0*dt;
    *out_c0 = v0;
}

/* Velocity where the acceleration crosses zero inside an interval (a0 != a1). */
static inline double jsg_interval_velocity_extremum(double v0, double a0, double a1, double dt) {
    return (1.0/2.0)*(a0*a0)*dt/(a0 - a1) + v0;
}

/* State after time tau of constant jerk from (p0, v0, a0). */
static inline void jsg_ramp_state(double p0, double v0, double a0, double jerk, double tau, double *out_pos, double *out_vel, double *out_acc) {
    const double _t0 = (1.0/2.0)*(tau*tau);
    *out_pos = _t0*a0 + (1.0/6.0)*jerk*(tau*(tau*tau)) + p0 + tau*v0;
    *out_vel = _t0*jerk + a0*tau + v0;
    *out_acc = a0 + jerk*tau;
}

/* Peak position under constant acceleration a0 < 0 from velocity v0 > 0. */
static inline double jsg_hold_peak(double p0, double v0, double a0) {
    return p0 - 1.0/2.0*(v0*v0)/a0;
}

/* Magnitude x of the lowest crossing setpoint -x whose careful return keeps v >= v_lim, for a return of n steps; margin = (v0 + dt a0 / 2 - v_lim) / dt. */
static inline double jsg_rebound_floor(double margin, double step_jerk, double n) {
    return (margin + (1.0/2.0)*n*step_jerk*(n - 1))/n;
}

/* Real-valued number of careful-return steps for the rebound floor (take the ceiling). */
static inline double jsg_rebound_floor_steps_real(double margin, double step_jerk) {
    return (1.0/2.0)*(sqrt(8*margin/step_jerk + 1) - 1);
}

/* Braking magnitude b whose worst rebound (dt * b, then a careful return of n steps) just keeps v >= v_lim (v_lim < 0). */
static inline double jsg_brake_floor(double v_lim, double step_jerk, double dt, double n) {
    const double _t0 = dt*step_jerk;
    return -(-_t0*(n*n) + _t0*n + 2*v_lim)/(dt*(2*n + 1));
}

/* Real-valued number of careful-return steps for the brake floor (take the ceiling). */
static inline double jsg_brake_floor_steps_real(double v_lim, double step_jerk, double dt) {
    return sqrt(1 - 2*v_lim/(dt*step_jerk)) - 1;
}

/* Coefficients (qa, qb, qc) of qa x^2 + qb x + qc <= 0 where the overshooting return from the crossing setpoint -x keeps v >= v_lim, with c = step_jerk - x (the fastest step up); margin = (v0 + dt a0 / 2 - v_lim) / dt, w = (v0 + dt a0 / 2) / dt. */
static inline void jsg_rebound_overshoot_jerk(double margin, double step_jerk, double *out_qa, double *out_qb, double *out_qc) {
    *out_qa = 1;
    *out_qb = step_jerk;
    *out_qc = -2*margin*step_jerk;
}

/* Coefficients (qa, qb, qc) of qa x^2 + qb x + qc <= 0 where the overshooting return from the crossing setpoint -x keeps v >= v_lim, with c = return_cap (min(a_max, j_dn), so one step returns it to 0); margin = (v0 + dt a0 / 2 - v_lim) / dt, w = (v0 + dt a0 / 2) / dt. */
static inline void jsg_rebound_overshoot_cap(double margin, double return_cap, double *out_qa, double *out_qb, double *out_qc) {
    const double _t0 = 2*margin;
    *out_qa = 2;
    *out_qb = -_t0 + return_cap;
    *out_qc = -_t0*return_cap;
}

/* Coefficients (qa, qb, qc) of qa x^2 + qb x + qc <= 0 where the overshooting return from the crossing setpoint -x keeps v >= v_lim, with c = the setpoint whose step back to 0 ends at velocity 0; margin = (v0 + dt a0 / 2 - v_lim) / dt, w = (v0 + dt a0 / 2) / dt. */
static inline void jsg_rebound_overshoot_stop(double margin, double w, double *out_qa, double *out_qb, double *out_qc) {
    *out_qa = 3;
    *out_qb = -4*margin - w;
    *out_qc = 2*margin*w;
}

/* The setpoint c after a0 at velocity v0 whose step back to 0 ends at velocity 0. */
static inline double jsg_overshoot_stop_setpoint(double v0, double a0, double dt) {
    return -1.0/2.0*a0 - v0/dt;
}

/* Coefficients (qa, qb, qc) of qa x1^2 + qb x1 + qc = 0 where the velocity peak reaches v_top, the crossing setpoint is the fixed a_floor < 0 (the acceleration floor): the peak of the crossing interval x1 > 0 -> a_floor. */
static inline void jsg_velocity_root_clamped(double v0, double a0, double dt, double a_floor, double v_top, double *out_qa, double *out_qb, double *out_qc) {
    const double _t0 = a0*dt + 2*v0 - 2*v_top;
    *out_qa = 2*dt;
    *out_qb = _t0 - a_floor*dt;
    *out_qc = -_t0*a_floor;
}

/* Coefficients (qa, qb, qc) of qa x1^2 + qb x1 + qc = 0 where the velocity peak reaches v_top, the crossing setpoint is x1 - step_jerk (the fastest ramp down): the peak of the crossing interval x1 > 0 -> x1 - step_jerk. */
static inline void jsg_velocity_root_ramp(double v0, double a0, double dt, double step_jerk, double v_top, double *out_qa, double *out_qb, double *out_qc) {
    *out_qa = dt;
    *out_qb = dt*step_jerk;
    *out_qc = step_jerk*(a0*dt + 2*v0 - 2*v_top);
}

/* Coefficients (qa, qb, qc) of qa x1^2 + qb x1 + qc = 0 where the velocity peak reaches v_top, the peak inside the interval a0 > 0 -> x1 <= 0 itself. */
static inline void jsg_velocity_root_interval(double v0, double a0, double dt, double v_top, double *out_qa, double *out_qb, double *out_qc) {
    *out_qa = 0;
    *out_qb = 2*(-v0 + v_top);
    *out_qc = a0*(a0*dt + 2*v0 - 2*v_top);
}

/* ------------------------------------------------------------------------
 * Case logic: a step-by-step port of jaxsafe/certificates.py, search.py
 * and ranges.py (hand-written in
 * codegen/native_template.c). Each function names its Python counterpart.
 * jnp.where(c, a, b) becomes c ? a : b; where only one branch's value is
 * used, only that branch is computed (the result is the same).
 * ------------------------------------------------------------------------ */

static inline double js_max(double a, double b) { return a > b ? a : b; }
static inline double js_min(double a, double b) { return a < b ? a : b; }
/* jnp.clip(x, lo, hi) = minimum(hi, maximum(lo, x)) */
static inline double js_clip(double x, double lo, double hi) { return js_min(hi, js_max(lo, x)); }

/* kinematics.safe_sqrt */
static inline double js_safe_sqrt(double x) { return x > 0 ? sqrt(x) : 0.0; }

/* kinematics._velocity_roots followed by the position maximum of
 * kinematics.interval_extrema (the only extremum the solver needs),
 * together with the velocity maximum and the end state (the step map). */
static inline void js_interval_max(double pos, double vel, double acc, double acc_next, double dt,
                                   double *pos_max, double *vel_max, double *pos_end,
                                   double *vel_end) {
    double pos1, vel1;
    jsg_interval_end(pos, vel, acc, acc_next, dt, &pos1, &vel1);
    *pos_end = pos1;
    *vel_end = vel1;
    int cross_down = (acc > 0) && (acc_next < 0);
    double vm = js_max(vel, vel1);
    if (cross_down) {
        vm = js_max(vm, jsg_interval_velocity_extremum(vel, acc, acc_next, dt));
    }
    double c2, c1, c0;
    jsg_interval_velocity_coeffs(vel, acc, acc_next, dt, &c2, &c1, &c0);
    double disc = c1 * c1 - 4.0 * c2 * c0;
    double sign = c1 >= 0 ? 1.0 : -1.0;
    double q = -0.5 * (c1 + sign * js_safe_sqrt(disc));
    int has_root = disc >= 0;
    double r1 = (has_root && c2 != 0) ? q / c2 : 0.0;
    double r2 = (has_root && q != 0) ? c0 / q : 0.0;
    double s1 = js_clip(r1, 0.0, 1.0), s2 = js_clip(r2, 0.0, 1.0);
    double p1, p2, unused_v, unused_a;
    jsg_interval_state(pos, vel, acc, acc_next, dt, s1, &p1, &unused_v, &unused_a);
    jsg_interval_state(pos, vel, acc, acc_next, dt, s2, &p2, &unused_v, &unused_a);
    *pos_max = js_max(js_max(pos, pos1), js_max(p1, p2));
    *vel_max = vm;
}

/* certificates._brake_floor */
static double js_brake_floor(double v_opp, double j_up, double dt, double a_min) {
    double steps = js_max(ceil(jsg_brake_floor_steps_real(v_opp, j_up, dt)), 1.0);
    return js_min(-a_min, jsg_brake_floor(v_opp, j_up, dt, steps));
}

/* certificates._rebound_excursion */
static double js_rebound_excursion(double b, double b_other, double j_up, double dt) {
    double n_b = ceil(b / j_up);
    double drop = b * (n_b - 0.5) - j_up * n_b * (n_b - 1.0) / 2.0;
    double speed = dt * (b + drop);
    double n_o = ceil(b_other / j_up);
    return speed * dt * (1.0 + n_b + n_o) + speed * speed / (2.0 * b_other);
}

/* certificates.REBOUND_RAMP_WEIGHT: the opposite stop's ramp counts half its
 * steps at full speed in the rebound velocity's travel (js_rebound_velocity). */
#define JS_REBOUND_RAMP_WEIGHT 0.5
/* certificates.CROSSING_CHORD_WEIGHT: the crossing interval's travel is at most
 * half the interval at full speed less half of v_c dt (js_rebound_velocity). */
#define JS_CROSSING_CHORD_WEIGHT 0.5

/* certificates._make_side */
static void js_make_side(double p_lim, double p_opp, double v_lim, double v_opp, double a_min,
                         double a_max, double j_dn, double j_up, double brake, double brake_opp,
                         double dt, jaxsafe_side *s) {
    int p_finite = isfinite(p_lim) && isfinite(p_opp);
    double span = p_lim - p_opp;
    s->p_lim = p_finite ? p_lim : 0.0;
    s->p_finite = p_finite ? 1.0 : 0.0;
    s->p_scale = isfinite(span) ? span : 1.0;
    s->v_lim = v_lim;
    s->v_opp = v_opp;
    s->v_scale = v_lim - v_opp;
    s->a_min = a_min;
    s->a_max = a_max;
    s->j_dn = j_dn;
    s->j_up = j_up;
    s->brake = brake;
    s->brake_opp = brake_opp;
    double n_r = ceil(-a_min / j_up), ramp = JS_REBOUND_RAMP_WEIGHT * ceil(brake_opp / j_up);
    s->rebound_lin = dt * (JS_CROSSING_CHORD_WEIGHT + n_r + ramp);
    s->jerk = j_dn / dt;
    s->dt_over_j_dn = dt / j_dn;
}

/* certificates.sides: fits(scale) */
static int js_fits(double scale, double b_up, double b_lo, double j_up, double j_dn, double dt,
                   double span) {
    double e_up = js_rebound_excursion(scale * b_up, scale * b_lo, j_up, dt);
    double e_lo = js_rebound_excursion(scale * b_lo, scale * b_up, j_dn, dt);
    return js_max(e_up, e_lo) <= span;
}

/* JointLimits validation (jaxsafe/limits.py _validate) for one joint. */
static int js_limits_valid(const jaxsafe_limits *f) {
    const double finite[6] = {f->vel_min, f->vel_max, f->acc_min, f->acc_max, f->jerk_min,
                              f->jerk_max};
    for (int k = 0; k < 6; ++k) {
        if (!isfinite(finite[k])) return 0;
    }
    if (isnan(f->pos_min) || isnan(f->pos_max)) return 0;
    if (!(f->pos_min < f->pos_max)) return 0;
    if (f->pos_min == INFINITY || f->pos_max == -INFINITY) return 0;
    if (!(f->vel_min < 0 && f->vel_max > 0)) return 0;
    if (!(f->acc_min < 0 && f->acc_max > 0)) return 0;
    if (!(f->jerk_min < 0 && f->jerk_max > 0)) return 0;
    return 1;
}

/* certificates.sides */
int jaxsafe_prepare(const jaxsafe_limits *f, double dt, jaxsafe_prepared *out) {
    if (!js_limits_valid(f)) return JAXSAFE_EINVAL_LIMITS;
    if (!(isfinite(dt) && dt > 0)) return JAXSAFE_EINVAL_DT;
    double j_dn = -f->jerk_min * dt, j_up = f->jerk_max * dt;
    double b_up = js_brake_floor(f->vel_min, j_up, dt, f->acc_min);
    double b_lo = js_brake_floor(-f->vel_max, j_dn, dt, -f->acc_max);
    double span = f->pos_max - f->pos_min;
    double scale = 1.0;
    if (!js_fits(1.0, b_up, b_lo, j_up, j_dn, dt, span)) {
        double lo = 0.0, hi = 1.0;
        for (int k = 0; k < JS_BRAKE_SCALE_ITERATIONS; ++k) {
            double mid = 0.5 * (lo + hi);
            if (js_fits(mid, b_up, b_lo, j_up, j_dn, dt, span)) lo = mid;
            else hi = mid;
        }
        scale = lo;
    }
    js_make_side(f->pos_max, f->pos_min, f->vel_max, f->vel_min, f->acc_min, f->acc_max, j_dn,
                 j_up, scale * b_up, scale * b_lo, dt, &out->upper);
    js_make_side(-f->pos_min, -f->pos_max, -f->vel_min, -f->vel_max, -f->acc_max, -f->acc_min,
                 j_up, j_dn, scale * b_lo, scale * b_up, dt, &out->lower);
    out->dt = dt;
    return 0;
}

/* certificates._rebound_velocity (the rebound from state (pos, vel) with setpoint acc) */
static inline double js_rebound_velocity(const jaxsafe_side *s, double dt, double pos,
                                         double vel, double acc) {
    if (s->p_finite == 0.0) return s->v_opp;
    double p_c = pos + js_max(acc, 0.0) * js_min(vel, 0.0) * s->dt_over_j_dn; /* hoisted */
    double v_c = vel + 0.5 * dt * js_min(acc, 0.0); /* the line vel + acc t's mean */
    double room = js_max(p_c - (s->p_lim - s->p_scale) + JS_CROSSING_CHORD_WEIGHT * dt * v_c, 0.0);
    double lin = s->rebound_lin;
    double speed = 2.0 * room / (lin + sqrt(lin * lin + 2.0 * room / s->brake_opp));
    return js_max(s->v_opp, -speed);
}

/* certificates._bound_root */
static inline double js_bound_root(double qa, double qb, double qc) {
    double sq = js_safe_sqrt(qb * qb - 4.0 * qa * qc);
    double den = qb + sq;
    return qb < 0 ? (sq - qb) * (0.5 / qa) : -2.0 * qc / (den > 0 ? den : 1.0);
}

/* certificates._return_cap */
static inline double js_return_cap(const jaxsafe_side *s) { return js_min(s->a_max, s->j_dn); }

/* certificates._overshoot_floor */
static inline double js_overshoot_floor(const jaxsafe_side *s, double dt, double v_floor,
                                        double margin) {
    if (!(margin <= s->j_up)) return 0.0;
    double w = margin + v_floor / dt;
    double qa, qb, qc;
    jsg_rebound_overshoot_jerk(margin, s->j_up, &qa, &qb, &qc);
    double x_j = js_bound_root(qa, qb, qc);
    jsg_rebound_overshoot_cap(margin, js_return_cap(s), &qa, &qb, &qc);
    double x_k = js_bound_root(qa, qb, qc);
    jsg_rebound_overshoot_stop(margin, w, &qa, &qb, &qc);
    double x_s = js_bound_root(qa, qb, qc);
    return -js_min(js_min(x_j, x_k), x_s);
}

/* certificates._overshoot_step */
static inline double js_overshoot_step(const jaxsafe_side *s, double dt, double vel, double acc) {
    double up = acc + s->j_up;
    if (up < 0) return up;
    if (!(acc < 0)) return 0.0;
    double c = js_min(js_min(up, js_return_cap(s)), jsg_overshoot_stop_setpoint(vel, acc, dt));
    return js_max(c, 0.0);
}

/* certificates._rebound_floor. With overshoot, the floor only matters where
 * it is above `above` (js_crossing_setpoint takes max(above, floor), above =
 * max(ramp, a_min)); the overshooting floor is at most the careful one, so
 * where the careful floor is not above it, neither is the overshooting one,
 * and it is not computed (the result is the same). */
static inline double js_rebound_floor(const jaxsafe_side *s, double dt, double vel, double acc,
                                      double v_floor, int overshoot, double above) {
    double margin = js_max((vel + dt * acc / 2.0 - v_floor) / dt, 0.0);
    double steps = js_max(ceil(jsg_rebound_floor_steps_real(margin, s->j_up)), 1.0);
    double careful = -jsg_rebound_floor(margin, s->j_up, steps);
    if (!overshoot || !(careful > above)) return careful;
    return js_min(careful, js_overshoot_floor(s, dt, v_floor, margin));
}

/* certificates._crossing_setpoint */
static inline double js_crossing_setpoint(const jaxsafe_side *s, double ramp, double floor_) {
    return js_min(js_max(js_max(ramp, s->a_min), floor_), 0.0);
}

/* certificates._brake_step */
static inline double js_brake_step(const jaxsafe_side *s, double acc) {
    double b = s->brake;
    return acc >= -b ? js_max(acc - s->j_dn, -b) : js_min(-b, acc + s->j_up);
}

/* certificates._velocity_certificate_peak */
static inline double js_velocity_certificate_peak(const jaxsafe_side *s, double dt, double pos1,
                                                  double vel1, double x, int overshoot) {
    if (!(x > 0)) return vel1;
    double m = js_max(ceil(x / s->j_dn), 1.0);
    double a_m = js_max(x - (m - 1.0) * s->j_dn, 0.0); /* last positive setpoint */
    double v_m = vel1 + dt * (m - 1.0) * (x + a_m) / 2.0;
    double ramp = a_m - s->j_dn;
    double floor_ = js_rebound_floor(s, dt, v_m, a_m, js_rebound_velocity(s, dt, pos1, vel1, x),
                                     overshoot,
                                     js_max(ramp, s->a_min));
    double cross = js_crossing_setpoint(s, ramp, floor_);
    cross = js_min(cross, a_m - DBL_MIN);
    return jsg_interval_velocity_extremum(v_m, a_m, cross, dt);
}

/* certificates._position_certificate_peak */
static inline double js_position_certificate_peak(const jaxsafe_side *s, double dt, double pos1,
                                                  double vel1, double x) {
    double b = s->brake;
    double jerk = s->jerk; /* j_dn / dt, hoisted */
    double n_ramp = js_max(floor((x + b) / s->j_dn), 0.0);
    double t_ramp = n_ramp * dt;
    /* Stage 1: straight ramp from x at -jerk for n_ramp intervals. */
    double disc = x * x + 2.0 * jerk * vel1;
    double sq = js_safe_sqrt(disc);
    double t_root = 0.0;
    if (disc >= 0) {
        if (x >= 0) {
            t_root = (x + sq) / jerk;
        } else {
            double denom = sq - x > 0 ? sq - x : 1.0;
            t_root = 2.0 * vel1 / denom;
        }
    }
    t_root = js_clip(t_root, 0.0, t_ramp);
    double p_stage1, p_r, v_r, unused_v, unused_a;
    jsg_ramp_state(pos1, vel1, x, -jerk, t_root, &p_stage1, &unused_v, &unused_a);
    jsg_ramp_state(pos1, vel1, x, -jerk, t_ramp, &p_r, &v_r, &unused_a);
    double a_r = x - n_ramp * s->j_dn;
    /* Stage 2: the partial interval onto the floor (or up toward it). */
    double y = js_brake_step(s, a_r);
    double p_stage2, unused_vm, p_h, v_h;
    js_interval_max(p_r, v_r, a_r, y, dt, &p_stage2, &unused_vm, &p_h, &v_h);
    /* Stage 3: hold the floor until the velocity crosses zero. */
    double p_stage3 = v_h > 0 ? jsg_hold_peak(p_h, v_h, y) : p_h;
    double peak = js_max(js_max(p_stage1, p_stage2), p_stage3);
    /* From below the floor: the rebound check (certificates.py says why). */
    if (x >= -b || v_h >= 0) return peak;
    double floor_ = js_rebound_floor(s, dt, v_r, a_r, s->v_opp, 0, 0.0);
    return y >= floor_ ? peak : INFINITY;
}

/* certificates._return_setpoint */
static inline double js_return_setpoint(const jaxsafe_side *s, double dt, double pos, double vel,
                                        double acc) {
    double floor_ = js_rebound_floor(s, dt, vel, acc, js_rebound_velocity(s, dt, pos, vel, acc), 0,
                                     0.0);
    double c = js_max(js_max(acc - s->j_dn, s->a_min), js_max(floor_, -s->j_up));
    return js_min(c, 0.0);
}

/* certificates._stop_drift */
static inline double js_stop_drift(const jaxsafe_side *s, double dt, double vel) {
    if (!(vel > 0)) return 0.0;
    double b = s->brake;
    if (!(b > 0)) return INFINITY;
    double t = dt + b * dt / s->j_dn;
    return vel * t + vel * vel / b;
}

/* certificates._return_certificate_peak */
static inline double js_return_certificate_peak(const jaxsafe_side *s, double dt, double pos1,
                                                double vel1, double x) {
    double c = js_return_setpoint(s, dt, pos1, vel1, x);
    double pk1, pk2, unused_vm, p_c, v_c, p_e, v_end;
    js_interval_max(pos1, vel1, x, c, dt, &pk1, &unused_vm, &p_c, &v_c);
    js_interval_max(p_c, v_c, c, 0.0, dt, &pk2, &unused_vm, &p_e, &v_end);
    if (!(c >= x - s->j_dn)) return INFINITY;
    double peak = js_max(js_max(pk1, pk2), p_e + js_stop_drift(s, dt, js_max(v_end, 0.0)));
    return peak;
}

/* certificates.velocity_tail */
static inline double js_velocity_tail(const jaxsafe_side *s, double dt, double pos, double vel,
                                      double acc, int overshoot) {
    double ramp = acc - s->j_dn;
    if (!(acc > 0)) return js_overshoot_step(s, dt, vel, acc);
    if (ramp > 0) return ramp;
    double floor_ = js_rebound_floor(s, dt, vel, acc, js_rebound_velocity(s, dt, pos, vel, acc),
                                     overshoot,
                                     js_max(ramp, s->a_min));
    return js_crossing_setpoint(s, ramp, floor_);
}

/* certificates.certificate_tail */
static inline double js_certificate_tail(const jaxsafe_side *s, double dt, double pos, double vel,
                                         double acc) {
    double pos_next = js_brake_step(s, acc);
    double vel_next = js_velocity_tail(s, dt, pos, vel, acc, 1);
    if (js_return_certificate_peak(s, dt, pos, vel, acc)
        < js_position_certificate_peak(s, dt, pos, vel, acc)) {
        pos_next = js_return_setpoint(s, dt, pos, vel, acc);
    }
    return js_min(pos_next, vel_next);
}

/* An upper bound on the position certificate's peak after the interval, for
 * x >= -brake (brake > 0), given a bound v_peak on its velocity: at most
 * max(v_peak, 0) per second while the setpoint ramps from x down to -brake (at
 * most (x + brake) / j_dn + 1 intervals), then v^2 / (2 brake) on the floor.
 * (js_residual_lazy and js_top_is_clear.) */
static inline double js_position_peak_bound(const jaxsafe_side *s, double dt, double pos1,
                                            double v_peak, double x) {
    double b = s->brake, v = js_max(v_peak, 0.0);
    return pos1 + v * dt * ((x + b) / s->j_dn + 1.0) + v * v / (2.0 * b);
}

/* The margin, as a fraction of a limit's span, by which a closed-form upper
 * bound must clear what it is compared with before the C path relies on it
 * (js_residual_lazy, js_top_is_clear). The bounds are exact in real arithmetic;
 * the margin covers their rounding and that of the exact peaks they bound
 * (each about 1e-15 of the span), a million times over. */
#define JS_CLEAR_MARGIN 1e-9

/* certificates.first_largest */
static inline int js_first_largest(const double c[3]) {
    return c[2] > js_max(c[0], c[1]) ? 2 : (c[1] > c[0] ? 1 : 0);
}

/* certificates.residual_parts: (velocity, interval position, certificate
 * position), each a peak minus its limit over the span (-1 for the position
 * parts of a continuous joint), into parts; their maximum, certificates.residual,
 * into *max. With may_skip, evaluated lazily: the position parts matter only
 * where one exceeds the velocity part, so
 * - where an upper bound on the position certificate's peak
 *   (js_position_peak_bound, valid for x >= -brake) keeps them
 *   JS_CLEAR_MARGIN below the velocity part, neither certificate is evaluated;
 * - else, where the interval and the position certificate alone keep them at
 *   or below the velocity part, the return certificate is not evaluated (it
 *   can only lower the minimum; subtraction and division round
 *   monotonically, so this comparison is exact).
 * Returns 1 where every part is evaluated, 0 where the position parts are
 * skipped: then parts[0] and *max are the full evaluation's, and parts[1] =
 * parts[2] = -INFINITY, which changes neither the maximum nor the first
 * largest part (each skipped part is at most the velocity part, which comes
 * first). tests/c/residual_check.c checks all of it. Measured on
 * throughput.reachable_states (session 11, the search of then): 28% less time
 * per joint at 20 Hz, 32% at 10 Hz, 27% at 4 Hz. */
static int js_residual_eval(const jaxsafe_side *s, double dt, double pos, double vel,
                            double acc, double x, int may_skip, int overshoot, double parts[3],
                            double *max) {
    double ext_pos_max, ext_vel_max, pos1, vel1;
    js_interval_max(pos, vel, acc, x, dt, &ext_pos_max, &ext_vel_max, &pos1, &vel1);
    double v_peak = js_max(ext_vel_max,
                           js_velocity_certificate_peak(s, dt, pos1, vel1, x, overshoot));
    double r_vel = (v_peak - s->v_lim) / s->v_scale;
    parts[0] = r_vel;
    if (s->p_finite == 0.0) {
        parts[1] = -1.0;
        parts[2] = -1.0;
        *max = js_max(r_vel, -1.0);
        return 1;
    }
    parts[1] = -INFINITY;
    parts[2] = -INFINITY;
    *max = r_vel;
    double b = s->brake;
    if (may_skip && b > 0 && x >= -b) {
        double p_bound = js_position_peak_bound(s, dt, pos1, v_peak, x);
        double r_bound = (js_max(ext_pos_max, p_bound) - s->p_lim) / s->p_scale;
        if (r_bound + JS_CLEAR_MARGIN <= r_vel) return 0;
    }
    double p_pos = js_position_certificate_peak(s, dt, pos1, vel1, x);
    if (may_skip && (js_max(ext_pos_max, p_pos) - s->p_lim) / s->p_scale <= r_vel) return 0;
    double p_cert = js_min(p_pos, js_return_certificate_peak(s, dt, pos1, vel1, x));
    parts[1] = (ext_pos_max - s->p_lim) / s->p_scale;
    parts[2] = (p_cert - s->p_lim) / s->p_scale;
    *max = js_max(r_vel, js_max(parts[1], parts[2]));
    return 1;
}

/* Every part evaluated; returns their maximum. */
static double js_residual_parts(const jaxsafe_side *s, double dt, double pos, double vel,
                                double acc, double x, double parts[3]) {
    double max;
    js_residual_eval(s, dt, pos, vel, acc, x, 0, 1, parts, &max);
    return max;
}

/* Lazily evaluated (js_residual_eval with may_skip). */
static int js_residual_lazy(const jaxsafe_side *s, double dt, double pos, double vel,
                            double acc, double x, double parts[3], double *max) {
    return js_residual_eval(s, dt, pos, vel, acc, x, 1, 1, parts, max);
}

/* certificates.accepted_upper_bound */
static inline double js_accepted_upper_bound(const jaxsafe_side *s, double dt, double pos,
                                             double vel, double acc, double tol) {
    double v_max = s->v_lim + tol * s->v_scale;
    double c = vel + dt * acc / 2.0 - v_max;
    double x_vel = 0.0;
    if (c <= 0) {
        double arg = js_max(0.25 - 2.0 * c / (dt * s->j_dn), 0.25);
        x_vel = s->j_dn * (sqrt(arg) - 0.5);
    }
    if (s->p_finite == 0.0) return js_min(x_vel, INFINITY);
    double p_max = s->p_lim + tol * s->p_scale;
    double b = -s->a_min; /* the return certificate may brake down to a_min */
    double p0_ = pos + vel * dt + dt * dt * acc / 3.0, k = dt * dt / 6.0;
    double v0_ = vel + dt * acc / 2.0, h = dt / 2.0;
    double x_lin = (p_max - p0_) / k;
    double x_pos;
    if (v0_ + h * x_lin <= 0) {
        x_pos = x_lin;
    } else {
        double qa = h * h / (2.0 * b), qb = k + v0_ * h / b;
        double qc = p0_ + v0_ * v0_ / (2.0 * b) - p_max;
        double disc = qb * qb - 4.0 * qa * qc;
        x_pos = (-qb + js_safe_sqrt(disc)) / (2.0 * qa);
    }
    return js_min(x_vel, js_max(x_pos, -b));
}

/* certificates._larger_root: 1 and the larger real root of qa x^2 + qb x + qc
 * (qa >= 0) into *root, or 0 where there is none. */
static inline int js_larger_root(double qa, double qb, double qc, double *root) {
    double disc = qb * qb - 4.0 * qa * qc;
    double sq = js_safe_sqrt(disc);
    double q = -0.5 * (qb >= 0 ? qb + sq : qb - sq);
    *root = 0.0;
    if (!(disc >= 0) || q == 0) return 0;
    double r_c = qc / q;
    *root = qa > 0 ? js_max(q / qa, r_c) : r_c;
    return 1;
}

/* certificates.velocity_root: 1 and the setpoint just below the one where
 * the velocity part reaches v_top into *x, where one of its three closed-form
 * shapes applies (certificates.velocity_root says why the end then lies
 * within max(rtol |x|, its rounding) above it, if *x is accepted). */
static inline int js_velocity_root(const jaxsafe_side *s, double dt, double vel, double acc,
                                   double v_top, double rtol, double *x) {
    double qa, qb, qc, xv, top;
    *x = 0.0;
    if (vel + 0.5 * dt * js_max(acc, 0.0) > v_top) { /* the root is negative */
        if (!(acc > 0)) return 0;
        jsg_velocity_root_interval(vel, acc, dt, v_top, &qa, &qb, &qc);
        if (!js_larger_root(qa, qb, qc, &xv)) return 0;
        top = 0.0;
    } else {
        double knee = s->j_dn + s->a_min; /* above it, the ramp is above a_min */
        jsg_velocity_root_clamped(vel, acc, dt, s->a_min, v_top, &qa, &qb, &qc);
        if (!(js_larger_root(qa, qb, qc, &xv) && xv > 0 && xv <= knee)) {
            jsg_velocity_root_ramp(vel, acc, dt, s->j_dn, v_top, &qa, &qb, &qc);
            if (!(js_larger_root(qa, qb, qc, &xv) && xv > knee)) return 0;
        }
        top = s->j_dn;
    }
    double relative = rtol * fabs(xv);
    double rounding = JS_CLOSED_FORM_ULPS * DBL_EPSILON
                      * (dt * fabs(acc) + 2.0 * fabs(vel) + 2.0 * fabs(v_top)) / dt;
    double half = 0.5 * js_max(relative, rounding);
    if (!(relative > 0 && xv + half <= top)) return 0;
    *x = xv - half;
    return 1;
}

/* A quick, conservative test that the top setpoint x is accepted with room to
 * spare; used before any residual (no JAX counterpart: it changes no result).
 *
 * Upper bounds, all from the certificates' shapes (certificates.py):
 * - velocity: over the interval to x at most max(vel, vel1, vel + dt acc+ / 2)
 *   (a crossing from acc > 0 down to x < 0 peaks at most half an interval of acc);
 *   under the velocity certificate at most vel1 + dt (x^2 / (2 j_dn) + min(x / 2,
 *   j_dn / 8)) for x > 0: the positive part of a ramp down at j_dn per step whose
 *   crossing interval ends at or below 0 (the position certificate's ramp is the
 *   same or steeper, so it never goes faster either);
 * - position, for x >= -b: over the interval at most pos + dt max(v, 0); after it,
 *   at most vel+ per second while the acceleration ramps to -b (at most
 *   (x + b) / j_dn + 1 intervals), then vel+^2 / (2 b) while it holds -b. The return
 *   certificate peaks lower wherever it counts (the residual takes the minimum).
 * Where both bounds stay JS_CLEAR_MARGIN of the span inside the limits, the exact
 * residual of x is at most -JS_CLEAR_MARGIN, far below the acceptance level (tol / 2,
 * 7e-15) even after the residual's own rounding (about 1e-15 of the span), so the
 * solve would return x: js_solve returns it without evaluating a residual. The
 * margin costs nothing measurable: a state within 1e-9 of the span of a limit
 * simply takes the general path. */
static inline int js_top_is_clear(const jaxsafe_side *s, double dt, double pos, double vel,
                                  double acc, double x) {
    double pos1, vel1;
    jsg_interval_end(pos, vel, acc, x, dt, &pos1, &vel1);
    double v_int = js_max(js_max(vel, vel1), vel + 0.5 * dt * js_max(acc, 0.0));
    double xp = js_max(x, 0.0);
    double v_cert = vel1 + dt * (xp * xp / (2.0 * s->j_dn) + js_min(0.5 * xp, 0.125 * s->j_dn));
    double v_peak = js_max(v_int, v_cert);
    if (!(v_peak <= s->v_lim - JS_CLEAR_MARGIN * s->v_scale)) return 0;
    if (s->p_finite == 0.0) return 1;
    double b = s->brake;
    if (!(b > 0) || !(x >= -b)) return 0;
    double p_peak = js_max(pos + dt * js_max(v_int, 0.0),
                           js_position_peak_bound(s, dt, pos1, v_peak, x));
    return p_peak <= s->p_lim - JS_CLEAR_MARGIN * s->p_scale;
}

/* search._anderson_bjorck_factor: the weight of an end kept twice in a row. */
static inline double js_ab_factor(double g_new, double g_old) {
    if (!(isfinite(g_new) && isfinite(g_old) && fabs(g_old) >= JS_AB_MIN_DIVISOR)) return 0.5;
    double m = 1.0 - g_new / g_old;
    return (m > 0 && m < 1) ? m : 0.5;
}

/* The bracketing loop stops once the bracket is this narrow relative to its
 * accepted end: a tenth of the 1e-12 relative agreement with the JAX path
 * that tests/test_native.py checks. Its effect on time is measured by
 * benchmarks/latency.py --c-baseline (against a revision without it). No JAX
 * counterpart: the JAX path runs a fixed count. */
#define JS_EXIT_RTOL 1e-13

/* search.solve: the largest setpoint the search returns on one side; *infeasible set
 * when even the bottom's residual exceeds the tolerance (and the cap is not
 * accepted either). */
static double js_solve(const jaxsafe_side *s, double dt, double pos, double vel, double acc,
                       int *infeasible) {
    const double tol = JS_FEASIBILITY_TOL;
    /* certificates.bounds */
    double top = js_min(acc + s->j_up, s->a_max);
    double bottom = js_min(js_max(acc - s->j_dn, s->a_min), top);
    *infeasible = 0;
    if (js_top_is_clear(s, dt, pos, vel, acc, top)) return top; /* case 1 */
    double cap = js_clip(js_accepted_upper_bound(s, dt, pos, vel, acc, tol), bottom, top);
    /* The search target (tolerances.SEARCH_MARGIN) lies in [tol / 4, 3 tol / 4]:
     * a point accepted at or below tol / 4 is accepted at every level. */
    const double low_target = (0.5 - JS_SEARCH_MARGIN) * tol;
    /* search._closed_form_point: the closed-form root of the velocity part,
     * for the lowest target; where it lies above the velocity certificate's
     * next setpoint and below the cap, and is accepted there, it is the end,
     * whatever the cap's, the bottom's and the tail's residuals (the
     * velocity part rejects the cap then). */
    double xc;
    if (js_velocity_root(s, dt, vel, acc, s->v_lim + low_target * s->v_scale,
                         JS_CLOSED_FORM_RTOL, &xc)
        && xc < cap && xc > js_clip(js_velocity_tail(s, dt, pos, vel, acc, 0), bottom, top)) {
        /* judged without the overshooting return, as search._closed_form_point does */
        double cc[3], gc;
        js_residual_eval(s, dt, pos, vel, acc, xc, 1, 0, cc, &gc);
        if (gc <= low_target) return xc;
    }
    double p_cap[3], p_bot[3], p_tail[3], r_cap, r_bot, r_tail;
    js_residual_lazy(s, dt, pos, vel, acc, cap, p_cap, &r_cap);
    /* A cap accepted at the lowest target is returned whatever the level
     * (case 1 if cap == top, else case 0), and then the side is not flagged,
     * whatever the bottom's residual. */
    if (r_cap <= low_target) return cap;
    int known_bot = js_residual_lazy(s, dt, pos, vel, acc, bottom, p_bot, &r_bot);
    *infeasible = r_bot > tol;
    if (*infeasible) return bottom; /* case 2 */
    double tail = js_clip(js_certificate_tail(s, dt, pos, vel, acc), bottom, top);
    int known_tail = js_residual_lazy(s, dt, pos, vel, acc, tail, p_tail, &r_tail);
    /* Past tol / 2 but not flagged: accept what ties with the tail or the
     * bottom (search.solve explains why); search below that level. */
    double level = js_clip(js_max(r_tail, r_bot), 0.5 * tol, tol);
    double target = level - JS_SEARCH_MARGIN * tol;
    double g_cap = r_cap - target;
    if (g_cap <= 0) return cap;
    /* search._regula_falsi_on_parts, from the certificate tail where it is
     * accepted (search.solve says why). An accepted start above the target
     * is itself the end (cases 3, 4). */
    int from_tail = (r_tail <= level) && (tail > bottom) && (tail < cap);
    double x0 = from_tail ? tail : bottom;
    double g0 = (from_tail ? r_tail : r_bot) - target;
    if (g0 > 0) return x0;
    /* cl: the parts minus the target at xl. Where the lazy residual skipped
     * the position parts there, they are evaluated once a position part is
     * the largest at xh and scaled by each factor the velocity part was
     * scaled by since, in turn (factors_l), so every step is the JAX path's. */
    double xl = x0, xh = cap, gh = g_cap, cl[3];
    for (int i = 0; i < 3; ++i) {
        cl[i] = (from_tail ? p_tail[i] : p_bot[i]) - target;
        p_cap[i] -= target;
    }
    int part = js_first_largest(p_cap);
    int known_l = from_tail ? known_tail : known_bot, n_factors_l = 0, last = 0;
    double factors_l[JS_SOLVER_ITERATIONS + 1];
    for (int k = 0; k < JS_SOLVER_ITERATIONS; ++k) {
        if (part > 0 && !known_l) {
            js_residual_parts(s, dt, pos, vel, acc, xl, cl);
            for (int i = 0; i < 3; ++i) {
                cl[i] -= target;
                for (int h = 0; h < n_factors_l; ++h) cl[i] = cl[i] * factors_l[h];
            }
            known_l = 1;
        }
        /* Regula falsi on the part largest at xh, each end's value at least
         * the residual's resolution from zero (search._regula_falsi_on_parts). */
        double g_h = js_max(gh, JS_RESIDUAL_RESOLUTION);
        double g_l = js_min(cl[part], -JS_RESIDUAL_RESOLUTION);
        double secant = xh - g_h * (xh - xl) / (g_h - g_l);
        double x = js_clip(isfinite(secant) ? secant : 0.5 * (xl + xh), xl, xh);
        double cx[3], gx;
        int known_x = js_residual_lazy(s, dt, pos, vel, acc, x, cx, &gx);
        for (int i = 0; i < 3; ++i) cx[i] -= target;
        gx -= target;
        if (gx <= 0) {
            if (last == 1) { /* xh kept twice: the part's new and old values at xl */
                if (part > 0 && !known_x) {
                    js_residual_parts(s, dt, pos, vel, acc, x, cx);
                    for (int i = 0; i < 3; ++i) cx[i] -= target;
                    known_x = 1;
                }
                gh = gh * js_ab_factor(cx[part], cl[part]);
            }
            for (int i = 0; i < 3; ++i) cl[i] = cx[i];
            xl = x;
            known_l = known_x;
            n_factors_l = 0;
            last = 1;
        } else {
            if (last == -1) { /* xl kept twice: g's new and old values at xh */
                double m = js_ab_factor(gx, gh);
                for (int i = 0; i < 3; ++i) cl[i] = cl[i] * m;
                factors_l[n_factors_l++] = m;
            }
            xh = x;
            gh = gx;
            part = js_first_largest(cx);
            last = -1;
        }
        /* Every later iteration stays inside [xl, xh], so from here the end
         * the JAX path reaches (it runs them all) is within JS_EXIT_RTOL of xl. */
        if (xh - xl <= JS_EXIT_RTOL * fabs(xl)) break;
    }
    return xl;
}

/* ranges._recovery_choice: 1 for lo, 2 for hi, 0 for a tie; plus 2 where the
 * chosen end is accepted by both sides at the lowest level, tol / 2 (a tie of
 * such ends takes lo). */
static int js_recovery_choice(const jaxsafe_prepared *p, double pos, double vel, double acc,
                              double lo, double hi) {
    double dt = p->dt, parts[3];
    double s_lo = js_max(js_residual_parts(&p->upper, dt, pos, vel, acc, lo, parts),
                         js_residual_parts(&p->lower, dt, -pos, -vel, -acc, -lo, parts));
    double s_hi = js_max(js_residual_parts(&p->upper, dt, pos, vel, acc, hi, parts),
                         js_residual_parts(&p->lower, dt, -pos, -vel, -acc, -hi, parts));
    double level = 0.5 * JS_FEASIBILITY_TOL;
    int choice = s_lo < s_hi ? 1 : (s_hi < s_lo ? 2 : 0);
    if (choice == 0 && s_lo <= level && s_hi <= level) choice = 1; /* false for a NaN */
    return choice + ((choice > 0 && js_min(s_lo, s_hi) <= level) ? 2 : 0);
}

/* ranges.safe_acceleration_range_with_status, one joint. */
int jaxsafe_range_prepared(const jaxsafe_prepared *p, double pos, double vel, double acc,
                           double *lo, double *hi) {
    double dt = p->dt;
    if (!(isfinite(pos) && isfinite(vel) && isfinite(acc) && isfinite(dt))) {
        double fb = js_clip(isfinite(acc) ? acc : 0.0, -p->lower.a_max, p->upper.a_max);
        *lo = fb;
        *hi = fb;
        return JAXSAFE_NONFINITE;
    }
    int bad_hi, bad_lo;
    double h = js_solve(&p->upper, dt, pos, vel, acc, &bad_hi);
    double l = -js_solve(&p->lower, dt, -pos, -vel, -acc, &bad_lo);
    int empty = (l > h) && !bad_hi && !bad_lo;
    if (bad_hi || bad_lo || empty) {
        double recovery = bad_hi ? h : l;
        if (bad_hi && bad_lo) recovery = vel > 0 ? h : l;
        if (empty) recovery = 0.5 * (l + h);
        int choice = js_recovery_choice(p, pos, vel, acc, l, h);
        if (choice >= 3) { /* accepted by both sides: a safe point, not empty */
            choice -= 2;
            empty = 0;
        }
        if (choice == 1) recovery = l;
        if (choice == 2) recovery = h;
        l = recovery;
        h = recovery;
    }
    *lo = l;
    *hi = h;
    return (bad_hi ? JAXSAFE_UPPER_UNRECOVERABLE : 0) | (bad_lo ? JAXSAFE_LOWER_UNRECOVERABLE : 0)
           | (empty ? JAXSAFE_EMPTY : 0);
}

int jaxsafe_range(const jaxsafe_limits *lim, double dt, double pos, double vel, double acc,
                  double *lo, double *hi) {
    jaxsafe_prepared p;
    int err = jaxsafe_prepare(lim, dt, &p);
    if (err != 0) return err;
    return jaxsafe_range_prepared(&p, pos, vel, acc, lo, hi);
}

int jaxsafe_range_n(const jaxsafe_prepared *prep, size_t n, const double *pos,
                    const double *vel, const double *acc, double *lo, double *hi, int *status) {
    int all = 0;
    for (size_t i = 0; i < n; ++i) {
        int st = jaxsafe_range_prepared(&prep[i], pos[i], vel[i], acc[i], &lo[i], &hi[i]);
        if (status) status[i] = st;
        all |= st;
    }
    return all;
}

void jaxsafe_step(double pos, double vel, double acc, double acc_next, double dt,
                  double *pos_next, double *vel_next) {
    jsg_interval_end(pos, vel, acc, acc_next, dt, pos_next, vel_next);
}

double jaxsafe_action_to_acceleration(double action, double lo, double hi) {
    double a = js_clip(action, -1.0, 1.0);
    return lo + 0.5 * (1.0 + a) * (hi - lo);
}
