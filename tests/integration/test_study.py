"""``crazympc study``: the quick study end to end, its tables regenerated from its CSVs, resume after an
interruption, and bad output folders."""

from __future__ import annotations

import csv
import json
import re

import matplotlib.image as mpimg
import numpy as np
import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.errors import ConfigError
from crazympc.experiments.reporting import read_csv
from crazympc.experiments.study import ClosedLoopUnit, OpenLoopUnit, StudyPlan, run_study, units_dir
from crazympc.experiments.study.authors import authors_table, claim_sentences, claims_table
from crazympc.experiments.study.plan import SpeedupUnit
from crazympc.experiments.study.progress import EtaLines
from crazympc.experiments.study.tables import (
    SPEEDUP_COLUMNS,
    closed_loop_table,
    open_loop_table,
    speedup_rows,
    speedup_table,
)
from crazympc.solvers.hpipm_lib import HpipmBuild, resolve
from tests.conftest import tiny_study_plan
from tests.unit.test_architecture import import_graph

FIGURES = [
    "fig3_solve_time_vs_N",
    "fig4_open_loop_deviation",
    "fig5_solve_time_vs_h",
    "fig6_trajectory_3d",
    "fig7_deviation",
    "fig8_motor_speeds",
    "fig9_setpoints",
    "fig10_hover",
    "fig11_step_times",
]


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = CliRunner().invoke(app, ["study", "--quick", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


@pytest.mark.slow
def test_quick_study_writes_report_figures_and_data(quick_study):
    out, output = quick_study
    assert "0 failed" in output
    for name in FIGURES:
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        img = mpimg.imread(png)
        assert img.shape[0] > 200 and img.shape[1] > 300, name
        assert float(np.std(img[..., :3])) > 0.05, f"{name} is blank"
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(FIGURES)  # self-contained
    for fig in range(3, 12):  # each of the report's figures (and ours), embedded with its caption
        assert f"<figure><img alt='fig{fig}' src='data:image/png;base64," in html, fig
    assert html.count("<figcaption>") == len(FIGURES)
    md = (out / "report.md").read_text()
    assert "**Table II.**" in md and "## Conclusions (computed from the data)" in md
    for name in FIGURES:
        assert f"figures/{name}.png" in md
    study = json.loads((out / "study.json").read_text())
    assert study["plan"]["quick"] is True and study["provenance"]["cpu"]
    record = json.loads(next(units_dir(out).glob("cl_fair_setpoint_dms_ipopt.json")).read_text())
    assert record["config_hash"] and record["config"]["transcription"]["N"] == 20


@pytest.mark.slow
def test_quick_study_tables_have_one_row_per_experiment(quick_study):
    out, _ = quick_study
    plan = StudyPlan.quick_plan()
    units = plan.units()
    ol = read_csv(out / "data" / "open_loop.csv")
    cl = read_csv(out / "data" / "closed_loop.csv")
    want_ol = {(u.method, u.N, u.h, u.backend) for u in units if isinstance(u, OpenLoopUnit)}
    want_cl = {
        (u.preset, u.task, u.method, u.backend, u.plant_kind or "") for u in units if isinstance(u, ClosedLoopUnit)
    }
    assert {(r["method"], int(r["N"]), float(r["h_s"]), r["backend"]) for r in ol} == want_ol
    assert {(r["preset"], r["task"], r["method"], r["backend"], r["plant_kind"]) for r in cl} == want_cl
    assert len(ol) == len(want_ol) and len(cl) == len(want_cl)
    assert not any(r["error"] for r in ol + cl)
    # Table II has the report's row and ours for both methods.
    md = (out / "report.md").read_text()
    t2 = md.split("**Table II.**")[1].split("\n\n")[1]
    assert len(t2.splitlines()) == 2 + 4
    assert "| DMS | report | 0.05 |" in t2 and "| DMS | this study | 0.01 |" in t2


@pytest.mark.slow
def test_report_tables_are_regenerated_from_the_csv(quick_study):
    out, _ = quick_study
    md = (out / "report.md").read_text()
    cl = read_csv(out / "data" / "closed_loop.csv")
    ol = read_csv(out / "data" / "open_loop.csv")
    sp = read_csv(out / "data" / "speedups.csv")
    for table in (closed_loop_table(cl), speedup_table(sp), open_loop_table(ol), claims_table(cl)):
        assert table.markdown() in md
    # ... and the CSV's numbers are the trajectories' own: recompute one median step time.
    row = next(
        r for r in cl if (r["preset"], r["task"], r["method"], r["backend"]) == ("fair", "setpoint", "dms", "rti")
    )
    with (out / row["trajectory"]).open() as fh:
        steps = list(csv.DictReader(fh))[:-1]
    ms = np.array([float(s["wall_ms"]) + float(s["prepare_ms"]) for s in steps])
    assert float(row["step_ms_median"]) == pytest.approx(np.median(ms), rel=1e-4)
    assert int(row["steps"]) == len(steps)
    line = next(line for line in md.splitlines() if line.startswith("| fair | setpoint | dms | rti |"))
    assert f"| {float(row['step_ms_median']):.2f} |" in line


@pytest.mark.slow
def test_table_c_names_the_hpipm_build_the_fast_backend_ran_on(quick_study):
    out, _ = quick_study
    sp = read_csv(out / "data" / "speedups.csv")
    want = resolve(HpipmBuild.AUTO).label  # what a configuration's default selects on this machine
    assert {r["hpipm_build"] for r in sp if r["backend"] == "rti"} == {want}
    assert {r["hpipm_build"] for r in sp if r["backend"] in ("baseline", "baseline-opti", "ipopt")} == {""}
    assert f"| rti | {want} |" in (out / "report.md").read_text()


@pytest.mark.slow
def test_quick_study_reproduces_the_model_facts(quick_study):
    """Not timings: the closed-loop outcomes that follow from the corrected model (docs/model.md)."""
    out, _ = quick_study
    cl = {(r["preset"], r["task"], r["method"], r["backend"]): r for r in read_csv(out / "data" / "closed_loop.csv")}
    for method in ("dms", "dc"):
        fair = cl[("fair", "setpoint", method, "ipopt")]
        assert fair["inside_box"] == "true" and fair["failures"] == "0"
        assert 15 <= int(fair["steps_to_converge"]) <= 30
    # The report's own DMS (h = 0.01 s, 0.2 s horizon) never reaches 0.05 m and its NLPs turn infeasible.
    paper_dms = cl[("paper", "setpoint", "dms", "ipopt")]
    assert paper_dms["steps_to_converge"] == "" and int(paper_dms["failures"]) > 0
    assert cl[("paper", "setpoint", "dc", "ipopt")]["steps_to_converge"] != ""
    md = (out / "report.md").read_text()
    assert "only collocation reached 0.05 m" in md  # the conclusion follows the data


@pytest.mark.slow
def test_quick_study_reproduces_the_authors_counts(quick_study):
    """The configuration behind the report's numbers, flown as the authors did (the NLP's prediction as
    the plant, their stopping rule): the counts of the authors' own code (docs/model.md)."""
    plan = StudyPlan.quick_plan()
    if not plan.authors_backends:
        pytest.skip("the quick plan has no authors runs")
    out, _ = quick_study
    cl = read_csv(out / "data" / "closed_loop.csv")
    table = authors_table(cl)
    assert len(table.rows) == 2 * 2 * len(plan.authors_backends)  # plants x methods x backends
    assert table.markdown() in (out / "report.md").read_text()
    want = {"dms": ("7", "10", "64"), "dc": ("8", "15", "66")}
    for r in cl:
        if r["preset"] == "authors" and r["plant_kind"] == "prediction":
            got = (r["solves_to_0.05m"], r["solves_to_0.01m"], r["converged_in_steps"])
            assert got == want[r["method"]], (r["method"], r["backend"], got)
            assert not r["error"] and r["failures"] == "0" and float(r["authors_average_ms"]) > 0
    assert {r["plant_kind"] for r in cl if r["preset"] == "authors"} == {"prediction", "real"}


def test_interrupted_study_resumes_without_rerunning_finished_experiments(tmp_path):
    plan = tiny_study_plan()
    n_units = len(plan.units())
    assert n_units == 6  # 2 open-loop grids x 2 methods + 2 closed-loop runs
    done = []

    def interrupt(unit, cost, skipped):
        done.append(unit.id)
        if len(done) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(plan, tmp_path, on_done=interrupt)
    saved = sorted(p.name for p in units_dir(tmp_path).glob("*.json"))
    assert saved == sorted(f"{u}.json" for u in done)
    stamps = {p: (units_dir(tmp_path) / p).read_bytes() for p in saved}
    outcome = run_study(plan, tmp_path, resume=True)
    assert sorted(outcome.skipped) == sorted(done)
    assert len(outcome.ran) == n_units - 3 and not outcome.errors
    for p, content in stamps.items():
        assert (units_dir(tmp_path) / p).read_bytes() == content  # not rerun
    assert len(read_csv(tmp_path / "data" / "open_loop.csv")) == 4
    assert len(read_csv(tmp_path / "data" / "closed_loop.csv")) == 2
    assert (tmp_path / "report.html").is_file()


def test_changed_plan_reruns_only_experiments_whose_spec_differs(tmp_path):
    plan = tiny_study_plan()
    run_study(plan, tmp_path)
    more = StudyPlan(**{**plan.__dict__, "repeats": 2})
    outcome = run_study(more, tmp_path, resume=True)
    assert all(u.startswith("ol_") for u in outcome.ran) and len(outcome.ran) == 4
    assert all(u.startswith("cl_") for u in outcome.skipped)


def test_existing_study_needs_resume_or_overwrite(tmp_path):
    run_study(tiny_study_plan(), tmp_path)
    result = CliRunner().invoke(app, ["study", "--quick", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "--resume" in result.output and "Traceback" not in result.output


def test_unwritable_out_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    result = CliRunner().invoke(app, ["study", "--quick", "--out", str(blocker / "study")])
    assert result.exit_code == 2
    assert re.search(r"output folder .* is not writable", result.output)
    assert "Traceback" not in result.output


def test_bad_plan_values_are_config_errors():
    with pytest.raises(ConfigError, match=r"study backends \['acados'\] are unknown"):
        StudyPlan(backends=("ipopt", "acados"))
    with pytest.raises(ConfigError, match="needs the ipopt backend"):
        StudyPlan(backends=("rti",))
    with pytest.raises(ConfigError, match="repeats must be >= 1, got 0"):
        StudyPlan(repeats=0)


def test_the_study_never_imports_the_robustness_sweep():
    """One way: the robustness sweep may refresh a study's report, the study reads the sweep's files only."""
    graph = import_graph()
    seen, todo = set(), [m for m in graph if m.startswith("crazympc.experiments.study")]
    while todo:
        mod = todo.pop()
        if mod not in seen:
            seen.add(mod)
            todo += graph.get(mod, ())
    assert "crazympc.experiments.study.report" in seen
    assert sorted(m for m in seen if m.startswith("crazympc.experiments.robustness")) == []
    # the shared reporting module sits below both
    assert sorted(d for d in graph["crazympc.experiments.reporting"] if d.startswith("crazympc.experiments")) == []


# ---- tables from synthetic records (no solves) ---------------------------------------------------------


def _authors_row(method, backend, plant, s05, s01, conv, avg, **kw):
    row = {c: "" for c in ("error", "grid", "step_ms_median", "failures", "steps_to_converge")}
    row.update(
        {
            "preset": "authors",
            "task": "setpoint",
            "method": method,
            "backend": backend,
            "plant_kind": plant,
            "stop_rule": "count",
            "grid": "N=20 h=0.1",
            "solves_to_0.05m": str(s05),
            "solves_to_0.01m": str(s01),
            "converged_in_steps": str(conv),
            "authors_average_ms": str(avg),
            "failures": "0",
            **kw,
        }
    )
    return row


def _synthetic_closed_loop():
    rows = []
    for plant in ("prediction", "real"):
        for backend, scale in (("ipopt", 1.0), ("baseline", 2.0)):
            rows.append(_authors_row("dms", backend, plant, 7, 10, 64, 30.0 * scale))
            rows.append(_authors_row("dc", backend, plant, 8, 15, 66, 40.0 * scale))
    for preset, dms_steps in (("paper", ""), ("fair", "22")):
        for method, steps, ms in (("dms", dms_steps, "20"), ("dc", "23", "30")):
            rows.append(
                {
                    "preset": preset,
                    "task": "setpoint",
                    "method": method,
                    "backend": "ipopt",
                    "plant_kind": "",
                    "steps_to_converge": steps,
                    "step_ms_median": ms,
                    "error": "",
                }
            )
    return rows


def test_authors_table_puts_the_authors_counts_beside_the_reports_figures():
    table = authors_table(_synthetic_closed_loop())
    assert table.title == "Table D" and "RK4 substep: h = 0.1 s with 2 substeps" in table.caption
    col = {name: i for i, name in enumerate(table.header)}
    for name in ("solves to 0.05 m", "solves to 0.01 m", "converged in (steps)", "their average ms"):
        assert name in col
    assert len(table.rows) == 8
    first = table.rows[0]  # prediction plant, DMS, IPOPT first
    assert first[col["plant"]].startswith("NLP's prediction") and first[col["method"]] == "dms"
    assert [first[col[k]] for k in ("solves to 0.05 m", "solves to 0.01 m", "converged in (steps)")] == [
        "7",
        "10",
        "64",
    ]
    assert (
        first[col["their code: solves to 0.05 / 0.01 m"]] == "7 / 10" and first[col["their code: converged in"]] == "64"
    )
    assert first[col["report average ms"]] == "75.80" and first[col["report steps"]] == "84"
    dc = next(r for r in table.rows if r[col["method"]] == "dc" and r[col["backend"]] == "report's method")
    assert [dc[col["solves to 0.01 m"]], dc[col["report average ms"]], dc[col["report steps"]]] == ["15", "31.39", "15"]
    assert table.rows[-1][col["plant"]] == "real plant"


def test_the_reports_claims_are_regenerated_per_configuration():
    table = claims_table(_synthetic_closed_loop())
    verdict = {(r[0], r[1], r[2], r[4].split(":")[0]): r[3] for r in table.rows}
    few, fast = "collocation converges in fewer steps", "collocation is faster"
    # authors: DMS needs 10 solves to 0.01 m and 64 steps, DC 15 and 66; DC's average is longer
    assert verdict[("authors (NLP's prediction as plant)", "ipopt", few, "solves to 0.01 m")] == "does not survive"
    assert verdict[("authors (real plant)", "report's method", few, "their 'converged in'")] == "does not survive"
    assert verdict[("authors (real plant)", "ipopt", fast, "their average")] == "does not survive"
    # paper: DMS never reaches 0.05 m, DC does; fair: 22 against 23 steps
    assert verdict[("paper", "ipopt", few, "steps to 0.05 m")] == "survives"
    assert verdict[("fair", "ipopt", few, "steps to 0.05 m")] == "does not survive"
    sentences = claim_sentences(table)
    assert any(
        s.startswith("The report's claim that collocation converges in fewer steps survives in the paper")
        for s in sentences
    )
    assert len(sentences) == 8  # two claims in each of four configurations


def test_a_speed_claim_from_separate_runs_needs_a_clear_ratio():
    rows = [r for r in _synthetic_closed_loop() if r["preset"] == "fair"]
    for r in rows:
        r["step_ms_median"] = {"dms": "33", "dc": "30"}[r["method"]]  # 1.1x: within what load can move
    table = claims_table(rows)
    assert [r[3] for r in table.rows if r[2] == "collocation is faster"] == ["not shown"]
    assert "The report's claim that collocation is faster is not shown in the fair configuration" in " ".join(
        claim_sentences(table)
    )


def test_speedups_come_from_interleaved_runs_with_their_spread():
    unit = SpeedupUnit("fair", "dms", ("ipopt", "rti"), repeats=3, max_time=1.0)
    runs = []
    for load in (1.0, 2.0, 3.0):  # the load triples between runs: every term of a run moves with it
        wall = {
            "baseline": [500.0] + [40.0 * load] * 4,
            "ipopt": [90.0] + [20.0 * load] * 4,
            "rti": [9.0] + [0.5 * load] * 4,
        }
        cpu = {k: [v / load for v in vs] for k, vs in wall.items()}
        runs.append({"steps": 5, "wall_ms": wall, "cpu_ms": cpu, "ok": {k: [True] * 5 for k in wall}})
    record = {"kind": "speedup", "spec": {"preset": "fair", "method": "dms", "reference": "baseline"}, "error": None}
    record["result"] = {
        "reference": unit.reference,
        "grid": "N=20 h=0.05",
        "runs": runs,
        "config_hashes": {},
        "hpipm_builds": {"baseline": None, "ipopt": None, "rti": "acados X64_INTEL_HASWELL"},
    }
    rows = speedup_rows([record])
    assert len(rows) == 9 and set(rows[0]) == set(SPEEDUP_COLUMNS)
    assert {r["ratio"] for r in rows if r["backend"] == "rti"} == {80.0}  # the cold first step is left out
    table = speedup_table([{k: "" if v is None else str(v) for k, v in r.items()} for r in rows])
    col = {name: i for i, name in enumerate(table.header)}
    rti = next(r for r in table.rows if r[col["backend"]] == "rti")
    assert (
        rti[col["x report's method (wall)"]] == "80.00 (80.00-80.00)" and rti[col["x ipopt"]] == "40.00 (40.00-40.00)"
    )
    assert rti[col["x report's method (CPU)"]] == "80.00 (80.00-80.00)"  # CPU times scaled alike here
    assert rti[col["runs"]] == "3" and rti[col["median ms"]] == "1.00"
    assert rti[col["HPIPM"]] == "acados X64_INTEL_HASWELL"
    assert {r[col["HPIPM"]] for r in table.rows if r[col["backend"]] != "rti"} == {"-"}
    old = [{k: v for k, v in r.items() if k != "hpipm_build"} for r in rows]  # a study from before the column
    assert {r[col["HPIPM"]] for r in speedup_table([{k: str(v) for k, v in r.items()} for r in old]).rows} == {
        "not recorded"
    }


def test_progress_lines_off_a_terminal_name_each_experiment_with_an_eta():
    plan = tiny_study_plan()
    units = plan.units()
    clock = iter([0.0, 0.0, 2.0, 2.0, 5.0])
    lines: list[str] = []
    eta = EtaLines(units[:2], lines.append, now=lambda: next(clock))
    for unit in units[:2]:
        eta.on_start(unit, unit.cost())
        eta.on_done(unit, unit.cost(), False)
    assert lines[0].startswith(f"[1/2] {units[0].label}: 2.0 s (elapsed 0:02, ETA ~")
    assert lines[1] == f"[2/2] {units[1].label}: 3.0 s (elapsed 0:05, ETA ~0:00)"
