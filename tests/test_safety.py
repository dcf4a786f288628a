"""Continuous-time safety and no dead ends, over rollouts at many frequencies.

Every interval of every rollout is checked exactly (peak of the cubic position
and quadratic velocity inside the interval) by an independent float64 checker
(``helpers.reference_violations``), and by the library's own jitted checker.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FREQUENCIES, actions, joint_limits, random_limits, reference_violations
from oracle import exact_range

import jaxsafe as js
from jaxsafe import certificates, ranges

STEPS = 400
BATCH = 24
TOL = {np.float64: 1e-9, np.float32: 1e-4}  # the guarantee, as a fraction of the span

@jax.jit
def _rollout(limits, dt, pos0, acts):
    zero = jnp.zeros_like(pos0)
    return js.rollout(limits, dt, pos0, zero, zero, acts)


def _limits(kind, freq, seed):
    if kind == "iiwa":
        return js.JointLimits.iiwa7(1.0 / freq)
    return random_limits(seed, 7, 1.0 / freq)


def _start_positions(limits, seed, dtype):
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 1.0, (BATCH, 7))
    return (limits.pos_min + u * (limits.pos_max - limits.pos_min)).astype(dtype)


@pytest.mark.parametrize("kind", ["iiwa", "random_limits"])
@pytest.mark.parametrize("freq", FREQUENCIES)
def test_rollouts_are_safe_in_continuous_time(freq, kind):
    dt = 1.0 / freq
    for seed, mode in enumerate(["random", "bang", "const"]):
        limits = _limits(kind, freq, seed)
        pos0 = _start_positions(limits, seed, np.float64)
        acts = actions(mode, seed, STEPS, (BATCH, 7), switch_prob=min(0.1, 20.0 / freq))
        tr = _rollout(limits, dt, pos0, acts)
        assert (np.asarray(tr.status) == js.Status.OK).all(), f"{mode}: flagged states"
        assert (np.asarray(tr.acc_lo) <= np.asarray(tr.acc_hi)).all(), f"{mode}: empty range"
        worst = reference_violations(limits, dt, pos0, 0.0, 0.0, tr.acc[1:])
        for name, value in worst.items():
            assert value.max() <= TOL[np.float64], f"{mode}: {name} violated by {value.max():.3e}"
        own = js.trajectory_violations(limits, dt, pos0, 0.0, 0.0, tr.acc[1:])
        for name in own._fields:
            np.testing.assert_allclose(np.asarray(getattr(own, name)), worst[name], atol=1e-12)


@pytest.mark.parametrize("freq", [2.5, 10.0, 240.0])
def test_float32_rollouts_are_safe(freq):
    dt = 1.0 / freq
    for seed, mode in enumerate(["random", "bang"]):
        limits = js.JointLimits.iiwa7(dt).astype(np.float32)
        pos0 = _start_positions(limits, seed, np.float32)
        acts = actions(mode, seed, STEPS, (BATCH, 7)).astype(jnp.float32)
        tr = _rollout(limits, np.float32(dt), pos0, acts)
        assert tr.acc.dtype == jnp.float32
        assert (np.asarray(tr.status) == js.Status.OK).all()
        # Check the float32 setpoints in float64 from the float32 start.
        setpoints = np.asarray(tr.acc[1:], np.float64)
        worst = reference_violations(limits.astype(np.float64), dt, pos0.astype(np.float64),
                                     0.0, 0.0, setpoints)
        for name, value in worst.items():
            assert value.max() <= TOL[np.float32], f"{mode}: {name} violated by {value.max():.3e}"


@pytest.mark.parametrize("freq", [1.134, 2.49, 13.443])
def test_float32_start_at_rest_inside_the_margin_band_is_safe(freq):
    """A float32 joint at rest between its tightened and its true position
    limit (a valid state, e.g. a start position) is not flagged, keeps a
    non-empty range, and pushing outward as hard as the range allows never
    crosses the true limit. Such starts used to come out EMPTY and collapse to
    a hard acceleration (1e9 campaign, replay 12:933)."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt).astype(np.float32)
    span = limits.pos_max - limits.pos_min
    band = float(js.tolerances.LIMIT_MARGIN[np.dtype(np.float32)])
    for frac in (0.1, 0.5, 0.9):
        for action, pos in ((-1.0, limits.pos_min + frac * band * span),
                            (1.0, limits.pos_max - frac * band * span)):
            pos0 = np.broadcast_to(pos, (2, 7)).astype(np.float32)
            acts = np.full((40, 2, 7), action, np.float32)
            tr = _rollout(limits, np.float32(dt), pos0, acts)
            assert (np.asarray(tr.status) == js.Status.OK).all(), (frac, action)
            assert (np.asarray(tr.acc_lo) <= np.asarray(tr.acc_hi)).all(), (frac, action)
            worst = reference_violations(limits.astype(np.float64), dt, pos0.astype(np.float64),
                                         0.0, 0.0, np.asarray(tr.acc[1:], np.float64))
            for name, value in worst.items():
                assert value.max() <= 0.0, f"{frac}, {action}: {name} {value.max():.3e}"


