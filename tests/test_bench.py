"""``crazympc bench`` end to end on a small case: every number comes from this run."""

from __future__ import annotations

import json

import pytest

from crazympc.config import Method
from crazympc.experiments.bench import BenchCase, run_bench
from crazympc.experiments.bench_report import bench_markdown, write_bench


@pytest.mark.slow
def test_bench_measures_baseline_and_backends_in_one_run(tmp_path):
    case = BenchCase("dms N=20 h=0.05 (fair)", Method.DMS, "fair", 0.3, 0.3)
    rows = run_bench(quick=True, repeats=2, loops=2, cases=(case,), backends=("baseline", "rti"))
    base, rti = (r.results for r in rows)
    assert base["steps"] == rti["steps"] == 6
    assert base["steps_per_loop"] == rti["steps_per_loop"] == [6, 6]  # the repeated runs are the same run
    assert base["failures"] == rti["failures"] == 0
    ratio = base["step_total_ms"]["median"] / rti["step_total_ms"]["median"]
    assert rti["speedup_step_total"] == pytest.approx(ratio)
    assert base["speedup_step_total"] == pytest.approx(1.0)
    assert rti["prepare_ms"]["median"] > 0 and base["prepare_ms"]["median"] == 0
    assert rti["compiler_calls_cold"] >= 1 and rti["compiler_calls_cached"] == 0  # the second build is the cache's
    assert base["compiler_calls_cold"] == base["compiler_calls_cached"] == 0
    assert rti["hpipm"] and base["hpipm"] is None
    paths = write_bench(rows, tmp_path, quick=True, repeats=2)
    data = json.loads(paths["json"].read_text())
    assert [r["backend"] for r in data["rows"]] == ["baseline", "rti"]
    assert data["provenance"]["cpu"]
    table = bench_markdown(rows)
    assert table.count("\n") == 3 and "| rti |" in table
