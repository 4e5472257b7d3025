"""Layering a run configuration: defaults, preset, task, file, ``--set``; and the checks across keys.

Everything that needs no built object is checked here, so that a bad value fails before a run
starts; what needs the OCP (a path task's feasibility within its box and bounds) is checked when
the OCP is built (:func:`crazympc.runner.build_ocp`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from crazympc.errors import ConfigError
from crazympc.ocp import CostQuadrature
from crazympc.params import load_params
from crazympc.references import PathKind
from crazympc.sim.closed_loop import StopRule
from crazympc.sim.onboard import check_plant_step
from crazympc.sim.plant import PlantKind, steps_per_period
from crazympc.sim.realism import CommandPath
from crazympc.solvers import Backend

from .schema import build, check_parts, check_table, enum_value, keys_of, merge, subsections_of
from .sections import SECTIONS, Method, Preset, RunConfig

#: Task name -> its settings (overriding the task defaults). Set-point navigation is the seed's
#: (0, 0, 0) -> (-0.5, 0.5, 0.5) from rest on the ground; hover holds (0, 0, 0.5), from rest there or
#: from a perturbed start (0.1 m off in x, y and z, tilted and turned). The path tasks track two
#: turns (8 s each) from rest at the start point, the error measured over the second: a circle of
#: 0.5 m radius at 0.5 m height; a figure-8 of +-0.6 m in x and +-0.3 m in y at 0.5 m; a helix of
#: 0.5 m radius climbing 0.2 m per turn from 0.3 m. All stay 0.4 m inside the seed's box in x and y
#: and need at most 0.47 m/s and 0.12 rad/s (figure-8; ``references.feasibility``).
TASKS: dict[str, dict[str, Any]] = {
    "setpoint": {},
    "hover": {"start": (0.0, 0.0, 0.5), "target": (0.0, 0.0, 0.5), "max_time": 2.0, "stop_at_tolerance": False},
    "hover-perturbed": {
        "start": (0.1, -0.1, 0.4),
        "start_rpy_deg": (5.0, -5.0, 15.0),
        "target": (0.0, 0.0, 0.5),
        "max_time": 3.0,
        "stop_at_tolerance": False,
    },
    "circle": {"path": "circle", "max_time": 16.0, "stop_at_tolerance": False},
    "figure8": {"path": "figure8", "max_time": 16.0, "stop_at_tolerance": False},
    "helix": {"path": "helix", "path_center": (0.0, 0.0, 0.3), "max_time": 16.0, "stop_at_tolerance": False},
}

#: Section name -> its raw values (as TOML gives them), nested sections as nested tables.
Tables = dict[str, dict[str, Any]]

#: What :func:`load_config` runs without being told.
DEFAULT_TASK = "setpoint"
DEFAULT_PRESET = Preset.FAIR


def load_config(
    method: Method | str,
    task: str = DEFAULT_TASK,
    preset: Preset | str = DEFAULT_PRESET,
    file: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
) -> RunConfig:
    """Build and validate a run configuration (see :mod:`crazympc.config` for the layers).

    Raises:
        ConfigError: unknown method, task, preset, section or key; unreadable file; a value of the
            wrong type or out of range.
    """
    meth = enum_value(Method, method, "method")
    pre = enum_value(Preset, preset, "preset")
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; allowed: {sorted(TASKS)}")
    preset_text = (resources.files("crazympc") / "data" / "configs" / f"{pre.value}.toml").read_text("utf-8")
    layers = [
        (_parse(preset_text, f"preset {pre.value!r}"), f"preset {pre.value!r}"),
        ({"task": TASKS[task]}, f"task {task!r}"),
    ]
    if file is not None:
        path = Path(file)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"config file {str(path)!r} cannot be read: {exc.strerror}") from None
        layers.append((_parse(text, str(path)), str(path)))
    layered = layer(SECTIONS, meth, layers, overrides)
    built = {name: build(cls, layered[name], name) for name, cls in SECTIONS.items()}
    cfg = RunConfig(method=meth, task_name=task, preset=pre.value, **built)
    for value in built.values():
        check_parts(value)
    _check(cfg)
    return cfg


def _parse(text: str, origin: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None


def layer(
    sections: Mapping[str, type],
    method: Method,
    tables: Iterable[tuple[Mapping[str, Any], str]],
    overrides: Iterable[str] = (),
) -> Tables:
    """The raw values of every section: ``tables`` (each a parsed TOML document and where it came
    from), then ``overrides``, later ones winning; ``[dms.*]``/``[dc.*]`` tables apply to ``method`` only.

    Raises:
        ConfigError: an unknown section or key (naming where it was and what is allowed), a
            section that is not a table, or a malformed override.
    """
    layered: Tables = {name: {} for name in sections}
    for data, origin in tables:
        _merge(sections, layered, data, method, origin)
    for item in overrides:
        _apply_override(sections, layered, item)
    return layered


def _merge(
    sections: Mapping[str, type],
    layered: dict[str, dict[str, Any]],
    data: Mapping[str, Any],
    method: Method,
    origin: str,
) -> None:
    allowed = set(sections) | {m.value for m in Method}
    for name, body in data.items():
        if name not in allowed:
            raise ConfigError(f"{origin}: unknown section [{name}]; allowed: {sorted(allowed)}")
        if not isinstance(body, dict):
            raise ConfigError(f"{origin}: [{name}] must be a table")
        if name in sections:
            check_table(sections[name], body, f"{origin} [{name}]")
            merge(layered[name], body, sections[name])
    per_method = data.get(method.value, {})
    for name, body in per_method.items():
        if name not in sections or not isinstance(body, dict):
            raise ConfigError(f"{origin}: unknown section [{method.value}.{name}]; allowed: {sorted(sections)}")
        check_table(sections[name], body, f"{origin} [{method.value}.{name}]")
        merge(layered[name], body, sections[name])


def _apply_override(sections: Mapping[str, type], layered: Tables, item: str) -> None:
    """``section[.subsection...].key=value`` (the value in TOML syntax, or a bare word: a string)."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. transcription.N=40")
    lhs, rhs = item.split("=", 1)
    *path, key = lhs.strip().split(".")
    if not path or path[0] not in sections:
        raise ConfigError(f"--set {item!r}: the key must be section.key with a section in {sorted(sections)}")
    cls, table = sections[path[0]], layered[path[0]]
    for i, name in enumerate(path[1:], start=1):
        subs = subsections_of(cls)
        if name not in subs:
            check_table(cls, {name: None}, f"--set {item!r} [{'.'.join(path[:i])}]")
            raise ConfigError(f"--set {item!r}: [{'.'.join(path[:i])}] {name} is a key, not a section")
        cls, table = subs[name], table.setdefault(name, {})
    if key in (subs := subsections_of(cls)):
        keys = sorted(keys_of(subs[key]))
        raise ConfigError(f"--set {item!r}: {lhs.strip()} is a section; set one of its keys: {keys}")
    check_table(cls, {key: None}, f"--set {item!r} [{'.'.join(path)}]")
    try:
        table[key] = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        table[key] = rhs.strip()  # a bare word: a string


