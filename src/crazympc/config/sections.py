"""The sections of a run configuration, and :class:`RunConfig`, whose fields are the sections.

``[prediction]`` is :class:`~crazympc.estimation.PredictionOptions` itself; ``[solver]``,
``[plant]`` and ``[transcription]`` are generated from the options dataclasses their components take
(:func:`~crazympc.config.schema.section`); ``[params]``, ``[ocp]`` and ``[task]`` are the
configuration's own. To add a section: one field of :class:`RunConfig` whose type is the dataclass.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from enum import StrEnum

from crazympc.controller import ControllerOptions
from crazympc.dynamics import InputModel
from crazympc.estimation import PredictionOptions
from crazympc.flight_options import FlightOptions
from crazympc.ocp import CostQuadrature, CostScaling
from crazympc.records import jsonable
from crazympc.references import Circle, Figure8, Helix, PathKind, Reference
from crazympc.sim.closed_loop import StopRule
from crazympc.sim.plant import PlantConfig, PlantKind
from crazympc.sim.realism import PlantRealism
from crazympc.solvers import Backend, FatropOptions, IpoptOptions, SqpOptions
from crazympc.transcription import DirectCollocation, MultipleShooting

from .schema import Part, section, subsections_of


class Method(StrEnum):
    """Transcription methods."""

    DMS = "dms"
    DC = "dc"


class Preset(StrEnum):
    """Shipped configuration presets."""

    PAPER = "paper"
    FAIR = "fair"
    DEFAULT = "default"
    AUTHORS = "authors"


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
    ``cost_scaling``: the stage cost per interval (``per_interval``, the mean of l) or per second
    (``per_second``, the integral); ``cost_quadrature``: where l is evaluated inside an interval
    (``node``: at the node for dms, the collocation points for dc; ``integral``: the RK4 quadrature
    along the substeps for dms, the collocation points for dc; :class:`~crazympc.ocp.CostQuadrature`).
    ``u_ref`` (4, input unit): a fixed input reference of the R term; ``None``: the hover input.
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
    cost_quadrature: CostQuadrature = CostQuadrature.NODE
    u_ref: tuple[float, ...] | None = None


@section(
    dms=Part(MultipleShooting, defaults={"h": 0.05}),
    dc=Part(DirectCollocation, shared=("N", "h")),
)
class TranscriptionSection:
    """Time grid and scheme: the fields of :class:`~crazympc.transcription.MultipleShooting` (``dms()``)
    and :class:`~crazympc.transcription.DirectCollocation` (``dc()``), which share ``N`` and ``h``.
    ``substeps``: RK4 steps per interval (dms); ``degree``/``scheme``: dc; ``condensed``: dc with the
    collocation states eliminated per interval (states at the nodes only, the same solution; needed by
    the ``sqp`` and ``rti`` backends)."""

    def for_method(self, method: Method) -> MultipleShooting | DirectCollocation:
        """The transcription of ``method``."""
        return self.dms() if method is Method.DMS else self.dc()  # type: ignore[attr-defined]


@section(
    controller=Part(ControllerOptions),
    ipopt=Part(IpoptOptions, defaults={"mu_init_warm": 1e-3, "warm_bound_push": 1e-3}),
    sqp=Part(
        SqpOptions,
        keys={
            "max_iter": "sqp_max_iter",
            "tol": "sqp_tol",
            "compile.enabled": "compile",
            "compile.compiler": "compiler",
            "compile.cache_dir": "cache_dir",
        },
        defaults={"qp_mode": "auto", "compiler": "gcc"},
    ),
    fatrop=Part(
        FatropOptions,
        prefix="fatrop_",
        keys={"max_iter": "max_iter"},
        shared=("max_iter",),
        defaults={"fatrop_tol": 1e-4},
    ),
)
class SolverSection:
    """Backend and its settings: the fields of the options each backend takes.

    ``warm_start``, ``retry_cold``: :class:`~crazympc.controller.ControllerOptions` (``controller()``);
    ``tol``, ``max_iter``, ``acceptable``, ``print_level``, ``warm_bound_push``, ``mu_init_warm``:
    :class:`~crazympc.solvers.IpoptOptions` (``ipopt()``); ``sqp_max_iter``, ``sqp_tol`` and the other
    fields of :class:`~crazympc.solvers.SqpOptions` by their names (``qp_tol``, ``qp_mode``,
    ``hessian``, ``hpipm``, ``rti_correction``, ``prepare_threads``, ...; ``sqp()``): the structured
    SQP and RTI backends, with their code generation (:class:`~crazympc.solvers.codegen.CompileOptions`)
    as ``compile`` (on/off), ``compiler``, ``compile_flags`` (a list, or one string split on spaces),
    ``cache_dir`` (default ``$CRAZYMPC_CACHE`` or ``~/.cache/crazympc``) and ``compile_timeout``;
    ``fatrop_tol``, ``fatrop_print_level``, ``fatrop_lift`` and the shared ``max_iter``:
    :class:`~crazympc.solvers.FatropOptions` (``fatrop()``; with the rate bound active FATROP's
    multipliers grow large and a tight tolerance is never met).
    """

    backend: Backend = Backend.IPOPT


@section(integration=Part(PlantConfig), realism=Part(PlantRealism))
class PlantSection:
    """The simulated vehicle. ``set``: its parameter set (default: the controller's); ``dt``,
    ``integrator`` (``rk4`` or ``cvodes``), ``rtol``, ``atol``: :class:`~crazympc.sim.plant.PlantConfig`
    (``integration()``); the other keys are the realism options of
    :class:`~crazympc.sim.realism.PlantRealism` (``realism()``, all off by default): ``motor_tau`` (s),
    ``drag`` (3, N/(m/s)), ``latency`` (s, a multiple of ``dt``), ``noise_std`` (4: m, m/s, rad, rad/s),
    ``bias`` (12, same units), ``wind`` (3, m/s), ``gust_std`` (3, m/s), ``gust_tau`` (s),
    ``mass_scale``, ``inertia_scale``, ``thrust_scale``, ``arm_scale``, ``command_path``
    (``motors`` or ``setpoints``) and ``seed``. ``kind``: ``integrator`` (this plant) or ``prediction``
    (no plant: the next state is the controller's own predicted x1, as the report's authors ran it;
    :mod:`crazympc.sim.prediction`; takes no realism option, no ``set`` and no ``[prediction]``)."""

    kind: PlantKind = PlantKind.INTEGRATOR
    set: str | None = None


@dataclass(frozen=True)
class TaskSection:
    """Start (m, at rest; attitude as roll, pitch, yaw in degrees), target (m, level, at rest),
    tolerance on the position deviation (m), and the stopping rule (s; the closed loop's
    :class:`~crazympc.sim.closed_loop.LoopOptions`).

    ``path``: ``setpoint`` (fly to ``target``) or a path to track (:mod:`crazympc.references`):
    ``circle`` (``path_center``, ``path_radius``), ``figure8`` (``path_center``, ``path_amplitudes``
    = (a_x, a_y)), ``helix`` (``path_center``, ``path_radius``, ``path_climb`` per turn), all in m,
    with ``path_period`` s per turn or figure-8 and a fixed heading ``path_yaw_deg``. A path task
    starts at rest at the path's start point (``start`` and ``target`` are not used; the start
    attitude is ``start_rpy_deg`` with the path's yaw added), must run to ``max_time``
    (``stop_at_tolerance = false``), and its tracking RMSE and largest error are taken over the
    states from ``settle_time`` s on (default: one ``path_period``).

    ``stop_rule``: ``tolerance`` (the seed's Algorithm 1: stop on the first reach, or after
    ``hold_time``) or ``count`` (the report's authors' loop: stop once the position deviation has been
    below ``tol`` after more than ``stop_count`` steps, not necessarily consecutive).

    ``control_period``: time between two controller steps, s (unset: the transcription's h); e.g. 0.02
    on h = 0.05 flies the simulation at the flight loop's 50 Hz.
    """

    start: tuple[float, ...] = (0.0, 0.0, 0.0)
    start_rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    target: tuple[float, ...] = (-0.5, 0.5, 0.5)
    tol: float = 0.05
    max_time: float = 5.0
    hold_time: float = 0.0
    stop_at_tolerance: bool = True
    stop_rule: StopRule = StopRule.TOLERANCE
    stop_count: int = 50
    abort_outside: float = 0.5
    path: PathKind = PathKind.SETPOINT
    path_center: tuple[float, ...] = (0.0, 0.0, 0.5)
    path_radius: float = 0.5
    path_amplitudes: tuple[float, ...] = (0.6, 0.3)
    path_period: float = 8.0
    path_climb: float = 0.2
    path_yaw_deg: float = 0.0
    settle_time: float | None = None
    control_period: float | None = None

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
    """Everything one closed-loop run needs: the method, the task's and preset's names, and one field
    per section (``[name]`` in TOML), each a dataclass whose fields are the section's keys."""

    method: Method
    task_name: str
    preset: str
    params: ParamsSection
    ocp: OcpSection
    transcription: TranscriptionSection
    solver: SolverSection
    plant: PlantSection
    task: TaskSection
    prediction: PredictionOptions
    flight: FlightOptions

    def to_dict(self) -> dict:
        """The configuration as JSON-ready tables (the sections' keys, as a TOML file would give them)."""
        return jsonable(dataclasses.asdict(self))

    def digest(self) -> str:
        """A short hash of the whole configuration (for file names and provenance)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


#: Section name -> its dataclass: the dataclass-typed fields of :class:`RunConfig`.
SECTIONS: dict[str, type] = subsections_of(RunConfig)
