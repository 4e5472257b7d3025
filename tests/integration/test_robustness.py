"""The Monte-Carlo robustness sweep: its randomisation, reproducibility, resume, executors and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.errors import ConfigError
from crazympc.experiments.reporting import read_csv
from crazympc.experiments.robustness import draw_trials, read_trials, run_sweep, run_trial
from crazympc.experiments.robustness import trials as rb

METRICS = ("success", "rmse_m", "hold_max_m", "time_to_reach_s", "failures", "steps", "stopped")


def test_plants_are_drawn_within_the_stated_ranges_and_shared_by_the_controllers():
    trials = draw_trials(200, ["nmpc-dms", "pid", "report-dms"], seed=3, report_trials=20)
    by = {c: [t for t in trials if t.controller == c] for c in ("nmpc-dms", "pid", "report-dms")}
    assert len(by["nmpc-dms"]) == len(by["pid"]) == 200 and len(by["report-dms"]) == 20
    m = np.array([t.mass_scale for t in by["nmpc-dms"]])
    j = np.array([t.inertia_scale for t in by["nmpc-dms"]])
    k = np.array([t.thrust_scale for t in by["nmpc-dms"]])
    g = np.array([t.gust_std for t in by["nmpc-dms"]])
    assert 0.85 <= m.min() and m.max() <= 1.15 and m.max() - m.min() > 0.25  # the whole range is used
    assert 0.8 <= j.min() and j.max() <= 1.2 and 0.9 <= k.min() and k.max() <= 1.1
    assert 0 <= g.min() and g.max() <= rb.GUST_STD_MAX
    for a, b in zip(by["nmpc-dms"], by["pid"], strict=True):
        assert (a.seed, a.mass_scale, a.gust_std) == (b.seed, b.mass_scale, b.gust_std)
    assert len({t.seed for t in by["nmpc-dms"]}) == 200
    assert draw_trials(5, ["pid"], seed=3) == draw_trials(5, ["pid"], seed=3)
    assert draw_trials(5, ["pid"], seed=3) != draw_trials(5, ["pid"], seed=4)


def test_a_trial_is_reproduced_bit_for_bit_from_its_seed():
    t = draw_trials(2, ["nmpc-dms"], seed=11)
    first, again, other = run_trial(t[0]), run_trial(t[0]), run_trial(t[1])
    assert first["error"] is None
    for key in METRICS:
        assert first[key] == again[key], key
    assert first["rmse_m"] != other["rmse_m"]


def test_trial_plant_has_every_realism_option_of_the_criterion():
    t = draw_trials(1, ["nmpc-dms"], seed=0)[0]
    cfg = rb.CONTROLLERS["nmpc-dms"].config(t.plant_overrides())
    p = cfg.plant
    assert p.motor_tau == rb.MOTOR_TAU and p.latency == rb.LATENCY and p.seed == t.seed
    assert p.mass_scale == t.mass_scale and p.thrust_scale == t.thrust_scale and p.inertia_scale == t.inertia_scale
    assert max(p.drag) > 0 and tuple(p.gust_std) == t.gust_std
    # the default NMPC: soft constraints, real-time iteration, lag-aware, offset-free, delay-compensated
    assert cfg.ocp.soft and cfg.solver.backend.value == "rti"
    assert (
        cfg.prediction.motor_tau == rb.MOTOR_TAU and cfg.prediction.offset_free and cfg.prediction.delay == rb.LATENCY
    )
    report = rb.CONTROLLERS["report-dms"].config(t.plant_overrides())
    assert not report.ocp.soft and report.solver.backend.value == "ipopt" and report.prediction.motor_tau is None


def test_a_trial_that_raises_is_a_failed_trial_not_a_crash(monkeypatch):
    t = draw_trials(1, ["nmpc-dms"], seed=0)[0]

    def broken(*a, **k):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(rb.runner, "run_task", broken)
    rec = run_trial(t)
    assert rec["success"] is False and rec["error"] == "RuntimeError: solver exploded"
    assert "broken" in rec["trace"]


def test_interrupted_sweep_keeps_finished_trials_and_resumes(tmp_path):
    seen = []

    def stop_after_two(rec):
        seen.append(rec["id"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(tmp_path, trials=2, controllers=["nmpc-dms", "pid"], workers=1, on_trial=stop_after_two)
    assert [r["id"] for r in read_trials(tmp_path)] == seen
    with pytest.raises(ConfigError, match="already holds 2 trials: pass --resume"):
        run_sweep(tmp_path, trials=2, controllers=["nmpc-dms", "pid"], workers=1)
    recs = run_sweep(tmp_path, trials=2, controllers=["nmpc-dms", "pid"], workers=1, resume=True)
    assert sorted(r["id"] for r in recs) == ["nmpc-dms#0", "nmpc-dms#1", "pid#0", "pid#1"]
    rows = {r["controller"]: r for r in read_csv(tmp_path / "summary.csv")}
    assert rows["nmpc-dms"]["trials"] == "2" and rows["pid"]["trials"] == "2"
    n_ok = sum(r["success"] for r in recs if r["spec"]["controller"] == "nmpc-dms")
    assert rows["nmpc-dms"]["successes"] == str(n_ok)
    assert (tmp_path / "robustness_boxplots.png").stat().st_size > 10_000
    assert "Table R" in (tmp_path / "robustness.md").read_text()


@pytest.mark.slow
def test_dask_local_cluster_matches_the_local_executor(tmp_path):
    kw = {"trials": 1, "controllers": ["nmpc-dms", "pid"], "seed": 5}
    local = {r["id"]: r for r in run_sweep(tmp_path / "local", workers=1, **kw)}
    dask = {r["id"]: r for r in run_sweep(tmp_path / "dask", workers=2, executor="dask", **kw)}
    assert set(local) == set(dask) == {"nmpc-dms#0", "pid#0"}
    for tid, rec in local.items():
        for key in METRICS:
            assert rec[key] == dask[tid][key], (tid, key)
    meta = json.loads((tmp_path / "dask" / "sweep.json").read_text())
    assert meta["executor"] == "dask"


@pytest.mark.slow
def test_default_nmpc_holds_the_setpoint_on_randomised_plants(tmp_path):
    """A small sample of the 200-trial criterion (the full sweep is `crazympc robustness`; README)."""
    recs = run_sweep(tmp_path, trials=4, controllers=["nmpc-dms", "nmpc-dc"], workers=1, seed=9)
    assert all(r["success"] for r in recs), [(r["id"], r["stopped"]) for r in recs if not r["success"]]
    assert all(r["failures"] == 0 and not r["left_box"] for r in recs)


def test_cli_errors_are_one_line(tmp_path):
    runner = CliRunner()
    bad = runner.invoke(app, ["robustness", "--executor", "spark", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "--executor" in bad.output and "Traceback" not in bad.output
    bad = runner.invoke(app, ["robustness", "-c", "mystery", "--out", str(tmp_path / "y")])
    assert bad.exit_code == 2 and "unknown controller" in bad.output
    blocker = tmp_path / "file"
    blocker.write_text("x")
    bad = runner.invoke(app, ["robustness", "--out", str(blocker / "z")])
    assert bad.exit_code == 2 and "not writable" in bad.output


def test_a_sweep_inside_a_study_folder_joins_the_study_report(tmp_path):
    from crazympc.experiments.study import run_study
    from tests.conftest import tiny_study_plan

    plan = tiny_study_plan(N_grid=(5,))
    run_study(plan, tmp_path)
    assert "Robustness" not in (tmp_path / "report.md").read_text()
    run_sweep(tmp_path / "robustness", trials=1, controllers=["nmpc-dms"], workers=1)
    md = (tmp_path / "report.md").read_text()
    assert "## Robustness (crazympc robustness)" in md and "| nmpc-dms | " in md
    assert "robustness/robustness_boxplots.png" in md
    assert (tmp_path / "report.html").read_text().count("data:image/png;base64,") >= 2
