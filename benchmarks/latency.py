"""Latency per joint and decision step: the C path, its Python binding, klimits, Ruckig.

``python benchmarks/latency.py [--calls 1000000] [--freq 4] [--tag cpu] [--c-baseline REV,...]``

Same run, same machine, one core, each call timed alone:

* (a) the pure C loop: ``benchmarks/native/latency_bench.c`` (compiled here with
  ``cc -O2`` and ``-O3``, ``-ffp-contract=off``) calls ``jaxsafe_range_n`` for
  the 7 iiwa joints, timing each call with ``clock_gettime``;
* (a') with ``--c-baseline``: the same C loop built from the generated C path
  as committed at other git revisions (an earlier solver), same states;
* (b) the Python binding, 7 joints per call: ``jaxsafe.native.prepare(...)``
  once, then ``Prepared.range_with_status(pos, vel, acc)`` on 1-D float64
  arrays (outputs allocated per call), timed with ``perf_counter_ns``;
  ``Prepared.range_into`` on the same states, writing into output arrays the
  caller keeps (a control loop's way: no allocation per call); and, for
  context, the module-level call with ``JointLimits`` (validation and
  preparation every call, fewer calls);
* (c) the reference library klimits 1.1.3, its raw 7-joint
  ``calculate_valid_acceleration_range`` on prepared float64 arrays;
* (d) Ruckig 0.19: ``Ruckig(7).calculate`` of a full 7-DoF time-optimal
  trajectory to a random target at rest (inputs set outside the timer).

States: ours from random-action rollouts of the JAX library at ``--freq``
(``throughput.reachable_states``); klimits and Ruckig from klimits'
random-action rollouts (as in ``peers.py``), since they must be valid for
those libraries. Each state set is cycled to ``--calls`` calls. Reported:
median, 99th percentile and worst per call and per joint (per call / 7), and
each median as a multiple of the C -O3 median. Timer overheads are measured and
reported, not subtracted. Writes ``benchmarks/results/latency_<tag>.md/json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from throughput import RESULTS, machine, reachable_states  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import native  # noqa: E402

N_JOINTS = 7
N_STATES = 200_000  # distinct states, cycled
WARMUP = 2000  # untimed calls before each timed loop


def _stats(ns: np.ndarray) -> dict:
    us = ns.astype(np.float64) / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "worst_us": float(us.max()), "mean_us": float(us.mean()), "calls": int(us.size)}


def time_c(states, freq: float, calls: int, opt: str, workdir: pathlib.Path,
           src: pathlib.Path | None = None) -> dict:
    """(a) per-call nanoseconds of the C benchmark program, built from ``src``
    (``jaxsafe.c`` beside its ``jaxsafe.h``; default: the package's)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    exe = workdir / f"latency_bench{opt}{'_' + src.parent.name if src else ''}"
    src = src or pathlib.Path(native.source_path())
    subprocess.run([cc, opt, "-std=c99", "-ffp-contract=off", f"-I{src.parent}",
                    str(HERE / "native" / "latency_bench.c"), str(src), "-lm", "-o", str(exe)],
                   check=True)
    p, v, a = states
    blob = workdir / "states.bin"
    with open(blob, "wb") as f:
        np.array([freq], np.float64).tofile(f)
        np.array([len(p)], np.int64).tofile(f)
        np.ascontiguousarray(np.stack([p, v, a], axis=1), np.float64).tofile(f)
    out_times = workdir / "times.bin"
    out = subprocess.run([str(exe), str(blob), str(calls), str(out_times)], check=True,
                         capture_output=True, text=True).stdout
    info = dict(line.split() for line in out.splitlines())
    res = _stats(np.fromfile(out_times, np.int64))
    res["timer_overhead_us"] = float(info["timer_overhead_ns"]) / 1e3
    res["untimed_mean_us"] = float(info["untimed_mean_ns"]) / 1e3
    res["flagged_any"] = int(info["flagged"])
    return res


def _timer_overhead_ns() -> float:
    clock = time.perf_counter_ns
    d = np.empty(100_000, np.int64)
    for k in range(d.size):
        t0 = clock()
        d[k] = clock() - t0
    return float(np.median(d))


def _time_loop(call, args_list, calls: int) -> np.ndarray:
    clock = time.perf_counter_ns
    n = len(args_list)
    for k in range(min(WARMUP, calls)):
        call(*args_list[k % n])
    ns = np.empty(calls, np.int64)
    for k in range(calls):
        a = args_list[k % n]
        t0 = clock()
        call(*a)
        ns[k] = clock() - t0
    return ns


def _prepared_state_args(states, freq: float):
    """The prepared iiwa limits and each state as three 1-D C-contiguous arrays."""
    dt = 1.0 / freq
    prep = native.prepare(js.JointLimits.iiwa7(dt), dt)
    p, v, a = states
    args = [(np.ascontiguousarray(p[k]), np.ascontiguousarray(v[k]), np.ascontiguousarray(a[k]))
            for k in range(len(p))]
    return prep, args


def time_python(states, freq: float, calls: int) -> dict:
    """(b) the binding's prepared 7-joint call."""
    prep, args = _prepared_state_args(states, freq)
    res = _stats(_time_loop(prep.range_with_status, args, calls))
    res["timer_overhead_us"] = _timer_overhead_ns() / 1e3
    return res


def time_python_into(states, freq: float, calls: int) -> dict:
    """(b) the prepared 7-joint call into caller-owned output arrays."""
    prep, args = _prepared_state_args(states, freq)
    outs = (np.empty(N_JOINTS), np.empty(N_JOINTS), np.empty(N_JOINTS, np.int32))
    return _stats(_time_loop(prep.range_into, [(*a, *outs) for a in args], calls))


def time_python_module(states, freq: float, calls: int) -> dict:
    """(b') the module-level call with JointLimits (validates and prepares every call)."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    p, v, a = states
    args = [(limits, dt, p[k], v[k], a[k]) for k in range(min(len(p), calls))]
    return _stats(_time_loop(native.safe_acceleration_range_with_status, args, calls))


def _peer_states(freq: float, n: int, seed: int = 0):
    from peers import klimits_rollout

    rng = np.random.default_rng(seed)
    pos, vel, acc, _ = klimits_rollout(freq, rng.uniform(-1, 1, (n, N_JOINTS)))
    return pos[1:], vel[1:], acc[1:]


def time_klimits(freq: float, calls: int, n_states: int) -> dict:
    """(c) klimits' raw 7-joint call on prepared writable float64 arrays."""
    from peers import klimits_range

    p, v, a = _peer_states(freq, n_states)
    f = klimits_range(freq, N_JOINTS)
    args = [(np.array(p[k]), np.array(v[k]), np.array(a[k])) for k in range(len(p))]
    return _stats(_time_loop(f.limiter.calculate_valid_acceleration_range, args, calls))


def time_ruckig(freq: float, calls: int, n_states: int, seed: int = 0) -> dict:
    """(d) Ruckig(7).calculate per call; setting the inputs is outside the timer."""
    import ruckig
    from peers import IIWA_POS_MAX, _ruckig_input

    p, v, a = _peer_states(freq, n_states, seed)
    targets = np.random.default_rng(seed + 1).uniform(-0.9, 0.9, (len(p), N_JOINTS))
    targets = targets * IIWA_POS_MAX
    inp = _ruckig_input(freq, N_JOINTS, 1.0)
    otg, traj = ruckig.Ruckig(N_JOINTS), ruckig.Trajectory(N_JOINTS)
    ok = (ruckig.Result.Working, ruckig.Result.Finished)
    clock = time.perf_counter_ns
    ns = np.empty(calls, np.int64)
    bad = 0
    for k in range(-min(WARMUP, calls), calls):
        i = k % len(p)
        inp.current_position, inp.current_velocity = p[i], v[i]
        inp.current_acceleration, inp.target_position = a[i], targets[i]
        t0 = clock()
        res = otg.calculate(inp, traj)
        t1 = clock()
        if k >= 0:
            ns[k] = t1 - t0
            bad += res not in ok
    out = _stats(ns)
    out["failed_calls"] = int(bad)
    return out


def source_at(rev: str, workdir: pathlib.Path) -> pathlib.Path:
    """The generated C path (source and header) as committed at git ``rev``."""
    out = workdir / f"rev_{rev}"
    out.mkdir()
    for name in ("jaxsafe.c", "jaxsafe.h"):
        text = subprocess.run(["git", "show", f"{rev}:jaxsafe/native/{name}"], cwd=HERE,
                              check=True, capture_output=True, text=True).stdout
        (out / name).write_text(text)
    return out / "jaxsafe.c"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=1_000_000)
    parser.add_argument("--freq", type=float, default=4.0)
    parser.add_argument("--module-calls", type=int, default=20_000,
                        help="calls of the module-level JointLimits variant")
    parser.add_argument("--skip-peers", action="store_true")
    parser.add_argument("--tag", default="cpu")
    parser.add_argument("--c-baseline", metavar="REV[,REV...]",
                        help="also time the pure C loop (-O3) of the C path committed at "
                             "these git revisions, in the same run")
    args = parser.parse_args(argv)
    info = machine()
    info["loadavg_start"] = os.getloadavg()
    n_states = min(N_STATES, args.calls)
    states = reachable_states(args.freq, n_states)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for opt in ("-O2", "-O3"):
            rows[f"C {opt} (jaxsafe_range_n, 7 joints)"] = time_c(
                states, args.freq, args.calls, opt, pathlib.Path(tmp))
        for rev in args.c_baseline.split(",") if args.c_baseline else ():
            src = source_at(rev, pathlib.Path(tmp))
            rows[f"C -O3 as of {rev} (7 joints)"] = time_c(
                states, args.freq, args.calls, "-O3", pathlib.Path(tmp), src)
    rows["Python Prepared.range_with_status (7 joints)"] = time_python(
        states, args.freq, args.calls)
    rows["Python Prepared.range_into, kept outputs (7 joints)"] = time_python_into(
        states, args.freq, args.calls)
    rows["Python safe_acceleration_range_with_status(JointLimits) (7 joints)"] = \
        time_python_module(states, args.freq, args.module_calls)
    if not args.skip_peers:
        rows["klimits 1.1.3 calculate_valid_acceleration_range (7 joints)"] = time_klimits(
            args.freq, args.calls, n_states)
        rows["Ruckig 0.19 Ruckig(7).calculate (7-DoF trajectory)"] = time_ruckig(
            args.freq, args.calls, n_states)
    info["loadavg_end"] = os.getloadavg()
    base = rows["C -O3 (jaxsafe_range_n, 7 joints)"]["median_us"]
    lines = [f"# Latency per decision step ({args.freq:g} Hz iiwa states, one core)", "",
             f"Machine: {info}", "",
             "Per call (7 joints) and per joint (= per call / 7), microseconds; each call "
             "timed alone. x C: median over the C -O3 median (same run).", "",
             "| method | calls | median | p99 | worst | median/joint | p99/joint | "
             "worst/joint | x C |", "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['calls']} | {r['median_us']:.3f} | {r['p99_us']:.3f} | "
            f"{r['worst_us']:.1f} | {r['median_us'] / N_JOINTS:.3f} | "
            f"{r['p99_us'] / N_JOINTS:.3f} | {r['worst_us'] / N_JOINTS:.1f} | "
            f"{r['median_us'] / base:.2f} |")
    c3 = rows["C -O3 (jaxsafe_range_n, 7 joints)"]
    py = rows["Python Prepared.range_with_status (7 joints)"]
    lines += ["", f"C timer (clock_gettime) overhead per timed region: "
              f"{c3['timer_overhead_us'] * 1e3:.0f} ns; untimed C loop mean per call: "
              f"{c3['untimed_mean_us']:.3f} us ({c3['untimed_mean_us'] / N_JOINTS:.3f} us/joint). "
              f"Python perf_counter_ns overhead: {py['timer_overhead_us'] * 1e3:.0f} ns.",
              f"Python binding overhead over C (medians): "
              f"{py['median_us'] - c3['median_us']:.3f} us per 7-joint call.",
              "Goals (issue 3): C <= 0.1 us per joint and step; Python 7-joint call <= 3 us. "
              "Paper: 111 us per joint (i7-8700K)."]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"latency_{args.tag}.md").write_text(text)
    (RESULTS / f"latency_{args.tag}.json").write_text(json.dumps(
        {"machine": info, "freq": args.freq, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
