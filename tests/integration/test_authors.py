"""The `authors` preset: the report's authors' configuration, their closed loop without a plant and
their stopping rule reproduce the report's own counts (docs/model.md, "How the report's authors
actually ran it")."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.config import load_config
from crazympc.errors import ConfigError
from crazympc.ocp import CostQuadrature, CostScaling
from crazympc.runner import build_dynamics, build_loop_plant, build_ocp, simulate
from crazympc.sim.closed_loop import StopRule
from crazympc.sim.plant import Plant, PlantKind
from crazympc.sim.prediction import PredictionPlant

Q_AUTHORS = (120.0, 100.0, 100.0, 1e-2, 1e-2, 1e-2, 1e-2, 0.7, 1.0, 4.0)


def test_authors_preset_is_their_configuration():
    dms, dc = load_config("dms", "setpoint", "authors"), load_config("dc", "setpoint", "authors")
    for cfg in (dms, dc):
        tr, o, t = cfg.transcription, cfg.ocp, cfg.task
        assert (tr.N, tr.h) == (20, 0.1) and cfg.params.set == "authors"
        assert o.R == (0.06,) * 4 and o.terminal_factor == 50 and o.u_ref == (18.175,) * 4
        assert (o.position_min, o.position_max) == ((-1.0, -1.0, 0.0), (1.0, 1.0, 1.5))
        assert (o.velocity_max, o.rate_max, o.soft) == (2.5, 10.0, False)
        assert (o.cost_scaling, o.cost_quadrature) == (CostScaling.PER_SECOND, CostQuadrature.INTEGRAL)
        assert cfg.solver.backend.value == "ipopt" and cfg.solver.max_iter == 3000
        assert (t.tol, t.stop_rule, t.stop_count) == (0.01, StopRule.COUNT, 50)
        assert cfg.plant.kind is PlantKind.INTEGRATOR  # the study runs it both ways
    assert dms.transcription.substeps == 2 and dc.transcription.degree == 2
    assert dms.ocp.Q == (*Q_AUTHORS, 0.1, 0.1, 0.1) and dc.ocp.Q == (*Q_AUTHORS, 1.0, 1.0, 1.0)


def test_other_presets_keep_their_problem():
    for preset in ("paper", "fair", "default"):
        cfg = load_config("dms", "setpoint", preset)
        assert cfg.ocp.cost_quadrature is CostQuadrature.NODE and cfg.ocp.u_ref is None
        assert cfg.plant.kind is PlantKind.INTEGRATOR and cfg.task.stop_rule is StopRule.TOLERANCE


def test_prediction_kind_builds_no_plant():
    cfg = load_config("dms", "setpoint", "authors", overrides=["plant.kind=prediction"])
    ocp = build_ocp(cfg, build_dynamics(cfg))
    assert isinstance(build_loop_plant(cfg, ocp), PredictionPlant)
    assert isinstance(build_loop_plant(load_config("dms", "setpoint", "authors"), ocp), Plant)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["plant.kind=prediction", "plant.motor_tau=0.05"], r"plant.kind = 'prediction' .* \['plant.motor_tau'\]"),
        (["plant.kind=prediction", "plant.latency=0.01"], r"plant.kind = 'prediction' .* \['plant.latency'\]"),
        (["plant.kind=prediction", "plant.set=foerster2015"], r"plant.kind = 'prediction' .* \['plant.set'\]"),
        (
            ["plant.kind=prediction", "prediction.motor_tau=0.05"],
            r"plant.kind = 'prediction' .* got \['\[prediction\] \(motor_tau",
        ),
        (
            ["plant.kind=prediction", "plant.motor_tau=0.05", "plant.command_path=setpoints"],
            r"\['plant.motor_tau', 'plant.command_path'\]",
        ),
        (["plant.kind=nothing"], r"plant.kind must be one of \['integrator', 'prediction'\]"),
        (
            ["solver.backend=rti"],
            r"ocp.cost_quadrature = 'integral' \(dms\) is not supported by solver.backend = 'rti'",
        ),
        (
            ["solver.backend=sqp"],
            r"ocp.cost_quadrature = 'integral' \(dms\) is not supported by solver.backend = 'sqp'",
        ),
        (["task.stop_rule=always"], r"task.stop_rule must be one of \['tolerance', 'count'\]"),
        (["task.stop_count=-1"], r"task.stop_count must be an integer >= 0, got -1"),
        (["task.hold_time=0.5"], r"task.hold_time = 0.5 s needs task.stop_rule = 'tolerance'"),
        (["ocp.u_ref=[18.0, 18.0]"], r"ocp.u_ref must have 4 entries, got 2"),
        (["ocp.cost_quadrature=trapezoid"], r"ocp.cost_quadrature must be one of \['node', 'integral'\]"),
    ],
)
def test_authors_options_refuse_what_they_cannot_do(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config("dms", "setpoint", "authors", overrides=overrides)


def test_collocation_integral_cost_runs_on_the_structured_solvers_config():
    """For dc the integral cost is the collocation quadrature it always was: no refusal."""
    cfg = load_config("dc", "setpoint", "authors", overrides=["solver.backend=rti", "transcription.condensed=true"])
    assert cfg.ocp.cost_quadrature is CostQuadrature.INTEGRAL


def test_cli_simulate_takes_the_authors_preset(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "simulate",
            "-m",
            "dc",
            "-t",
            "setpoint",
            "--preset",
            "authors",
            "--set",
            "plant.kind=prediction",
            "--set",
            "task.max_time=0.3",
            "--out",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "authors_dc_setpoint.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize(("method", "to_5cm", "to_1cm", "converged_in"), [("dms", 7, 10, 64), ("dc", 8, 15, 66)])
def test_authors_configuration_reproduces_the_reports_counts(method, to_5cm, to_1cm, converged_in):
    """Their configuration, loop without a plant and stop rule: 7 / 10 solves (DMS) and 8 / 15 (DC)
    to 0.05 / 0.01 m, "converged in 64 / 66 steps", as the authors' code prints."""
    cfg = load_config(method, "setpoint", "authors", overrides=["plant.kind=prediction"])
    s = simulate(cfg).summary()
    assert (s["solves_to_0.05m"], s["solves_to_0.01m"]) == (to_5cm, to_1cm)
    assert s["converged_in_steps"] == converged_in == s["steps"]
    assert s["stopped"] == "below tol after more than 50 steps" and s["failures"] == 0
    assert s["authors_average_ms"] > 0
