"""Run configuration: immutable, typed, validated, layered from presets, files and ``key=value``.

A run is one method (``dms`` or ``dc``) on one task. Its configuration is built in layers, later
ones winning:

1. the dataclass defaults below;
2. a preset (``paper``: the seed report's own settings, per method; ``fair``: both methods at
   N = 20, h = 0.05 s with the same weights, bounds and tolerance, hard bounds, IPOPT: the fair side
   of the comparison; ``default``: the command line's default for simulating and flying, the fair
   grid with soft constraints and the real-time iteration), a TOML file shipped in
   ``crazympc/data/configs``;
3. the task's own settings (:data:`TASKS`);
4. a user TOML file of the same form (``--config``);
5. ``--set section.key=value`` overrides (values in TOML syntax: ``--set transcription.N=40``,
   ``--set ocp.soft=true``, ``--set task.target=[0.2,0.2,0.6]``).

A preset or user file has sections ``[params] [ocp] [transcription] [solver] [plant] [task]``, and may
nest the same sections under ``[dms]`` or ``[dc]`` to apply to one method only. Unknown sections or
keys, wrong types and invalid values raise :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, fields
from enum import Enum, StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from crazympc.dynamics import InputModel
from crazympc.errors import ConfigError
from crazympc.integrators import CollocationFamily
from crazympc.ocp import CostScaling
from crazympc.params import load_params
from crazympc.references import Circle, Figure8, Helix, PathKind, Reference, feasibility
from crazympc.sim.closed_loop import LoopOptions
from crazympc.sim.onboard import check_plant_step
from crazympc.sim.plant import PlantIntegrator, steps_per_period
from crazympc.sim.realism import CommandPath, PlantRealism
from crazympc.solvers import Backend
from crazympc.solvers.sqp import HpipmMode
from crazympc.transcription import DirectCollocation, MultipleShooting


class Method(StrEnum):
    """Transcription methods."""

    DMS = "dms"
    DC = "dc"


class Preset(StrEnum):
    """Shipped configuration presets."""

    PAPER = "paper"
    FAIR = "fair"
    DEFAULT = "default"


# The seed's weights (Eqs. 18-20, docs/model.md): DMS rates 0.1, DC rates 1.
Q_SEED_DMS = (120.0, 100.0, 100.0, 1e-2, 1e-2, 1e-2, 1e-2, 0.07, 4.0, 1.0, 0.1, 0.1, 0.1)
Q_SEED_DC = (120.0, 100.0, 100.0, 1e-2, 1e-2, 1e-2, 1e-2, 0.07, 4.0, 1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class ParamsSection:
    """The controller's vehicle. ``set``: a shipped parameter set name or a TOML path."""

    set: str = "seed_corrected"
    input_model: InputModel = InputModel.MOTOR_SPEED_KRPM


@dataclass(frozen=True)
class OcpSection:
    """Cost and bounds (docs/model.md, "the seed's optimal control problem").

    ``Q`` (13) and ``R`` (4) are diagonal weights; the terminal weight is ``terminal_factor * Q``.
    Position box in m, body velocity bound in m/s, body-rate bound in rad/s. ``u_max`` in the input
    unit (krpm for motor speeds), ``None`` for the parameter set's physical maximum.
    """

    Q: tuple[float, ...] = Q_SEED_DMS
    R: tuple[float, ...] = (1e-2, 1e-2, 1e-2, 1e-2)
    terminal_factor: float = 50.0
    position_min: tuple[float, ...] = (-1.0, -1.0, 0.0)
    position_max: tuple[float, ...] = (1.0, 1.0, 1.0)
    velocity_max: float = 3.0
    rate_max: float = 0.5
    u_max: float | None = None
    soft: bool = False
    soft_l1: float = 1e3
    soft_l2: float = 1e1
    cost_scaling: CostScaling = CostScaling.PER_INTERVAL


@dataclass(frozen=True)
class TranscriptionSection:
    """Time grid and scheme. ``substeps``: RK4 steps per interval (dms); ``degree``/``scheme``: dc;
    ``condensed``: dc with the collocation states eliminated per interval (states at the nodes only,
    the same solution; needed by the ``sqp`` and ``rti`` backends)."""

    N: int = 20
    h: float = 0.05
    substeps: int = 1
    degree: int = 2
    scheme: CollocationFamily = CollocationFamily.LEGENDRE
    condensed: bool = False


