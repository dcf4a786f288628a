"""The committed paper tables are rebuilt from the committed runs they list.

``benchmarks/results/paper_tables_runs.txt`` names every row's run folder or
evaluation file; ``paper_tables.py --runs-file`` of it must give the committed
``paper_tables.md`` again (all but its first lines, which name the machine the
table was written on), so no row is edited by hand or left without its files.
"""

from __future__ import annotations

import json
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "benchmarks"))

from paper_tables import _load, read_runs_file, tables  # noqa: E402

HEADER_LINES = 4  # title, blank, "Tables written on: <machine> ...", blank


def test_committed_tables_are_rebuilt_from_the_listed_runs():
    runs = read_runs_file(RESULTS / "paper_tables_runs.txt")
    evals = [_load(run, evaluate=False, episodes=1000) for run in runs]
    assert all(evals), [str(r) for r, ev in zip(runs, evals) if not ev]
    committed = (RESULTS / "paper_tables.md").read_text().splitlines()
    assert committed[2].startswith("Tables written on:")
    assert tables(evals).splitlines() == committed[HEADER_LINES:]
    assert json.loads((RESULTS / "paper_tables.json").read_text()) == json.loads(
        json.dumps(evals, sort_keys=True))


def test_runs_file_names_the_line_of_a_missing_run(tmp_path):
    listed = tmp_path / "runs.txt"
    listed.write_text("# a comment\n\nbenchmarks/results/gpu_runs/vm20_safe\n"
                      "benchmarks/results/no_such_run  # gone\n")
    with pytest.raises(ValueError, match="line 4: benchmarks/results/no_such_run"):
        read_runs_file(listed)
    listed.write_text("benchmarks/results/gpu_runs/vm20_safe  # a row\n")
    assert read_runs_file(listed) == [ROOT / "benchmarks/results/gpu_runs/vm20_safe"]


def test_profile_subtracts_nested_thunks_from_their_parent():
    """benchmarks/profile_range.py: a while thunk spanning two kernels keeps
    only its own time; events that follow one another keep theirs."""
    from profile_range import _self_times

    events = [(0, 100, "while"), (10, 30, "body_a"), (40, 90, "body_b"), (100, 120, "next"),
              (130, 150, "last")]
    assert sorted(_self_times(events)) == sorted(
        [("while", 30), ("body_a", 20), ("body_b", 50), ("next", 20), ("last", 20)])
    # nested two deep: the middle event loses its child, the outer its middle
    deep = [(0, 100, "outer"), (10, 60, "middle"), (20, 30, "inner")]
    assert sorted(_self_times(deep)) == [("inner", 10), ("middle", 40), ("outer", 50)]
    # a child starting with its parent; a partial overlap costs only the overlap
    assert sorted(_self_times([(0, 50, "p"), (0, 20, "c")])) == [("c", 20), ("p", 30)]
    assert sorted(_self_times([(0, 50, "a"), (40, 70, "b")])) == [("a", 40), ("b", 30)]
