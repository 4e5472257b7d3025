"""The optimal control problem, independent of any transcription: it knows no N and no integrator.

    minimise   sum_k  l(x, u; x_ref_k, u_ref_k)  over each interval  +  |x_N - x_ref_N|^2_QN
    subject to x_dot = f(x, u),  x(0) = x0,  u_min <= u <= u_max,  x_min <= x <= x_max (hard or soft)

with the seed's stage cost ``l = |x - x_ref|^2_Q + |u - u_ref|^2_R``. How l is accumulated over an
interval of length h is :class:`CostScaling`: the seed's per-interval sum (the mean of l over the
interval, i.e. ``(1/h) * integral``), or the integral itself. Where l is evaluated over an interval
is :class:`CostQuadrature`: at the node (multiple shooting; collocation always uses its collocation
points), or along the integrator's own stages (the report's authors' code: the RK4 quadrature of l
over the substeps for multiple shooting, the Gauss quadrature at the collocation points for
collocation). The initial state, the references (one per node) and the input reference are
parameters of the transcribed NLP, so the NLP is built once and solved for any x0 / x_ref; the input
reference defaults to the hover input, or to the fixed ``u_ref`` of the OCP.

State bounds are hard (variable bounds) or soft: one slack s >= 0 per bounded state per interval,
``x_min - s <= x <= x_max + s`` at every point of the interval where the transcription enforces
path constraints, penalised by ``l1 * sum(s) + l2 * sum(s^2)`` (an exact L1 penalty: with l1 larger
than the constraint multipliers the soft problem has the hard problem's solution whenever that one
is feasible). Input bounds are physical and always hard.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import casadi as ca
import numpy as np

from crazympc.dynamics import Dynamics
from crazympc.errors import ConfigError


class CostScaling(StrEnum):
    """How the stage cost is accumulated over one interval of length h."""

    PER_INTERVAL = "per_interval"  # the seed's sum of l over intervals (mean of l over each interval)
    PER_SECOND = "per_second"  # the integral of l over time


class CostQuadrature(StrEnum):
    """Where the stage cost is evaluated inside an interval (its mean over the interval)."""

    NODE = "node"  # multiple shooting: l at the interval's start node; collocation: at its points
    INTEGRAL = "integral"  # the integrator's quadrature of l: RK4 stages (dms), collocation points (dc)


@dataclass(frozen=True)
class SoftConstraints:
    """Penalty weights of the state-bound slacks (per slack, in cost units)."""

    l1: float = 1e3
    l2: float = 1e1


@dataclass(frozen=True)
class Ocp:
    """An NMPC optimal control problem.

    Attributes:
        dynamics: The continuous dynamics.
        Q: Diagonal stage state weights (13,).
        R: Diagonal stage input weights (4,).
        QN: Diagonal terminal weights (13,).
        x_min, x_max: State bounds (13,); +-inf where unbounded.
        u_min, u_max: Input bounds (4,), in the dynamics' input unit.
        soft: Slack penalties when the state bounds are soft; ``None`` for hard bounds.
        cost_scaling: How the stage cost is accumulated over an interval.
        cost_quadrature: Where the stage cost is evaluated inside an interval.
        u_ref: A fixed input reference (4,) of the R term, in the input unit; ``None``: the hover input.
    """

    dynamics: Dynamics
    Q: np.ndarray
    R: np.ndarray
    QN: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    soft: SoftConstraints | None = None
    cost_scaling: CostScaling = CostScaling.PER_INTERVAL
    cost_quadrature: CostQuadrature = CostQuadrature.NODE
    u_ref: np.ndarray | None = None

    def __post_init__(self) -> None:
        nx, nu = self.dynamics.nx, self.dynamics.nu
        for name, size in (
            ("Q", nx),
            ("QN", nx),
            ("R", nu),
            ("x_min", nx),
            ("x_max", nx),
            ("u_min", nu),
            ("u_max", nu),
        ):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (size,):
                raise ConfigError(f"ocp.{name} must have {size} entries, got shape {arr.shape}")
            if np.isnan(arr).any():
                raise ConfigError(f"ocp.{name} contains NaN: {arr.tolist()}")
            object.__setattr__(self, name, arr)
        for name in ("Q", "QN", "R"):
            arr = getattr(self, name)
            if (arr < 0).any() or not np.isfinite(arr).all():
                raise ConfigError(f"ocp.{name} weights must be finite and >= 0, got {arr.tolist()}")
        if (self.R <= 0).any():
            raise ConfigError(
                f"ocp.R weights must be > 0 (the input cost must be strictly convex), got {self.R.tolist()}"
            )
        u_names = [f"u{i + 1}" for i in range(nu)]
        for lo, hi, names in (("x_min", "x_max", self.dynamics.state_names), ("u_min", "u_max", u_names)):
            bad = [n for n, a, b in zip(names, getattr(self, lo), getattr(self, hi), strict=True) if not a < b]
            if bad:
                raise ConfigError(f"ocp bounds: {lo} must be below {hi} for {bad}")
        below = self.u_min < self.dynamics.u_min - 1e-12
        above = self.u_max > self.dynamics.u_max + 1e-12
        if below.any() or above.any():
            raise ConfigError(
                f"ocp input bounds [{self.u_min.tolist()}, {self.u_max.tolist()}] exceed the physical range "
                f"[{self.dynamics.u_min.tolist()}, {self.dynamics.u_max.tolist()}] {self.dynamics.input_unit}"
            )
        u_hover = self.dynamics.hover_input()
        if (u_hover <= self.u_min).any() or (u_hover >= self.u_max).any():
            raise ConfigError(
                f"ocp input bounds [{self.u_min.tolist()}, {self.u_max.tolist()}] do not contain the hover input "
                f"{u_hover.tolist()} {self.dynamics.input_unit}: the vehicle could not hover"
            )
        if self.soft is not None and not (self.soft.l1 > 0 and self.soft.l2 >= 0):
            raise ConfigError(f"ocp soft penalties need l1 > 0 and l2 >= 0, got {self.soft}")
        object.__setattr__(self, "cost_scaling", CostScaling(self.cost_scaling))
        object.__setattr__(self, "cost_quadrature", CostQuadrature(self.cost_quadrature))
        if self.u_ref is not None:
            self._check_u_ref()

    def _check_u_ref(self) -> None:
        u_ref = np.asarray(self.u_ref, dtype=float)
        if u_ref.shape != (self.nu,) or not np.isfinite(u_ref).all():
            raise ConfigError(f"ocp.u_ref must be {self.nu} finite numbers, got {np.ravel(u_ref).tolist()}")
        if (u_ref < self.u_min).any() or (u_ref > self.u_max).any():
            raise ConfigError(
                f"ocp.u_ref {u_ref.tolist()} is outside the input bounds "
                f"[{self.u_min.tolist()}, {self.u_max.tolist()}] {self.dynamics.input_unit}"
            )
        object.__setattr__(self, "u_ref", u_ref)

    @property
    def nx(self) -> int:
        return self.dynamics.nx

    @property
    def nu(self) -> int:
        return self.dynamics.nu

    @property
    def bounded_states(self) -> np.ndarray:
        """Indices of the states with at least one finite bound."""
        return np.flatnonzero(np.isfinite(self.x_min) | np.isfinite(self.x_max))

    def input_reference(self) -> np.ndarray:
        """The input reference (4,) of the R term when none is given per solve: ``u_ref`` or the hover input."""
        return self.dynamics.hover_input() if self.u_ref is None else self.u_ref.copy()

    def stage_cost(self) -> ca.Function:
        """``l(x, u, x_ref, u_ref) = |x - x_ref|^2_Q + |u - u_ref|^2_R`` as a CasADi function."""
        x, xr = ca.SX.sym("x", self.nx), ca.SX.sym("x_ref", self.nx)
        u, ur = ca.SX.sym("u", self.nu), ca.SX.sym("u_ref", self.nu)
        dx, du = x - xr, u - ur
        val = ca.dot(dx, ca.DM(self.Q) * dx) + ca.dot(du, ca.DM(self.R) * du)
        return ca.Function("l", [x, u, xr, ur], [val], ["x", "u", "x_ref", "u_ref"], ["l"])

    def terminal_cost(self) -> ca.Function:
        """``E(x, x_ref) = |x - x_ref|^2_QN``."""
        x, xr = ca.SX.sym("x", self.nx), ca.SX.sym("x_ref", self.nx)
        dx = x - xr
        return ca.Function("E", [x, xr], [ca.dot(dx, ca.DM(self.QN) * dx)], ["x", "x_ref"], ["E"])

    def interval_weight(self, h: float) -> float:
        """Factor turning the mean of l over an interval of length h into its contribution to the cost."""
        return 1.0 if self.cost_scaling is CostScaling.PER_INTERVAL else h

    def slack_penalty(self, s: ca.SX | ca.MX) -> ca.SX | ca.MX:
        """Cost of a slack vector (zero for hard bounds)."""
        if self.soft is None:
            return 0
        return self.soft.l1 * ca.sum1(s) + self.soft.l2 * ca.sumsqr(s)
