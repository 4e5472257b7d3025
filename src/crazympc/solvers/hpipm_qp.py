"""The ctypes binding of the compiled QP glue (``c/ocp_sqp.h``, ``c/ocp_irk.c``, ``c/ocp_sqp.c``,
``c/ocp_rti.c``; the whole real-time iteration step is bound by :mod:`crazympc.solvers.rti_core`).

:class:`HpipmOcpQp` generates the stage functions of a shooting NLP, compiles them together with the
glue against one HPIPM/BLASFEO build (:mod:`crazympc.solvers.codegen` caches the library, keyed on the
whole source: generated code, the glue's three files and the problem's ``#define`` lines) and calls
it through ctypes on numpy arrays bound once. Every call into the glue is timed around the ctypes
call, HPIPM's own solves inside the glue (:class:`GlueTimes`), so that a step's time splits into
linearisation, QP and Python from measurements.
"""

from __future__ import annotations

import ctypes
import dataclasses
import time
from dataclasses import dataclass
from importlib import resources

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError, SolverError
from crazympc.solvers import riccati_qp
from crazympc.solvers.codegen import CompiledLibrary, build
from crazympc.solvers.hpipm_lib import HpipmLibrary
from crazympc.solvers.hpipm_lib import resolve as resolve_hpipm
from crazympc.solvers.rti_shift import rti_defines
from crazympc.solvers.sqp_options import Hessian, HpipmMode, QpMethod, SqpOptions
from crazympc.solvers.stage_functions import library_name, stage_functions, uses_implicit
from crazympc.transcription.base import Nlp, ShootingStructure

#: Status of a feedback on a failed linearisation (HPIPM's own statuses are 0-3).
LINEARISATION_FAILED = 4
#: Status of a C-core step without a prepared QP (``c/ocp_rti.c``; the controller never asks for one).
NOT_PREPARED = 5
#: Statuses of the Riccati QP's failures (``c/ocp_sqp.h``, ``CMPC_RQP_*``; its iteration limit and a
#: non-finite value are HPIPM's 1 and 3).
RQP_INFEASIBLE, RQP_WORKING_SET_FULL, RQP_FACTOR_FAILED = 6, 7, 8

#: The glue's C files, in the order they are appended to the generated code.
GLUE_SOURCES = ("cmpc_project.h", "ocp_sqp.h", "ocp_irk.c", "ocp_rqp.c", "ocp_sqp.c", "ocp_rti.c")
#: The Riccati QP's iteration limit and violation tolerance on the host (the problem's units; its exits
#: and statuses: ``c/ocp_rqp.c``).
RICCATI_ITER_MAX = 1000
RICCATI_TOL = 1e-10

_MODE_ID = {HpipmMode.SPEED_ABS: 0, HpipmMode.SPEED: 1, HpipmMode.BALANCE: 2, HpipmMode.ROBUST: 3}
_STATS = 13


@dataclass
class GlueTimes:
    """Time spent in the compiled glue since the last :meth:`reset`, s.

    Attributes:
        prepare: Inside ``cmpc_prepare`` calls (the linearisation and loading of the QP), measured
            around the ctypes call.
        feedback: Inside ``cmpc_step`` and ``cmpc_feedback`` calls (solve, step, correction), measured
            around the ctypes call.
        qp: HPIPM's interior-point solves within those calls, measured by the glue.
        qp_iterations: HPIPM's iterations within those calls.
        calls: ctypes calls timed.
    """

    prepare: float = 0.0
    feedback: float = 0.0
    qp: float = 0.0
    qp_iterations: int = 0
    calls: int = 0

    def reset(self) -> None:
        self.prepare = self.feedback = self.qp = 0.0
        self.qp_iterations = self.calls = 0

    @property
    def total(self) -> float:
        """Time inside every timed ctypes call, s."""
        return self.prepare + self.feedback


