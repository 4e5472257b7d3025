"""What every transcription produces: a stage-wise ordered NLP with named blocks.

The decision vector w, the constraint vector g and the parameter vector p are each described by a
:class:`VectorLayout`: an ordered list of named blocks, each belonging to one stage. Results are read
by name (``layout.get(w, "x")`` -> (N+1, 13)), never by slicing, and a warm start shifts every block
to its successor stage by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError
from crazympc.ocp import Ocp


@dataclass(frozen=True)
class Block:
    """A named piece of a vector: ``vec[start:start + size]`` reshaped to ``shape``."""

    name: str
    stage: int
    start: int
    shape: tuple[int, ...]
    size: int

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


@dataclass
class VectorLayout:
    """Ordered named blocks of a flat vector (decision variables, constraints or parameters).

    Reading and writing by name use index arrays computed once per layout, so that they cost a
    single numpy gather or scatter on the per-step path.
    """

    blocks: list[Block] = field(default_factory=list)
    size: int = 0
    _index: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _shift: np.ndarray | None = field(default=None, repr=False)

    def add(self, name: str, stage: int, shape: int | tuple[int, ...]) -> slice:
        """Append a block and return its slice in the flat vector."""
        shp = (shape,) if isinstance(shape, int) else tuple(shape)
        blk = Block(name, stage, self.size, shp, int(np.prod(shp)))
        if any(b.name == name and b.stage == stage for b in self.blocks):
            raise ValueError(f"block {name!r} at stage {stage} added twice")
        self.blocks.append(blk)
        self.size += blk.size
        self._index.clear()
        self._shift = None
        return blk.slice

    def names(self) -> list[str]:
        """Distinct block names in order of first appearance."""
        return list(dict.fromkeys(b.name for b in self.blocks))

    def of(self, name: str) -> list[Block]:
        """The blocks of one name, ordered by stage."""
        found = sorted((b for b in self.blocks if b.name == name), key=lambda b: b.stage)
        if not found:
            raise KeyError(f"no block named {name!r}; names: {self.names()}")
        return found

    def stages(self, name: str) -> list[int]:
        return [b.stage for b in self.of(name)]

    def index(self, name: str) -> np.ndarray:
        """Indices of every block ``name`` in the flat vector: (n_stages, *shape) (column-major)."""
        idx = self._index.get(name)
        if idx is None:
            blocks = self.of(name)
            if len({b.shape for b in blocks}) != 1:
                raise ValueError(f"blocks {name!r} differ in shape")
            shape = blocks[0].shape
            idx = np.stack([np.arange(b.start, b.start + b.size).reshape(shape, order="F") for b in blocks])
            self._index[name] = idx
        return idx

    def get(self, vec: np.ndarray, name: str) -> np.ndarray:
        """Values of every block ``name``, stacked by stage: shape (n_stages, *block shape)."""
        return np.asarray(vec).ravel()[self.index(name)]

    def set(self, vec: np.ndarray, name: str, values: np.ndarray) -> None:
        """Write ``values`` (n_stages, *shape), or one block's value broadcast to every stage, in place."""
        idx = self.index(name)
        vals = np.asarray(values, dtype=float)
        if vals.shape == idx.shape[1:]:
            vals = np.broadcast_to(vals, idx.shape)
        if vals.shape != idx.shape:
            raise ValueError(f"{name!r}: values of shape {vals.shape} for blocks {idx.shape}")
        vec[idx] = vals

    def shift(self, vec: np.ndarray) -> np.ndarray:
        """Copy of ``vec`` in which each block takes the value of its successor stage (same name);
        the last block of each name keeps its own value."""
        if self._shift is None:
            perm = np.arange(self.size)
            by_key = {(b.name, b.stage): b for b in self.blocks}
            for b in self.blocks:
                nxt = by_key.get((b.name, b.stage + 1))
                if nxt is not None and nxt.shape == b.shape:
                    perm[b.slice] = np.arange(nxt.start, nxt.start + nxt.size)
            self._shift = perm
        return np.asarray(vec, dtype=float).ravel()[self._shift]


