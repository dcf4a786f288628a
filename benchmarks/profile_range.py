"""Where the range's time goes on XLA:CPU: time per kernel (thunk) of one call.

``python benchmarks/profile_range.py [--freq 4] [--dtype float32] [--batch 4096]
[--calls 50] [--top 30] [--tag cpu]``

The jitted range on ``--batch`` x 7 reachable iiwa states
(``throughput.reachable_states``) is compiled ahead, run a few times, then
``--calls`` calls are traced with ``jax.profiler``. Each XLA thunk's events
on the runtime's threads are summed, less the events nested in them (a
``while`` spans its body's kernels), and divided by the calls; each is
named with the JAX op that XLA's metadata gives for it in the compiled
program: the op of the fusion's root instruction, so a fused solve shows
as the ``stack`` of :func:`jaxsafe.search._one_kernel` (a first pass) or
the ``slice`` of a switch branch (a gathered solve). A kernel's event spans
its parallel partitions (the process's CPU time, also given, says how many
cores were busy), and the thunks run mostly one after another here: their
times add up to about the wall time per call, also given. A tool for
finding what to speed up, not a speed claim: the wall time under the
profiler is a little above ``benchmarks/throughput.py``'s. Writes
``benchmarks/results/profile_range_<tag>.md``.
"""

from __future__ import annotations

import argparse
import collections
import os
import pathlib
import re
import tempfile
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from throughput import machine, reachable_states  # noqa: E402

import jaxsafe as js  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
WARMUP_CALLS = 20  # before tracing: thread pools and caches settle
WORKER_THREAD = "tf_XLA"  # prefix of XLA:CPU's thread names in the trace
RUNTIME_EVENTS = ("ThunkExecutor",)  # scheduling events, not kernels


def _op_names(hlo_text: str) -> dict[str, str]:
    """Instruction name -> the JAX op XLA's metadata names for it, from a
    compiled program's text (the last part of its ``op_name`` path)."""
    names = {}
    for m in re.finditer(r"%([\w.\-]+) = [^\n]*?op_name=\"([^\"]*)\"", hlo_text):
        names.setdefault(m.group(1), m.group(2).split("jit(_range_with_status)/")[-1])
    return names


def _self_times(events):
    """``(name, self time)`` of each ``(start, end, name)`` event of one
    thread: its duration less that of the events nested in it (a ``while``
    or ``conditional`` thunk spans the kernels of its body), so that no
    kernel's time is counted twice. An event that overlaps the next without
    containing it (not seen in XLA's traces) loses only the overlap."""
    out, stack = [], []  # stack: [end, name, self time] of the open events
    for start, end, name in sorted(events, key=lambda e: (e[0], -e[1])):
        while stack and stack[-1][0] <= start:
            out.append(tuple(stack.pop()[1:]))
        if stack:
            stack[-1][2] -= min(end, stack[-1][0]) - start
        stack.append([end, name, end - start])
    out += [tuple(e[1:]) for e in reversed(stack)]
    return out


def profile(freq: float, dtype, batch: int, calls: int):
    """``(rows, wall_us, total_us, cpu_us)``: per thunk (name, us per call,
    events per call, op), the wall time, the thunks' total time and the
    process's CPU time per call."""
    states = reachable_states(freq, batch)
    limits = js.JointLimits.iiwa7(1.0 / freq).astype(dtype)
    p, v, a = (jnp.asarray(x, dtype) for x in states)
    fn = jax.jit(lambda p, v, a: js.safe_acceleration_range_with_status(
        limits, dtype(1.0 / freq), p, v, a)).lower(p, v, a).compile()
    ops = _op_names(fn.as_text())
    for _ in range(WARMUP_CALLS):
        jax.block_until_ready(fn(p, v, a))
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir)
        start, times = time.perf_counter(), os.times()
        for _ in range(calls):
            jax.block_until_ready(fn(p, v, a))
        wall = (time.perf_counter() - start) / calls
        after = os.times()
        process = (after.user - times.user + after.system - times.system) / calls
        jax.profiler.stop_trace()
        path = next(pathlib.Path(trace_dir).rglob("*.xplane.pb"))
        spent, count = _thunk_times(jax.profiler.ProfileData.from_file(str(path)))
    rows = [(name, t / calls / 1e3, count[name] / calls, ops.get(name.split(".clone")[0], "?"))
            for name, t in spent.most_common()]
    return rows, wall * 1e6, sum(spent.values()) / calls / 1e3, process * 1e6


def _thunk_times(data) -> tuple[collections.Counter, collections.Counter]:
    """``(ns, events)`` per thunk name over the worker threads of a trace
    (``jax.profiler.ProfileData``), each event's nested events subtracted."""
    spent, count = collections.Counter(), collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            if line.name.startswith(WORKER_THREAD):
                events = [(e.start_ns, e.end_ns, e.name) for e in line.events
                          if not e.name.startswith(RUNTIME_EVENTS)]
                for name, self_ns in _self_times(events):
                    spent[name] += self_ns
                    count[name] += 1
    return spent, count


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freq", type=float, default=4.0)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--calls", type=int, default=50)
    parser.add_argument("--top", type=int, default=30, help="kernels listed")
    parser.add_argument("--tag", default="cpu")
    args = parser.parse_args(argv)
    if args.batch < 1 or args.calls < 1 or args.top < 1:
        parser.error("--batch, --calls and --top must be >= 1")
    rows, wall, total, process = profile(args.freq, getattr(np, args.dtype), args.batch,
                                         args.calls)
    lines = [f"# Time per XLA thunk of one range call, {args.batch} x 7 {args.dtype} "
             f"at {args.freq:g} Hz",
             "", f"Machine: {machine()}", "",
             f"Wall time {wall:.0f} us per call under the profiler; the thunks' times "
             f"add up to {total:.0f} us over {len(rows)} distinct thunks; process CPU time "
             f"{process:.0f} us per call ({process / wall:.2f} cores busy).", "",
             "| thunk | us per call | share | events per call | JAX op |",
             "|---|---|---|---|---|"]
    lines += [f"| {name} | {us:.1f} | {us / total:.1%} | {n:.1f} | {op} |"
              for name, us, n, op in rows[:args.top]]
    rest = sum(us for _, us, _, _ in rows[args.top:])
    lines += [f"| the other {max(len(rows) - args.top, 0)} | {rest:.1f} | {rest / total:.1%} | | |"]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"profile_range_{args.tag}.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