class HpipmOcpQp:
    """The stage-wise QP of a shooting NLP, compiled against HPIPM.

    Raises:
        ConfigError: the NLP is not of shooting type.
        SolverError: the code could not be compiled (no compiler, or a failed build).
    """

    def __init__(self, nlp: Nlp, options: SqpOptions):
        if nlp.shooting is None:
            raise ConfigError(
                f"the {nlp.method} NLP ({nlp.description}) has states between the nodes; the structured SQP and "
                "RTI solvers need a shooting form: multiple shooting, or condensed collocation"
            )
        self.nlp = nlp
        self.options = options
        if options.qp_method is QpMethod.RICCATI:
            riccati_qp.check(nlp)
        ocp, st = nlp.ocp, nlp.shooting
        self.N, self.nx, self.nu = nlp.N, ocp.nx, ocp.nu
        self.np_stage = 2 * self.nx + self.nu
        self.idxbx = ocp.bounded_states
        self.nc = 0 if st.path is None else st.path.size1_out(0)
        #: The HPIPM/BLASFEO this QP is compiled against.
        self.hpipm: HpipmLibrary = resolve_hpipm(options.hpipm)
        #: Time spent in the glue (see :class:`GlueTimes`); the caller resets it.
        self.times = GlueTimes()
        funcs = stage_functions(nlp, options.hessian)
        t0 = time.perf_counter()
        self.library: CompiledLibrary = self._build(funcs)
        self.build_time = time.perf_counter() - t0
        self._lib = _bind(ctypes.CDLL(str(self.library.path)))
        self._handle = self._lib.cmpc_create(
            options.qp_tol,
            options.qp_iter_max,
            _MODE_ID[options.qp_mode],
            options.qp_warm_start,
            options.prepare_threads,
            _MODE_ID[options.qp_endgame or HpipmMode.ROBUST],  # the second preset: endgame and retries
            options.qp_mu0 or 0.0,
            options.qp_cond_horizon or 0,
        )
        if not self._handle:
            raise SolverError("HPIPM workspace could not be allocated")
        self._allocate()
        lay = nlp.p_layout
        #: Where x0 and the references sit in an NLP parameter vector.
        self.x0_index = lay.index("x0")[0]
        self._ref_indices = (lay.index("x_ref"), lay.index("u_ref"))

    def _build(self, funcs: list[ca.Function]) -> CompiledLibrary:
        opts = self.options
        compile_opts = opts.compile
        if opts.prepare_threads > 1:
            compile_opts = dataclasses.replace(compile_opts, flags=(*compile_opts.flags, "-fopenmp"))
        lib = build(library_name(self.nlp), funcs, compile_opts, extra_c=self._glue(), hpipm=self.hpipm)
        if lib is None:
            raise SolverError(
                "the structured QP code could not be compiled (see the warning above); "
                "install a C compiler, or use the ipopt backend"
            )
        return lib

    def _allocate(self) -> None:
        """The arrays the glue reads and writes, and their pointers (bound once)."""
        N, nx, nu = self.N, self.nx, self.nu
        self.X = np.zeros((N + 1, nx))
        self.U = np.zeros((N, nu))
        self.P = np.zeros((N, self.np_stage))
        self.PN = np.zeros(nx)
        self.x0 = np.zeros(nx)
        self.dX = np.zeros((N + 1, nx))
        self.dU = np.zeros((N, nu))
        self.PI = np.zeros((N, nx))
        #: Gap multipliers the exact Hessian is formed with (the last QP's, or shifted ones).
        self.LAM = np.zeros((N, nx))
        #: The QP's path-constraint multipliers (``lam_ug - lam_lg``, stages 0..N-1; the NLP's
        #: ``lam_g`` of the path constraints), and those the exact Hessian is formed with.
        self.NU_C = np.zeros((N, self.nc))
        self.LAM_C = np.zeros((N, self.nc))
        #: HPIPM's status, iterations and residuals, the largest gap at the linearisation point,
        #: then (:meth:`step`) corrected, Hessian fallback, bound violation of the iterate, step size,
        #: solved again with the second preset; [12] the seconds of HPIPM's solves (the glue's clock).
        self.stats = np.zeros(_STATS)
        self._linearised = False
        dp = ctypes.POINTER(ctypes.c_double)
        names = ("X", "U", "P", "PN", "x0", "dX", "dU", "PI", "LAM", "NU_C", "LAM_C", "stats")
        self._p = {k: getattr(self, k).ctypes.data_as(dp) for k in names}

    def pointers(self, *names: str) -> tuple:
        """The ctypes pointers of the named bound arrays (``"X"``, ``"U"``, ``"LAM"``, ``"LAM_C"``, ...)."""
        return tuple(self._p[k] for k in names)

    @property
    def native(self) -> tuple[ctypes.CDLL, int]:
        """The loaded glue (its signatures declared) and this QP's handle, for the C core of the
        real-time iteration (:class:`~crazympc.solvers.rti_core.RtiCore`), which shares the handle."""
        return self._lib, self._handle

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        if handle:
            self._lib.cmpc_free(handle)
            self._handle = None

    def set_parameters(self, p: np.ndarray) -> None:
        """Load x0 and the references from an NLP parameter vector."""
        ixr, iur = self._ref_indices
        xr = p[ixr]
        self.x0[:] = p[self.x0_index]
        self.P[:, : self.nx] = xr[:-1]
        self.P[:, self.nx : 2 * self.nx] = xr[1:]
        self.P[:, 2 * self.nx :] = p[iur]
        self.PN[:] = xr[-1]

    def prepare(self) -> bool:
        """Linearise around the current (X, U); False when a generated function failed (e.g. the
        Newton solve of an implicit interval): the next :meth:`feedback` then reports
        :data:`LINEARISATION_FAILED` without solving."""
        p = self._p
        args = (p["X"], p["U"], p["P"], p["PN"], p["LAM"], p["LAM_C"])
        t0 = time.perf_counter()
        status = self._lib.cmpc_prepare(self._handle, *args)
        self.times.prepare += time.perf_counter() - t0
        self.times.calls += 1
        self._linearised = status == 0
        return self._linearised

    def set_tolerance(self, tol: float) -> None:
        """HPIPM's tolerances of the following ``qp_mode`` solves (the second preset keeps ``qp_tol``)."""
        self._lib.cmpc_set_tol(self._handle, tol)

    def use_endgame(self, on: bool) -> None:
        """Solve the next QPs with ``SqpOptions.qp_endgame`` (``on``) or ``qp_mode``."""
        self._lib.cmpc_use_endgame(self._handle, int(bool(on)))

    def violation(self) -> float:
        """Bound violation of (X, U): the input bounds, and with hard state bounds the state bounds
        of X[1..N] (the glue's measure, also ``stats[9]`` after :meth:`step`)."""
        p = self._p
        return float(self._lib.cmpc_violation(self._handle, p["X"], p["U"]))

    def feedback(self) -> int:
        """Solve the prepared QP for the current x0; returns HPIPM's status (0: solved)."""
        if not self._linearised:
            self.stats[:2] = (LINEARISATION_FAILED, 0)
            return LINEARISATION_FAILED
        p = self._p
        t0 = time.perf_counter()
        status = self._lib.cmpc_feedback(self._handle, p["x0"], p["dX"], p["dU"], p["PI"], p["NU_C"], p["stats"])
        self._count(time.perf_counter() - t0)
        return int(status)

    def step(self, correction: float = 0.0) -> int:
        """One full step in one call: solve the prepared QP for the current x0 (when HPIPM does not
        solve it: again with the second preset, ``qp_endgame`` or ``robust``; exact-Hessian builds
        then with the curvature weighted 0.5, then 0) and, when solved, update X, U, LAM and LAM_C in
        place; with ``correction > 0`` and hard bounds, move ``U[0]`` the least that brings the
        nonlinear successor of the first input back inside a hard state bound it leaves by more than
        ``correction`` (Gauss-Newton steps with the first stage's input Jacobian, ``c/ocp_sqp.c``),
        ``X[1]`` set to the corrected successor. ``stats[7:13]``: corrected (0/1), Hessian fallback
        (0/1), the iterate's bound violation, the largest step component, solved again with the
        second preset (0/1), the seconds of HPIPM's solves. Returns HPIPM's status. dX, dU, PI and
        NU_C are not written."""
        if not self._linearised:
            self.stats[:2] = (LINEARISATION_FAILED, 0)
            self.stats[7:] = (0.0, 0.0, self.violation(), 0.0, 0.0, 0.0)
            return LINEARISATION_FAILED
        p = self._p
        args = (p["x0"], p["X"], p["U"], p["LAM"], p["LAM_C"], correction, p["stats"])
        t0 = time.perf_counter()
        status = self._lib.cmpc_step(self._handle, *args)
        self._count(time.perf_counter() - t0)
        return int(status)

    def _count(self, seconds: float) -> None:
        t = self.times
        t.feedback += seconds
        t.qp += float(self.stats[12])
        t.qp_iterations += int(self.stats[1])
        t.calls += 1

    def _glue(self) -> str:
        """The ``#define`` lines of this problem followed by the glue's C files."""
        folder = resources.files("crazympc") / "solvers" / "c"
        glue = "\n".join((folder / name).read_text() for name in GLUE_SOURCES)
        if self.options.qp_method is QpMethod.RICCATI:
            glue = riccati_qp.host_source(self.nlp, RICCATI_ITER_MAX, RICCATI_TOL) + "\n" + glue
        return "\n".join(self._defines()) + "\n" + glue

    def _defines(self) -> list[str]:
        ocp, st = self.nlp.ocp, self.nlp.shooting
        soft, hessian = ocp.soft, self.options.hessian
        cmin = st.c_min if self.nc else np.zeros(1)
        cmax = st.c_max if self.nc else np.zeros(1)
        return [
            f"#define CMPC_N {self.N}",
            f"#define CMPC_NX {self.nx}",
            f"#define CMPC_NU {self.nu}",
            f"#define CMPC_NBX {len(self.idxbx)}",
            f"#define CMPC_NC {self.nc}",
            f"#define CMPC_NP {self.np_stage}",
            f"#define CMPC_SOFT {0 if soft is None else 1}",
            f"#define CMPC_SOFT_L1 {0.0 if soft is None else soft.l1!r}",
            f"#define CMPC_SOFT_L2 {0.0 if soft is None else soft.l2!r}",
            f"#define CMPC_HPIPM_SPLIT_SOFT {int(self.hpipm.split_soft_dims)}",
            f"#define CMPC_HPIPM_EXPAND_WITH_QP {int(_expand_takes_the_condensed_qp(self.hpipm))}",
            f"#define CMPC_EXACT_HESSIAN {int(hessian == Hessian.EXACT)}",
            f"#define CMPC_QP_RICCATI {int(self.options.qp_method is QpMethod.RICCATI)}",
            *_irk_defines(st, hessian),
            f"#define CMPC_PATH_MULTIPLIERS {int(hessian == Hessian.EXACT and self.nc > 0)}",
            f"static const int CMPC_IDXBX[] = {{{', '.join(str(int(i)) for i in self.idxbx)}}};",
            f"static const double CMPC_XMIN[] = {_c_array(ocp.x_min[self.idxbx])};",
            f"static const double CMPC_XMAX[] = {_c_array(ocp.x_max[self.idxbx])};",
            f"static const double CMPC_UMIN[] = {_c_array(ocp.u_min)};",
            f"static const double CMPC_UMAX[] = {_c_array(ocp.u_max)};",
            f"static const double CMPC_CMIN[] = {_c_array(cmin)};",
            f"static const double CMPC_CMAX[] = {_c_array(cmax)};",
            *rti_defines(self.nlp, self.nc),
        ]


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the glue's C signatures on the loaded library."""
    dp = ctypes.POINTER(ctypes.c_double)
    lib.cmpc_create.restype = ctypes.c_void_p
    lib.cmpc_create.argtypes = [ctypes.c_double, *[ctypes.c_int] * 5, ctypes.c_double, ctypes.c_int]
    lib.cmpc_use_endgame.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.cmpc_set_tol.argtypes = [ctypes.c_void_p, ctypes.c_double]
    lib.cmpc_prepare.restype = ctypes.c_int
    lib.cmpc_prepare.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp, dp]
    lib.cmpc_feedback.restype = ctypes.c_int
    lib.cmpc_feedback.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp, dp]
    lib.cmpc_free.argtypes = [ctypes.c_void_p]
    lib.cmpc_violation.restype = ctypes.c_double
    lib.cmpc_violation.argtypes = [ctypes.c_void_p, dp, dp]
    lib.cmpc_step.restype = ctypes.c_int
    lib.cmpc_step.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp, ctypes.c_double, dp]
    lib.cmpc_rti_bind.argtypes = [ctypes.c_void_p, ctypes.c_double, dp, dp, dp, dp, dp, dp]
    lib.cmpc_rti_reset.argtypes = [ctypes.c_void_p]
    lib.cmpc_rti_start.restype = ctypes.c_int
    lib.cmpc_rti_start.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp]
    lib.cmpc_rti_step.restype = ctypes.c_int
    lib.cmpc_rti_step.argtypes = [ctypes.c_void_p, dp]
    return lib