# Robots of `benchmarks/safety_campaign.py --joint-steps 1e9 --robots 4096
# --steps 2000 --dtype float32` that broke a limit (up to 2.0 of the velocity
# span) before the fixes in search.solve: three started at rest inside the
# float32 margin band; three reached a sliver of accepted setpoints far from
# the bottom of the bracket. Two more broke a position limit by 7.6e-6 of the
# span with the first return certificate, counted only where its velocity
# ended <= 0 (see certificates._return_certificate_peak).
CAMPAIGN_REPLAYS = ["12:933", "0:668", "12:3175", "6:88", "2:785", "13:390", "8:7", "4:318"]


def _campaign():
    """``benchmarks/safety_campaign.py``, imported on first use (it sets XLA
    flags and float64 at import, so not at this module's import)."""
    import importlib
    import pathlib
    import sys

    bench = str(pathlib.Path(__file__).resolve().parent.parent / "benchmarks")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    return importlib.import_module("safety_campaign")


def test_float32_campaign_replays_are_safe():
    """Each replay's robot, with the limits, start and actions it had in its
    chunk; all of them rolled out side by side in one batch."""
    sc = _campaign()
    draw_chunk, run_chunk = sc.draw_chunk, sc.run_chunk

    specs = [tuple(int(x) for x in spec.split(":")) for spec in CAMPAIGN_REPLAYS]
    batch = []  # (limits, dt, pos0, actions) of each replay's robot
    for seed, robot in specs:
        batch.append(draw_chunk(seed, 4096, 2000, np.float32, select=np.array([robot]))[:4])
    cat = lambda *xs: np.concatenate(xs)  # noqa: E731
    limits = jax.tree_util.tree_map(cat, *[b[0] for b in batch])
    worst, _, counts, _ = run_chunk(limits, cat(*[b[1] for b in batch]),
                                 cat(*[b[2] for b in batch]),
                                 jnp.asarray(np.concatenate([b[3] for b in batch], axis=1)))
    worst = np.asarray(worst).max(axis=-1)  # (pos, vel, acc, jerk) x replay
    for spec, w in zip(CAMPAIGN_REPLAYS, worst.T):
        assert (w <= 0).all(), f"{spec}: signed excess (pos, vel, acc, jerk) {w}"
    assert (np.asarray(counts) == 0).all(), f"empty, non-finite, flagged {counts}"


# Robots of `benchmarks/safety_campaign.py --joint-steps 5e7 --start moving`
# (float64, 512 robots x 500 steps) whose joints started at a random velocity
# and acceleration with status OK and went on to break a limit, by 10, 88 and
# 26 spans of the position, when a collapsed range took the midpoint (EMPTY)
# or the strongest correction regardless of the other side (session 28).
# Each start's range was already slightly wider than exact (a known defect
# off the states reached from rest; see the xfail below), so a small excess
# remains: MOVING_START_EXCESS bounds it, 4 times the largest measured over
# the whole campaign (2.4e-5 of the span), far below the spans before.
MOVING_REPLAYS = ["1:337", "10:363", "11:85"]
MOVING_START_EXCESS = 1e-4