# ---- checks across keys ------------------------------------------------------------------------


def _check(cfg: RunConfig) -> None:
    """Cross-field checks that the sections cannot do alone."""
    o, t, tr = cfg.ocp, cfg.task, cfg.transcription
    load_params(cfg.params.set)
    if cfg.plant.set is not None:
        load_params(cfg.plant.set)
    steps_per_period(tr.h, cfg.plant.dt, "transcription.h")
    _check_lengths(cfg)
    for name in ("tol", "max_time"):  # also the closed loop's own (LoopOptions), built by the runner
        if not getattr(t, name) > 0:
            raise ConfigError(f"task.{name} must be positive, got {getattr(t, name)!r}")
    if not t.hold_time >= 0:
        raise ConfigError(f"task.hold_time must be >= 0, got {t.hold_time!r}")
    for name in ("terminal_factor", "velocity_max", "rate_max", "soft_l1"):
        if not getattr(o, name) > 0:
            raise ConfigError(f"ocp.{name} must be positive, got {getattr(o, name)!r}")
    if not t.abort_outside > 0:
        raise ConfigError(f"task.abort_outside must be positive (m beyond the box), got {t.abort_outside!r}")
    if o.u_max is not None and not o.u_max > 0:
        raise ConfigError(f"ocp.u_max must be positive, got {o.u_max!r}")
    s = cfg.solver
    if not s.tol > 0 or s.max_iter < 1:
        raise ConfigError(f"solver.tol must be > 0 and solver.max_iter >= 1, got {s.tol!r}, {s.max_iter!r}")
    cfg.plant.realism().check(cfg.plant.dt, load_params(cfg.plant.set or cfg.params.set))
    if cfg.plant.command_path is CommandPath.SETPOINTS:
        check_plant_step(cfg.plant.dt)
    _check_box(cfg)
    _check_path(cfg)
    _check_authors_options(cfg)
    _check_prediction_lag(cfg)
    _check_control_period(cfg)


def _check_control_period(cfg: RunConfig) -> None:
    period, h = cfg.task.control_period, cfg.transcription.h
    if period is not None and not (math.isfinite(period) and 0 < period <= h + 1e-12):
        raise ConfigError(
            f"task.control_period = {period!r} s must be positive and at most the step transcription.h = {h:g} s "
            f"(the controller solves again before its plan's next node)"
        )


#: RK4's stability limit on the negative real axis, |h lambda| <= 2.785 (the root of
#: 1 + z + z^2/2 + z^3/6 + z^4/24 = 1 at z = -2.785).
RK4_STABILITY = 2.785


