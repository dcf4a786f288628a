"""The paper's Table IV on this machine: compute time to generate a 1000 s trajectory.

``python benchmarks/table4.py [--seconds 1000] [--freqs 240,120,20,10] [--hidden 256,256]``

One 7-joint iiwa trajectory of ``--seconds`` seconds at each decision frequency,
split as in the paper into action prediction (a policy MLP of training size:
observation ``(pos / pos_max, vel / vel_max, acc / acc_max)``, 21 inputs,
``--hidden`` tanh layers, 7 tanh outputs, random float32 weights, float32 as a
trained policy runs), safety checks (the
safe acceleration range) and the rest (mapping the action onto the range,
integrating the state, bookkeeping), on two paths:

* C path: one decision step at a time, as on a robot: the MLP in float32
  numpy, the range from ``jaxsafe.native`` (``Prepared.range_with_status``),
  the action mapping and state update by ``Prepared.apply`` (C, in place);
  the policy and the range are each timed with ``perf_counter`` around them,
  the rest is the loop's total minus those.
* batched JAX path: the same total number of decision steps as ``--envs``
  parallel trajectories of ``seconds / envs`` each, one jitted ``lax.scan``
  (float64; compile time excluded). The split comes from three more scans of
  the same length: MLP and state update only, range and state update only,
  and state update only (rest); action prediction = (MLP-only - rest-only),
  safety = (range-only - rest-only). The full scan's time is the total.

Paper (i7-8700K + GTX 1080 Ti, 1000 s): 240 Hz 544 s (194 / 187 / 163),
120 Hz 284 s, 20 Hz 71 s, 10 Hz 49 s. Writes
``benchmarks/results/table4_<tag>.md/json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()
# One decision step is a 1 x 256 matrix-vector product: BLAS threads only add overhead.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from throughput import RESULTS, machine  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import native  # noqa: E402

PAPER = {240.0: (544.0, 194.0, 187.0, 163.0), 120.0: (284.0, 96.0, 93.0, 95.0),
         20.0: (71.0, 16.0, 16.0, 39.0), 10.0: (49.0, 8.0, 8.0, 33.0)}
N_JOINTS = 7


def mlp_params(hidden: tuple[int, ...], seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random float32 weights (LeCun-normal) of a 21 -> hidden... -> 7 MLP."""
    rng = np.random.default_rng(seed)
    sizes = (3 * N_JOINTS, *hidden, N_JOINTS)
    return [(rng.normal(0, 1 / np.sqrt(m), (m, n)).astype(np.float32), np.zeros(n, np.float32))
            for m, n in zip(sizes[:-1], sizes[1:])]


class NumpyPolicy:
    """The MLP in float32 numpy with preallocated buffers (no allocation per step)."""

    def __init__(self, params):
        self.params = params
        self.obs = np.empty(3 * N_JOINTS, np.float32)
        self.bufs = [np.empty(w.shape[1], np.float32) for w, _ in params]
        self.action = np.empty(N_JOINTS, np.float64)

    def __call__(self, state: np.ndarray, inv_scale: np.ndarray) -> np.ndarray:
        """Action (7,) float64 for the state ``(3, 7)`` (pos, vel, acc rows)."""
        np.multiply(state.reshape(-1), inv_scale, out=self.obs, casting="same_kind")
        x = self.obs
        for (w, b), h in zip(self.params, self.bufs):
            np.matmul(x, w, out=h)
            np.add(h, b, out=h)
            np.tanh(h, out=h)
            x = h
        self.action[:] = x
        return self.action


def mlp_jax(params, obs):
    x = obs.astype(jnp.float32)
    for w, b in params:
        x = jnp.tanh(x @ w + b)
    return x.astype(obs.dtype)