def test_moving_start_replays_degrade_gracefully():
    sc = _campaign()
    draw_chunk, draw_start, run_chunk = sc.draw_chunk, sc.draw_start, sc.run_chunk

    batch = []
    for spec in MOVING_REPLAYS:
        seed, robot = (int(x) for x in spec.split(":"))
        limits, dt, pos0, acts, _ = draw_chunk(seed, 512, 500, np.float64,
                                               select=np.array([robot]))
        batch.append((limits, dt, pos0, acts, *draw_start(seed, limits, dt, pos0, 512,
                                                          np.array([robot]))))
    cat = lambda *xs: np.concatenate(xs)  # noqa: E731
    limits = jax.tree_util.tree_map(cat, *[b[0] for b in batch])
    dt, pos0, vel0, acc0 = (cat(*[b[k] for b in batch]) for k in (1, 2, 4, 5))
    assert (vel0 != 0).any(axis=1).all()  # every replay starts moving
    acts = jnp.asarray(np.concatenate([b[3] for b in batch], axis=1))
    worst, _, counts, _ = run_chunk(limits, dt, pos0, acts, vel0, acc0)
    worst = np.asarray(worst).max(axis=-1)  # (pos, vel, acc, jerk) x replay
    for spec, w in zip(MOVING_REPLAYS, worst.T):
        assert w[0] <= MOVING_START_EXCESS, f"{spec}: position excess {w[0]:.3g} of the span"
        assert (w[1:] <= TOL[np.float64]).all(), f"{spec}: vel, acc, jerk excess {w[1:]}"
    assert int(np.asarray(counts)[0]) == 0 and int(np.asarray(counts)[1]) == 0


def test_campaign_draw_of_selected_robots_is_their_part_of_the_whole_chunk():
    sc = _campaign()
    draw_chunk = sc.draw_chunk

    whole = draw_chunk(3, 64, 50, np.float32)
    robots = np.array([5, 17, 63])
    part = draw_chunk(3, 64, 50, np.float32, select=robots)
    for got, full in zip(jax.tree_util.tree_leaves(part[:3]), jax.tree_util.tree_leaves(whole[:3])):
        np.testing.assert_array_equal(got, full[robots])
    np.testing.assert_array_equal(part[3], whole[3][:, robots])
    assert np.unique(whole[4]["mode"][robots]).size > 1  # not all of one action mode


def test_campaign_shared_limits_are_one_row_for_the_whole_chunk():
    """--limits shared: one limit set and dt per chunk, as rows that broadcast
    (constant over the batch, so the range may take the joint-major layout);
    start positions, actions and the info stay per robot, and a replay's
    selected robots get the whole chunk's draws."""
    sc = _campaign()
    draw_chunk = sc.draw_chunk

    limits, dt, pos0, acts, info = draw_chunk(4, 64, 30, np.float64, shared=True)
    assert np.shape(dt) == (1, 1)
    assert all(np.shape(v) == (1, 7) for v in jax.tree_util.tree_leaves(limits))
    assert pos0.shape == (64, 7) and acts.shape == (30, 64, 7)
    assert np.unique(pos0[:, 0]).size == 64 and np.unique(info["freq"]).size == 1
    assert ((pos0 >= np.asarray(limits.pos_min)) & (pos0 <= np.asarray(limits.pos_max))).all()
    robots = np.array([0, 9, 63])
    part = draw_chunk(4, 64, 30, np.float64, select=robots, shared=True)
    leaves = jax.tree_util.tree_leaves
    for got, full in zip(leaves(part[:2]), leaves((limits, dt))):
        np.testing.assert_array_equal(got, full)
    np.testing.assert_array_equal(part[2], pos0[robots])
    np.testing.assert_array_equal(part[3], acts[:, robots])