@dataclass(frozen=True)
class ImplicitStage:
    """An interval whose successor is defined implicitly (condensed collocation), as SX functions
    the structured solvers' glue evaluates around its own Newton solve and factorisation: the
    unknowns ``z`` (the collocation states, ``nz``) solve ``G(x, z, u) = 0``; the successor, the
    cost residual and the path constraints are affine in ``z``.

    Attributes:
        G: ``(x, z, u) -> G`` (nz,), the collocation equations.
        guess: ``(x, u) -> z0``, where Newton's method starts.
        end: ``(x, z) -> x_next``.
        residual: ``(x, u, z, p_k) -> r`` (the stage cost is ``|r|^2_W``).
        path: ``(z) -> c``.
        tol: Newton's method stops when ``max |G| <= tol``.
        max_iter: ... or after this many steps (not converged: the linearisation fails).
    """

    G: ca.Function
    guess: ca.Function
    end: ca.Function
    residual: ca.Function
    path: ca.Function
    tol: float = 1e-10
    max_iter: int = 20

    @property
    def nz(self) -> int:
        return self.G.size1_in(1)


@dataclass(frozen=True)
class ShootingStructure:
    """The stage-wise pieces of a shooting-type NLP (states at the nodes only), for the structured
    SQP and real-time-iteration solvers.

    With stage parameters ``p_k = [x_ref_k, x_ref_{k+1}, u_ref_k]``, the NLP's cost is
    ``sum_k |r(x_k, u_k, p_k)|^2_W + |x_N - x_ref_N|^2_WN`` (+ slack penalties) and its gaps are
    ``x_{k+1} - F(x_k, u_k)``; optional path constraints ``c_min <= c(x_k, u_k) <= c_max`` hold
    inside each interval (the collocation-point states of condensed collocation).

    Attributes:
        F: ``(x, u) -> x_next``.
        residual: ``(x, u, p_k) -> r``.
        weights: W, the diagonal weight of r.
        terminal_weights: WN (13,).
        path: ``(x, u) -> c`` or ``None``.
        c_min, c_max: Bounds of c.
        linearization: Optional ``(x, u, p_k) -> (x_next, dF/d(x,u), r, dr/d(x,u), c, dc/d(x,u))``
            written by the transcription when automatic differentiation of F would be wasteful
            (condensed collocation: sensitivities by the implicit function theorem, one
            factorisation per interval).
        successor: Optional ``(x, u) -> (x_next, c)`` in one evaluation (condensed collocation: one
            Newton solve for both, where ``F`` and ``path`` would take one each); ``None``: F and path.
        implicit: Optional :class:`ImplicitStage` (condensed collocation): lets the glue solve the
            collocation equations and their sensitivities itself (one LU factorisation per Newton
            step and one for the sensitivities, with BLASFEO) instead of through ``linearization``.
        exact_linearization: Optional ``(x, u, p_k, pi, nu) -> (the six above, Hc)`` for the exact
            Hessian where F has no explicit expression: ``Hc`` is the Hessian in (x, u) of the stage
            Lagrangian's terms beyond ``2 Jr' W Jr``, with gap multipliers ``pi`` (the Lagrangian
            term ``+ pi' F``) and path multipliers ``nu`` (``+ nu' c``).
    """

    F: ca.Function
    residual: ca.Function
    weights: np.ndarray
    terminal_weights: np.ndarray
    path: ca.Function | None = None
    c_min: np.ndarray | None = None
    c_max: np.ndarray | None = None
    linearization: ca.Function | None = None
    successor: ca.Function | None = None
    implicit: ImplicitStage | None = None
    exact_linearization: ca.Function | None = None


