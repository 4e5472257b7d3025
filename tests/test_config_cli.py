"""Configuration layering and validation; the command line's errors and files."""

from __future__ import annotations

import csv
import json
import os

import pytest
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.config import Q_SEED_DC, Q_SEED_DMS, load_config
from crazympc.errors import ConfigError
from crazympc.records import write_atomic

runner = CliRunner()


def test_paper_preset_is_the_seeds_configuration():
    dms, dc = load_config("dms", "setpoint", "paper"), load_config("dc", "setpoint", "paper")
    assert (dms.transcription.N, dms.transcription.h) == (20, 0.01)
    assert (dc.transcription.N, dc.transcription.h, dc.transcription.degree) == (20, 0.05, 2)
    assert dms.ocp.Q == Q_SEED_DMS and dc.ocp.Q == Q_SEED_DC  # erratum 9: Eq. 19 is the DC weight
    assert dms.ocp.R == (1e-2,) * 4 and dms.ocp.terminal_factor == 50
    assert not dms.ocp.soft


def test_fair_preset_gives_both_methods_the_same_everything_but_the_transcription():
    dms, dc = load_config("dms", "setpoint", "fair"), load_config("dc", "setpoint", "fair")
    assert dms.ocp == dc.ocp and dms.task == dc.task and dms.solver == dc.solver
    assert (dms.transcription.N, dms.transcription.h) == (dc.transcription.N, dc.transcription.h) == (20, 0.05)


def test_layers_file_then_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[transcription]\nN = 30\n[dc.transcription]\ndegree = 3\n[ocp]\nsoft = true\n")
    cfg = load_config("dc", "setpoint", "fair", path, ["transcription.N=40", "task.target=[0.2, 0.2, 0.6]"])
    assert cfg.transcription.N == 40 and cfg.transcription.degree == 3 and cfg.ocp.soft
    assert cfg.task.target == (0.2, 0.2, 0.6)
    assert load_config("dms", "setpoint", "fair", path).transcription.degree == 2


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["transcription.N=0"], r"N must be a positive integer, got 0"),
        (["transcription.N=2.5"], r"transcription.N must be an integer, got 2.5"),
        (["transcription.h=0.0025"], r"transcription.h 0.0025 s must be an integer multiple of plant.dt"),
        (["ocp.soft=yes"], r"ocp.soft must be true or false, got 'yes'"),
        (["ocp.R=[1,1,1,1,1]"], r"ocp.R must have 4 entries, got 5"),
        (["solver.backend=snopt"], r"solver.backend must be one of \['ipopt'"),
        (["transcription.scheme=chebyshev"], r"transcription.scheme must be one of \['legendre', 'radau'\]"),
        (["task.target=[0, 0, 1.5]"], r"task.target z = 1.5 m is outside the OCP box \[0.0, 1.0\] m"),
        (["task.tol=-1"], r"task.tol must be positive"),
        (["params.set=heavy"], r"unknown parameter set 'heavy'"),
        (["ocp.colour=1"], r"unknown key\(s\) \['colour'\]"),
        (["nope"], r"expected section.key=value"),
        (["x.y=1"], r"section in \["),
        (["plant.dt=0"], r"plant.dt must be positive"),
        (["ocp.soft_l1=0"], r"ocp.soft_l1 must be positive"),
        (["task.abort_outside=-1"], r"task.abort_outside must be positive"),
        (["ocp.rate_max=-0.5"], r"ocp.rate_max must be positive"),
        (["solver.qp_mode=fastest"], r"solver.qp_mode must be one of \['auto', 'speed_abs'"),
        (["transcription.condensed=1"], r"transcription.condensed must be true or false"),
    ],
)
def test_bad_values_name_key_value_and_what_is_allowed(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_config("dms", "setpoint", "fair", overrides=overrides)


def test_bad_method_task_preset():
    with pytest.raises(ConfigError, match=r"method must be one of \['dms', 'dc'\], got 'rk'"):
        load_config("rk")
    with pytest.raises(ConfigError, match=r"unknown task 'loop'; allowed"):
        load_config("dms", "loop")
    with pytest.raises(ConfigError, match=r"preset must be one of \['paper', 'fair', 'default'\]"):
        load_config("dms", "setpoint", "unfair")


def test_bad_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ocp\nsoft = true")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config("dms", file=bad)
    bad.write_text("[weather]\nwind = 3\n")
    with pytest.raises(ConfigError, match=r"unknown section \[weather\]"):
        load_config("dms", file=bad)
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config("dms", file=tmp_path / "missing.toml")


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--set", "transcription.N=0"],
        ["simulate", "--set", "task.target=[5, 0, 0.5]"],
        ["simulate", "--config", "/nonexistent/c.toml"],
        ["simulate", "--task", "loop"],
        ["simulate", "--set", "solver.max_iter=many"],
    ],
)
def test_cli_bad_input_is_one_line_exit_2_and_no_files(tmp_path, args):
    out = tmp_path / "out"
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not out.exists()


def test_cli_bad_enum_option_exits_2(tmp_path):
    result = runner.invoke(app, ["simulate", "--method", "rk", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and not (tmp_path / "o").exists()


def test_cli_unwritable_out(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = runner.invoke(app, ["simulate", "--out", str(blocker / "sub")])
    assert result.exit_code == 2 and "not writable" in result.output


def test_cli_simulate_writes_consistent_json_and_csv(tmp_path):
    result = runner.invoke(
        app, ["simulate", "-m", "dc", "-t", "hover", "-p", "fair", "--set", "task.max_time=0.3", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "fair_dc_hover.json").read_text())
    rows = list(csv.DictReader((tmp_path / "fair_dc_hover.csv").open()))
    assert summary["summary"]["steps"] == 6 == len(rows) - 1
    assert summary["config"]["transcription"]["degree"] == 2
    assert summary["provenance"]["versions"]["casadi"].startswith("3.8")
    solve_ms = sorted(float(r["solve_ms"]) for r in rows[:-1])
    assert summary["summary"]["solve_ms_max"] == pytest.approx(solve_ms[-1], rel=1e-5)
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_cli_params_lists_and_shows():
    listed = runner.invoke(app, ["params"])
    assert listed.exit_code == 0 and "seed_corrected" in listed.output
    shown = runner.invoke(app, ["params", "foerster2015"])
    assert shown.exit_code == 0 and "1.657e-05" in shown.output
    assert runner.invoke(app, ["params", "nope"]).exit_code == 2


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "r.json"
    write_atomic(target, "old")

    def boom(*_):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_atomic(target, "new")
    assert target.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["r.json"]


def test_cli_default_preset_has_soft_constraints_and_the_real_time_iteration(tmp_path):
    """Outside the report's configuration (and the comparison's fair side) soft constraints are on."""
    result = runner.invoke(app, ["simulate", "-m", "dc", "--set", "task.hold_time=1.0", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "default_dc_setpoint.json").read_text())
    cfg, s = data["config"], data["summary"]
    assert cfg["ocp"]["soft"] is True and cfg["solver"]["backend"] == "rti" and cfg["transcription"]["condensed"]
    assert s["stopped"] == "reached and held" and s["failures"] == 0
    assert not load_config("dms", preset="paper").ocp.soft and not load_config("dms", preset="fair").ocp.soft