# A state with status OK whose range is wider than exact (session 15). Joint 1
# of the iiwa at 1 Hz, moving fast toward pos_min: the lower side accepts its
# lower end through the return certificate, whose return to acceleration 0
# then ends above vel_max (its rebound floor is unattainable and falls back
# to 0); the upper side accepts the same end through its own certificate,
# which ramps the acceleration down at once and so would cross pos_min. No
# single continuation keeps both, and the state that end leads to has no safe
# setpoint at all (the exact oracle agrees). It was reached by the
# experimental lookahead range (tests/test_lookahead.py, the grid test); the
# rollouts here, from rest and with the base range alone, never reach such a
# state (a 201-point grid inside the base range at all 616 states of that
# test's rollout: every successor and the states after its range's ends OK).
OFF_DISTRIBUTION_STATE = (1, -0.762793408626477, -1.470471890314789, -1.620891796013322)
ORACLE_TOL = 1e-9  # the oracle's tolerance, as in benchmarks/tightness.py


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "known defect (session 15): from some states with status OK that rollouts from rest do "
    "not reach, the range is wider than exact (lower end 3.9e-5 rad/s^2 below) and its end "
    "leads to a state with no safe setpoint"))
def test_range_from_an_off_distribution_ok_state_is_never_wider_than_exact():
    dt = 1.0
    limits = js.JointLimits.iiwa7(dt)
    j, p, v, a = OFF_DISTRIBUTION_STATE
    state = [np.zeros(7) for _ in range(3)]
    for arr, value in zip(state, (p, v, a)):
        arr[j] = value
    lo, hi, status = (np.asarray(x)[j] for x in
                      js.safe_acceleration_range_with_status(limits, dt, *state))
    lim = joint_limits(limits, j)
    exact_lo, exact_hi = exact_range(lim, dt, p, v, a, tol=ORACLE_TOL)
    if status != js.Status.OK or not exact_lo < exact_hi:  # the premise, not the defect
        raise RuntimeError(f"premise changed: status {status}, exact [{exact_lo}, {exact_hi}]")
    # The oracle's ends are outer bounds within its tolerance.
    slack = 10 * ORACLE_TOL * (lim["acc_max"] - lim["acc_min"])
    assert lo >= exact_lo - slack and hi <= exact_hi + slack, (lo, hi, exact_lo, exact_hi)
    p2, v2 = (float(np.asarray(x)) for x in js.step(p, v, a, lo, dt))
    dead = np.isnan(exact_range(lim, dt, p2, v2, float(lo), tol=ORACLE_TOL)[0])
    assert not dead, "the range's lower end leads to a state with no safe setpoint"


# A range this narrow (fraction of the acceleration span) counts as a point
# below: 1e-9 is far above the solver's rounding (ends at the target to ~1e-13
# of the span) and far below any range a rollout chooses inside on purpose.
NARROW = 1e-9
NEAR_LIMIT = 0.05  # "near" a position limit: within this fraction of the span
NARROW_STATES = 6  # the narrow states nearest a position limit that are checked