def c_path(freq: float, seconds: float, params) -> dict:
    """Seconds spent in each part for one trajectory, one step at a time."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    prep = native.prepare(limits, dt)
    inv_scale = 1.0 / np.concatenate([limits.pos_max, limits.vel_max, limits.acc_max])
    policy = NumpyPolicy(params)
    state = np.zeros((3, N_JOINTS))  # rows: pos, vel, acc (contiguous views)
    pos, vel, acc = state
    steps = int(round(seconds * freq))
    clock = time.perf_counter
    t_policy = t_safety = 0.0
    flagged = 0
    start = clock()
    for _ in range(steps):
        t0 = clock()
        action = policy(state, inv_scale)
        t1 = clock()
        lo, hi, status = prep.range_with_status(pos, vel, acc)
        t2 = clock()
        t_policy += t1 - t0
        t_safety += t2 - t1
        flagged += int(status.any())
        prep.apply(pos, vel, acc, action, lo, hi)  # eq. (5) and the step, in place (C)
    total = clock() - start
    return {"total_s": total, "policy_s": t_policy, "safety_s": t_safety,
            "rest_s": total - t_policy - t_safety, "steps": steps, "flagged_steps": flagged}


def _scan(freq: float, steps: int, envs: int, params, use_policy: bool, use_range: bool):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    scale = jnp.concatenate([jnp.asarray(limits.pos_max), jnp.asarray(limits.vel_max),
                             jnp.asarray(limits.acc_max)])
    jparams = [(jnp.asarray(w), jnp.asarray(b)) for w, b in params]
    amax = jnp.asarray(limits.acc_max)

    def body(state, _):
        p, v, a = state
        if use_policy:
            action = mlp_jax(jparams, jnp.concatenate([p, v, a], axis=-1) / scale)
        else:
            action = jnp.full_like(p, 0.3)
        if use_range:
            lo, hi = js.safe_acceleration_range(limits, dt, p, v, a)
        else:  # a stand-in range of the same shape, no safety
            lo, hi = -amax * jnp.ones_like(p), amax * jnp.ones_like(p)
        a1 = js.action_to_acceleration(action, lo, hi)
        p1, v1 = js.step(p, v, a, a1, dt)
        return (p1, v1, a1), None

    @jax.jit
    def run(p0):
        z = jnp.zeros_like(p0)
        return jax.lax.scan(body, (p0, z, z), None, length=steps)[0]

    p0 = jnp.zeros((envs, N_JOINTS))
    jax.block_until_ready(run(p0))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(run(p0 + 0.0))
    return time.perf_counter() - t0


def jax_path(freq: float, seconds: float, params, envs: int) -> dict:
    total_steps = int(round(seconds * freq))
    steps = -(-total_steps // envs)
    t_full = _scan(freq, steps, envs, params, True, True)
    t_pol = _scan(freq, steps, envs, params, True, False)
    t_rng = _scan(freq, steps, envs, params, False, True)
    t_rest = _scan(freq, steps, envs, params, False, False)
    return {"total_s": t_full, "policy_s": max(t_pol - t_rest, 0.0),
            "safety_s": max(t_rng - t_rest, 0.0), "rest_s": t_rest,
            "steps": steps * envs, "envs": envs, "scan_length": steps}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1000.0)
    parser.add_argument("--freqs", default="240,120,20,10")
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--tag", default="cpu")
    args = parser.parse_args(argv)
    freqs = [float(f) for f in args.freqs.split(",")]
    hidden = tuple(int(h) for h in args.hidden.split(","))
    params = mlp_params(hidden)
    info = machine()
    info["loadavg_start"] = os.getloadavg()
    rows = []
    for freq in freqs:
        for name, res in (("C (numpy MLP, 1 step at a time)", c_path(freq, args.seconds, params)),
                          (f"JAX batched ({args.envs} envs, scan)",
                           jax_path(freq, args.seconds, params, args.envs))):
            paper = PAPER.get(freq)
            # The paper's time for a trajectory of the same length (it reports 1000 s).
            paper_s = None if paper is None else paper[0] * args.seconds / 1000.0
            res.update(freq=freq, path=name, paper_total_s=paper_s,
                       speedup_vs_paper=None if paper is None else paper_s / res["total_s"])
            rows.append(res)
            print(f"{freq:g} Hz {name}: {res['total_s']:.2f} s", flush=True)
    info["loadavg_end"] = os.getloadavg()
    lines = [f"# Table IV: compute time for a {args.seconds:g} s trajectory (7-joint iiwa)", "",
             f"Machine: {info}", "",
             f"Policy MLP 21 -> {' -> '.join(map(str, hidden))} -> 7 (tanh), float32; ranges "
             "and states float64. "
             "Seconds (and share of the total).", "",
             "| freq | path | total | action prediction | safety checks | rest "
             "| paper, same length "
             "| x faster than paper |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        share = lambda k, r=r: f"{r[k]:.2f} ({100 * r[k] / r['total_s']:.0f}%)"
        paper = "-" if r["paper_total_s"] is None else f"{r['paper_total_s']:g}"
        speed = "-" if r["speedup_vs_paper"] is None else f"{r['speedup_vs_paper']:.0f}"
        lines.append(f"| {r['freq']:g} Hz | {r['path']} | {r['total_s']:.2f} | "
                     f"{share('policy_s')} | {share('safety_s')} | {share('rest_s')} | "
                     f"{paper} | {speed} |")
    lines += ["", "JAX split: action prediction and safety are differences of separate scans "
              "(MLP only, range only) over a scan with neither, so the parts need not add up "
              "to the total of the full scan exactly.",
              "Paper (i7-8700K, GTX 1080 Ti): 240 Hz 544 s = 194 + 187 + 163; 120 Hz 284 s; "
              "20 Hz 71 s; 10 Hz 49 s."]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"table4_{args.tag}.md").write_text(text)
    (RESULTS / f"table4_{args.tag}.json").write_text(json.dumps(
        {"machine": info, "seconds": args.seconds, "hidden": hidden, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
