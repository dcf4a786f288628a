"""Reference states and JAX float64 ranges for tests/test_native.py (run as a script).

``python tests/native_reference.py OUT.npz`` writes states reachable from JAX
rollouts (random actions, several frequencies, iiwa and random asymmetric
limits, a continuous joint) and random states inside the limits, with the
JAX float64 range and status of each. ``tests/test_native.py`` runs it in a
subprocess with XLA's value-changing rewrites off (FMA contraction via
``--xla_cpu_max_isa=SSE4_2``, the algebraic simplifier via
``--xla_disable_hlo_passes=algsimp``), so that JAX evaluates the expressions
exactly as written, as IEEE float64, like the C path.
"""

from __future__ import annotations

import os
import sys

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from helpers import random_limits  # noqa: E402

import jaxsafe as js  # noqa: E402

FREQUENCIES = (2.5, 4.0, 10.0, 20.0, 240.0)
BATCH = 24  # rollouts per frequency and limit set
STEPS = 40  # decision steps per rollout
RANDOM_STATES = 1000  # per frequency and limit set, uniform inside the limits


def _limit_sets(freq: float) -> dict[str, js.JointLimits]:
    dt = 1.0 / freq
    iiwa = js.JointLimits.iiwa7(dt)
    rand = random_limits(int(freq * 10), 7, dt)
    fields = {k: np.array(v, np.float64) for k, v in vars(rand).items()}
    fields["pos_min"][6], fields["pos_max"][6] = -np.inf, np.inf  # a continuous joint
    return {"iiwa": iiwa, "random": rand, "continuous": js.JointLimits(**fields)}


@jax.jit
def _rollout(limits, dt, pos0, acts):
    zero = jnp.zeros_like(pos0)
    return js.rollout(limits, dt, pos0, zero, zero, acts)


@jax.jit
def _range(limits, dt, pos, vel, acc):
    return js.safe_acceleration_range_with_status(limits, dt, pos, vel, acc)


def _finite(x, fallback):
    return np.where(np.isfinite(x), x, fallback)


def generate(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {k: [] for k in ("dt", "pos", "vel", "acc", "lo", "hi", "status", "set", "lim")}
    for fi, freq in enumerate(FREQUENCIES):
        dt = 1.0 / freq
        for si, limits in enumerate(_limit_sets(freq).values()):
            lim = {k: np.asarray(v, np.float64) for k, v in vars(limits).items()}
            pmin, pmax = _finite(lim["pos_min"], -3.0), _finite(lim["pos_max"], 3.0)
            pos0 = pmin + rng.uniform(0, 1, (BATCH, 7)) * (pmax - pmin)
            acts = rng.uniform(-1, 1, (STEPS, BATCH, 7))
            tr = _rollout(limits, dt, pos0, acts)
            pos, vel, acc = (np.asarray(x).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc))
            # Random states inside the limits (some outside the safe set: flagged).
            u = lambda lo, hi: lo + rng.uniform(0, 1, (RANDOM_STATES, 7)) * (hi - lo)
            pos = np.concatenate([pos, u(pmin, pmax)])
            vel = np.concatenate([vel, u(lim["vel_min"], lim["vel_max"])])
            acc = np.concatenate([acc, u(lim["acc_min"], lim["acc_max"])])
            lo, hi, status = (np.asarray(x) for x in _range(limits, dt, pos, vel, acc))
            n = pos.shape[0]
            out["dt"].append(np.full(n, dt))
            out["set"].append(np.full(n, fi * 10 + si))
            out["lim"].append(np.stack([np.broadcast_to(lim[k], (n, 7)) for k in lim], -1))
            for key, val in (("pos", pos), ("vel", vel), ("acc", acc), ("lo", lo), ("hi", hi),
                             ("status", status)):
                out[key].append(val)
    return {k: np.concatenate(v) for k, v in out.items()}


if __name__ == "__main__":
    np.savez(sys.argv[1], **generate(), xla_flags=os.environ.get("XLA_FLAGS", ""))
