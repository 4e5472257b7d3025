"""Settings of the structured SQP and RTI backends: every choice a ``StrEnum``.

The configuration builds its ``[solver]`` keys from these dataclasses' typed fields, so they stay
plain frozen dataclasses. A choice given as its string (TOML, ``--set``) is converted in
``__post_init__``; an unknown one is a :class:`~crazympc.errors.ConfigError` naming the field and the
allowed values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from crazympc.errors import ConfigError
from crazympc.solvers.codegen import CompileOptions
from crazympc.solvers.hpipm_lib import HpipmBuild


class HpipmMode(StrEnum):
    """HPIPM's interior-point presets (``enum hpipm_mode``), and ``auto``: ``speed_abs``, and with
    the exact Hessian ``robust`` for the rest of an SQP solve once a step below
    ``SqpOptions.endgame_step`` shrank by less than 10x. (``speed_abs`` stops on the barrier
    parameter alone, without residuals: with the exact Hessian's ill-conditioned QPs near a solution
    its steps are not accurate enough for SQP to converge on the report's h = 0.01 s grid; ``robust``
    stops on the residuals, but costs more per QP.)"""

    AUTO = "auto"
    SPEED_ABS = "speed_abs"
    SPEED = "speed"
    BALANCE = "balance"
    ROBUST = "robust"


class QpMethod(StrEnum):
    """How the stage-wise QP of an SQP or RTI step is solved: ``hpipm``, HPIPM's Riccati-based interior
    point (the host's default); ``riccati``, the project's own Riccati recursion with a dual active-set
    method on the bounds (``c/cmpc_qp_riccati.c``: exact, warm-started from the last working set; the
    MCU's default); ``daqp``, the states condensed out and the dense QP solved by DAQP (the MCU only)."""

    HPIPM = "hpipm"
    RICCATI = "riccati"
    DAQP = "daqp"


class Hessian(StrEnum):
    """The QP's Hessian: the cost's Gauss-Newton ``2 J' W J``, or the exact Hessian of the Lagrangian."""

    GAUSS_NEWTON = "gauss-newton"
    EXACT = "exact"


class ColdStart(StrEnum):
    """How a solve without a warm start begins: a converged IPOPT solve, or SQP from the cold guess."""

    IPOPT = "ipopt"
    SQP = "sqp"


def choice(name: str, kind: type[StrEnum], value: object) -> StrEnum:
    """``value`` as a member of ``kind``.

    Raises:
        ConfigError: ``value`` is none of ``kind``'s values (the message names ``solver.<name>``).
    """
    try:
        return kind(value)
    except ValueError:
        allowed = [m.value for m in kind]
        raise ConfigError(f"solver.{name} must be one of {allowed}, got {value!r}") from None


@dataclass(frozen=True)
class SqpOptions:
    """Structured SQP settings.

    Attributes:
        max_iter: SQP iterations of a converged solve (and of the first RTI solve).
        tol: Converged when the largest step and the largest constraint violation are below it.
        qp_tol: HPIPM's tolerances (stationarity, equality, inequality, complementarity).
        rti_qp_tol: RTI only: HPIPM's tolerances of the one QP per step after the converged first
            solve (``None``: ``qp_tol``; the first solve's QPs, and a QP solved again with the
            second preset, keep ``qp_tol``). 1e-5 takes 2-4 fewer interior-point iterations than
            1e-8 on the benchmark's grids, with the same closed loop (docs/solvers.md).
        qp_iter_max: HPIPM iteration limit (of the second preset, ``qp_endgame``: max(2 qp_iter_max, 50)).
        qp_mode: HPIPM preset (see :class:`HpipmMode`; ``auto`` is resolved here, into this and
            ``qp_endgame``).
        qp_endgame: The preset of an SQP's remaining QPs once a step below ``endgame_step`` shrank
            by less than 10x (stalled: Newton-type steps shrink by far more there; RTI steps always
            take ``qp_mode``), and of any QP HPIPM does not solve with ``qp_mode`` (solved again);
            ``None``: ``robust`` for the retries only.
        endgame_step: See ``qp_endgame``.
        qp_warm_start: HPIPM warm start from its previous solution: 0 none, 1 primal, 2 primal-dual.
        qp_mu0: HPIPM's initial barrier parameter (of ``qp_mode``'s solves; ``None``: the preset's).
        qp_cond_horizon: HPIPM's partial condensing: the QP condensed to this many stages before the
            interior point solves it (blocks of about N / qp_cond_horizon stages); 0 or N: none.
        hessian: ``gauss-newton`` (``2 J^T W J`` of the cost residuals: no multipliers, always
            positive semi-definite) or ``exact`` (plus the curvature of the dynamics weighted by the
            gap multipliers; for condensed collocation also that of the cost residuals and path
            constraints (the collocation-point states) through the Newton solve, weighted by the
            residuals and the path multipliers, by the adjoint of the collocation equations; see
            :func:`crazympc.solvers.stage_functions.stage_functions`). The path multipliers are
            HPIPM's ``lam_ug - lam_lg``, the NLP's ``lam_g`` of the path rows (soft bounds: of the
            ``soft_upper`` plus ``soft_lower`` rows of the collocation points). The exact stage
            Hessians are indefinite here (the input weights are small against the thrust map's
            curvature times the multipliers) but the QP is convex on the dynamics' null space near a
            solution: they are passed unmodified to HPIPM's classical Riccati recursion (which needs
            only R + B'PB positive definite), and an iteration whose QP HPIPM does not solve is taken
            again with the Gauss-Newton Hessian.
        prepare_threads: Threads that evaluate the stage linearisations of a preparation (OpenMP;
            above 1 the glue is compiled with ``-fopenmp``). Worth it where the stages are costly
            (condensed collocation's Newton solves); an OpenMP pool must not be forked, so keep 1
            in processes that fork workers after solving.
        rti_correction: RTI only, hard bounds only: when the nonlinear successor ``F(x0, u0)`` of
            the fed-back input violates a hard state bound (or a path constraint) by more than this,
            the first input is corrected before it is released; ``None`` or 0: never (the QP bounds
            the linearised successor only, and the plant overshoots by the linearisation error).
        cold_start: How a solve without a warm start begins: ``ipopt`` (a converged IPOPT solve,
            then SQP iterations from it: full-step SQP from a cold guess can diverge, e.g. on the
            report's h = 0.01 s grid) or ``sqp`` (SQP iterations from the cold guess).
        hpipm: The HPIPM/BLASFEO build to link: ``auto``, ``casadi`` or ``acados`` (see
            :mod:`crazympc.solvers.hpipm_lib`).
        qp_method: ``hpipm`` or ``riccati`` (:class:`QpMethod`; ``riccati``: Gauss-Newton on multiple
            shooting, the HPIPM settings above then unused).
        rti_core: RTI only: every step after the converged first solve is one C call
            (``c/ocp_rti.c``: references, feedback, input, shift, the next preparation); False: the
            Python-driven path (the controller shifts, the solver prepares and feeds back), the
            reference the C core is tested against. The same numbers either way.
        compile: Code generation settings.
    """

    max_iter: int = 50
    tol: float = 1e-7
    qp_tol: float = 1e-8
    rti_qp_tol: float | None = 1e-5
    qp_iter_max: int = 100
    qp_mode: HpipmMode = HpipmMode.BALANCE
    qp_endgame: HpipmMode | None = None
    endgame_step: float = 1e-3
    qp_warm_start: int = 0
    qp_mu0: float | None = None
    qp_cond_horizon: int = 0
    hessian: Hessian = Hessian.GAUSS_NEWTON
    rti_correction: float | None = 1e-8
    prepare_threads: int = 1
    cold_start: ColdStart = ColdStart.IPOPT
    hpipm: HpipmBuild = HpipmBuild.AUTO
    qp_method: QpMethod = QpMethod.HPIPM
    rti_core: bool = True
    compile: CompileOptions = field(default_factory=CompileOptions)

    def __post_init__(self) -> None:
        hessian = choice("hessian", Hessian, self.hessian)
        mode = choice("qp_mode", HpipmMode, self.qp_mode)
        endgame = None if self.qp_endgame is None else choice("qp_endgame", HpipmMode, self.qp_endgame)
        if mode is HpipmMode.AUTO:
            mode, endgame = HpipmMode.SPEED_ABS, HpipmMode.ROBUST if hessian is Hessian.EXACT else None
        if HpipmMode.AUTO in (mode, endgame):
            raise ConfigError("SqpOptions.qp_endgame cannot be 'auto'; qp_mode = 'auto' chooses it")
        for name, value in (
            ("hessian", hessian),
            ("qp_mode", mode),
            ("qp_endgame", endgame),
            ("cold_start", choice("cold_start", ColdStart, self.cold_start)),
            ("hpipm", choice("hpipm", HpipmBuild, self.hpipm)),
            ("qp_method", choice("qp_method", QpMethod, self.qp_method)),
        ):
            object.__setattr__(self, name, value)
        if self.qp_method is QpMethod.DAQP:
            raise ConfigError(
                "solver.qp_method = 'daqp' is the MCU's (crazympc mcu build --qp daqp); here: hpipm or riccati"
            )
        if self.qp_method is QpMethod.RICCATI and self.hessian is Hessian.EXACT:
            raise ConfigError(
                "solver.qp_method = 'riccati' takes the Gauss-Newton Hessian: use solver.hessian = 'gauss-newton'"
            )
        if self.rti_correction is not None and not self.rti_correction >= 0:
            raise ConfigError(f"solver.rti_correction must be >= 0 (0: off), got {self.rti_correction!r}")
        if not 1 <= self.prepare_threads <= 8:
            raise ConfigError(f"solver.prepare_threads must be 1 to 8, got {self.prepare_threads!r}")
        if self.rti_qp_tol is not None and not self.rti_qp_tol > 0:
            raise ConfigError(f"solver.rti_qp_tol must be > 0 (or unset: qp_tol), got {self.rti_qp_tol!r}")
        if self.qp_mu0 is not None and not self.qp_mu0 > 0:
            raise ConfigError(f"solver.qp_mu0 must be > 0 (or unset: the preset's), got {self.qp_mu0!r}")
        if self.qp_cond_horizon < 0:
            raise ConfigError(f"solver.qp_cond_horizon must be >= 0 (0: no condensing), got {self.qp_cond_horizon!r}")
        if self.qp_warm_start not in (0, 1, 2):
            raise ConfigError(f"solver.qp_warm_start must be 0, 1 or 2, got {self.qp_warm_start!r}")
        if self.max_iter < 1 or self.qp_iter_max < 1 or not self.tol > 0 or not self.qp_tol > 0:
            raise ConfigError(f"SQP options must have positive iteration limits and tolerances, got {self}")
