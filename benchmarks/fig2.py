"""The paper's Fig. 2: the largest safe acceleration at every step vs Ruckig, one joint.

``python benchmarks/fig2.py [--freqs 300,10,4] [--seconds 4] [--joint 3]``

From rest at 0, each iiwa joint in turn is driven toward its upper position
limit at 300, 10 and 4 Hz decision steps by

* ours: the upper end of the safe acceleration range at every decision step
  (action +1), from the C path (``jaxsafe.native``);
* Ruckig: a jerk-limited time-optimal trajectory to the position limit at
  zero velocity and acceleration, recomputed at every decision step from the
  current state; its acceleration one step ahead is the next setpoint
  (``peers.ruckig_step_toward``).

Both are executed the same way: the acceleration moves linearly between
setpoints (the motion the paper's method and robot controllers assume).
Continuous-time extrema are exact (``jaxsafe.interval_extrema``). Reported per
method and frequency: position overshoot (max position - limit, rad and % of
the span; <= 0 means no overshoot), the closest approach to the position limit,
the peak velocity against its limit, the time to reach 99.9% of the position
limit, and flagged steps (ours: status not OK; Ruckig: RuckigError, after
which the setpoint is 0), for every joint; the plot shows ``--joint`` (0-based;
joint 4 by default). Writes ``benchmarks/results/fig2.png`` and ``fig2.json``/``.md``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from peers import ruckig_step_toward  # noqa: E402
from throughput import RESULTS, machine  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import native  # noqa: E402

# A violation counts as an overshoot above the library's float64 guarantee (fraction
# of the span, as in tests/test_safety.py); below it is rounding at the limit.
OVERSHOOT_TOL = 1e-9
SAMPLES_PER_STEP_PLOT = 16  # points per interval in the plot only (numbers are exact)


def joint_limits(dt: float, joint: int) -> js.JointLimits:
    full = js.JointLimits.iiwa7(dt)
    return js.JointLimits(**{k: np.asarray(v)[joint:joint + 1] for k, v in vars(full).items()})


def drive(method: str, freq: float, seconds: float, joint: int):
    """Setpoints and states (steps + 1,) of one joint, from rest at 0."""
    import ruckig

    dt = 1.0 / freq
    limits = joint_limits(dt, joint)
    prep = native.prepare(limits, dt)
    steps = int(round(seconds * freq))
    pos, vel, acc = np.zeros(1), np.zeros(1), np.zeros(1)
    states, flagged = [(0.0, 0.0, 0.0)], 0  # flagged: our status != OK, or Ruckig errors
    target = np.asarray(limits.pos_max)
    for _ in range(steps):
        if method == "ours":
            _, hi, status = prep.range_with_status(pos, vel, acc)
            a1 = hi
            flagged += int(status[0] != 0)
        else:
            # ruckig_step_toward works on the first n iiwa joints: pad up to `joint`.
            n = joint + 1
            pad = lambda x: np.concatenate([np.zeros(joint), x])
            tgt = np.concatenate([np.zeros(joint), target])
            try:
                a1 = ruckig_step_toward(freq, pad(pos), pad(vel), pad(acc), tgt)[joint:n]
            except ruckig.RuckigError:
                # Seen at 300 Hz within ~1e-4 rad of the target at ~1e-13 rad/s:
                # Ruckig rejects the state; hold the acceleration at 0 and count it.
                a1 = np.zeros(1)
                flagged += 1
        p1, v1 = js.step(pos, vel, acc, a1, dt)
        pos, vel, acc = np.asarray(p1), np.asarray(v1), np.asarray(a1, np.float64)
        states.append((float(pos[0]), float(vel[0]), float(acc[0])))
    return np.array(states), flagged


def metrics(states: np.ndarray, freq: float, joint: int) -> dict:
    dt = 1.0 / freq
    lim = joint_limits(dt, joint)
    p_max, v_max = float(lim.pos_max[0]), float(lim.vel_max[0])
    p, v, a = states[:-1].T
    ext = js.interval_extrema(p, v, a, states[1:, 2], dt)
    pos_peak = float(np.max(ext.pos_max))
    vel_peak = float(np.max(ext.vel_max))
    vel_low = float(np.min(ext.vel_min))
    span_p, span_v = 2 * p_max, 2 * v_max
    viol = js.trajectory_violations(lim, dt, 0.0, 0.0, 0.0, states[1:, 2:3])
    return {
        "pos_peak_rad": pos_peak,
        "pos_overshoot_rad": pos_peak - p_max,
        "pos_overshoot_pct_span": 100 * (pos_peak - p_max) / span_p,
        "pos_closest_gap_rad": max(p_max - pos_peak, 0.0),
        "vel_peak": vel_peak,
        "vel_peak_over_limit_pct_span": 100 * max(vel_peak - v_max, 0.0) / span_v,
        "vel_peak_fraction_of_limit": vel_peak / v_max,
        "vel_min_over_limit_pct_span": 100 * max(-v_max - vel_low, 0.0) / span_v,
        "time_to_reach_s": _time_to_reach(ext.pos_max, p_max, dt),
        "violation_fraction_of_span": {k: float(np.max(getattr(viol, k))) for k in viol._fields},
    }


REACH_FRACTION = 0.999  # "reached the limit": within 0.1% of pos_max


def _time_to_reach(pos_max_per_interval, p_max: float, dt: float) -> float | None:
    """End of the first interval whose peak reaches REACH_FRACTION of pos_max (s)."""
    hit = np.flatnonzero(np.asarray(pos_max_per_interval) >= REACH_FRACTION * p_max)
    return None if hit.size == 0 else float((hit[0] + 1) * dt)


def dense(states: np.ndarray, freq: float):
    """Position and velocity sampled inside every interval, for the plot."""
    dt = 1.0 / freq
    p, v, a = (states[:-1, k][:, None] for k in range(3))
    a1 = states[1:, 2][:, None]
    s = np.linspace(0, 1, SAMPLES_PER_STEP_PLOT, endpoint=False)[None, :]
    pp, vv, _ = js.interpolate(p, v, a, a1, dt, s * dt)
    t = (np.arange(len(p))[:, None] + s) * dt
    return t.ravel(), np.asarray(pp).ravel(), np.asarray(vv).ravel()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freqs", default="300,10,4")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--joint", type=int, default=3, help="plotted joint (0-based)")
    args = parser.parse_args(argv)
    freqs = [float(f) for f in args.freqs.split(",")]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(freqs), figsize=(4.2 * len(freqs), 6), sharex=True)
    axes = np.atleast_2d(axes).reshape(2, len(freqs))
    results = []
    for col, freq in enumerate(freqs):
        lim = joint_limits(1.0 / freq, args.joint)
        for method, style in (("ours", "-"), ("ruckig", "--")):
            for joint in range(len(js.limits.IIWA7["pos"])):
                states_j, flagged = drive(method, freq, args.seconds, joint)
                m = metrics(states_j, freq, joint)
                m.update(method=method, freq=freq, joint=joint + 1, flagged_steps=flagged)
                results.append(m)
                if joint == args.joint:
                    states = states_j
            t, pp, vv = dense(states, freq)
            label = "ours (largest safe acc.)" if method == "ours" else "Ruckig (to limit, v=0)"
            axes[0, col].plot(t, pp, style, label=label)
            axes[1, col].plot(t, vv, style, label=label)
        for row, value in ((0, float(lim.pos_max[0])), (1, float(lim.vel_max[0]))):
            axes[row, col].axhline(value, color="k", lw=0.8, ls=":")
        axes[0, col].set_title(f"{freq:g} Hz")
        axes[1, col].set_xlabel("time [s]")
    axes[0, 0].set_ylabel(f"joint {args.joint + 1} position [rad]")
    axes[1, 0].set_ylabel("velocity [rad/s]")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "fig2.png", dpi=120)
    lines = ["# Fig. 2: each iiwa joint driven to its upper position limit from rest "
             f"(plot: joint {args.joint + 1})",
             "", f"Machine: {machine()}", "",
             "Exact continuous-time extrema; overshoot > 0 means the limit was exceeded. "
             "% of span: of pos_max - pos_min or vel_max - vel_min.", "",
             "| freq | method | joint | pos overshoot rad (% span) | closest gap to pos limit "
             "rad | peak vel / v_max | vel over limit % span | time to 99.9% of pos limit s | "
             "flagged steps |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(
            f"| {r['freq']:g} Hz | {r['method']} | {r['joint']} | {r['pos_overshoot_rad']:+.3e} "
            f"({r['pos_overshoot_pct_span']:+.3f}%) | {r['pos_closest_gap_rad']:.3e} | "
            f"{r['vel_peak_fraction_of_limit']:.4f} | {r['vel_peak_over_limit_pct_span']:.3f} | "
            f"{'never' if r['time_to_reach_s'] is None else format(r['time_to_reach_s'], '.3f')}"
            f" | {r['flagged_steps']} |")
    lines += ["", "Overshoots of order 1e-14 rad are float64 rounding at the limit (the "
              "guarantee: at most 1e-9 of the span). After reaching the limit, always taking "
              "the largest safe acceleration makes ours brake and push again near the limit "
              "(it never stops exactly at rest there).",
              "Ruckig's setpoint is its acceleration one step ahead, executed as a linear "
              "ramp like ours. At 4 Hz its plan from rest reaches v_max within one step with "
              "the acceleration back at 0, so every setpoint is 0 and the joint never moves "
              "(joint 1; the others move but fall short). Its 300 Hz overshoots (joints 2, 5) "
              "happen before any RuckigError step."]
    summary = ["", "| freq | method | joints overshooting pos | worst pos overshoot rad | "
               "joints over v_max | worst vel over limit % span | joints reaching 99.9% | "
               "flagged steps (all joints) |",
               "|---|---|---|---|---|---|---|---|"]
    for freq in freqs:
        for method in ("ours", "ruckig"):
            rs = [r for r in results if r["freq"] == freq and r["method"] == method]
            viol = lambda r, k: r["violation_fraction_of_span"][k] > OVERSHOOT_TOL
            over = [r["joint"] for r in rs if viol(r, "pos")]
            vover = [r["joint"] for r in rs if viol(r, "vel")]
            reach = [r["joint"] for r in rs if r["time_to_reach_s"] is not None]
            summary.append(
                f"| {freq:g} Hz | {method} | {over or '-'} | "
                f"{max(r['pos_overshoot_rad'] for r in rs):+.3e} | {vover or '-'} | "
                f"{max(r['vel_peak_over_limit_pct_span'] for r in rs):.3f} | {reach or '-'} | "
                f"{sum(r['flagged_steps'] for r in rs)} |")
    summary.append("")
    summary.append("Overshooting: the exact continuous-time checker "
                   "(jaxsafe.trajectory_violations) reports a violation above "
                   f"{OVERSHOOT_TOL:g} of the span (below that: float64 rounding at the limit).")
    text = "\n".join(lines[:6] + summary + lines[6:]) + "\n"
    print(text)
    (RESULTS / "fig2.md").write_text(text)
    (RESULTS / "fig2.json").write_text(json.dumps(
        {"joint": args.joint, "seconds": args.seconds, "rows": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
