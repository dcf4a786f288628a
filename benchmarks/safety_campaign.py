"""Safety at scale: many robots, random limits, every interval checked exactly.

``python benchmarks/safety_campaign.py --joint-steps 1e7 [--dtype float64]``
``python benchmarks/safety_campaign.py --replay SEED:ROBOT``

Each chunk draws ``--robots`` robots of 7 joints from a seed: asymmetric
random limits (scale of the iiwa, see ``draw_chunk``), a prediction frequency
log-uniform in [1, 1000] Hz, a jerk factor in [0.2, 1.0], a start at rest at a
random position inside the limits, and an action mode (random, bang-bang with
random switching, or constant). A ``lax.scan`` rolls all of them through
``safe_acceleration_range`` and, in the same jitted computation, checks every
interval exactly in continuous time (extrema of the quadratic velocity and the
cubic position, in float64 even for float32 rollouts), counting empty ranges,
non-finite outputs and flagged states. Prints a table and writes
``benchmarks/results/safety_campaign_<dtype>_<machine>.json`` and ``.md``
with the ten worst cases, each replayable by ``--replay SEED:ROBOT``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from throughput import machine  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe.kinematics import interval_extrema, step_compensated  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
N_JOINTS = 7
MODES = ("random", "bang", "const")
FIELDS = ("pos", "vel", "acc", "jerk")


def draw_chunk(seed: int, robots: int, steps: int, dtype):
    """Limits, dt, start positions and actions of one chunk (deterministic in seed)."""
    rng = np.random.default_rng(seed)
    shape = (robots, N_JOINTS)
    u = lambda lo, hi, s=shape: rng.uniform(lo, hi, s)
    pmax, vmax, amax = u(1.0, 3.0), u(1.0, 3.5), u(5.0, 25.0)
    pmin, vmin, amin = -pmax * u(0.6, 1.4), -vmax * u(0.6, 1.4), -amax * u(0.6, 1.4)
    freq = np.exp(u(np.log(1.0), np.log(1000.0), (robots, 1)))
    dt = 1.0 / freq
    jerk_factor = u(0.2, 1.0)
    jmax = jerk_factor * (amax - amin) / dt
    jmin = -jmax * u(0.7, 1.0)
    limits = js.JointLimits(pos_min=pmin, pos_max=pmax, vel_min=vmin, vel_max=vmax,
                            acc_min=amin, acc_max=amax, jerk_min=jmin, jerk_max=jmax)
    pos0 = pmin + u(0.0, 1.0) * (pmax - pmin)
    mode = rng.integers(0, len(MODES), (robots, 1))
    rand = rng.uniform(-1.0, 1.0, (steps, *shape))
    switch = rng.uniform(0.0, 1.0, (steps, *shape)) < np.minimum(0.2, 20.0 / freq)
    bang = np.cumprod(np.where(switch, -1.0, 1.0), axis=0)
    const = np.broadcast_to(rng.uniform(-1.0, 1.0, shape), (steps, *shape))
    acts = np.where(mode == 0, rand, np.where(mode == 1, bang, const))
    info = {"freq": freq[:, 0], "jerk_factor": jerk_factor, "mode": mode[:, 0]}
    return limits.astype(dtype), dt.astype(dtype), pos0.astype(dtype), acts.astype(dtype), info


def _excess(lo, hi, vmin, vmax):
    """Signed excess over the limits, as a fraction of the span: > 0 is a
    violation; <= 0 is none, and then says how close the motion came."""
    return jnp.maximum(hi - vmax, vmin - lo) / (vmax - vmin)


@jax.jit
def run_chunk(limits, dt, pos0, acts):
    """Roll out and check; per robot-joint worst violations and counts."""
    lim64 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), limits)
    dt64 = dt.astype(jnp.float64)

    def body(carry, action):
        (p, v, a, p_err, v_err), (p64, v64, a64, p64_lo, v64_lo), worst, worst_local, counts = carry
        lo, hi, status = js.safe_acceleration_range_with_status(limits, dt, p, v, a)
        a_next = js.action_to_acceleration(action, lo, hi)
        p1, v1, p_err, v_err = step_compensated(p, v, a, a_next, dt, p_err, v_err)
        # Exact check of the setpoint trajectory, integrated in float64.
        an64 = a_next.astype(jnp.float64)
        ext = interval_extrema(p64, v64, a64, an64, dt64)
        jerk = (an64 - a64) / dt64
        new = jnp.stack([
            _excess(ext.pos_min, ext.pos_max, lim64.pos_min, lim64.pos_max),
            _excess(ext.vel_min, ext.vel_max, lim64.vel_min, lim64.vel_max),
            _excess(an64, an64, lim64.acc_min, lim64.acc_max),
            _excess(jerk, jerk, lim64.jerk_min, lim64.jerk_max),
        ])
        # The range's own guarantee: the interval from the stored state.
        ext_s = interval_extrema(p.astype(jnp.float64), v.astype(jnp.float64), a64, an64, dt64)
        local = jnp.stack([
            _excess(ext_s.pos_min, ext_s.pos_max, lim64.pos_min, lim64.pos_max),
            _excess(ext_s.vel_min, ext_s.vel_max, lim64.vel_min, lim64.vel_max),
        ])
        # The reference itself as a double word in float64 (~1e-30 relative).
        p64n, v64n, p64_lo, v64_lo = step_compensated(p64, v64, a64, an64, dt64, p64_lo, v64_lo)
        counts = counts + jnp.stack([
            (lo > hi).sum(), (~jnp.isfinite(lo) | ~jnp.isfinite(hi)).sum(), (status != 0).sum(),
        ])
        carry = ((p1, v1, a_next, p_err, v_err), (p64n, v64n, an64, p64_lo, v64_lo),
                 jnp.maximum(worst, new),
                 jnp.maximum(worst_local, local), counts)
        return carry, None

    z = jnp.zeros_like(pos0)
    z64 = z.astype(jnp.float64)
    init = ((pos0, z, z, z, z), (pos0.astype(jnp.float64), z64, z64, z64, z64),
            jnp.full((4, *pos0.shape), -jnp.inf), jnp.full((2, *pos0.shape), -jnp.inf),
            jnp.zeros(3, jnp.int64))
    (_, _, worst, worst_local, counts), _ = jax.lax.scan(body, init, acts)
    return worst, worst_local.reshape(2, -1).max(1), counts


def campaign(joint_steps: float, robots: int, steps: int, dtype, seed0: int):
    per_chunk = robots * N_JOINTS * steps
    chunks = max(int(np.ceil(joint_steps / per_chunk)), 1)
    worst_all = np.full(4, -np.inf)
    local_all = np.full(2, -np.inf)
    counts_all = np.zeros(3, np.int64)
    cases = []  # (worst fraction, field, seed, robot)
    start = time.perf_counter()
    for c in range(chunks):
        seed = seed0 + c
        limits, dt, pos0, acts, _ = draw_chunk(seed, robots, steps, dtype)
        worst, local, counts = jax.device_get(run_chunk(limits, dt, pos0, jnp.asarray(acts)))
        worst_all = np.maximum(worst_all, worst.reshape(4, -1).max(1))
        local_all = np.maximum(local_all, local)
        counts_all += counts
        per_robot = worst.max(axis=2)  # (4, robots)
        score = per_robot.max(0)
        for r in np.argsort(score)[-10:]:
            cases.append((float(score[r]), FIELDS[int(per_robot[:, r].argmax())], seed, int(r)))
        cases = sorted(cases, reverse=True)[:10]
    seconds = time.perf_counter() - start
    return {"joint_steps": chunks * per_chunk, "chunks": chunks, "robots": robots,
            "steps": steps, "dtype": np.dtype(dtype).name, "seconds": seconds,
            "worst": dict(zip(FIELDS, map(float, worst_all))),
            "worst_from_stored_state": {"pos": float(local_all[0]), "vel": float(local_all[1])},
            "empty_ranges": int(counts_all[0]), "nonfinite_outputs": int(counts_all[1]),
            "flagged_states": int(counts_all[2]),
            "worst_cases": [{"fraction": f, "field": k, "replay": f"{s}:{r}"}
                            for f, k, s, r in cases]}


def replay(spec: str, robots: int, steps: int, dtype) -> None:
    seed, robot = (int(x) for x in spec.split(":"))
    limits, dt, pos0, acts, info = draw_chunk(seed, robots, steps, dtype)
    sel = lambda x: np.asarray(x)[robot:robot + 1]
    lim = jax.tree_util.tree_map(sel, limits)
    worst, _, counts = run_chunk(lim, sel(dt), sel(pos0), jnp.asarray(acts[:, robot:robot + 1]))
    print(f"seed {seed} robot {robot}: {info['freq'][robot]:.3f} Hz, "
          f"mode {MODES[int(info['mode'][robot])]}, jerk factors {info['jerk_factor'][robot]}")
    for k, name in enumerate(FIELDS):
        print(f"  worst signed {name} excess per joint: {np.asarray(worst[k, 0])}")
    print(f"  empty ranges {int(counts[0])}, non-finite {int(counts[1])}, "
          f"flagged {int(counts[2])}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--joint-steps", type=float, default=1e7)
    parser.add_argument("--robots", type=int, default=512)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--replay", default=None, help="SEED:ROBOT of a reported case")
    parser.add_argument("--tag", default=None)
    args = parser.parse_args(argv)
    dtype = np.dtype(args.dtype).type
    if args.replay:
        replay(args.replay, args.robots, args.steps, dtype)
        return 0
    out = campaign(args.joint_steps, args.robots, args.steps, dtype, args.seed)
    info = machine()
    out["machine"] = info
    lines = [f"# Safety campaign ({out['dtype']})", "", f"Machine: {info}", "",
             f"joint-steps checked: {out['joint_steps']:.3e} in {out['seconds']:.1f} s "
             f"({out['chunks']} chunks of {out['robots']} robots x 7 joints x {out['steps']} "
             "steps; 1-1000 Hz, jerk factor 0.2-1.0, random asymmetric limits)", "",
             "Worst signed excess over the limits as a fraction of the span (> 0: a violation;",
             "<= 0: none, and how close the motion came): of the commanded setpoint",
             "trajectory integrated exactly (float64) from the start, and of each interval from",
             "the state the rollout stored (double-word `step_compensated`, so the two agree",
             "to about 1e-11 of the span even in float32).", "",
             "| limit | setpoint trajectory | from stored state |", "|---|---|---|"]
    local = out["worst_from_stored_state"]
    lines += [f"| {k} | {v:.3e} | {local[k]:.3e} |" if k in local else f"| {k} | {v:.3e} | - |"
              for k, v in out["worst"].items()]
    lines += ["", f"empty ranges: {out['empty_ranges']}, non-finite outputs: "
              f"{out['nonfinite_outputs']}, flagged states: {out['flagged_states']}", "",
              "Ten robots closest to (or beyond) a limit (replay: "
              "`python benchmarks/safety_campaign.py --replay S:R "
              f"--robots {out['robots']} --steps {out['steps']} --dtype {out['dtype']}`):", ""]
    lines += [f"- {c['fraction']:.3e} ({c['field']}), replay {c['replay']}"
              for c in out["worst_cases"]]
    text = "\n".join(lines) + "\n"
    print(text)
    tag = args.tag or info["platform"]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"safety_campaign_{out['dtype']}_{tag}.md").write_text(text)
    (RESULTS / f"safety_campaign_{out['dtype']}_{tag}.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
