/* Public interface of the jaxsafe scalar C path: the safe range of the next
 * acceleration setpoint of one joint, for hard-real-time robot code.
 *
 * Self-contained: C99, no allocation, no global state, no dependencies
 * beyond <math.h> and <stddef.h>. Compile jaxsafe.c with your code
 * (for example `cc -O2 -std=c99 -c jaxsafe.c`) and link with -lm.
 *
 * Units: positions rad, velocities rad/s, accelerations rad/s^2, jerks
 * rad/s^3, times s. Between two decision steps the acceleration moves
 * linearly from the current setpoint to the next (constant jerk).
 *
 * Semantics are those of jaxsafe.safe_acceleration_range_with_status in
 * float64 (same solver, same iteration counts, same tolerances, same
 * status bits and fallbacks); the tests check equality within 1e-12.
 */
#ifndef JAXSAFE_H
#define JAXSAFE_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Status bits (jaxsafe.Status): the range is safe when the status is 0. */
#define JAXSAFE_OK 0
#define JAXSAFE_UPPER_UNRECOVERABLE 1 /* no setpoint keeps an upper limit */
#define JAXSAFE_LOWER_UNRECOVERABLE 2 /* no setpoint keeps a lower limit */
#define JAXSAFE_EMPTY 4               /* each side recoverable, not both */
#define JAXSAFE_NONFINITE 8           /* an input was NaN or infinite */

/* Error codes of jaxsafe_prepare (negative, never status bits). */
#define JAXSAFE_EINVAL_LIMITS (-1) /* limits violate the JointLimits rules */
#define JAXSAFE_EINVAL_DT (-2)     /* dt not finite or not > 0 */

/* One joint's limits. pos_min = -INFINITY and/or pos_max = +INFINITY mark a
 * continuous joint; every other field must be finite, each pair must contain 0
 * strictly (min < 0 < max for vel, acc, jerk) and pos_min < pos_max. */
typedef struct {
    double pos_min, pos_max;
    double vel_min, vel_max;
    double acc_min, acc_max;
    double jerk_min, jerk_max;
} jaxsafe_limits;

/* One side of a joint's limits, seen as an upper side (mirrored for lower).
 * Filled by jaxsafe_prepare; treat as opaque. */
typedef struct {
    double p_lim;     /* upper position limit (0 if continuous) */
    double p_finite;  /* 1 if the position limits exist, else 0 */
    double p_scale;   /* position span (1 if continuous) */
    double v_lim;     /* upper velocity limit */
    double v_opp;     /* opposite (lower) velocity limit, < 0 */
    double v_scale;   /* velocity span */
    double a_min;     /* acceleration floor (< 0) */
    double a_max;     /* acceleration ceiling (> 0) */
    double j_dn;      /* largest setpoint decrease per step, |jerk_min| dt */
    double j_up;      /* largest setpoint increase per step, jerk_max dt */
    double brake;     /* brake floor magnitude (position certificate) */
    double brake_opp; /* the opposite side's brake floor */
    /* Hoisted per-limit-set terms (same operations as certificates.py, done once): */
    double rebound_lin; /* _rebound_velocity's lin = dt (CROSSING_CHORD_WEIGHT
                           + ceil(-a_min / j_up) + REBOUND_RAMP_WEIGHT ceil(brake_opp / j_up)),
                           both weights 0.5 */
    double jerk;        /* _position_certificate_peak's jerk = j_dn / dt */
    double dt_over_j_dn; /* _rebound_velocity's dt / j_dn */
} jaxsafe_side;

/* Everything that depends only on one joint's limits and dt, computed once. */
typedef struct {
    jaxsafe_side upper, lower;
    double dt;
} jaxsafe_prepared;

/* Validate one joint's limits and dt and precompute its sides (brake floors).
 * Returns 0, or JAXSAFE_EINVAL_LIMITS / JAXSAFE_EINVAL_DT (out untouched). */
int jaxsafe_prepare(const jaxsafe_limits *lim, double dt, jaxsafe_prepared *out);

/* Safe range [*lo, *hi] of the next acceleration setpoint from the state
 * (pos, vel, acc) at a decision step: any setpoint in it, reached linearly
 * over dt, keeps every limit at every instant of the interval and leaves a
 * state whose range is again non-empty, as long as the returned status is
 * JAXSAFE_OK. Otherwise the range collapses to one point (see the bits). */
int jaxsafe_range_prepared(const jaxsafe_prepared *prep, double pos, double vel, double acc,
                           double *lo, double *hi);

/* The same from raw limits (prepares on every call). Returns the status
 * bits, or a negative JAXSAFE_EINVAL_* code (then *lo, *hi are untouched). */
int jaxsafe_range(const jaxsafe_limits *lim, double dt, double pos, double vel, double acc,
                  double *lo, double *hi);

/* A robot of n joints: joint i uses prep[i]; status may be NULL. Returns the
 * bitwise OR of all joints' status bits. */
int jaxsafe_range_n(const jaxsafe_prepared *prep, size_t n, const double *pos,
                    const double *vel, const double *acc, double *lo, double *hi, int *status);

/* The state at the next decision step after the setpoint acc_next. */
void jaxsafe_step(double pos, double vel, double acc, double acc_next, double dt,
                  double *pos_next, double *vel_next);

/* Paper eq. (5): lo + (1 + action) / 2 (hi - lo), action clipped to [-1, 1]. */
double jaxsafe_action_to_acceleration(double action, double lo, double hi);

#ifdef __cplusplus
}
#endif

#endif /* JAXSAFE_H */
