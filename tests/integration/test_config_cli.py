"""Configuration layering and validation; the command line's errors and files."""

from __future__ import annotations

import csv
import dataclasses
import inspect
import json
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from crazympc.cli import app
from crazympc.cli import flight as cli_flight
from crazympc.config import Q_SEED_DC, Q_SEED_DMS, Method, Preset, SolverSection, load_config
from crazympc.config.load import layer
from crazympc.config.schema import Part, build, keys_of, section, to_toml
from crazympc.crazyflie import commands
from crazympc.errors import ConfigError
from crazympc.records import write_atomic
from crazympc.references import PathKind
from crazympc.runner import check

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
    with pytest.raises(ConfigError, match=r"preset must be one of \['paper', 'fair', 'default', 'authors'\]"):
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
        ["simulate", "--task", "figure8", "--set", "task.path_period=3"],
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


# ---- sections read from the option dataclasses ---------------------------------------------------


def test_solver_section_keeps_its_keys_and_builds_the_options_each_backend_takes():
    from crazympc.controller import ControllerOptions
    from crazympc.solvers import FatropOptions, IpoptOptions
    from crazympc.solvers.codegen import CompileOptions, default_flags

    keys = set(keys_of(SolverSection))
    assert {
        "backend", "tol", "max_iter", "acceptable", "warm_start", "retry_cold", "mu_init_warm", "warm_bound_push",
        "fatrop_tol", "sqp_max_iter", "sqp_tol", "qp_tol", "qp_mode", "hpipm", "hessian", "rti_correction",
        "prepare_threads", "compile", "compiler", "compile_flags", "cache_dir",
    } <= keys  # fmt: skip
    s = load_config("dms", "setpoint", "fair").solver
    assert s.ipopt() == IpoptOptions(tol=1e-6, max_iter=200, acceptable=True, mu_init_warm=1e-3, warm_bound_push=1e-3)
    assert s.fatrop() == FatropOptions(tol=1e-4, max_iter=200)
    assert load_config("dms", overrides=["solver.max_iter=30"]).solver.fatrop().max_iter == 30  # shared with IPOPT
    assert s.controller() == ControllerOptions(warm_start=True, retry_cold=True)
    sqp = s.sqp()
    assert (sqp.max_iter, sqp.tol, sqp.qp_tol, sqp.rti_correction, sqp.prepare_threads) == (50, 1e-7, 1e-8, 1e-8, 1)
    assert sqp.compile == CompileOptions(enabled=True, compiler="gcc", flags=default_flags(), cache_dir=None)
    assert s.qp_mode == "auto" and sqp.qp_mode == "speed_abs"  # the section keeps the choice, SqpOptions resolves it
    custom = load_config(
        "dms", overrides=['solver.compile_flags="-O3 -march=native"', "solver.cache_dir=/tmp/c", "solver.compile=false"]
    ).solver.sqp()
    assert custom.compile == CompileOptions(
        enabled=False, compiler="gcc", flags=("-O3", "-march=native"), cache_dir=Path("/tmp/c")
    )
    plant = load_config("dms", overrides=["plant.integrator=cvodes", "plant.rtol=1e-8"]).plant.integration()
    assert (plant.integrator, plant.rtol, plant.dt) == ("cvodes", 1e-8, 0.001)


@dataclass(frozen=True)
class _Supervisor:
    max_tilt_deg: float = 30.0
    mode: PathKind = PathKind.SETPOINT


@dataclass(frozen=True)
class _Flight:
    rate_hz: float = 50.0
    log: Path | None = None
    supervisor: _Supervisor = _Supervisor(max_tilt_deg=25.0)


def test_a_dataclass_with_a_nested_dataclass_is_a_section_with_a_subsection():
    registry = {"flight": _Flight}
    doc = tomllib.loads(
        "[flight]\nrate_hz = 40\n[flight.supervisor]\nmode = 'circle'\n[dc.flight.supervisor]\nmax_tilt_deg = 10\n"
    )
    tables = layer(registry, Method.DMS, [(doc, "f.toml")], ["flight.log=/tmp/x", "flight.supervisor.max_tilt_deg=20"])
    flight = build(_Flight, tables["flight"], "flight")
    assert flight == _Flight(rate_hz=40.0, log=Path("/tmp/x"), supervisor=_Supervisor(20.0, PathKind.CIRCLE))
    assert (
        build(_Flight, layer(registry, Method.DC, [(doc, "f.toml")])["flight"], "flight").supervisor.max_tilt_deg == 10
    )
    assert build(_Flight, {}, "flight").supervisor == _Supervisor(max_tilt_deg=25.0)  # the enclosing default
    assert "[flight.supervisor]\nmax_tilt_deg = 20.0" in to_toml({"flight": dataclasses.asdict(flight)})


