"""Self-checks of the exact-range oracle (tests/oracle.py), independent of jaxsafe.

The continuations are checked by a dense evaluation written here from the
interval formulas, not by the oracle's own exact-extremum code.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import oracle

INF = math.inf

# iiwa 7 joint 1 and joint 4 (klimits' numbers, ../shared/FACTS.md)
IIWA_J1 = {"pos": 2.96705972839, "vel": 1.71042266695, "acc": 15.0}
IIWA_J4 = {"pos": 2.09439510239, "vel": 2.26892802759, "acc": 12.5}


def iiwa_limits(joint: dict, dt: float) -> dict:
    """Symmetric limits, jerk (acc_max - acc_min) / dt as in the reference library."""
    p, v, a = joint["pos"], joint["vel"], joint["acc"]
    return {"pos_min": -p, "pos_max": p, "vel_min": -v, "vel_max": v,
            "acc_min": -a, "acc_max": a, "jerk_min": -2 * a / dt, "jerk_max": 2 * a / dt}


def dense_check(limits, dt, p0, v0, a0, continuation, samples=2000):
    """Worst violation of each limit, as a fraction of its span, by dense sampling.

    ``continuation`` holds the setpoints a_1..a_N. Returns a dict of worst
    violations (<= 0 where kept) for acc, jerk, vel, pos and the final rest.
    """
    a = np.concatenate([[a0], np.asarray(continuation, float)])
    s = np.linspace(0.0, 1.0, samples + 1)
    p, v = p0, v0
    worst = {"acc": -INF, "jerk": -INF, "vel": -INF, "pos": -INF}
    acc_span = limits["acc_max"] - limits["acc_min"]
    jerk_span = limits["jerk_max"] - limits["jerk_min"]
    vel_span = limits["vel_max"] - limits["vel_min"]
    pos_span = limits["pos_max"] - limits["pos_min"]
    for k in range(len(a) - 1):
        ak, ak1 = a[k], a[k + 1]
        vs = v + dt * (ak * s + (ak1 - ak) * s ** 2 / 2)
        ps = p + dt * v * s + dt ** 2 * (ak * s ** 2 / 2 + (ak1 - ak) * s ** 3 / 6)
        jerk = (ak1 - ak) / dt
        worst["acc"] = max(worst["acc"], (ak1 - limits["acc_max"]) / acc_span,
                           (limits["acc_min"] - ak1) / acc_span)
        worst["jerk"] = max(worst["jerk"], (jerk - limits["jerk_max"]) / jerk_span,
                            (limits["jerk_min"] - jerk) / jerk_span)
        worst["vel"] = max(worst["vel"], (vs.max() - limits["vel_max"]) / vel_span,
                           (limits["vel_min"] - vs.min()) / vel_span)
        if math.isfinite(pos_span):
            worst["pos"] = max(worst["pos"], (ps.max() - limits["pos_max"]) / pos_span,
                               (limits["pos_min"] - ps.min()) / pos_span)
        p, v = ps[-1], vs[-1]
    worst["rest_acc"] = abs(a[-1]) / acc_span
    worst["rest_vel"] = abs(v) / vel_span
    return worst


def assert_safe(limits, dt, state, continuation, end, tol=1e-9):
    worst = dense_check(limits, dt, *state, continuation)
    slack = 1e-12      # rounding of the independent re-simulation
    assert worst["vel"] <= tol + slack, worst
    assert worst["pos"] <= tol + slack, worst
    assert worst["acc"] <= 1e-10, worst          # LP feasibility tolerance
    assert worst["jerk"] <= 1e-10, worst
    assert worst["rest_acc"] == 0.0, worst       # a_N is fixed to 0 by a bound
    assert worst["rest_vel"] <= 1e-9, worst
    # the continuation starts at the end it attains, to tol of the acc span
    acc_span = limits["acc_max"] - limits["acc_min"]
    assert abs(continuation[0] - end) <= 1.01 * tol * acc_span


# ---------------------------------------------------------------------------------
def test_iiwa_joint1_from_rest_4hz_matches_published_range():
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    lo, hi = oracle.exact_range(limits, dt, 0.0, 0.0, 0.0)
    assert abs(hi - 9.81) < 0.02
    assert abs(lo + hi) < 1e-6


@pytest.mark.parametrize("a0", [0.0, 3.0, -14.0, 15.0])
@pytest.mark.parametrize("dt", [0.25, 0.05])
def test_without_position_or_velocity_limit_range_is_the_jerk_acc_box(dt, a0):
    limits = {"pos_min": -INF, "pos_max": INF, "vel_min": -1e6, "vel_max": 1e6,
              "acc_min": -15.0, "acc_max": 15.0, "jerk_min": -20.0 / dt, "jerk_max": 40.0 / dt}
    lo, hi = oracle.exact_range(limits, dt, 0.3, 0.5, a0)
    assert lo == pytest.approx(max(a0 + limits["jerk_min"] * dt, limits["acc_min"]), abs=1e-9)
    assert hi == pytest.approx(min(a0 + limits["jerk_max"] * dt, limits["acc_max"]), abs=1e-9)


def test_velocity_limit_only_matches_closed_form():
    # No position limit, jerk never binding, v0 = a0 = 0. The largest a1 makes the
    # velocity peak of the next interval, braking at once to acc_min = -A, touch
    # vel_max: dt a/2 + dt a^2 / (2 (a + A)) = vel_max.
    dt, amax, vmax = 0.25, 15.0, 1.0
    limits = {"pos_min": -INF, "pos_max": INF, "vel_min": -10.0, "vel_max": vmax,
              "acc_min": -amax, "acc_max": amax, "jerk_min": -1e5, "jerk_max": 1e5}
    # (dt/2) a (a + A) + (dt/2) a^2 = vmax (a + A)  ->  dt a^2 + (dt A/2 - vmax) a - vmax A = 0
    qa, qb, qc = dt, dt * amax / 2 - vmax, -vmax * amax
    expected = (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
    lo, hi = oracle.exact_range(limits, dt, 0.0, 0.0, 0.0)
    assert hi == pytest.approx(expected, abs=1e-6)
    assert lo == pytest.approx(-amax, abs=1e-9)


STATES = [
    # (joint, dt, (p, v, a))
    (IIWA_J1, 0.25, (0.0, 0.0, 0.0)),
    (IIWA_J1, 0.25, (2.0, 1.2, 4.0)),         # heading for the upper position limit
    (IIWA_J4, 0.25, (-1.5, -2.0, 3.0)),
    (IIWA_J1, 0.05, (2.6, 1.0, -2.0)),
    (IIWA_J4, 0.05, (1.9, 0.4, 6.0)),
]


@pytest.mark.parametrize("joint, dt, state", STATES)
def test_continuations_are_safe_in_continuous_time(joint, dt, state):
    limits = iiwa_limits(joint, dt)
    r = oracle.exact_range(limits, dt, *state, return_sequence=True)
    assert r.lo <= r.hi
    assert r.slack == pytest.approx(0.5e-9)       # no recovery retry needed here
    assert len(r.seq_hi) == oracle.default_horizon(limits, dt)
    assert_safe(limits, dt, state, r.seq_hi, r.hi)
    assert_safe(limits, dt, state, r.seq_lo, r.lo)


def test_mirrored_state_gives_mirrored_range():
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    lo, hi = oracle.exact_range(limits, dt, 2.0, 1.2, 4.0)
    mlo, mhi = oracle.exact_range(limits, dt, -2.0, -1.2, -4.0)
    assert mlo == pytest.approx(-hi, abs=1e-7)
    assert mhi == pytest.approx(-lo, abs=1e-7)


def test_longer_horizon_changes_nothing():
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    n = oracle.default_horizon(limits, dt)
    for state in [(2.0, 1.2, 4.0), (-2.5, -1.0, -10.0)]:
        lo, hi = oracle.exact_range(limits, dt, *state)
        lo2, hi2 = oracle.exact_range(limits, dt, *state, horizon=2 * n)
        assert lo2 == pytest.approx(lo, abs=1e-7)
        assert hi2 == pytest.approx(hi, abs=1e-7)


def test_unrecoverable_states_give_nan():
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    # at the upper position limit at full speed: the position limit must break
    lo, hi = oracle.exact_range(limits, dt, limits["pos_max"], limits["vel_max"], 0.0)
    assert math.isnan(lo) and math.isnan(hi)
    # faster than the velocity limit and still accelerating
    r = oracle.exact_range(limits, dt, 0.0, 1.1 * limits["vel_max"], 15.0, return_sequence=True)
    assert math.isnan(r.lo) and r.seq_hi is None


def test_batch_matches_single_calls_and_rollout_stays_recoverable():
    # A rollout that always takes an end of the range reaches states with no slack
    # at all; the oracle must keep finding them recoverable (recover_slack).
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    rng = np.random.default_rng(0)
    p = v = a = 0.0
    states = []
    for _ in range(12):
        states.append((p, v, a))
        lo, hi = oracle.exact_range(limits, dt, p, v, a)
        assert not math.isnan(lo)
        a1 = hi if rng.uniform() < 0.5 else lo
        p, v, a = p + v * dt + dt * dt * (2 * a + a1) / 6, v + dt * (a + a1) / 2, a1
    blo, bhi = oracle.exact_range_batch(limits, dt, states)
    singles = np.array([oracle.exact_range(limits, dt, *s) for s in states[:4]])
    np.testing.assert_allclose(blo[:4], singles[:, 0], atol=1e-7)
    np.testing.assert_allclose(bhi[:4], singles[:, 1], atol=1e-7)
    assert np.all(blo <= bhi)


def test_bad_inputs_raise():
    dt = 0.25
    limits = iiwa_limits(IIWA_J1, dt)
    with pytest.raises(KeyError):
        oracle.exact_range({k: v for k, v in limits.items() if k != "jerk_max"}, dt, 0, 0, 0)
    with pytest.raises(ValueError):
        oracle.exact_range(dict(limits, vel_min=0.1), dt, 0, 0, 0)
    with pytest.raises(ValueError):
        oracle.exact_range(limits, 0.0, 0, 0, 0)