@dataclass
class Nlp:
    """A transcribed NMPC problem: ``min f(w, p) s.t. lbg <= g(w, p) <= ubg, lbw <= w <= ubw``.

    Attributes:
        ocp: The problem it transcribes.
        method: Short name of the transcription (``"dms"`` or ``"dc"``).
        description: Human-readable description (scheme, degree, substeps).
        N: Number of intervals; h: interval length, s.
        w, p: Decision and parameter symbols; f, g: cost and constraint expressions (SX).
        lbw, ubw, lbg, ubg: Bounds.
        w_layout, g_layout, p_layout: Named stage-wise blocks of w, g and p.
        node_times: Block name -> (n_stages, ...) times in s of every state-like block, for plots.
        shooting: The stage-wise pieces when the NLP is of shooting type (states at nodes only).
        equality: Mask of the rows of g that are equalities.
    """

    ocp: Ocp
    method: str
    description: str
    N: int
    h: float
    w: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    w_layout: VectorLayout
    g_layout: VectorLayout
    p_layout: VectorLayout
    node_times: dict[str, np.ndarray]
    shooting: ShootingStructure | None = None
    #: The OCP's input reference, checked (filled by the first :meth:`parameters` without one).
    _u_ref_default: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def equality(self) -> np.ndarray:
        return self.lbg == self.ubg

    def parameters(self, x0: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray | None = None) -> np.ndarray:
        """The parameter vector for an initial state and references.

        Args:
            x0: Initial state (13,).
            x_ref: State reference, one (13,) for every node or (N+1, 13) node by node.
            u_ref: Input reference, (4,) or (N, 4); when ``None`` the OCP's
                (:meth:`~crazympc.ocp.Ocp.input_reference`: its fixed ``u_ref``, else the hover input).
        """
        nx, nu = self.ocp.nx, self.ocp.nu
        x0 = _checked(x0, (nx,), "x0")
        xr = np.asarray(x_ref, dtype=float)
        xr = _checked(xr, (nx,) if xr.ndim == 1 else (self.N + 1, nx), "x_ref")
        if u_ref is None:  # the OCP's, checked once (it does not change)
            if self._u_ref_default is None:
                self._u_ref_default = _checked(self.ocp.input_reference(), (nu,), "u_ref")
            ur = self._u_ref_default
        else:
            ur = np.asarray(u_ref, dtype=float)
            ur = _checked(ur, (nu,) if ur.ndim == 1 else (self.N, nu), "u_ref")
        lay = self.p_layout
        p = np.zeros(lay.size)
        p[lay.index("x0")] = x0  # one scatter each; a single block broadcasts over the stages
        p[lay.index("x_ref")] = xr
        p[lay.index("u_ref")] = ur
        return p

    def initial_guess(self, x0: np.ndarray, u_guess: np.ndarray | None = None) -> np.ndarray:
        """A cold-start guess: every state-like block at x0, every input at ``u_guess`` (hover by
        default), slacks zero."""
        w = np.zeros(self.w_layout.size)
        u = self.ocp.dynamics.hover_input() if u_guess is None else u_guess
        for name in self.w_layout.names():
            blk = self.w_layout.of(name)[0]
            if name == "u":
                self.w_layout.set(w, name, np.asarray(u, dtype=float))
            elif name == "x":
                self.w_layout.set(w, name, np.asarray(x0, dtype=float))
            elif name == "xc":
                self.w_layout.set(w, name, np.repeat(np.asarray(x0, dtype=float)[:, None], blk.shape[1], axis=1))
        return np.clip(w, self.lbw, self.ubw)


class Transcription(Protocol):
    """A way of turning an :class:`~crazympc.ocp.Ocp` into an :class:`Nlp`."""

    N: int
    h: float

    def transcribe(self, ocp: Ocp) -> Nlp: ...

    def step_map(self, ocp: Ocp) -> ca.Function:
        """The NLP's own discretisation of one interval, ``(x, u) -> x_next``."""
        ...


def check_grid(N: int, h: float) -> None:
    """Validate a time grid.

    Raises:
        ConfigError: N not a positive integer or h not a positive finite number.
    """
    if isinstance(N, bool) or int(N) != N or N < 1:
        raise ConfigError(f"transcription N must be a positive integer, got {N!r}")
    if not (isinstance(h, (int, float)) and np.isfinite(h) and h > 0):
        raise ConfigError(f"transcription h must be a positive number of seconds, got {h!r}")


def _checked(arr: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}, got {arr.shape}")
    # A finite sum is the fast proof (every control step passes here); an infinite or NaN one is
    # looked at element by element (huge finite entries may overflow the sum).
    if not math.isfinite(float(arr.sum())) and not np.isfinite(arr).all():
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    return arr


