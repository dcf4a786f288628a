"""How far the bracketing solve stops from the root, against its iteration count.

``python benchmarks/solver_convergence.py [--iterations 12,20,24] [--freqs 1,2.5,10,240]``

For each frequency, both ends of every joint state of a random iiwa rollout
(float64, 64 robots x 60 steps of uniform random actions; the shape of
``tests/test_grad.py``'s states, not its action draw) are
solved with ``jaxsafe.Solver(iterations=...)`` at each count, and against 40
iterations, with ``--weights`` (default: ``search.ROOT_WEIGHTS`` for float64;
files before session 41 are Illinois', ``_cpu_s41`` is Anderson-Bjorck's).
Per count it reports the ends the solve calls a root (case 0)
whose residual is still more than 1e-9 / 1e-12 of the span below the
search target (there the implicit-function gradient is not the derivative
of the returned point; the target is tolerances.SEARCH_MARGIN below the
acceptance level since session 20),
and the largest shortfall of the end against 40 iterations (rad/s^2, the
tightness lost). The bracketing loop is rolled here (``Solver(unroll=False)``)
so that each count compiles in seconds; the values do not depend
on it. Prints a table and writes
``benchmarks/results/solver_convergence_<tag>.md``.
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import platform

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import certificates, ranges, search  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
REFERENCE_ITERATIONS = 40
GAPS = (1e-9, 1e-12)  # of the span: a converged root is within rounding of its
# target (tol / 4 ~ 3.6e-15 since session 20; tol / 2 before)


def rollout_states(freq: float, steps: int = 60, batch: int = 64, seed: int = 3):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    z = jnp.zeros((batch, 7))
    acts = jax.random.uniform(jax.random.PRNGKey(seed), (steps, batch, 7), minval=-1, maxval=1)
    # Rolled out with the loop rolled (rollout's default range): unrolled, the
    # solve inside a scan took many minutes to compile here (session 21;
    # solver_variants_cpu_partial.md).
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a))(acts)
    flat = lambda x: x[:-1].reshape(-1, 7)
    return limits, dt, flat(tr.pos), flat(tr.vel), flat(tr.acc)


def _ends(solver, limits, dt, p, v, a):
    """``(x, residual, case)`` of both sides' solves, concatenated."""
    upper, lower = certificates.sides(limits, dt, p.dtype)
    upper, lower, p_, v_, a_, dt_ = ranges._flat_operands(
        p.shape, upper, lower, p, v, a, jnp.asarray(dt, p.dtype))
    out = []
    for side, sign in ((lower, -1.0), (upper, 1.0)):
        state = (sign * p_, sign * v_, sign * a_)
        x, _, case = search.solve(side, dt_, *state, solver)
        out.append((x, certificates.residual(side, dt_, *state, x), case))
    return [jnp.concatenate([o[k] for o in out]) for k in range(3)]


def solve_with(iterations: int, states, weights: str | None = None):
    solver = js.Solver(iterations=iterations, unroll=False, kernel="xla", weights=weights)
    return [np.asarray(e) for e in jax.jit(functools.partial(_ends, solver))(*states)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", default="12,20,24")
    parser.add_argument("--freqs", default="1,2.5,10,240")
    parser.add_argument("--weights", choices=search.WEIGHTS, default=None,
                        help="the root finder's weighting of a kept end (default: "
                             "search.ROOT_WEIGHTS for float64)")
    parser.add_argument("--tag", default="cpu")
    args = parser.parse_args(argv)
    weights = args.weights or search.ROOT_WEIGHTS[np.dtype(np.float64)]
    counts = [int(c) for c in args.iterations.split(",")]
    rows = []
    for freq in (float(f) for f in args.freqs.split(",")):
        states = rollout_states(freq)
        ref = solve_with(REFERENCE_ITERATIONS, states, weights)[0]
        for n in counts:
            x, r, case = solve_with(n, states, weights)
            short = [int(((case == 0) & (r < -gap)).sum()) for gap in GAPS]
            rows.append((freq, n, x.size, *short, float(np.max(ref - x))))
            print(f"{freq:g} Hz, {n} iterations: {short} short of the root, "
                  f"shortfall {rows[-1][-1]:.2g}", flush=True)
    cpu = platform.processor() or platform.machine()
    lines = [f"# Bracketing solve against its iteration count (float64, {weights} "
             f"weights, reference {REFERENCE_ITERATIONS} of its steps)", "",
             f"Machine: {cpu}, {jax.devices()[0].platform}, jax {jax.__version__}", "",
             "| freq (Hz) | iterations | ends | short > 1e-9 | short > 1e-12 "
             "| max shortfall (rad/s^2) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {f:g} | {n} | {e} | {a} | {b} | {s:.2g} |" for f, n, e, a, b, s in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"solver_convergence_{args.tag}.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
