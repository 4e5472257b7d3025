"""The real-time iteration's C core: one call per control period (``c/ocp_rti.c``).

:class:`RtiCore` binds, once, the buffers a step writes (the solution, the input, its statistics)
to the compiled glue of an :class:`~crazympc.solvers.sqp.RtiSolver`, whose QP handle it shares.
After a converged solve (the cold start, IPOPT's) :meth:`RtiCore.start` shifts that solution and
prepares the first QP; every later :meth:`RtiCore.step` is one C call: x0 and the references from
the NLP's parameter vector, the feedback (QP, full step, bound correction), the input, the shift and
the next preparation, with the same numbers as the Python-driven path (``solver.rti_core = false``).
Python only turns the bound buffers into the step's :class:`~crazympc.solvers.base.NlpSolution`.

Times come from the glue's clock inside the call (``stats[13:17]``): the linearisations, the
preparation after the input, the time until the input was written and the whole call; what a step
takes beyond the call is its overhead (Python, ctypes, the solution object).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from crazympc.solvers.base import NlpSolution
from crazympc.solvers.rti_shift import check_stagewise_shift

#: Entries of a step's statistics (``CMPC_RTI_STATS`` in ``c/ocp_sqp.h``).
RTI_STATS = 20


class RtiCore:
    """The whole RTI step in C for ``solver`` (its QP's handle and glue).

    Args:
        solver: The :class:`~crazympc.solvers.sqp.RtiSolver` whose compiled QP the core drives
            (handed in: this module does not import the one that builds it); its counters
            (corrections, robust retries, Hessian fallbacks) and glue times are kept up to date.
        correction: The bound correction's threshold (0: off; see ``SqpOptions.rti_correction``).

    Raises:
        SolverError: the NLP's layouts do not shift stage by stage (see
            :func:`~crazympc.solvers.rti_shift.check_stagewise_shift`).
    """

    def __init__(self, solver: Any, correction: float):
        qp = solver.qp
        check_stagewise_shift(solver.nlp)
        self._solver = solver
        N, nx, nu = qp.N, qp.nx, qp.nu
        #: The last step's solution (what its NlpSolution is built from), its input and statistics.
        self.X, self.U = np.zeros((N + 1, nx)), np.zeros((N, nu))
        self.LAM = np.zeros((N, nx))
        self._lamc = np.zeros(N * qp.nc + 1)  # the C side's buffer; LAM_C is a view of it
        self.LAM_C = self._lamc[: N * qp.nc].reshape(N, qp.nc)
        self.u = np.zeros(nu)
        self.stats = np.zeros(RTI_STATS)
        self._p = np.zeros(solver.nlp.p_layout.size)
        dp = ctypes.POINTER(ctypes.c_double)
        ptr = {k: getattr(self, k).ctypes.data_as(dp) for k in ("X", "U", "LAM", "_lamc", "u", "stats", "_p")}
        lib, handle = qp.native
        self._handle = ctypes.c_void_p(handle)
        lib.cmpc_rti_bind(self._handle, correction, *(ptr[k] for k in ("X", "U", "LAM", "_lamc", "u", "stats")))
        self._lib, self._pp = lib, ptr["_p"]
        self._qp_ptrs = qp.pointers("X", "U", "LAM", "LAM_C")
        #: A QP is prepared for the next step (after :meth:`start`, and after every solved step).
        self.prepared = False
        #: The preparation after the last step's input (or of :meth:`start`), s (the glue's clock).
        self.t_prepare = 0.0

    def reset(self) -> None:
        """Forget the working point: the next step needs a converged solve and :meth:`start`."""
        self._lib.cmpc_rti_reset(self._handle)
        self.prepared = False

    def start(self, p: np.ndarray) -> float:
        """Start from the converged solution the solver's QP holds (its X, U and multipliers, as a
        solve leaves them) for the parameters ``p``: shift it and prepare the first QP. Returns the
        preparation's time, s. A failed linearisation is reported by the next step."""
        self._p[:] = p
        self._lib.cmpc_rti_start(self._handle, self._pp, *self._qp_ptrs)
        times = self._solver.qp.times
        self.t_prepare = float(self.stats[14])
        times.prepare += self.t_prepare
        times.calls += 1
        self.prepared = True
        return self.t_prepare

    def step(self, p: np.ndarray) -> NlpSolution:
        """One whole RTI step for the parameters ``p`` (x0 and the references), in one C call; the
        solution (``success`` False when the QP was not solved or its solution is not finite: the
        input is then not to be applied, and the core needs :meth:`start` again)."""
        self._p[:] = p
        status = self._lib.cmpc_rti_step(self._handle, self._pp)
        s, solver = self.stats, self._solver
        self.prepared = bool(s[18])
        solver.corrections += int(s[7])
        solver.gauss_newton_fallbacks += int(s[8])
        solver.robust_retries += int(s[11])
        times = solver.qp.times
        times.prepare += s[13]
        times.feedback += s[16] - s[13]
        times.qp += s[12]
        times.qp_iterations += int(s[1])
        times.calls += 1
        self.t_prepare = float(s[14]) if s[19] else 0.0
        point = (self.X, self.U, self.LAM, self.LAM_C, s)
        return solver._solution(int(status), 1, int(s[1]), float(s[15]), with_gaps=False, point=point)