@dataclass(frozen=True)
class SolverSection:
    """Backend and its settings.

    ``tol``/``max_iter``/``acceptable``/``mu_init_warm``/``warm_bound_push``: IPOPT (see
    :class:`crazympc.solvers.ipopt.IpoptOptions`); ``max_iter`` and ``fatrop_tol``: FATROP (with
    the rate bound active its multipliers grow large and a tight tolerance is never met);
    ``sqp_max_iter``, ``sqp_tol``, ``qp_tol`` (HPIPM's tolerances), ``qp_mode``, ``hpipm``
    (``auto``, ``casadi`` or ``acados``: the HPIPM/BLASFEO build, see :mod:`crazympc.solvers.hpipm_lib`),
    ``hessian`` (``gauss-newton`` or ``exact``), ``rti_correction`` (the bound violation of the nonlinear
    successor above which RTI corrects the first input; 0: off), ``prepare_threads`` (OpenMP threads of
    the stage linearisation): the structured SQP and RTI backends; ``compile``,
    ``compiler``, ``compile_flags`` (split on spaces) and ``cache_dir`` (default ``$CRAZYMPC_CACHE``
    or ``~/.cache/crazympc``): their code generation.
    """

    backend: Backend = Backend.IPOPT
    tol: float = 1e-6
    max_iter: int = 200
    acceptable: bool = True
    warm_start: bool = True
    retry_cold: bool = True
    mu_init_warm: float = 1e-3
    warm_bound_push: float = 1e-3
    fatrop_tol: float = 1e-4
    sqp_max_iter: int = 50
    sqp_tol: float = 1e-7
    qp_tol: float = 1e-8
    qp_mode: HpipmMode = HpipmMode.AUTO
    hpipm: str = "auto"
    hessian: str = "gauss-newton"
    rti_correction: float = 1e-8
    prepare_threads: int = 1
    compile: bool = True
    compiler: str = "gcc"
    compile_flags: str = "-O2"
    cache_dir: str | None = None


@dataclass(frozen=True)
class PlantSection(PlantRealism):
    """The simulated vehicle. ``set``: its parameter set (default: the controller's); ``dt``: its
    integration step, s; ``integrator``: ``rk4`` or ``cvodes``. The other keys are the realism options
    of :class:`crazympc.sim.realism.PlantRealism` (all off by default): ``motor_tau`` (s), ``drag``
    (3, N/(m/s)), ``latency`` (s, a multiple of ``dt``), ``noise_std`` (4: m, m/s, rad, rad/s),
    ``bias`` (12, same units), ``wind`` (3, m/s), ``gust_std`` (3, m/s), ``gust_tau`` (s),
    ``mass_scale``, ``inertia_scale``, ``thrust_scale``, ``arm_scale``, ``command_path``
    (``motors`` or ``setpoints``) and ``seed``."""

    set: str | None = None
    dt: float = 0.001
    integrator: PlantIntegrator = PlantIntegrator.RK4

    def realism(self) -> PlantRealism:
        """The realism options alone."""
        return PlantRealism(**{f.name: getattr(self, f.name) for f in fields(PlantRealism)})


@dataclass(frozen=True)
class PredictionSection:
    """What the controller's model and state estimate add (:mod:`crazympc.estimation`), all off by
    default and in both presets: ``motor_tau`` (s) carries first-order motor dynamics in the
    prediction (4 more states, the input becomes the motor command), ``offset_free`` estimates a
    world-frame disturbance acceleration (3 more states) so that a thrust or mass error leaves no
    steady offset, ``observer_gain`` (0, 1] its update per period, ``delay`` (s, below h) the
    actuation delay the start state is predicted across."""

    motor_tau: float | None = None
    offset_free: bool = False
    observer_gain: float = 0.3
    delay: float = 0.0