@pytest.mark.parametrize(
    ("toml", "overrides", "message"),
    [
        (
            "[flight.supervisor]\ncolour = 1\n",
            [],
            r"f.toml \[flight.supervisor\]: unknown key\(s\) \['colour'\]; allowed: \['max_tilt_deg', 'mode'\]",
        ),
        ("[flight]\nsupervisor = 3\n", [], r"supervisor is a section"),
        (
            "",
            ["flight.supervisor=3"],
            r"flight.supervisor is a section; set one of its keys: \['max_tilt_deg', 'mode'\]",
        ),
        ("", ["flight.rate_hz.x=3"], r"\[flight\] rate_hz is a key, not a section"),
        ("", ["flight.nope.x=3"], r"unknown key\(s\) \['nope'\]; allowed: \['log', 'rate_hz', 'supervisor'\]"),
        ("", ["flight.supervisor.mode=spiral"], r"flight.supervisor.mode must be one of \['setpoint', 'circle'"),
        ("", ["flight.rate_hz=fast"], r"flight.rate_hz must be a finite number, got 'fast'"),
    ],
)
def test_nested_section_errors_name_the_section_the_key_and_what_is_allowed(toml, overrides, message):
    with pytest.raises(ConfigError, match=message):
        build(
            _Flight,
            layer({"flight": _Flight}, Method.DMS, [(tomllib.loads(toml), "f.toml")], overrides)["flight"],
            "flight",
        )


@dataclass(frozen=True)
class _Widget:
    tol: float = 1e-3
    size: int = 2


def test_a_flat_section_takes_each_part_field_as_a_key():
    @section(first=Part(_Widget), second=Part(_Widget, prefix="second_", defaults={"second_tol": 0.5}))
    class Both:
        name: str = "x"

    assert list(keys_of(Both)) == ["name", "tol", "size", "second_tol", "second_size"]
    both = Both(size=3)
    assert both.first() == _Widget(1e-3, 3) and both.second() == _Widget(0.5, 2)
    with pytest.raises(TypeError, match=r"key 'tol' \(_Widget.tol\) is taken; give the part a prefix or a key"):
        section(a=Part(_Widget), b=Part(_Widget))(type("Clash", (), {}))
    with pytest.raises(TypeError, match=r"_Widget has no \['tl'\] for its defaults"):
        section(a=Part(_Widget, defaults={"tl": 1.0}))(type("Typo", (), {}))


@pytest.mark.parametrize(("method", "preset"), [(m, p) for m in Method for p in Preset])
def test_config_command_prints_a_file_that_loads_back_to_the_same_configuration(tmp_path, method, preset):
    result = runner.invoke(app, ["config", "-m", method.value, "-t", "hover", "-p", preset.value])
    assert result.exit_code == 0, result.output
    path = tmp_path / "c.toml"
    path.write_text(result.output)
    expected = load_config(method, "hover", preset)
    assert load_config(method, "hover", "fair", path) == dataclasses.replace(expected, preset="fair")
    assert f"config {expected.digest()}" in result.output.splitlines()[0]


def test_path_feasibility_is_checked_when_the_ocp_is_built():
    cfg = load_config("dms", "figure8", "fair", overrides=["task.path_period=3"])  # no OCP built here
    with pytest.raises(
        ConfigError, match=r"task.path = 'figure8' with .*task.path_period = 3: .*rate_max = 0\.5 rad/s"
    ):
        check(cfg)
    check(load_config("dms", "figure8", "fair"))


# ---- the command line's help and defaults -------------------------------------------------------


def _commands(group, path=()):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):
            yield from _commands(cmd, (*path, name))
        else:
            yield (*path, name), cmd


def test_every_help_text_shows_its_bracketed_words():
    top = typer.main.get_command(app)
    checked = 0
    for path, cmd in _commands(top):
        texts = [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]
        words = set(re.findall(r"\[[^\]\s]+\]", " ".join(texts)))
        shown = runner.invoke(app, [*path, "--help"]).output
        assert all(w in shown for w in words), (path, words, shown)
        checked += len(words)
    assert checked >= 3
    assert "[ocp], [transcription]" in runner.invoke(app, ["simulate", "--help"]).output


def test_cli_error_messages_keep_their_brackets(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[weather]\nwind = 3\n")
    result = runner.invoke(app, ["simulate", "--config", str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "unknown section [weather]" in result.output


def test_fly_passes_only_the_options_given_the_command_function_owns_the_defaults(monkeypatch):
    shown = " ".join(runner.invoke(app, ["fly", "--help"]).output.split())
    assert f"settings. (default: {inspect.signature(commands.fly_command).parameters['preset'].default})" in shown
    # (cli's annotations are evaluated when a command runs: read the help before patching)
    seen = []
    monkeypatch.setattr(cli_flight, "_FLY", lambda uri, **kw: seen.append((uri, kw)) or 0)
    assert runner.invoke(app, ["fly", "--uri", "udp://x"]).exit_code == 0
    assert (
        runner.invoke(app, ["fly", "--uri", "udp://y", "-p", "fair", "--rate", "20", "-s", "ocp.soft=true"]).exit_code
        == 0
    )
    assert seen == [
        ("udp://x", {"report": False}),
        ("udp://y", {"preset": "fair", "overrides": ["ocp.soft=true"], "rate_hz": 20.0, "report": False}),
    ]
