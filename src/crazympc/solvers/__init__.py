"""Solver backends, chosen by name.

=========  ==============================================================================
``ipopt``  IPOPT interior point on the expanded (SX) NLP: the reference.
``fatrop`` FATROP structure-exploiting interior point (stage-wise NLP).
``sqp``    SQP to convergence, Gauss-Newton or exact Hessian, HPIPM Riccati QP, compiled stage
           functions.
``rti``    Real-time iteration: converged first solve, then one QP per step with a
           preparation phase (linearisation) between steps and a feedback phase.
=========  ==============================================================================
"""

from __future__ import annotations

import warnings
from enum import StrEnum

from crazympc.errors import ConfigError, SolverError
from crazympc.solvers.base import NlpSolution, NlpSolver, plan_solution
from crazympc.solvers.codegen import CompileOptions
from crazympc.solvers.fatrop import FatropOptions, FatropSolver
from crazympc.solvers.hpipm_lib import HpipmBuild
from crazympc.solvers.ipopt import IpoptOptions, IpoptSolver
from crazympc.solvers.sqp import RtiSolver, SqpSolver
from crazympc.solvers.sqp_options import ColdStart, Hessian, HpipmMode, SqpOptions
from crazympc.transcription.base import Nlp


class Backend(StrEnum):
    """Available solver backends."""

    IPOPT = "ipopt"
    FATROP = "fatrop"
    SQP = "sqp"
    RTI = "rti"


def make_solver(
    nlp: Nlp,
    backend: Backend | str,
    ipopt: IpoptOptions | None = None,
    fatrop: FatropOptions | None = None,
    sqp: SqpOptions | None = None,
) -> NlpSolver:
    """Build the named backend for ``nlp``. ``sqp`` and ``rti`` run compiled code: when it cannot be
    compiled (no compiler, a failed build, or ``compile`` disabled) they fall back, with a warning
    naming why, to ``ipopt``, which needs none.

    Raises:
        ConfigError: unknown backend name, or a backend that cannot take this NLP (``sqp`` and
            ``rti`` need a shooting form).
    """
    try:
        which = Backend(backend)
    except ValueError:
        raise ConfigError(f"solver.backend must be one of {[b.value for b in Backend]}, got {backend!r}") from None
    if which is Backend.IPOPT:
        return IpoptSolver(nlp, ipopt)
    if which is Backend.FATROP:
        return FatropSolver(nlp, fatrop)
    try:
        return SqpSolver(nlp, sqp) if which is Backend.SQP else RtiSolver(nlp, sqp)
    except SolverError as exc:
        warnings.warn(
            f"solver.backend = {which.value!r} is not available: {exc}; falling back to 'ipopt' (no compiled code)",
            stacklevel=2,
        )
        return IpoptSolver(nlp, ipopt)


__all__ = [
    "Backend",
    "ColdStart",
    "CompileOptions",
    "FatropOptions",
    "FatropSolver",
    "Hessian",
    "HpipmBuild",
    "HpipmMode",
    "IpoptOptions",
    "IpoptSolver",
    "NlpSolution",
    "NlpSolver",
    "RtiSolver",
    "SqpOptions",
    "SqpSolver",
    "make_solver",
    "plan_solution",
]
