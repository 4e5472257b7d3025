"""``crazympc bench``: filters, layered configuration, the JSON file and the tables rendered from it.

Every number checked comes from the run itself; no test compares a duration with a threshold.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from crazympc.baselines import AuthorsMethod, OptiReportMethod
from crazympc.cli import app
from crazympc.errors import ConfigError
from crazympc.experiments.bench import (
    ALL_BACKENDS,
    BACKENDS,
    CASES,
    OPTI_REFERENCE,
    REFERENCE,
    bench_config,
    build_for_backend,
    pair_ratios,
    select,
)
from crazympc.experiments.bench_report import (
    RATIO_METHOD,
    SCHEMA,
    bench_markdown,
    horizon_table,
    load_bench,
    speedup,
)

RUNNER = CliRunner()


def test_filters_select_exactly_the_requested_cases_and_backends():
    cases, backends = select(["dc-gl2", "dms-fair", "dc-gl2"], ["rti", "baseline"])
    assert [c.name for c in cases] == ["dc-gl2", "dms-fair"]
    assert backends == ("rti", "baseline")
    assert select() == (CASES, BACKENDS)  # nothing named: every case, the standard backends
    assert "baseline-inline" in ALL_BACKENDS and "baseline-inline" not in BACKENDS
    assert {"rti-python", "rti-N80", "rti@casadi-N80"} <= set(BACKENDS)  # the C core's reference, the horizon
    assert "rti-cond10" in ALL_BACKENDS and "rti-cond10" not in BACKENDS  # the HPIPM settings: on request
    assert BACKENDS[:2] == (REFERENCE, OPTI_REFERENCE) == ("baseline", "baseline-opti")
    with pytest.raises(ConfigError, match=r"unknown bench case 'dms'; allowed: dms-paper, dms-fair, dc-gl2$"):
        select(["dms"])
    with pytest.raises(
        ConfigError,
        match=r"unknown bench backend 'acados'; allowed: baseline, baseline-opti, ipopt, .*baseline-inline, "
        r"rti-speed_abs, .*rti-N80-cond20$",
    ):
        select([], ["acados"])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--case", "nope"], "unknown bench case 'nope'; allowed: dms-paper, dms-fair, dc-gl2"),
        (["--backend", "rti", "--backend", "fast"], "unknown bench backend 'fast'; allowed: baseline, baseline-opti"),
        (["--set", "solver.qp_tol"], "solver.qp_tol"),
    ],
)
def test_a_bad_filter_or_override_is_a_one_line_error_before_any_measurement(tmp_path, args, message):
    out = tmp_path / "b.json"
    result = RUNNER.invoke(app, ["bench", "--case", "dms-fair", *args, "--out", str(out)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not out.exists()


def test_the_configuration_layers_reach_every_row(tmp_path):
    toml = tmp_path / "bench.toml"
    toml.write_text("[solver]\nqp_tol = 1e-6\nsqp_tol = 1e-6\n")
    case = CASES[1]
    cfg = bench_config(case, "rti@casadi", tmp_path / "cache", toml, ["solver.sqp_tol=1e-5", "solver.cache_dir='x'"])
    assert cfg.solver.backend == "rti" and cfg.solver.hpipm == "casadi"  # the variant's own overrides
    assert cfg.solver.qp_tol == 1e-6  # the file
    assert cfg.solver.sqp_tol == 1e-5  # --set after the file
    assert str(cfg.solver.cache_dir) == str(tmp_path / "cache")  # the row's private cache: cold builds stay cold
    cond = bench_config(CASES[2], "sqp-casadi-lin", tmp_path / "cache")
    assert cond.transcription.condensed and cond.solver.backend == "sqp"


def test_the_baseline_is_the_report_s_method_as_its_authors_ran_it_and_the_opti_form_is_named(tmp_path):
    for backend, kind in (("baseline", AuthorsMethod), ("baseline-opti", OptiReportMethod)):
        cfg = bench_config(CASES[2], backend, tmp_path / backend)
        nlp, ctrl = build_for_backend(cfg, backend)
        assert isinstance(ctrl, kind) and "xc" in nlp.w_layout.names()  # collocation states as variables
    assert isinstance(build_for_backend(cfg, "baseline-inline")[1], OptiReportMethod)


def test_speed_ups_pair_each_repeat_of_the_reference_with_the_same_repeat_of_the_row():
    ref = {"per_repeat": {"step_total_ms": [10.0, 30.0, 12.0]}}
    row = {"per_repeat": {"step_total_ms": [2.0, 3.0, 4.0]}}
    got = pair_ratios(ref, row, "step_total_ms")
    assert got == {"per_pair": [5.0, 10.0, 3.0], "min": 3.0, "median": 5.0, "max": 10.0}
    assert pair_ratios(None, row, "step_total_ms") is None  # no reference in the run: no ratio
    assert pair_ratios(ref, {"per_repeat": {"step_total_ms": [None, 3.0]}}, "step_total_ms")["per_pair"] == [10.0]
    assert speedup(got) == "5.0x (3.0-10.0)" and speedup(None) == "-" and speedup(2.0) == "2.0x"  # /1 files


def test_markdown_of_a_file_that_is_not_a_bench_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text(json.dumps({"rows": []}))
    result = RUNNER.invoke(app, ["bench", "--markdown", str(bad)])
    assert result.exit_code == 2 and "is not a crazympc bench file" in result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    """One quick run through the command line: the report's method (both forms), RTI (its C core)
    and RTI at N = 80 on the fair grid, two interleaved repeats."""
    tmp = tmp_path_factory.mktemp("bench")
    out = tmp / "bench.json"
    args = ["bench", "--quick", "--repeats", "2", "--loops", "2", "--case", "dms-fair", "--backend", "baseline"]
    args += ["--backend", "rti", "--backend", "baseline-opti", "--backend", "rti-N80"]
    args += ["--set", "solver.hpipm='casadi'", "--out", str(out)]
    result = RUNNER.invoke(app, args)
    assert result.exit_code == 0, result.output
    return out, result.output


@pytest.mark.slow
def test_bench_measures_baseline_and_backends_in_one_run(measured):
    data = load_bench(measured[0])
    assert data["schema"] == SCHEMA and data["date"].endswith("Z")
    assert data["provenance"]["cpu"] and data["provenance"]["cores"] >= 1
    assert data["provenance"]["versions"]["casadi"]
    assert data["cases"] == ["dms-fair"] and data["backends"] == ["baseline", "rti", "baseline-opti", "rti-N80"]
    assert [r["backend"] for r in data["rows"]] == ["baseline", "rti", "baseline-opti", "rti-N80"]
    assert {r["case_name"] for r in data["rows"]} == {"dms-fair"}
    base, rti, opti, _ = data["rows"]
    assert base["steps"] == rti["steps"]
    assert base["steps_per_loop"] == rti["steps_per_loop"] == [rti["steps"]] * 2  # the repeated runs are the same run
    assert base["failures"] == rti["failures"] == 0
    assert rti["prepare_ms"]["median"] > 0 and base["prepare_ms"]["median"] == 0
    assert rti["compiler_calls_cold"] >= 1 and rti["compiler_calls_cached"] == 0  # the second build is the cache's
    assert base["compiler_calls_cold"] == base["compiler_calls_cached"] == 0
    assert rti["hpipm_build"] == "casadi GENERIC" and base["hpipm"] is None  # --set reached the build
    assert base["split"] is None and base["split_ms"] is None
    # the faithful baseline times itself as the authors did, too; the Opti form clips nothing
    assert base["authors_time_ms"]["median"] > 0 and base["x0_projections"] >= 0
    assert opti["x0_projections"] is None and rti["authors_time_ms"] is None
    assert base["steps"] == opti["steps"] and opti["failures"] == 0


@pytest.mark.slow
def test_every_speed_up_is_the_per_pair_ratio_against_the_faithful_baseline(measured):
    data = load_bench(measured[0])
    assert data["ratios"] == RATIO_METHOD and data["ratios"]["reference"] == "baseline"
    rows = {r["backend"]: r for r in data["rows"]}
    base, opti = rows["baseline"], rows["baseline-opti"]
    for row in data["rows"]:
        for key, ref, suffix in (
            ("step_total_ms", base, ""),
            ("open_loop_ms", base, ""),
            ("step_total_ms", opti, "_vs_opti"),
            ("open_loop_ms", opti, "_vs_opti"),
        ):
            got = row[f"speedup_{key.removesuffix('_ms')}{suffix}"]
            a, b = ref["per_repeat"][key], row["per_repeat"][key]
            assert len(a) == len(b) == 2  # --loops 2 and --repeats 2: two pairs each
            assert got["per_pair"] == pytest.approx([x / y for x, y in zip(a, b, strict=True)], rel=1e-12)
            assert (got["min"], got["max"]) == (min(got["per_pair"]), max(got["per_pair"]))
            assert got["median"] == pytest.approx(np.median(got["per_pair"]))
    assert base["speedup_step_total"]["per_pair"] == [1.0, 1.0]  # the reference against itself
    # each repeat's step time is the median of that repeat's steps (rti: its split, loop by loop)
    rti = rows["rti"]
    steps = np.asarray(rti["split"]["step_ms"])
    cut = np.cumsum([n - 1 for n in rti["steps_per_loop"]])[:-1]
    medians = [float(np.median(chunk)) for chunk in np.split(steps, cut)]
    assert rti["per_repeat"]["step_total_ms"] == pytest.approx(medians)


@pytest.mark.slow
def test_the_split_of_every_rti_step_adds_up_to_the_step(measured):
    rti = load_bench(measured[0])["rows"][1]
    split = {k: np.asarray(v, dtype=float) for k, v in rti["split"].items()}
    assert len(split["step_ms"]) == sum(rti["steps_per_loop"]) - rti["loops"]  # every step after the first
    parts = split["linearisation_ms"] + split["qp_ms"] + split["glue_other_ms"] + split["python_ms"]
    np.testing.assert_allclose(parts, split["step_ms"], rtol=1e-9, atol=1e-9)
    # Each part is a measurement inside the step's window: none is negative, and the glue's calls
    # (one preparation, one feedback) lie within the step.
    for name in ("linearisation_ms", "qp_ms", "glue_other_ms", "python_ms"):
        assert (split[name] > 0).all(), name
    assert (split["qp_iterations"] >= 1).all() and (split["solves"] == 1).all()
    med = rti["split_ms"]
    assert med["qp_iterations"] == np.median(split["qp_iterations"])
    assert med["step_ms"] == pytest.approx(np.median(split["step_ms"]))
    # the split's steps are the steps of the closed-loop statistics (latency + preparation):
    assert med["step_ms"] == pytest.approx(rti["step_total_ms"]["median"])


@pytest.mark.slow
def test_the_markdown_rendered_from_the_json_holds_its_rows_and_provenance(measured):
    out, printed = measured
    data = json.loads(out.read_text())
    result = RUNNER.invoke(app, ["bench", "--markdown", str(out)])
    assert result.exit_code == 0, result.output
    text = result.output
    assert text.strip() == bench_markdown(data).strip()
    heading = text.splitlines()[0]
    prov = data["provenance"]
    for fact in (data["date"], prov["cpu"], f"{prov['cores']} cores", prov["versions"]["casadi"], prov["python"]):
        assert fact in heading
    assert "--set solver.hpipm='casadi'" in heading
    lines = text.splitlines()
    assert sum(line.startswith("| dms N=20 h=0.05 (fair) | baseline |") for line in lines) == 1
    for row in data["rows"]:  # the speed-up cells are the recorded per-pair ratios' median (min-max)
        (line,) = [x for x in lines if x.startswith(f"| dms N=20 h=0.05 (fair) | {row['backend']} |")][:1]
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[-3:] == [
            speedup(row["speedup_step_total"]),
            speedup(row["speedup_open_loop"]),
            speedup(row["speedup_step_total_vs_opti"]),
        ]
    assert "against `baseline-opti`" in text and "per pair of interleaved repeats" in text
    assert (
        sum(line.startswith("| dms N=20 h=0.05 (fair) | rti | casadi GENERIC |") for line in lines) == 3
    )  # the results, the split and the cost in the horizon
    med = data["rows"][1]["split_ms"]
    assert f"| {med['qp_iterations']:g} | {med['us_per_qp_iteration']:.1f} |" in text
    assert bench_markdown(data).strip() in printed  # what the measuring run printed


@pytest.mark.slow
def test_the_cost_in_the_horizon_pairs_each_n80_repeat_with_the_same_repeat_at_n20(measured):
    data = load_bench(measured[0])
    rows = {r["backend"]: r for r in data["rows"]}
    short, long = rows["rti"], rows["rti-N80"]
    assert (short["N"], long["N"]) == (20, 80) and long["failures"] == 0
    assert long["split_ms"]["qp_iterations"] >= 1  # the QP iterations beside the times
    ratios = [
        y / x for x, y in zip(short["per_repeat"]["step_total_ms"], long["per_repeat"]["step_total_ms"], strict=True)
    ]
    table = horizon_table(data["rows"])
    (line,) = [x for x in table.splitlines() if x.startswith("| dms N=20 h=0.05 (fair) | rti |")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3] == "20" and cells[6] == "80"
    expected = {"median": float(np.median(ratios)), "min": min(ratios), "max": max(ratios)}
    assert cells[-2] == speedup(expected)
    cpu = [y / x for x, y in zip(short["per_repeat"]["step_cpu_ms"], long["per_repeat"]["step_cpu_ms"], strict=True)]
    assert cells[-1] == speedup({"median": float(np.median(cpu)), "min": min(cpu), "max": max(cpu)})
    assert 0 < short["step_cpu_ms"]["median"]  # the stepping thread's CPU time, beside the wall time
    assert table in measured[1]  # printed by the measuring run


def test_the_horizon_table_needs_both_rows_of_a_pair():
    row = {"case": "c", "backend": "rti", "N": 20, "step_total_ms": {"median": 1.0}, "per_repeat": {}}
    assert horizon_table([row]) == ""  # no rti-N80 row: no table
    long = {**row, "backend": "rti-N80", "N": 80, "per_repeat": {"step_total_ms": [3.0, 4.0]}}
    short = {**row, "per_repeat": {"step_total_ms": [1.0, 1.0]}}
    (line,) = horizon_table([short, long]).splitlines()[2:]
    assert line.endswith("| 3.5x (3.0-4.0) | - |")  # no CPU times recorded: no CPU ratio
