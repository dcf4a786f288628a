"""Against the exact LP oracle: never wider than the exact range, and tight
from rest (the full per-frequency table is benchmarks/tightness.py)."""

import numpy as np
import pytest
from helpers import joint_limits
from oracle import exact_range

import jaxsafe as js

OUTSIDE_TOL = 1e-6  # rad/s^2: the oracle's own tolerance (1e-9 of the spans) in setpoint units


@pytest.mark.parametrize("freq", [2.5, 4.0, 20.0])
def test_never_wider_than_exact_on_rollout_states(freq):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    rng = np.random.default_rng(int(freq * 10))
    acts = rng.uniform(-1, 1, (int(6 * freq) + 5, 1, 7))
    z = np.zeros((1, 7))
    tr = js.rollout(limits, dt, z, z, z, acts)
    for t in rng.integers(1, acts.shape[0], 4):
        j = int(rng.integers(0, 7))
        p, v, a = (float(x[t, 0, j]) for x in (tr.pos, tr.vel, tr.acc))
        lim = joint_limits(limits, j)
        lo_x, hi_x = exact_range(lim, dt, p, v, a)
        lo, hi = float(tr.acc_lo[t, 0, j]), float(tr.acc_hi[t, 0, j])
        assert hi <= hi_x + OUTSIDE_TOL and lo >= lo_x - OUTSIDE_TOL


@pytest.mark.parametrize("freq", [4.0, 10.0])
def test_exact_from_rest(freq):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    z = np.zeros(7)
    lo, hi = js.safe_acceleration_range(limits, dt, z, z, z)
    for j in (0, 3, 6):
        lim = joint_limits(limits, j)
        lo_x, hi_x = exact_range(lim, dt, 0.0, 0.0, 0.0)
        assert (float(hi[j]) - float(lo[j])) / (hi_x - lo_x) >= 0.999


def test_alternation_count_of_the_tightness_benchmark():
    """benchmarks/tightness.py's 'smooth' split counts sign alternations of
    an exact continuation, ignoring setpoints within 5% of acc_max of 0."""
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    from tightness import ALTERNATION_STEPS, alternations

    assert alternations([5.0, 3.0, -4.0, -0.5, 0.4, 0.0], 10.0) == 1  # one crossing
    assert alternations([5.0, -9.0, 9.0, -9.0, 0.0], 10.0) == 3  # chattering
    assert alternations([5.0, -9.0, 2.0, 0.3, -0.3], 10.0) == 2  # an overshooting return
    late = [1.0] * ALTERNATION_STEPS + [-1.0]
    assert alternations(late, 10.0) == 0  # only the first ALTERNATION_STEPS count
