"""``crazympc robustness --grid``: the shipped controller on vehicles it does not know (issue 15's
grid), flown through the emulated firmware's setpoint path at 50 Hz, and its criterion."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.config import load_config
from crazympc.errors import ConfigError
from crazympc.experiments.reporting import read_csv
from crazympc.experiments.robustness import grid as vg
from crazympc.experiments.robustness import run_grid_sweep
from crazympc.setpoint import ThrustMap


def test_the_grid_spans_the_criterion_and_names_the_vehicles_that_cannot_hover():
    vs = vg.vehicles()
    assert len(vs) == 4 * 3 * 3 * 3 == len(set(vs))
    assert {v.motor_tau for v in vs} == {0.005, 0.05, 0.1, 0.15}
    assert {v.thrust_scale for v in vs} == {0.75, 1.0, 1.25} and {v.mass_scale for v in vs} == {0.85, 1.0, 1.15}
    assert {v.inertia_scale for v in vs} == {0.7, 1.0, 1.3}
    cfg = load_config("dms", "setpoint", "default")
    nominal = vg.thrust_to_weight(vg.Vehicle(0.1, 1.0, 1.0, 1.0), cfg)
    # The firmware's clamp (60000 of 65535 at 0.12 N a motor) over the 33 g model's weight.
    assert nominal == pytest.approx(ThrustMap().max_force / (0.033 * 9.81), rel=1e-3)
    assert ThrustMap().max_force == pytest.approx(4 * 0.12 * 60000 / 65535)
    cannot = {(v.thrust_scale, v.mass_scale) for v in vs if vg.thrust_to_weight(v, cfg) < 1.0}
    assert cannot == {(0.75, 1.15)}  # 0.75 x 1.36 / 1.15 = 0.89


def test_the_vehicle_plant_flies_the_flight_path():
    over = vg.Vehicle(0.15, 0.75, 0.85, 0.7).plant_overrides()
    cfg = vg.GRID_CONTROLLERS["default-dms"].config(over)
    p, t = cfg.plant, cfg.task
    assert p.command_path.value == "setpoints" and p.motor_tau == 0.15 and p.latency == vg.LATENCY
    assert (p.thrust_scale, p.mass_scale, p.inertia_scale) == (0.75, 0.85, 0.7) and any(p.drag)
    assert t.control_period == 0.02 and cfg.transcription.h == 0.05 and t.max_time == vg.RUN_S
    assert cfg.prediction.offset_free and cfg.prediction.motor_tau == 0.1  # the preset as shipped


@pytest.mark.slow
@pytest.mark.parametrize(
    "vehicle",
    [
        vg.Vehicle(0.15, 0.75, 0.85, 0.7),  # the slowest motors on the weakest vehicle that can hover well
        vg.Vehicle(0.005, 1.25, 0.85, 1.3),  # fast motors, strong, light
    ],
    ids=["slow-weak-light", "fast-strong-light"],
)
def test_the_shipped_default_holds_corners_of_the_grid(vehicle):
    rec = vg.run_grid_trial(vg.GridTrial(0, "default-dms", vehicle))
    assert rec["error"] is None and rec["failures"] == 0
    assert rec["held"], rec["failed_checks"]
    assert abs(rec["height_offset_m"]) < vg.HEIGHT_OFFSET_M and rec["body_rate_rms"] < vg.BODY_RATE_RMS
    assert rec["run_s"] == pytest.approx(vg.RUN_S)


@pytest.mark.slow
def test_a_vehicle_that_cannot_hover_is_not_held_and_says_why():
    rec = vg.run_grid_trial(vg.GridTrial(0, "default-dms", vg.Vehicle(0.05, 0.75, 1.15, 1.0)))
    assert not rec["held"] and rec["thrust_to_weight"] < 1.0
    assert "in_box" in rec["failed_checks"] and "reached" in rec["failed_checks"]


@pytest.mark.slow
def test_an_identified_vehicle_is_flown_with_its_calibrated_map():
    """A light vehicle with a weak thrust map, slow motors and a large inertia: calibrated and
    identified first, then flown with the profile's map."""
    vehicle = vg.Vehicle(0.1, 0.75, 0.85, 1.3)
    rec = vg.run_grid_trial(vg.GridTrial(0, "identified-dms", vehicle))
    ident = rec["identified"]
    assert rec["error"] is None and ident["error"] is None, ident
    assert ident["truth"] == pytest.approx(
        {"thrust_scale": 0.75 / 0.85, "motor_time_constant": 0.1, "inertia_scale": 1.3 / 0.85}
    )
    assert ident["thrust_scale"]["value"] == pytest.approx(0.75 / 0.85, rel=0.03)
    assert abs(ident["motor_time_constant"]["value"] - 0.1) < 0.010
    # the profile's hover command is the one the vehicle needs: fw_2025_09's for its mass over 0.75
    assert ident["hover_command"] == pytest.approx(ThrustMap().hover_command_for(0.033 * 0.85) / 0.75, rel=0.03)
    errs = vg.identification_errors(rec)
    assert errs["calibrated"] and abs(errs["thrust_scale_error_pct"]) < 3.0 and abs(errs["motor_lag_error_ms"]) < 10
    assert rec["held"], rec["failed_checks"]


