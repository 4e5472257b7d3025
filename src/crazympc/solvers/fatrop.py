"""FATROP through CasADi: a structure-exploiting interior-point method.

FATROP's structure detection needs the stage-wise order the transcriptions produce (variables
``x_k, u_k, ...`` stage by stage; each stage's gap ``x_{k+1} - F(x_k, u_k)`` first among its
constraints) and the list of which constraints are equalities. Collocation states and slacks are
stage "controls". A solve is warm started from the shifted primal solution only (FATROP's interior
point does not take a dual guess through CasADi).

Multiple shooting is solved in a *lifted* form: each interval gets the end state of its integrator
as extra stage "controls" ``z_k``, the gap becomes the linear ``x_{k+1} - z_k = 0`` and the
integrator moves into a stage path equality ``z_k - F(x_k, u_k) = 0`` -- the same shape as the
collocation NLP, on which FATROP converges. On the plain form (nonlinear gap, the rate bounds of
``x_{k+1}`` entering the Riccati recursion only through the cost-to-go of the next stage) FATROP's
Riccati factorisation reports a wrong inertia once the barrier terms of the active rate bounds
grow (mu <= 1e-2.5) although the KKT matrix has the correct one, and the large inertia
corrections that follow stall the dual infeasibility at ~1e-2. The lifted NLP has the same
solution; the solution, the bound multipliers and the constraint multipliers are mapped back to
the layout of the NLP the caller built (``z_k`` dropped; the multiplier of each gap is the one of
the lifted gap, to which the KKT condition in ``z_k`` equates the multiplier of the path equality).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.solvers.base import NlpSolution, ViolationMeter, call_nlpsol
from crazympc.transcription.base import Nlp


@dataclass(frozen=True)
class FatropOptions:
    """FATROP settings: convergence tolerance, iteration limit, output level, and whether
    multiple-shooting NLPs are solved in the lifted form (see the module docstring)."""

    tol: float = 1e-6
    max_iter: int = 300
    print_level: int = 0
    lift: bool = True


@dataclass(frozen=True)
class _Lifted:
    """The NLP FATROP is given and the maps back to the caller's NLP."""

    w: ca.SX
    g: ca.SX
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    w_keep: np.ndarray  # lifted index of every original variable, in original order
    g_keep: np.ndarray  # lifted index of every original constraint row, in original order
    z_index: np.ndarray  # (N, nx) lifted indices of z_k
    z_from: np.ndarray  # (N, nx) original indices of x_{k+1} (initial guess of z_k)


def _liftable(nlp: Nlp) -> bool:
    """A shooting NLP whose gaps are ``x_{k+1} - F(x_k, u_k)`` with F given (multiple shooting;
    condensed collocation is MX and solved as it is)."""
    names = nlp.g_layout.names()
    return (
        nlp.shooting is not None
        and isinstance(nlp.w, ca.SX)
        and "gap" in names
        and "xc" not in nlp.w_layout.names()
        and nlp.shooting.path is None
    )


