"""How far the C path is from the *default* jitted JAX float64 range, and why.

``python benchmarks/native_vs_jit.py [--freqs 2.5,4,10,240] [--states 100000]``

The C path ports ``jaxsafe/{certificates,search,ranges}.py`` operation by operation (IEEE float64,
no contraction). With default XLA flags, jit contracts multiply-adds into FMAs
(on CPUs that have them) and its algebraic simplifier rewrites a few
expressions; both change last bits, and where the root finder's accept test is
within those bits of its threshold the iterations diverge (by up to the
solver's resolution, not a safety matter: both results are accepted points).
This script measures, on reachable iiwa states in this process's XLA
configuration, the fraction of joint-states where C and jit agree bitwise and
within 1e-12 relative, the largest difference, and status agreement. Run it
again with ``XLA_FLAGS="--xla_cpu_use_fusion_emitters=false
--xla_cpu_max_isa=SSE4_2 --xla_disable_hlo_passes=algsimp"`` to see them
agree exactly. Writes ``benchmarks/results/native_vs_jit_<tag>.md/json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from throughput import RESULTS, machine, reachable_states  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import native  # noqa: E402

RTOL = 1e-12  # the equality criterion


def compare(freq: float, n: int) -> dict:
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    p, v, a = reachable_states(freq, n)
    f = jax.jit(lambda p, v, a: js.safe_acceleration_range_with_status(limits, dt, p, v, a))
    jlo, jhi, jst = (np.asarray(x) for x in f(p, v, a))
    clo, chi, cst = native.safe_acceleration_range_with_status(limits, dt, p, v, a)
    diff = np.maximum(np.abs(clo - jlo), np.abs(chi - jhi))
    mag = np.maximum(np.maximum(np.abs(jlo), np.abs(jhi)), np.finfo(np.float64).tiny)
    rel = diff / mag
    span = np.asarray(limits.acc_max - limits.acc_min)
    return {"freq": freq, "joint_states": int(diff.size),
            "bitwise_equal_fraction": float(np.mean(diff == 0)),
            "within_rtol_fraction": float(np.mean(rel <= RTOL)),
            "max_rel": float(rel.max()), "max_abs": float(diff.max()),
            "max_fraction_of_acc_span": float((diff / span).max()),
            "status_equal_fraction": float(np.mean(cst == jst))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freqs", default="2.5,4,10,240")
    parser.add_argument("--states", type=int, default=100_000, help="7-joint states per freq")
    parser.add_argument("--tag", default="cpu_default_flags")
    args = parser.parse_args(argv)
    rows = [compare(float(f), args.states) for f in args.freqs.split(",")]
    info = machine()
    info["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    lines = ["# C path vs jitted JAX float64 (iiwa random-action rollout states)", "",
             f"Machine: {info}", "",
             "| freq | joint-states | bitwise equal | within 1e-12 rel | max rel | "
             "max abs (rad/s^2) | max / acc span | status equal |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['freq']:g} Hz | {r['joint_states']} | "
                     f"{100 * r['bitwise_equal_fraction']:.2f}% | "
                     f"{100 * r['within_rtol_fraction']:.2f}% | {r['max_rel']:.2e} | "
                     f"{r['max_abs']:.2e} | {r['max_fraction_of_acc_span']:.2e} | "
                     f"{100 * r['status_equal_fraction']:.3f}% |")
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"native_vs_jit_{args.tag}.md").write_text(text)
    (RESULTS / f"native_vs_jit_{args.tag}.json").write_text(json.dumps(
        {"machine": info, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
