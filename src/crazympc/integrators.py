"""Integration schemes built on the one dynamics function: explicit RK4 and collocation.

Both the transcriptions and the plant use these; nothing here knows about the OCP.

* :func:`rk4` -- one interval of length h as M classical Runge-Kutta substeps (order 4).
* :class:`CollocationScheme` -- the Butcher data of Gauss-Legendre (order 2d) or Radau IIA
  (order 2d - 1) collocation of degree d, from CasADi's ``collocation_points`` /
  ``collocation_coeff``, and the collocation equations of one interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import casadi as ca
import numpy as np

from crazympc.errors import ConfigError


def rk4(f: ca.Function, h: float | ca.SX, substeps: int = 1, name: str = "F") -> ca.Function:
    """One interval of ``substeps`` RK4 steps of ``f`` with constant input.

    Args:
        f: Dynamics ``(x, u) -> xdot``.
        h: Interval length, s (a number, or a symbol that becomes an input ``h`` of the result).
        substeps: Number M of RK4 steps per interval (>= 1).
        name: Name of the returned function.

    Returns:
        ``casadi.Function(name, [x, u], [xf])`` (plus input ``h`` when ``h`` is symbolic).
    """
    if int(substeps) != substeps or substeps < 1:
        raise ConfigError(f"rk4 substeps must be a positive integer, got {substeps!r}")
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    dt = h / substeps
    xk = x
    for _ in range(int(substeps)):
        k1 = f(xk, u)
        k2 = f(xk + dt / 2 * k1, u)
        k3 = f(xk + dt / 2 * k2, u)
        k4 = f(xk + dt * k3, u)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    if isinstance(h, ca.SX):
        return ca.Function(name, [x, u, h], [xk], ["x", "u", "h"], ["xf"])
    return ca.Function(name, [x, u], [xk], ["x", "u"], ["xf"])


class CollocationFamily(StrEnum):
    """Collocation point families."""

    LEGENDRE = "legendre"
    RADAU = "radau"


@dataclass(frozen=True)
class CollocationScheme:
    """Collocation of degree ``degree`` on one interval, normalised to [0, 1].

    The state polynomial interpolates the interval start (tau_0 = 0) and the d collocation points
    tau_1..tau_d. With ``C`` (d+1, d), ``D`` (d+1,), ``B`` (d,) from ``casadi.collocation_coeff``:

    * derivative at tau_j: ``sum_r Z_r C[r, j-1] / h``  (Z_0 = interval start state),
    * end state: ``sum_r D[r] Z_r``,
    * quadrature of g over the interval: ``h * sum_j B[j] g(tau_j)``.

    Attributes:
        family: Gauss-Legendre or Radau IIA.
        degree: Number of collocation points d, 1..5.
        tau: Collocation points in (0, 1] (d,).
        C, D, B: Collocation coefficients as above.
    """

    family: CollocationFamily
    degree: int
    tau: np.ndarray
    C: np.ndarray
    D: np.ndarray
    B: np.ndarray

    @classmethod
    def create(cls, family: CollocationFamily | str, degree: int) -> CollocationScheme:
        """Validated scheme of a family and degree (1..5).

        Raises:
            ConfigError: unknown family or degree outside 1..5.
        """
        try:
            fam = CollocationFamily(family)
        except ValueError:
            allowed = [m.value for m in CollocationFamily]
            raise ConfigError(f"collocation scheme must be one of {allowed}, got {family!r}") from None
        if isinstance(degree, bool) or int(degree) != degree or not 1 <= degree <= 5:
            raise ConfigError(f"collocation degree must be an integer 1..5, got {degree!r}")
        tau = np.array(ca.collocation_points(int(degree), fam.value))
        C, D, B = ca.collocation_coeff(list(tau))
        return cls(fam, int(degree), tau, np.array(C), np.array(D).ravel(), np.array(B).ravel())

    @property
    def order(self) -> int:
        """Classical order of accuracy: 2d for Gauss-Legendre, 2d - 1 for Radau IIA."""
        return 2 * self.degree if self.family is CollocationFamily.LEGENDRE else 2 * self.degree - 1

    def residual(self, f: ca.Function, h: float) -> ca.Function:
        """The collocation equations of one interval and its end state.

        Returns:
            ``casadi.Function('collocation', [x0, xc, u], [res, xf])`` where ``xc`` (nx, d) holds the
            states at the collocation points, ``res`` (nx, d) the collocation residuals
            ``h f(xc_j, u) - sum_r Z_r C[r, j]`` (zero at a solution), ``xf`` the end state.
        """
        nx, nu, d = f.size1_in(0), f.size1_in(1), self.degree
        x0 = ca.SX.sym("x0", nx)
        xc = ca.SX.sym("xc", nx, d)
        u = ca.SX.sym("u", nu)
        Z = ca.horzcat(x0, xc)
        slopes = ca.mtimes(Z, ca.DM(self.C))  # (nx, d): h * x_dot at each collocation point
        fj = ca.horzcat(*[f(xc[:, j], u) for j in range(d)])
        res = h * fj - slopes
        xf = ca.mtimes(Z, ca.DM(self.D))
        return ca.Function("collocation", [x0, xc, u], [res, xf], ["x0", "xc", "u"], ["res", "xf"])

    def euler_guess(self, f: ca.Function, h: float) -> ca.Function:
        """The explicit Euler guess ``x0 + tau_j h f(x0, u)`` of the collocation states, where
        Newton's method on the collocation equations starts.

        Returns:
            ``casadi.Function('euler_guess', [x0, u], [z0])``, ``z0`` the states stacked point by point.
        """
        x0, u = ca.SX.sym("x0", f.size1_in(0)), ca.SX.sym("u", f.size1_in(1))
        f0 = f(x0, u)
        return ca.Function("euler_guess", [x0, u], [ca.vertcat(*[x0 + (float(t) * h) * f0 for t in self.tau])])

    def implicit_step(self, f: ca.Function, h: float) -> ca.Function:
        """The collocation states and end state of one interval as functions of its start and input:
        the collocation equations solved by Newton's method (CasADi's ``fast_newton``, which can be
        code generated), started from the explicit Euler guess ``x0 + tau_j h f(x0, u)``, to a
        residual of 1e-10 (on the seed vehicle at h = 0.05 s with rates of 0.4 rad/s and velocities
        of 1 m/s: residual 1e-1, 3e-4, 2e-11 after 0, 1, 2 iterations, against 3, 9e-2, 5e-7, 5e-15
        from the constant guess ``x0``: two Newton steps instead of three).

        Returns:
            ``casadi.Function('irk', [x0, u], [xf, xc])`` with ``xc`` (nx, d).
        """
        nx, nu, d = f.size1_in(0), f.size1_in(1), self.degree
        col = self.residual(f, h)
        xc = ca.SX.sym("xc", nx * d)
        x0 = ca.SX.sym("x0", nx)
        u = ca.SX.sym("u", nu)
        res, _ = col(x0, ca.reshape(xc, nx, d), u)
        G = ca.Function("G", [xc, ca.vertcat(x0, u)], [ca.vec(res)])
        solve = ca.rootfinder("solve", "fast_newton", G, {"abstol": 1e-10, "max_iter": 50, "error_on_fail": False})
        x0m = ca.MX.sym("x0", nx)
        um = ca.MX.sym("u", nu)
        guess = self.euler_guess(f, h)(x0m, um)
        xcs = ca.reshape(solve(guess, ca.vertcat(x0m, um)), nx, d)
        _, xf = col(x0m, xcs, um)
        return ca.Function("irk", [x0m, um], [xf, xcs], ["x0", "u"], ["xf", "xc"])

    def integrator(self, f: ca.Function, h: float) -> ca.Function:
        """An implicit Runge-Kutta step (see :meth:`implicit_step`).

        Returns:
            ``casadi.Function('irk', [x0, u], [xf])``.
        """
        step = self.implicit_step(f, h)
        x0, u = ca.MX.sym("x0", f.size1_in(0)), ca.MX.sym("u", f.size1_in(1))
        return ca.Function("irk", [x0, u], [step(x0, u)[0]], ["x0", "u"], ["xf"])