def _lift(nlp: Nlp) -> _Lifted:
    N, nx = nlp.N, nlp.ocp.nx
    F = nlp.shooting.F
    wl, gl = nlp.w_layout, nlp.g_layout
    w_orig = ca.vertsplit(nlp.w)
    x_idx, u_idx = wl.index("x"), wl.index("u")
    z_sym = [ca.SX.sym(f"z_{k}", nx) for k in range(N)]

    # Variables: z_k right before x_{k+1}, i.e. as the last stage-k "controls".
    w_parts, lbw, ubw, w_keep, z_index = [], [], [], np.empty(wl.size, dtype=int), np.empty((N, nx), dtype=int)
    pos = 0
    for blk in wl.blocks:
        if blk.name == "x" and blk.stage >= 1:
            k = blk.stage - 1
            w_parts.append(z_sym[k])
            lbw.append(np.full(nx, -np.inf))
            ubw.append(np.full(nx, np.inf))
            z_index[k] = np.arange(pos, pos + nx)
            pos += nx
        sl = blk.slice
        w_parts.extend(w_orig[sl])
        lbw.append(nlp.lbw[sl])
        ubw.append(nlp.ubw[sl])
        w_keep[sl] = np.arange(pos, pos + blk.size)
        pos += blk.size

    # Constraints: the lifted gap in place of the gap, the integrator right after the stage's
    # gap and initial-value rows (every row of stage k still before the gap of stage k+1).
    g_orig = ca.vertsplit(nlp.g)
    g_parts, lbg, ubg, g_keep = [], [], [], np.empty(gl.size, dtype=int)
    pos = 0
    pending: list[int] = []  # stages whose integrator rows are still to be placed

    def flush() -> None:
        nonlocal pos
        for k in pending:
            xk, uk = nlp.w[x_idx[k].tolist()], nlp.w[u_idx[k].tolist()]
            g_parts.append(z_sym[k] - F(xk, uk))
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            pos += nx
        pending.clear()

    for blk in gl.blocks:
        if pending and not (blk.name == "init" and blk.stage == pending[-1]):
            flush()
        sl = blk.slice
        if blk.name == "gap":
            k = blk.stage
            g_parts.append(nlp.w[x_idx[k + 1].tolist()] - z_sym[k])
            pending.append(k)
        else:
            g_parts.extend(g_orig[sl])
        lbg.append(nlp.lbg[sl])
        ubg.append(nlp.ubg[sl])
        g_keep[sl] = np.arange(pos, pos + blk.size)
        pos += blk.size
    flush()
    return _Lifted(
        w=ca.vertcat(*w_parts),
        g=ca.vertcat(*g_parts),
        lbw=np.concatenate(lbw),
        ubw=np.concatenate(ubw),
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
        w_keep=w_keep,
        g_keep=g_keep,
        z_index=z_index,
        z_from=x_idx[1:],
    )


class FatropSolver:
    """FATROP for one transcribed NLP."""

    name = "fatrop"

    def __init__(self, nlp: Nlp, options: FatropOptions | None = None):
        self.nlp = nlp
        self.options = opts = options or FatropOptions()
        self._lifted = _lift(nlp) if opts.lift and _liftable(nlp) else None
        if self._lifted is not None:
            L = self._lifted
            w, g, self._bounds = L.w, L.g, (L.lbw, L.ubw, L.lbg, L.ubg)
        else:
            w, g, self._bounds = nlp.w, nlp.g, (nlp.lbw, nlp.ubw, nlp.lbg, nlp.ubg)
        problem = {"x": w, "p": nlp.p, "f": nlp.f, "g": g}
        solver_opts = {
            "structure_detection": "auto",
            "equality": [bool(e) for e in self._bounds[2] == self._bounds[3]],
            "print_time": False,
            "record_time": True,
            "expand": True,
            "fatrop": {"tol": opts.tol, "max_iter": opts.max_iter, "print_level": opts.print_level},
        }
        self._solver = ca.nlpsol("fatrop", "fatrop", problem, solver_opts)
        self._violation = ViolationMeter(nlp)

    @property
    def lifted(self) -> bool:
        """Whether the NLP is solved in the lifted multiple-shooting form."""
        return self._lifted is not None

    def solve(
        self,
        p: np.ndarray,
        w0: np.ndarray,
        lam_w0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
    ) -> NlpSolution:
        L = self._lifted
        w0 = np.asarray(w0, dtype=float).ravel()
        if L is None:
            return call_nlpsol(self._solver, self.nlp, self._violation, {"x0": w0, "p": p})
        x0 = np.empty(L.lbw.size)
        x0[L.w_keep] = w0
        x0[L.z_index] = w0[L.z_from]
        return call_nlpsol(
            self._solver,
            self.nlp,
            self._violation,
            {"x0": x0, "p": p},
            bounds=self._bounds,
            to_caller=lambda w, lam_w, lam_g: (w[L.w_keep], lam_w[L.w_keep], lam_g[L.g_keep]),
        )
