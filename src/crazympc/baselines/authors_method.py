"""The report's method as its authors wrote it: a raw ``nlpsol('ipopt')`` on a fully expanded SX NLP.

What the authors' published code does (their simulation module and notebook, read 2026-12-16), and
what this controller does on the project's own problem:

* the NLP is SX, the dynamics and the cost SX functions called on SX symbols (every call inlined);
* the decision vector is ordered stage by stage, ``[X0, U0, (Xc0), X1, U1, (Xc1), ..., XN]``;
* EVERY box bound is a variable bound (``lbx``/``ubx``), including those of X0 and of the
  collocation states; X0 is tied to the measured state by the equality ``X0 - x0_hat = 0``
  (``x0_hat`` a parameter), the first rows of g;
* IPOPT with ``max_iter = 3000``, ``print_level = 0`` and every other option at its default (MUMPS,
  exact Hessian, ``tol = 1e-8``), no JIT;
* warm start: the previous solve's primal solution as it came out, NOT shifted, no multipliers;
* timing: ``time.time()`` around the solve (:attr:`AuthorsMethod.authors_times`), beside the
  solver's own time and the step's wall time, as the project times every backend.

The NLP is built from the project's transcribed :class:`~crazympc.transcription.base.Nlp` of the
configured problem (:func:`authors_nlp`): its variables (already in the authors' stage order), its
cost and its dynamics rows, so the dynamics, cost form, bounds and grid are the configuration's,
whichever cost form the configuration chooses. Only the form changes: X0 gets the state box, and the
constraint rows are reordered to ``[X0 - x0_hat, then per interval its collocation equations and its
continuity (or its RK4 gap)]``. It supports hard bounds and the uncondensed transcriptions only, as
the report.

One step the authors never needed: their loop had no plant (the next state was the NLP's own x1,
inside the box up to IPOPT's bound relaxation), but a plant integrating more finely than the
predictor lands ~1e-7 outside a rate bound, where the equality ``X0 = x0_hat`` and the box on X0
make the NLP infeasible. With ``project_x0`` (the default) a measured state outside the box relaxed
as IPOPT relaxes it (``bound_relax_factor`` 1e-8) is clipped onto the box before it becomes
``x0_hat`` (counted in :attr:`AuthorsMethod.x0_projections`); a state inside, as in the authors' own
loop, is passed unchanged. ``project_x0 = False`` is the literal method, infeasible after such a step.

What it keeps from the project: a failed solve is never applied (the next input of the last good
plan, then hover, as :class:`~crazympc.controller.NmpcController`), and its cold first guess is the
project's (:meth:`~crazympc.transcription.base.Nlp.initial_guess`: every state at x0, inputs at hover).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.controller import ControlStep, InputSource
from crazympc.errors import ConfigError
from crazympc.solvers.base import NlpSolution, ViolationMeter
from crazympc.transcription.base import Nlp

#: The IPOPT options the authors set; every other option is IPOPT's default.
AUTHORS_IPOPT = {"max_iter": 3000, "print_level": 0}

#: IPOPT's default ``bound_relax_factor``: how far it relaxes every variable bound.
_BOUND_RELAX = 1e-8

#: Constraint blocks of the transcriptions, in the order the authors' form writes an interval.
_INTERVAL_ORDER = {"collocation": 0, "gap": 1, "continuity": 1}


@dataclass(frozen=True)
class AuthorsNlp:
    """The authors' form of a project NLP (same variables, parameters and cost).

    Attributes:
        nlp: The project's NLP it was made from (its ``w``, ``p``, ``f`` and layouts).
        g: The constraints in the authors' order: ``nlp.g[order]``.
        order: Row permutation, ``g = nlp.g[order]``.
        lbx, ubx: Variable bounds: ``nlp``'s, with the state box on X0 too.
        lbg, ubg: Constraint bounds (all zero: equalities).
    """

    nlp: Nlp
    g: ca.SX
    order: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray

    def problem(self) -> dict[str, ca.SX]:
        """The ``nlpsol`` problem dictionary."""
        return {"x": self.nlp.w, "p": self.nlp.p, "f": self.nlp.f, "g": self.g}

    def to_project_g(self, lam_g: np.ndarray) -> np.ndarray:
        """Constraint multipliers in the authors' order, back in ``nlp.g``'s order."""
        out = np.empty_like(np.asarray(lam_g, dtype=float).ravel())
        out[self.order] = np.asarray(lam_g, dtype=float).ravel()
        return out


def authors_nlp(nlp: Nlp) -> AuthorsNlp:
    """The authors' form of ``nlp`` (see the module docstring).

    Raises:
        ConfigError: soft state bounds, or an NLP that is not a fully expanded SX problem with the
            collocation states as variables (condensed collocation).
    """
    ocp = nlp.ocp
    if ocp.soft is not None:
        raise ConfigError("the report's method has hard state bounds only (set ocp.soft = false)")
    if not isinstance(nlp.w, ca.SX):
        raise ConfigError(
            f"the report's method needs the expanded SX NLP with the collocation states as variables; "
            f"got {nlp.description} (set transcription.condensed = false)"
        )
    allowed = {"init", *_INTERVAL_ORDER}
    blocks = nlp.g_layout.blocks
    other = sorted({b.name for b in blocks} - allowed)
    if other:
        raise ConfigError(f"the report's method knows the constraints {sorted(allowed)}, the NLP also has {other}")
    ordered = sorted(blocks, key=lambda b: (-1, 0) if b.name == "init" else (b.stage, _INTERVAL_ORDER[b.name]))
    order = np.concatenate([np.arange(b.start, b.start + b.size) for b in ordered])
    lbx, ubx = nlp.lbw.copy(), nlp.ubw.copy()
    first = nlp.w_layout.index("x")[0]
    lbx[first], ubx[first] = ocp.x_min, ocp.x_max
    return AuthorsNlp(nlp, nlp.g[order.tolist()], order, lbx, ubx, nlp.lbg[order], nlp.ubg[order])


class AuthorsMethod:
    """The report's method as the authors ran it; the interface of
    :class:`~crazympc.controller.NmpcController` (the :class:`~crazympc.controller.Controller`
    protocol).

    Args:
        nlp: The project's NLP of the configured problem (uncondensed, hard bounds).
        project_x0: Clip a measured state outside the (relaxed) box onto it (see the module docstring).
        max_iter: IPOPT's iteration limit (the authors': 3000; a test of what a failed solve does
            needs not wait 3000 iterations for it).

    Attributes:
        authors_times: ``time.time()`` around each solve since the last :meth:`reset`, s (how the
            authors timed a step).
        x0_projections: Measured states clipped onto the box, every run together (not reset).
    """

    name = "report-method-nlpsol"

    #: One constant reference state (13,) per solve, as the report: no node-by-node reference.
    takes_reference_horizon = False

    def __init__(self, nlp: Nlp, project_x0: bool = True, max_iter: int = AUTHORS_IPOPT["max_iter"]):
        self.nlp = nlp
        self.project_x0 = project_x0
        self.x0_projections = 0
        ocp = nlp.ocp
        relax = _BOUND_RELAX * np.maximum(1.0, np.abs(np.nan_to_num(np.r_[ocp.x_min, ocp.x_max], posinf=0, neginf=0)))
        self._relaxed = (ocp.x_min - relax[: ocp.nx], ocp.x_max + relax[ocp.nx :])
        self.form = authors_nlp(nlp)
        ipopt = {**AUTHORS_IPOPT, "max_iter": int(max_iter)}
        opts = {"print_time": False, "record_time": True, **{f"ipopt.{k}": v for k, v in ipopt.items()}}
        opts["ipopt.sb"] = "yes"  # no banner (output only)
        self.solver = ca.nlpsol("report_method", "ipopt", self.form.problem(), opts)
        self._violation = ViolationMeter(nlp)
        self._u_hover = nlp.ocp.dynamics.hover_input()
        self.reset()

    @property
    def h(self) -> float:
        """Control period, s (the NLP's interval length)."""
        return self.nlp.h

    def reset(self) -> None:
        """Forget the warm start, the last plan and the recorded times."""
        self._guess: np.ndarray | None = None
        self._plan: np.ndarray | None = None
        self._age = 0
        self.authors_times: list[float] = []

    def solve(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> NlpSolution:
        """One solve for ``x0``, started from the previous solve's primal solution (unshifted) or,
        the first time, from the project's cold guess.

        Raises:
            ConfigError: a non-finite or wrongly shaped state or reference.
        """
        nlp, form = self.nlp, self.form
        x0 = self._projected(np.asarray(x0, dtype=float))
        p = nlp.parameters(x0, x_ref, u_ref)
        w0 = nlp.initial_guess(np.asarray(x0, dtype=float)) if self._guess is None else self._guess
        t0 = time.perf_counter()
        tt = time.time()
        out = self.solver(x0=w0, p=p, lbx=form.lbx, ubx=form.ubx, lbg=form.lbg, ubg=form.ubg)
        self.authors_times.append(time.time() - tt)
        t_wall = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(out["x"]).ravel()
        finite = bool(np.isfinite(w).all())
        status = str(st.get("return_status", ""))
        self._guess = w if finite else None  # the authors' next guess: this solution as it came out
        return NlpSolution(
            nlp=nlp,
            w=w,
            lam_w=np.asarray(out["lam_x"]).ravel(),
            lam_g=form.to_project_g(np.asarray(out["lam_g"])),
            cost=float(out["f"]),
            success=bool(st["success"]) and finite,
            status=status if finite else f"{status} (non-finite solution)",
            iterations=int(st.get("iter_count", -1)),
            t_solver=float(st.get("t_wall_total", t_wall)),
            t_wall=t_wall,
            max_violation=self._violation(w, p) if finite else float("inf"),
        )

    def _projected(self, x: np.ndarray) -> np.ndarray:
        lo, hi = self._relaxed
        if not self.project_x0 or x.shape != lo.shape or ((x >= lo) & (x <= hi)).all() or not np.isfinite(x).all():
            return x
        self.x0_projections += 1
        return np.clip(x, self.nlp.ocp.x_min, self.nlp.ocp.x_max)

    def step(self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> ControlStep:
        """Solve for the measured state ``x`` and return the input to apply; a failed solve is not
        applied (the last good plan's next input, then hover).

        Raises:
            ConfigError: a non-finite or wrongly shaped state or reference.
        """
        t0 = time.perf_counter()
        sol = self.solve(x, x_ref, u_ref)
        if sol.success:
            self._plan, self._age = sol.u, 0
            u, src = sol.u[0].copy(), InputSource.SOLUTION
        else:
            self._age += 1
            if self._plan is not None and self._age < len(self._plan):
                u, src = self._plan[self._age].copy(), InputSource.PREVIOUS_PLAN
            else:
                u, src = self._u_hover.copy(), InputSource.HOVER
        return ControlStep(u, src, sol, 1, sol.t_solver, time.perf_counter() - t0)