@dataclass(frozen=True)
class TaskSection:
    """Start (m, at rest; attitude as roll, pitch, yaw in degrees), target (m, level, at rest),
    tolerance on the position deviation (m), and the stopping rule (s).

    ``path``: ``setpoint`` (fly to ``target``) or a path to track (:mod:`crazympc.references`):
    ``circle`` (``path_center``, ``path_radius``), ``figure8`` (``path_center``, ``path_amplitudes``
    = (a_x, a_y)), ``helix`` (``path_center``, ``path_radius``, ``path_climb`` per turn), all in m,
    with ``path_period`` s per turn or figure-8 and a fixed heading ``path_yaw_deg``. A path task
    starts at rest at the path's start point (``start`` and ``target`` are not used; the start
    attitude is ``start_rpy_deg`` with the path's yaw added), must run to ``max_time``
    (``stop_at_tolerance = false``), and its tracking RMSE and largest error are taken over the
    states from ``settle_time`` s on (default: one ``path_period``).
    """

    start: tuple[float, ...] = (0.0, 0.0, 0.0)
    start_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    target: tuple[float, ...] = (-0.5, 0.5, 0.5)
    tol: float = 0.05
    max_time: float = 5.0
    hold_time: float = 0.0
    stop_at_tolerance: bool = True
    abort_outside: float = 0.5
    path: PathKind = PathKind.SETPOINT
    path_center: tuple[float, ...] = (0.0, 0.0, 0.5)
    path_radius: float = 0.5
    path_amplitudes: tuple[float, ...] = (0.6, 0.3)
    path_period: float = 8.0
    path_climb: float = 0.2
    path_yaw_deg: float = 0.0
    settle_time: float | None = None

    def reference(self) -> Reference | None:
        """The path to track, or ``None`` for a set-point task."""
        yaw = math.radians(self.path_yaw_deg)
        if self.path is PathKind.CIRCLE:
            return Circle(self.path_center, self.path_radius, self.path_period, yaw)
        if self.path is PathKind.FIGURE8:
            return Figure8(self.path_center, self.path_amplitudes, self.path_period, yaw)
        if self.path is PathKind.HELIX:
            return Helix(self.path_center, self.path_radius, self.path_period, yaw, self.path_climb)
        return None

    def tracking_from(self) -> float | None:
        """Start of the tracking-error window, s (None for a set-point task)."""
        if self.path is PathKind.SETPOINT:
            return None
        return self.path_period if self.settle_time is None else self.settle_time