def shortest_stable_lag(method: Method, h: float, substeps: int) -> float:
    """The shortest motor time constant the prediction model can carry on this grid, s: on the
    multiple-shooting grid RK4 with ``substeps`` steps of h/substeps each diverges on a faster lag
    (0 for collocation, whose Gauss-Legendre scheme is A-stable)."""
    return h / (RK4_STABILITY * substeps) if method is Method.DMS else 0.0


def _check_prediction_lag(cfg: RunConfig) -> None:
    tau, t = cfg.prediction.motor_tau, cfg.transcription
    shortest = shortest_stable_lag(cfg.method, t.h, t.substeps)
    if tau is not None and tau > 0 and tau < shortest:
        raise ConfigError(
            f"prediction.motor_tau = {tau!r} s is below {shortest:.4f} s, the shortest lag RK4 integrates "
            f"stably with transcription.h = {t.h:g} s and substeps = {t.substeps}: raise substeps, or leave "
            f"the lag at {shortest:.4f} s"
        )


def _check_lengths(cfg: RunConfig) -> None:
    o, t = cfg.ocp, cfg.task
    for name, val, n in (
        ("ocp.Q", o.Q, 13),
        ("ocp.R", o.R, 4),
        ("ocp.position_min", o.position_min, 3),
        ("ocp.position_max", o.position_max, 3),
        ("task.start", t.start, 3),
        ("task.target", t.target, 3),
        ("task.start_rpy_deg", t.start_rpy_deg, 3),
        ("task.path_center", t.path_center, 3),
        ("task.path_amplitudes", t.path_amplitudes, 2),
        ("ocp.u_ref", o.u_ref or (0.0,) * 4, 4),
    ):
        if len(val) != n:
            raise ConfigError(f"{name} must have {n} entries, got {len(val)}: {list(val)}")


def _check_box(cfg: RunConfig) -> None:
    """The box is a box, and the set-point task's start and target lie in it."""
    o, t = cfg.ocp, cfg.task
    for i, axis in enumerate("xyz"):
        lo, hi = o.position_min[i], o.position_max[i]
        if not lo < hi:
            raise ConfigError(f"ocp.position_min[{i}] = {lo} must be below ocp.position_max[{i}] = {hi}")
        for name, point in (("task.target", t.target), ("task.start", t.start)):
            if not lo <= point[i] <= hi:
                raise ConfigError(
                    f"{name} {axis} = {point[i]} m is outside the OCP box [{lo}, {hi}] m: "
                    f"the reference would be unreachable"
                )


def _check_path(cfg: RunConfig) -> None:
    """The path keys (their feasibility within the OCP is checked when the OCP is built)."""
    t = cfg.task
    for name, unit in (("path_radius", "m"), ("path_period", "s")):
        if not getattr(t, name) > 0:
            raise ConfigError(f"task.{name} must be a positive number of {unit}, got {getattr(t, name)!r}")
    for i, a in enumerate(t.path_amplitudes):
        if not a > 0:
            raise ConfigError(f"task.path_amplitudes[{i}] must be a positive number of m, got {a!r}")
    if t.settle_time is not None and not 0 <= t.settle_time < t.max_time:
        raise ConfigError(
            f"task.settle_time = {t.settle_time!r} s must be >= 0 and below task.max_time = {t.max_time:g} s "
            f"(the tracking error is measured after it)"
        )
    if t.path is not PathKind.SETPOINT and t.stop_at_tolerance:
        raise ConfigError(f"task.stop_at_tolerance must be false for a path task (task.path = {t.path.value!r})")


def _check_authors_options(cfg: RunConfig) -> None:
    """The options of the report's authors' problem (``cost_quadrature``, ``plant.kind``,
    ``stop_rule``) against the rest of the configuration."""
    o, t, p = cfg.ocp, cfg.task, cfg.plant
    if (
        o.cost_quadrature is CostQuadrature.INTEGRAL
        and cfg.method is Method.DMS
        and cfg.solver.backend in (Backend.SQP, Backend.RTI)
    ):
        raise ConfigError(
            f"ocp.cost_quadrature = 'integral' (dms) is not supported by solver.backend = "
            f"{cfg.solver.backend.value!r}: use ipopt or fatrop, or ocp.cost_quadrature = 'node'"
        )
    if t.stop_count < 0:
        raise ConfigError(f"task.stop_count must be an integer >= 0, got {t.stop_count!r}")
    if t.stop_rule is StopRule.COUNT and t.hold_time > 0:
        raise ConfigError(f"task.hold_time = {t.hold_time:g} s needs task.stop_rule = 'tolerance' (count: 0)")
    if p.kind is not PlantKind.PREDICTION:
        return
    clash = [f"plant.{name}" for name in p.realism().active()] + (["plant.set"] if p.set is not None else [])
    if cfg.prediction.active:
        clash.append("[prediction] (motor_tau, offset_free, delay)")
    if clash:
        raise ConfigError(f"plant.kind = 'prediction' (no plant) takes no plant realism or model options, got {clash}")