@pytest.mark.slow
def test_a_vehicle_that_cannot_be_calibrated_is_flown_without_a_profile_and_says_why():
    rec = vg.run_grid_trial(vg.GridTrial(0, "identified-dms", vg.Vehicle(0.05, 0.75, 1.15, 1.0)))
    assert rec["identified"]["error"].startswith("CalibrationError: ")
    assert not rec["held"] and vg.identification_errors(rec)["calibrated"] is False
    assert vg.grid_rows([rec])[0]["error"] == rec["identified"]["error"]  # the row says why


def test_the_grid_sweep_resumes_and_writes_its_report(tmp_path, monkeypatch):
    few = [vg.Vehicle(0.1, 1.0, 1.0, 1.0), vg.Vehicle(0.1, 0.75, 1.15, 1.0)]
    monkeypatch.setattr(vg, "vehicles", lambda: few)
    calls = []

    def fake(trial):  # the sweep's plumbing, not the flight (flown in the tests above)
        calls.append(trial.id)
        held = trial.vehicle.mass_scale == 1.0
        return {
            "id": trial.id,
            "spec": {"index": trial.index, "controller": trial.controller, "vehicle": vars(trial.vehicle)},
            "error": None,
            "held": held,
            "failed_checks": [] if held else ["reached", "in_box"],
            "height_offset_m": 1e-4 if held else -0.6,
            "body_rate_rms": 0.01 if held else 0.4,
            "max_error_m": 0.002,
            "run_s": vg.RUN_S if held else 0.9,
            "thrust_to_weight": 1.36 if held else 0.89,
            "thrust_clamped_s": 0.0 if held else 4.5,
            "failures": 0,
        }

    monkeypatch.setattr(vg, "run_grid_trial", fake)
    from crazympc.experiments.robustness import sweep

    monkeypatch.setattr(sweep, "run_grid_trial", fake)
    run_grid_sweep(tmp_path, ["default-dms"], workers=1)
    assert calls == ["default-dms@0", "default-dms@1"]
    first = json.loads((tmp_path / "sweep.json").read_text())["provenance"]
    with pytest.raises(ConfigError, match="already holds 2 trials: pass --resume"):
        run_grid_sweep(tmp_path, ["default-dms"], workers=1)
    monkeypatch.setattr(sweep, "provenance", lambda: {**first, "date": "later"})
    run_grid_sweep(tmp_path, ["default-dms"], workers=1, resume=True)
    assert len(calls) == 2  # nothing flown again
    again = json.loads((tmp_path / "sweep.json").read_text())
    assert again["provenance"] == first and "resumed" not in again  # the run that flew them, not this one
    summary = read_csv(tmp_path / "grid_summary.csv")
    assert [(r["held"], r["can_hover"], r["held_of_can_hover"]) for r in summary] == [("1", "1", "1")]
    assert float(summary[0]["worst_height_offset_mm"]) == pytest.approx(0.1)  # over the vehicles that can hover
    md = (tmp_path / "grid.md").read_text()
    assert "| default-dms | 0.1 | 0.75 | 1.15 | 1 | 0.89 | 4.5 | reached in_box | -600 | 0.4 |" in md
    assert len(read_csv(tmp_path / "grid_not_held.csv")) == 1
    assert (tmp_path / vg.GRID_FIGURE).stat().st_size > 10_000


def test_an_unknown_grid_controller_is_a_one_line_error(tmp_path):
    result = CliRunner().invoke(app, ["robustness", "--grid", "-c", "nope", "--out", str(tmp_path / "g")])
    assert result.exit_code == 2
    assert "unknown grid controller(s) ['nope']" in result.output and "Traceback" not in result.output


def test_a_predicted_lag_rk4_cannot_integrate_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"prediction.motor_tau = 0.005 s is below 0.0180 s, the shortest lag RK4"):
        load_config("dms", "setpoint", "default", overrides=["prediction.motor_tau=0.005"])
    load_config("dms", "setpoint", "default", overrides=["prediction.motor_tau=0.005", "transcription.substeps=4"])
    load_config("dc", "setpoint", "default", overrides=["prediction.motor_tau=0.005"])  # collocation: A-stable
