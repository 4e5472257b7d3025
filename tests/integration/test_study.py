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
from crazympc.experiments.study.tables import closed_loop_table, open_loop_table, speedup_table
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
    want_cl = {(u.preset, u.task, u.method, u.backend) for u in units if isinstance(u, ClosedLoopUnit)}
    assert {(r["method"], int(r["N"]), float(r["h_s"]), r["backend"]) for r in ol} == want_ol
    assert {(r["preset"], r["task"], r["method"], r["backend"]) for r in cl} == want_cl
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
    for table in (closed_loop_table(cl), speedup_table(cl), open_loop_table(ol)):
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