@dataclass(frozen=True)
class RunConfig:
    """Everything one closed-loop run needs."""

    method: Method
    task_name: str
    preset: str
    params: ParamsSection
    ocp: OcpSection
    transcription: TranscriptionSection
    solver: SolverSection
    plant: PlantSection
    task: TaskSection
    prediction: PredictionSection = PredictionSection()

    def to_dict(self) -> dict[str, Any]:
        from crazympc.records import jsonable

        return jsonable(dataclasses.asdict(self))

    def digest(self) -> str:
        """A short hash of the whole configuration (for file names and provenance)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


SECTIONS: dict[str, type] = {
    "params": ParamsSection,
    "ocp": OcpSection,
    "transcription": TranscriptionSection,
    "solver": SolverSection,
    "plant": PlantSection,
    "task": TaskSection,
    "prediction": PredictionSection,
}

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


def load_config(
    method: Method | str,
    task: str = "setpoint",
    preset: Preset | str = Preset.FAIR,
    file: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
) -> RunConfig:
    """Build and validate a run configuration (see the module docstring for the layers).

    Raises:
        ConfigError: unknown method, task, preset, section or key; unreadable file; a value of the
            wrong type or out of range.
    """
    meth = _enum(Method, method, "method")
    pre = _enum(Preset, preset, "preset")
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; allowed: {sorted(TASKS)}")
    layered: dict[str, dict[str, Any]] = {name: {} for name in SECTIONS}
    preset_text = (resources.files("crazympc") / "data" / "configs" / f"{pre.value}.toml").read_text("utf-8")
    _merge(layered, _parse(preset_text, f"preset {pre.value!r}"), meth, f"preset {pre.value!r}")
    layered["task"].update(TASKS[task])
    if file is not None:
        path = Path(file)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"config file {str(path)!r} cannot be read: {exc.strerror}") from None
        _merge(layered, _parse(text, str(path)), meth, str(path))
    for item in overrides:
        section, key, value = _parse_override(item)
        layered[section][key] = value
    built = {name: _build(cls, layered[name], name) for name, cls in SECTIONS.items()}
    cfg = RunConfig(method=meth, task_name=task, preset=pre.value, **built)
    _check(cfg)
    return cfg


def _parse(text: str, origin: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None


def _merge(layered: dict[str, dict[str, Any]], data: dict[str, Any], method: Method, origin: str) -> None:
    allowed = set(SECTIONS) | {m.value for m in Method}
    for name, body in data.items():
        if name not in allowed:
            raise ConfigError(f"{origin}: unknown section [{name}]; allowed: {sorted(allowed)}")
        if not isinstance(body, dict):
            raise ConfigError(f"{origin}: [{name}] must be a table")
        if name in SECTIONS:
            _check_keys(SECTIONS[name], body, f"{origin} [{name}]")
            layered[name].update(body)
    per_method = data.get(method.value, {})
    for name, body in per_method.items():
        if name not in SECTIONS or not isinstance(body, dict):
            raise ConfigError(f"{origin}: unknown section [{method.value}.{name}]; allowed: {sorted(SECTIONS)}")
        _check_keys(SECTIONS[name], body, f"{origin} [{method.value}.{name}]")
        layered[name].update(body)


def _check_keys(cls: type, body: dict[str, Any], where: str) -> None:
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(body) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(names)}")


def _parse_override(item: str) -> tuple[str, str, Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. transcription.N=40")
    lhs, rhs = item.split("=", 1)
    parts = lhs.strip().split(".")
    if len(parts) != 2 or parts[0] not in SECTIONS:
        raise ConfigError(f"--set {item!r}: the key must be section.key with a section in {sorted(SECTIONS)}")
    section, key = parts
    _check_keys(SECTIONS[section], {key: None}, f"--set {item!r}")
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()  # a bare word: a string
    return section, key, value


def _build(cls: type, values: dict[str, Any], section: str) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {
        f.name: _coerce(values[f.name], hints[f.name], f"{section}.{f.name}") for f in fields(cls) if f.name in values
    }
    return cls(**kwargs)


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], key)
    if isinstance(hint, type) and issubclass(hint, Enum):
        return _enum(hint, value, key)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{key} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list of numbers, got {value!r}")
        return tuple(_coerce(v, float, f"{key}[{i}]") for i, v in enumerate(value))
    raise ConfigError(f"{key}: unsupported type {hint!r}")  # pragma: no cover


def _enum(cls: type[Enum], value: Any, key: str) -> Any:
    try:
        return cls(value)
    except ValueError:
        raise ConfigError(f"{key} must be one of {[m.value for m in cls]}, got {value!r}") from None


def _check(cfg: RunConfig) -> None:
    """Cross-field checks that the sections cannot do alone (everything that can be checked
    before a run starts is checked here, so that a bad value never leaves partial output)."""
    o, t, tr = cfg.ocp, cfg.task, cfg.transcription
    load_params(cfg.params.set)
    if cfg.plant.set is not None:
        load_params(cfg.plant.set)
    if cfg.method is Method.DMS:
        MultipleShooting(N=tr.N, h=tr.h, substeps=tr.substeps)
    else:
        DirectCollocation(N=tr.N, h=tr.h, degree=tr.degree, scheme=tr.scheme, condensed=tr.condensed)
    steps_per_period(tr.h, cfg.plant.dt, "transcription.h")
    LoopOptions(tol=t.tol, max_time=t.max_time, hold_time=t.hold_time, stop_at_tolerance=t.stop_at_tolerance)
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
    ):
        if len(val) != n:
            raise ConfigError(f"{name} must have {n} entries, got {len(val)}: {list(val)}")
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
    if not cfg.plant.dt > 0:
        raise ConfigError(f"plant.dt must be positive, got {cfg.plant.dt!r}")
    cfg.plant.realism().check(cfg.plant.dt, load_params(cfg.plant.set or cfg.params.set))
    if cfg.plant.command_path is CommandPath.SETPOINTS:
        check_plant_step(cfg.plant.dt)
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
    _check_path(cfg)


def _check_path(cfg: RunConfig) -> None:
    """The path keys, and a path task's feasibility within the controller's OCP over the run and
    the horizon beyond it (the controller looks ``N h`` ahead)."""
    t, tr = cfg.task, cfg.transcription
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
    reference = t.reference()
    if reference is None:
        return
    if t.stop_at_tolerance:
        raise ConfigError(f"task.stop_at_tolerance must be false for a path task (task.path = {t.path.value!r})")
    from crazympc.runner import build_dynamics, build_ocp  # the OCP as the run builds it (runner imports config)

    ocp = build_ocp(cfg, build_dynamics(cfg))
    try:
        feasibility(reference, ocp, duration=t.max_time + tr.N * tr.h)
    except ConfigError as exc:
        keys = ", ".join(f"task.{k} = {_show(getattr(t, k))}" for k in _PATH_KEYS[t.path])
        raise ConfigError(f"task.path = {t.path.value!r} with {keys}: {exc}") from None


#: The keys that shape each path (for error messages).
_PATH_KEYS: dict[PathKind, tuple[str, ...]] = {
    PathKind.CIRCLE: ("path_center", "path_radius", "path_period"),
    PathKind.FIGURE8: ("path_center", "path_amplitudes", "path_period"),
    PathKind.HELIX: ("path_center", "path_radius", "path_period", "path_climb"),
}


def _show(value: Any) -> str:
    return str([float(v) for v in value]) if isinstance(value, tuple) else f"{value:g}"
