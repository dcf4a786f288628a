"""The named tolerances of the safe range, per float dtype.

Each is a fraction of a limit's span (``vel_max - vel_min``, ``pos_max -
pos_min``): the level at which the root finder accepts a setpoint and flags a
state (:data:`FEASIBILITY_TOL`), how far float32 moves the limits inward
(:data:`LIMIT_MARGIN`), and how far below the level the search aims
(:data:`SEARCH_MARGIN`). The comments give each value's reason.
"""

import numpy as np

__all__ = ["FEASIBILITY_TOL", "LIMIT_MARGIN", "SEARCH_MARGIN", "CLOSED_FORM_RTOL",
           "CLOSED_FORM_ULPS", "RESIDUAL_RESOLUTION"]

# The root finder accepts a candidate only when its worst residual (a violation
# as a fraction of the limit's span, vel_max - vel_min or pos_max - pos_min) is
# <= tol / 2. A state is flagged unrecoverable only when even the strongest
# correction has a residual above this tolerance: re-evaluating the same
# accepted continuation one step later rounds differently (a few dozen
# operations), and a state exactly on a limit (at rest at pos_max) must not be
# flagged. The tolerance bounds the violation a flagged-free run can reach; it is far below
# the guarantee checked by the tests (1e-9 of the span in float64, 1e-4 in
# float32).
FEASIBILITY_TOL = {np.dtype(np.float32): 64 * float(np.finfo(np.float32).eps),
                   np.dtype(np.float64): 64 * float(np.finfo(np.float64).eps)}


# The float32 policy. In float32 an accepted setpoint may still break a limit
# by up to FEASIBILITY_TOL of its span (the certificate residual is evaluated
# in float32), and the state it starts from is one rounding off the exact
# integration of the setpoints (given :func:`jaxsafe.kinematics.step_compensated`,
# which :func:`jaxsafe.rollout` uses). So in float32 the position and velocity
# limits are tightened by LIMIT_MARGIN of their span before anything else, and
# the jerk bounds by the same fraction (the setpoint ``acc + jerk dt`` rounds up
# by at most an ulp): twice the tolerance covers the tolerance plus 64 ulps of
# state rounding, so what float32 rounding leaves stays inside the true limits.
# Its cost in range width is measured by ``benchmarks/float32_policy.py``. A
# state is flagged unrecoverable only beyond tol past the *untightened* limits,
# so a joint at rest exactly on its limit is not flagged. float64's own
# rounding (1e-14 of the span) needs no margin.
LIMIT_MARGIN = {np.dtype(np.float32): 2 * FEASIBILITY_TOL[np.dtype(np.float32)],
                np.dtype(np.float64): 0.0}

# The search aims below the acceptance level, by this fraction of
# FEASIBILITY_TOL: an end it returns (top, cap or root) has a residual of at
# most level - SEARCH_MARGIN * tol, tol / 4 at the lowest level, not the
# level itself. One step later that end's certificate tail is re-evaluated
# from the rounded state (the residual's own rounding is a few ulps of the
# span, about 1e-15 in float64 against tol / 4 = 3.6e-15), so it stays below
# the lowest level and the level does not creep up. Where the accepted start
# (certificate tail or bottom) is itself above the target, as in the float32
# margin band, the start is the end. Aimed at the level itself, the converged
# search of session 19 (24 iterations) broke two things: constant-action
# rollouts at 1 kHz reached flagged states, and a float32 joint at rest on
# its true limit (2 tol past the tightened one, where the level is the
# bottom's residual) took a sliver of positive setpoints whose residual
# rounds to that level (upper end +2.6e-4 rad/s^2). Cost: tol / 4 of the span
# in residual, far below any width the tests resolve.
SEARCH_MARGIN = 0.25

# The width of the bracket around a closed-form root of the velocity part
# (jaxsafe.certificates.velocity_root), as a fraction of its magnitude (never
# narrower than CLOSED_FORM_ULPS, below): the
# point it returns lies half of it below the root, and the velocity part
# rejects the point half of it above, so an accepted point is within this of
# the end, as close as the root finder's own ends (benchmarks/
# solver_convergence.py: within 1e-12 of the span after its iterations).
# float64: 1e-13, the bracket width at which the C path's search loop stops;
# half of it is 225 ulps, far above the rounding of the closed form (a few
# ulps where the quadratic is well conditioned; tests/test_closed_form.py
# checks the rejection above). float32: 64 ulps (as FEASIBILITY_TOL), the
# float32 search's own resolution.
CLOSED_FORM_RTOL = {np.dtype(np.float32): 64 * float(np.finfo(np.float32).eps),
                    np.dtype(np.float64): 1e-13}

# The closed-form root's bracket is also never narrower than this many ulps
# of the velocity terms that cancel in it, converted to a setpoint:
# CLOSED_FORM_ULPS * eps * (dt |acc| + 2 |vel| + 2 |v_top|) / dt
# (jaxsafe.certificates.velocity_root). Near x = 0 the root comes from
# vel + dt acc / 2 - v_top, a difference of terms far larger than it, so its
# rounding is absolute, not relative to the root: at 2.2 Hz, 0.1 rad/s and
# -14 rad/s^2 ending at the velocity limit, the float32 root was 6.19e-5
# rad/s^2, 6e-7 above the float32 residual's crossing (0.2 of these ulps),
# so it was rejected and the root finder stalled on the residual's rounding
# plateau, 2.8e-4 short; the range came out empty (session 36's float32 GPU
# campaign, 7 robot-joints in 1e9 steps). 4: ten times the error seen. In
# float64 the floor is about 1e-14 rad/s^2 on the iiwa.
CLOSED_FORM_ULPS = 4.0

# The root finder's secant (jaxsafe.search._regula_falsi_on_parts) takes each
# end's residual as at least this far from zero: one ulp of the residual's
# parts, which are differences of peaks and limits over a span (magnitude
# about 1 or less), so a value nearer zero is rounding. Without it, an end
# within rounding of the root (a residual of 5e-12 in float32) made steps
# below an ulp of the setpoint, and the other end never moved.
RESIDUAL_RESOLUTION = {np.dtype(np.float32): float(np.finfo(np.float32).eps),
                       np.dtype(np.float64): float(np.finfo(np.float64).eps)}