def _expand_takes_the_condensed_qp(lib: HpipmLibrary) -> bool:
    """Whether this HPIPM's ``d_part_cond_qp_expand_sol`` takes the condensed QP as its second
    argument (acados' older HPIPM does; CasADi's does not), read from its header."""
    header = next((d / "hpipm_d_part_cond.h" for d in lib.include_dirs if (d / "hpipm_d_part_cond.h").is_file()), None)
    if header is None:
        return False
    text = " ".join(header.read_text().split())
    return "d_part_cond_qp_expand_sol(struct d_ocp_qp *ocp_qp, struct d_ocp_qp *part_dense_qp" in text


def _irk_defines(st: ShootingStructure, hessian: Hessian) -> list[str]:
    if not uses_implicit(st, hessian):
        return ["#define CMPC_IRK 0"]
    imp = st.implicit
    return [
        "#define CMPC_IRK 1",
        f"#define CMPC_NZC {imp.nz}",
        f"#define CMPC_NR {len(st.weights)}",
        f"#define CMPC_IRK_TOL {imp.tol!r}",
        f"#define CMPC_IRK_MAX_ITER {int(imp.max_iter)}",
    ]


def _c_array(values: np.ndarray) -> str:
    vals = [repr(float(v)) if np.isfinite(v) else ("1e8" if v > 0 else "-1e8") for v in np.atleast_1d(values)]
    return "{" + ", ".join(vals) + "}"