def test_narrow_ranges_near_a_position_limit_lie_inside_exact_and_lead_on():
    """After a hard brake toward a position limit (bang-bang, 2.5 Hz, random
    limits) the next range can be a point, ends 1e-11 apart. Such a range must
    lie inside the exact one (the oracle's), and both its ends must lead to a
    state with status OK and a non-empty range: a solver returning ends a few
    tolerances inside its target turned these into EMPTY ranges (session 21),
    which the rollouts above catch only where their actions happen to take
    an end. (The exact range is not always a point there: at one of these
    states it is [-4.03, 0], a loss of tightness, not of safety.)"""
    freq, seed = 2.5, 1
    dt = 1.0 / freq
    limits = random_limits(seed, 7, dt)
    pos0 = _start_positions(limits, seed, np.float64)
    acts = actions("bang", seed, STEPS, (BATCH, 7), switch_prob=min(0.1, 20.0 / freq))
    tr = _rollout(limits, dt, pos0, acts)  # the compile of the test above, reused
    lo, hi = np.asarray(tr.acc_lo), np.asarray(tr.acc_hi)  # the range at each state but the last
    p, v, a = (np.asarray(x)[:-1] for x in (tr.pos, tr.vel, tr.acc))
    span_a = np.asarray(limits.acc_max - limits.acc_min)
    span_p = np.asarray(limits.pos_max - limits.pos_min)
    gap = np.minimum(limits.pos_max - p, p - limits.pos_min) / span_p
    narrow = ((hi - lo) <= NARROW * span_a) & (gap <= NEAR_LIMIT)
    picked = np.argwhere(narrow)[np.argsort(gap[narrow], kind="stable")[:NARROW_STATES]]
    assert len(picked) == NARROW_STATES, f"premise: only {len(picked)} narrow states"
    nxt = []  # the states each end of each picked range leads to
    for t, b, j in picked:
        lim = joint_limits(limits, j)
        exact_lo, exact_hi = exact_range(lim, dt, p[t, b, j], v[t, b, j], a[t, b, j],
                                         tol=ORACLE_TOL)
        slack = 10 * ORACLE_TOL * span_a[j]  # the oracle's ends are outer bounds
        assert exact_lo - slack <= lo[t, b, j] <= hi[t, b, j] <= exact_hi + slack, (t, b, j)
        for end in (lo[t, b, j], hi[t, b, j]):
            p1, v1 = (float(x) for x in js.step(p[t, b, j], v[t, b, j], a[t, b, j], end, dt))
            nxt.append((j, p1, v1, float(end)))
    joints, p1, v1, a1 = (np.array(c) for c in zip(*nxt))
    # Each next state with its own joint's limits.
    one = js.JointLimits(**{k: np.asarray(val)[joints] for k, val in vars(limits).items()})
    lo1, hi1, status1 = (np.asarray(x) for x in
                         js.safe_acceleration_range_with_status(one, dt, p1, v1, a1,
                                                                   unroll=False))
    assert (status1 == js.Status.OK).all(), status1
    assert (lo1 <= hi1).all(), hi1 - lo1


# A 1 Hz iiwa state (joint 4) of a random rollout where the residual is not
# monotone in x (ranges' module docstring): it is above the acceptance level
# from x = -4.61194 (where the default range ends) to -4.60894, and accepted
# again up to the Illinois root finder's end -4.60817. Found by a scan of
# 3 x 3840 rollout states (random 1 Hz actions, seeds 0 to 2) in session 44:
# the crossing interval's tighter travel bound accepts session 43's pinned
# sliver points (joint 1, -3.0687 and -3.0680; a sliver about 6e-6 wide
# remains near -3.06794), as session 43's bound did session 15's (joint 0
# near x = -1.7845).
NON_MONOTONE_JOINT = 4
NON_MONOTONE_STATE = (1.3416771748897283, 0.45017557089592364, 5.540506828884228)
SLIVER = (-4.6117, -4.6094)  # setpoints inside the range that the residual rejects


@pytest.mark.parametrize("weights", ["illinois", None])
def test_a_range_over_a_rejected_sliver_lies_inside_exact_and_leads_on(weights):
    """Where the residual is not monotone the range can hold rejected setpoints;
    those must still be safe: the range lies inside the exact one (whose
    setpoints form an interval), and the sliver's setpoints and both ends lead
    to states with status OK and non-empty ranges.

    The state was found with 14 Illinois steps (float64's root finder until
    session 41), whose root lies above the sliver: the premise is checked
    with that solver (``weights="illinois"``). The float64 default since
    (Anderson-Bjorck weights, 10 steps) stops at a root below the sliver
    here; its range is checked the same way, its ends only."""
    from jaxsafe import certificates, tolerances

    dt, j = 1.0, NON_MONOTONE_JOINT
    limits = js.JointLimits.iiwa7(dt)
    one = js.JointLimits(**{k: np.asarray(v)[j] for k, v in vars(limits).items()})
    solver = js.Solver(iterations=None if weights is None else 14, weights=weights,
                       unroll=False)
    p, v, a = (np.float64(x) for x in NON_MONOTONE_STATE)
    lo, hi, status = (float(x) for x in
                      js.safe_acceleration_range_with_status(one, dt, p, v, a, solver=solver))
    assert status == js.Status.OK
    upper, _ = certificates.sides(one, jnp.float64(dt), jnp.float64)
    level = 0.5 * tolerances.FEASIBILITY_TOL[np.dtype(np.float64)]
    r_sliver = [float(certificates.residual(upper, jnp.float64(dt), p, v, a, jnp.float64(x)))
                for x in SLIVER]
    # Premise: the sliver is rejected, and lies inside the Illinois range
    # (above the default's).
    assert r_sliver[0] > level, r_sliver
    if weights == "illinois":
        assert lo < SLIVER[0] < SLIVER[1] < hi, (lo, hi)
    else:
        assert lo < hi < SLIVER[0], (lo, hi)
    exact_lo, exact_hi = exact_range(joint_limits(limits, j), dt, p, v, a, tol=ORACLE_TOL)
    slack = 10 * ORACLE_TOL * float(one.acc_max - one.acc_min)  # outer-bound ends
    assert exact_lo - slack <= lo <= hi <= exact_hi + slack
    a1 = np.array([lo, *SLIVER, hi] if weights == "illinois" else [lo, hi])
    p1, v1 = js.step(p, v, a, a1, dt)
    lo1, hi1, status1 = (np.asarray(x) for x in
                         js.safe_acceleration_range_with_status(one, dt, p1, v1, a1,
                                                                   solver=solver))
    assert (status1 == js.Status.OK).all() and (lo1 <= hi1).all(), (status1, hi1 - lo1)