class NlpBuilder:
    """Accumulates stage-wise variables and constraints while a transcription writes the NLP."""

    def __init__(self, ocp: Ocp, N: int, symbolic: type = ca.SX):
        self.ocp = ocp
        self.N = N
        self.sym = symbolic
        self.w_layout, self.g_layout, self.p_layout = VectorLayout(), VectorLayout(), VectorLayout()
        self._w: list[ca.SX] = []
        self._lbw: list[np.ndarray] = []
        self._ubw: list[np.ndarray] = []
        self._g: list[ca.SX] = []
        self._lbg: list[np.ndarray] = []
        self._ubg: list[np.ndarray] = []
        self._p: list[ca.SX] = []
        self.cost = self.sym(0)

    def var(self, name: str, stage: int, shape: int | tuple[int, int], lb: np.ndarray, ub: np.ndarray) -> ca.SX:
        """A new decision-variable block with bounds (broadcast to its shape, column-major)."""
        shp = (shape,) if isinstance(shape, int) else shape
        columns = 1 if len(shp) == 1 else shp[1]  # 2-D blocks are stored column by column
        sym = self.sym.sym(f"{name}_{stage}", int(np.prod(shp)))
        self.w_layout.add(name, stage, shp)
        self._w.append(sym)
        self._lbw.append(np.tile(np.broadcast_to(np.asarray(lb, dtype=float), (shp[0],)), columns))
        self._ubw.append(np.tile(np.broadcast_to(np.asarray(ub, dtype=float), (shp[0],)), columns))
        return sym if len(shp) == 1 else ca.reshape(sym, shp[0], shp[1])

    def ocp_parameters(self) -> tuple[ca.SX, list[ca.SX], list[ca.SX]]:
        """The parameters every transcription has: x0, the node references x_ref (N+1) and the
        input references u_ref (N), in that order."""
        nx, nu, N = self.ocp.nx, self.ocp.nu, self.N
        x0 = self.param("x0", 0, nx)
        x_ref = [self.param("x_ref", k, nx) for k in range(N + 1)]
        u_ref = [self.param("u_ref", k, nu) for k in range(N)]
        return x0, x_ref, u_ref

    def state_bounds(self) -> tuple[bool, int, np.ndarray, np.ndarray]:
        """``(hard, n_soft, x_lo, x_hi)``: whether the state box is hard, the number of slacks per
        interval when soft, and the bounds of the node states (unbounded when soft)."""
        ocp = self.ocp
        hard = ocp.soft is None
        inf = np.full(ocp.nx, np.inf)
        x_lo, x_hi = (ocp.x_min, ocp.x_max) if hard else (-inf, inf)
        return hard, len(ocp.bounded_states), x_lo, x_hi

    def param(self, name: str, stage: int, size: int) -> ca.SX:
        sym = self.sym.sym(f"{name}_{stage}", size)
        self.p_layout.add(name, stage, size)
        self._p.append(sym)
        return sym

    def constraint(self, name: str, stage: int, expr: ca.SX, lb: np.ndarray | float, ub: np.ndarray | float) -> None:
        expr = ca.vec(expr)
        n = expr.numel()
        if n == 0:
            return
        self.g_layout.add(name, stage, n)
        self._g.append(expr)
        self._lbg.append(np.broadcast_to(np.asarray(lb, dtype=float), (n,)).copy())
        self._ubg.append(np.broadcast_to(np.asarray(ub, dtype=float), (n,)).copy())

    def soft_box(self, stage: int, x_points: list[ca.SX], s: ca.SX) -> None:
        """``x_min - s <= x <= x_max + s`` at every point, on the bounded states (slack s per bounded state)."""
        ocp = self.ocp
        idx = ocp.bounded_states.tolist()
        lo, hi = ocp.x_min[idx], ocp.x_max[idx]
        lo_sel, hi_sel = np.flatnonzero(np.isfinite(lo)).tolist(), np.flatnonzero(np.isfinite(hi)).tolist()
        n = len(x_points)
        lower = ca.vertcat(*[x[idx][lo_sel] + s[lo_sel] for x in x_points])
        upper = ca.vertcat(*[x[idx][hi_sel] - s[hi_sel] for x in x_points])
        self.constraint("soft_lower", stage, lower, np.tile(lo[lo_sel], n), np.inf)
        self.constraint("soft_upper", stage, upper, -np.inf, np.tile(hi[hi_sel], n))

    def build(
        self,
        method: str,
        description: str,
        h: float,
        node_times: dict[str, np.ndarray],
        shooting: ShootingStructure | None = None,
    ) -> Nlp:
        return Nlp(
            ocp=self.ocp,
            method=method,
            description=description,
            N=self.N,
            h=h,
            w=ca.vertcat(*self._w),
            p=ca.vertcat(*self._p),
            f=self.cost,
            g=ca.vertcat(*self._g),
            lbw=np.concatenate(self._lbw),
            ubw=np.concatenate(self._ubw),
            lbg=np.concatenate(self._lbg),
            ubg=np.concatenate(self._ubg),
            w_layout=self.w_layout,
            g_layout=self.g_layout,
            p_layout=self.p_layout,
            node_times=node_times,
            shooting=shooting,
        )