# States where session 36's 1e9-step float32 GPU campaign (65536 robots x
# 1100 steps, `safety_campaign.py --device-actions`) first flagged a joint
# EMPTY: (replay, joint, dt, limits (pos, vel, acc, jerk; min, max), state
# (pos, vel, acc) reached by taking an end of the range one step before).
# The root finder had stalled an end far short of its root: on a stretch where
# the float32 residual rounds to one value just above the root, or where the
# secant's step fell below an ulp of the setpoint (fixed:
# tolerances.RESIDUAL_RESOLUTION), after a closed-form root near 0 was
# rejected by its own rounding (fixed: tolerances.CLOSED_FORM_ULPS).
# JointLimits' fields in the order of the data rows below.
LIMIT_FIELDS = ("pos_min", "pos_max", "vel_min", "vel_max", "acc_min", "acc_max", "jerk_min",
                "jerk_max")
EMPTY_IN_FLOAT32 = [
    ('0:29264', 6, 0.12133967,
     (-1.7307557, 2.7263522, -0.7440961, 1.0684581,
      -28.44331, 21.222107, -300.39127, 342.94992),
     (2.7259889, 0.09060651, -13.757655)),
    ('0:55882', 4, 0.2963228,
     (-1.7795157, 2.1133835, -2.092999, 3.2821522,
      -15.411511, 23.361689, -91.98433, 109.46837),
     (2.11257, 0.15103142, -15.145272)),
    ('0:61353', 6, 0.29641435,
     (-1.5910705, 1.3101152, -0.77206963, 1.16548,
      -25.749357, 23.07776, -75.76862, 93.68427),
     (1.2999328, 0.3859964, -7.813632)),
    ('1:23974', 4, 0.53326255,
     (-1.8065301, 1.7224395, -1.1812842, 1.318783,
      -15.957977, 21.802677, -49.534748, 62.603844),
     (1.7140218, 0.29948837, -5.553492)),
    ('1:28842', 4, 0.6873518,
     (-1.9795606, 1.8299828, -2.099126, 2.7760088,
      -16.939186, 15.995706, -24.996107, 25.878115),
     (0.2673206, -2.0256107, -1.0642886)),
    ('1:55890', 6, 0.4216673,
     (-1.8892648, 2.5892198, -1.9869106, 2.5757127,
      -11.729278, 17.863901, -47.338165, 61.76574),
     (2.5891325, 0.02288858, -9.532297)),
    ('1:58543', 5, 0.44524065,
     (-1.8969266, 2.3075173, -1.3283771, 1.8592166,
      -26.33863, 20.321722, -71.77763, 94.36889),
     (2.3054278, 0.16354126, -6.7014065)),
]


@pytest.mark.parametrize("unroll", [True, False])
def test_float32_states_the_campaign_flagged_empty_have_a_range(unroll):
    limits = js.JointLimits(**{name: np.array([row[3][k] for row in EMPTY_IN_FLOAT32],
                                              np.float32) for k, name in enumerate(LIMIT_FIELDS)})
    dt = np.array([row[2] for row in EMPTY_IN_FLOAT32], np.float32)
    pos, vel, acc = (np.array([row[4][k] for row in EMPTY_IN_FLOAT32], np.float32)
                     for k in range(3))
    lo, hi, status = (np.asarray(x) for x in js.safe_acceleration_range_with_status(
        limits, dt, pos, vel, acc, unroll=unroll))
    assert (status == js.Status.OK).all(), (status, lo, hi)
    assert (lo <= hi).all()


# Session 39: an EMPTY step of the float32 CPU campaign with shared limits
# (`safety_campaign.py --joint-steps 1e9 --robots 2048 --steps 1000 --dtype
# float32 --limits shared`, replay 5:145, joint 0, step 217, 5.088 Hz;
# benchmarks/results/safety_campaign_float32_cpu_s39_shared.json): limits
# (pos, vel, acc, jerk min / max), dt and the state, reached by a bang-bang
# policy riding near vel_min. float64 finds the range [14.109004, 14.123295]
# there (both ends roots); float32's lower side returns its certificate
# tail, 14.1230545, 2 ulps above the upper end 14.1230526: float32's
# LIMIT_MARGIN raises the lower side's residual by 1.52e-5 of the span, and
# that residual falls only 9.5e-4 per rad/s^2 there, so its root moves past
# the upper end. Both ends are accepted by both sides (each scores 1.91e-6,
# against the lowest level tol / 2 = 3.8e-6), but they tie, and a tie was
# never marked accepted, so the range was reported EMPTY (session 40 found
# it; ranges._recovery_choice). The collapsed range kept every limit (no
# excess in the campaign).
SHARED_EMPTY_LIMITS = (-2.132795810699463, 2.6100058555603027, -1.4446468353271484,
                       1.1131880283355713, -19.739002227783203, 22.95355224609375,
                       -71.86012268066406, 99.0152816772461)
SHARED_EMPTY_DT = 0.19653984904289246
SHARED_EMPTY_STATE = (1.0356011390686035, -1.4039970636367798, -2.631497621536255)
SHARED_EMPTY_FLOAT64_RANGE = (14.109004, 14.123295)  # rounded inward
SHARED_EMPTY_SIDE_ENDS = (14.1230545, 14.1230526)  # float32: the lower side's, the upper's


@pytest.mark.parametrize("unroll", [False, True])
def test_float32_collapses_the_shared_limits_empty_state_to_a_point_of_float64s_range(unroll):
    """Status OK (the tie of two accepted ends is marked), and the point the
    range collapses to lies inside the range float64 finds there, so it is a
    safe setpoint by the float64 search's own standard; and both sides accept
    it at the lowest level in float32 too."""
    limits = js.JointLimits(**{name: np.float32(v)
                               for name, v in zip(LIMIT_FIELDS, SHARED_EMPTY_LIMITS)})
    dt = np.float32(SHARED_EMPTY_DT)
    pos, vel, acc = map(np.float32, SHARED_EMPTY_STATE)
    lo, hi, status = (np.asarray(x) for x in js.safe_acceleration_range_with_status(
        limits, dt, pos, vel, acc, unroll=unroll))
    assert status == js.Status.OK and lo == hi  # collapsed to one point
    assert SHARED_EMPTY_FLOAT64_RANGE[0] <= lo <= SHARED_EMPTY_FLOAT64_RANGE[1]
    # The premise: both sides' own ends (the collapse point among them) are
    # accepted by both sides at the lowest level.
    upper, lower = certificates.sides(limits, jnp.float32(dt), jnp.float32)
    level = 0.5 * js.tolerances.FEASIBILITY_TOL[np.dtype(np.float32)]
    for x in (*map(np.float32, SHARED_EMPTY_SIDE_ENDS), lo):
        assert float(certificates.residual(upper, dt, pos, vel, acc, x)) <= level
        assert float(certificates.residual(lower, dt, -pos, -vel, -acc, -x)) <= level


# Session 37: the float32 GPU campaign's last EMPTY step (replay 0:25465, joint
# 1, step 373, benchmarks/results/safety_campaign_float32_gpu_s36_fixed.json):
# limits (pos, vel, acc, jerk min / max), dt, state, and the two ends the H200's
# compacted kernels returned: the upper side's closed-form point (hi) below the
# lower side's root (lo). On the CPU the range is [19.7846012, 19.7846718].
GPU_EMPTY_LIMITS = (-1.6916471719741821, 2.378994941711426, -1.5976340770721436,
                    1.8345072269439697, -29.89531135559082, 21.48567771911621,
                    -98.43606567382812, 140.2552947998047)
GPU_EMPTY_DT = 0.20099391
GPU_EMPTY_STATE = (-0.03591778874397278, -1.3922024965286255, -7.462191104888916)
GPU_EMPTY_ENDS = (19.7846012, 19.7845955)  # (lo, hi): lo > hi


@pytest.mark.parametrize("ends,accepted", [(GPU_EMPTY_ENDS, True), ((19.80, 19.70), False),
                                           ((GPU_EMPTY_ENDS[0],) * 2, True)])  # a tie
def test_a_collapsed_range_whose_end_both_sides_accept_is_marked_so(ends, accepted):
    """ranges._recovery_choice adds 2 where the chosen end is accepted by
    both sides at the lowest level (tol / 2); then an EMPTY range is not reported
    (its collapse point is safe). A tie of accepted ends is marked too, as lo.
    Ends outside both sides' accepted sets (above the upper end, below the
    lower end) are not marked."""
    limits = js.JointLimits(**{k: np.float32(v) for k, v in zip(LIMIT_FIELDS, GPU_EMPTY_LIMITS)})
    dt = jnp.float32(GPU_EMPTY_DT)
    pos, vel, acc = (jnp.float32(v) for v in GPU_EMPTY_STATE)
    lo, hi = (jnp.float32(v) for v in ends)
    upper, lower = certificates.sides(limits, dt, jnp.float32)
    choice = float(ranges._recovery_choice(upper, lower, dt, pos, vel, acc, lo, hi))
    if accepted:
        assert choice == 3.0  # lo, accepted by both
    else:
        assert choice in (0.0, 1.0, 2.0)
    # the CPU's own range there is not empty, and contains the marked end
    r_lo, r_hi, status = (float(x) for x in js.safe_acceleration_range_with_status(
        limits, dt, pos, vel, acc))
    assert status == js.Status.OK and r_lo <= r_hi
    if accepted:
        assert r_lo <= float(lo) <= r_hi


def test_campaign_at_long_steps_keeps_every_limit_without_dead_ends():
    """``--freqs 1,5``: the long steps, where the rebound floors and the
    rebound velocity's position room bind (session 43 tightened that room's
    travel bound). Random asymmetric limits, jerk factor 0.2 to 1, random,
    bang-bang and constant actions from rest, every interval checked exactly:
    no excess past the float64 guarantee, no empty range, no flag."""
    sc = _campaign()
    GUARANTEE, campaign = sc.GUARANTEE, sc.campaign

    out = campaign(256 * 7 * 300, 256, 300, np.float64, 11, freqs=(1.0, 5.0))
    assert out["freqs"] == [1.0, 5.0]
    assert max(out["worst"].values()) <= GUARANTEE[np.dtype(np.float64)]
    assert (out["empty_ranges"], out["nonfinite_outputs"], out["flagged_states"]) == (0, 0, 0)


def test_campaign_frequency_range_is_drawn_and_validated():
    sc = _campaign()
    _parse_freqs, draw_chunk = sc._parse_freqs, sc.draw_chunk

    info = draw_chunk(5, 64, 10, np.float64, freqs=(2.0, 3.0))[4]
    assert ((info["freq"] >= 2.0) & (info["freq"] <= 3.0)).all()
    assert np.unique(info["freq"]).size == 64
    assert _parse_freqs("1,5") == (1.0, 5.0)
    for bad in ("5,1", "0,5", "1", "1,inf", "a,b"):
        with pytest.raises(ValueError, match="--freqs"):
            _parse_freqs(bad)
