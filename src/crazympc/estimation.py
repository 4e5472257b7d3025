"""Offset-free, lag-aware and delay-compensated NMPC: the measured 13-state made into the model's state.

:class:`PredictiveController` wraps an :class:`~crazympc.controller.NmpcController` whose model
carries the augmentations of :class:`~crazympc.dynamics.Dynamics` and, every step:

1. **Motor states** (``motor_tau``): the motors' actual inputs are not measured; they are the
   commanded inputs passed through the modelled first-order lag, integrated with the same model
   the controller predicts with.
2. **Disturbance estimate** (``offset_free``): the model predicted the state now from the last
   measurement and the input applied since; the world-frame velocity it got wrong is the
   integrated disturbance acceleration, so ``d += gain * (v_measured - v_predicted) / dt``
   (clipped to ``d_max``), dt the time since the last measurement: h when the estimator is stepped
   once per control period (the simulation), any other period when the caller passes it (the flight
   loop steps it at its own rate, 50 Hz on h = 0.05 s). The prediction spans that same dt, and at a
   period dt other than h the gain becomes ``1 - (1 - gain) ** (dt / h)``: whatever the call period,
   the estimate's error shrinks by ``1 - gain`` per h of time (the same observer in continuous time).
   With a constant disturbance the prediction error vanishes only when d
   is exact, and then the NMPC's steady state has no position offset (its equilibrium input does
   not depend on the position). A thrust-coefficient or mass error appears as d_z, a steady push
   as d_x, d_y.
3. **Delay compensation** (``delay``, s, below one period): the input computed now reaches the
   motors ``delay`` later, so the state the NMPC starts from is the measurement predicted ``delay``
   ahead under the input still being applied.

The wrapper has the controller interface (``h``, ``nlp``, ``reset``, ``step``) and takes and
returns 13-states like every other controller, so the closed loop and the flight loop need not know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.controller import ControlStep, NmpcController
from crazympc.dynamics import STATE, rotation_matrix
from crazympc.errors import ConfigError
from crazympc.integrators import rk4


@dataclass(frozen=True)
class PredictionOptions:
    """What the controller's state estimate adds to the measurement.

    Attributes:
        motor_tau: Modelled motor time constant, s (None: motors follow at once). Must match the
            model's (:class:`~crazympc.dynamics.Dynamics` ``motor_tau``).
        offset_free: Estimate the disturbance acceleration (the model must carry it).
        observer_gain: Fraction of each period's velocity prediction error attributed to the
            disturbance, in (0, 1]; with 0.3 the error of a constant disturbance's estimate shrinks
            by 0.7 per period (to a third in 3 periods), and estimate noise is averaged over several.
        d_max: Clip of each disturbance component, m/s^2 (2 g).
        delay: Actuation delay to compensate, s, in [0, h).
        substeps: RK4 steps per period of the internal prediction.
    """

    motor_tau: float | None = None
    offset_free: bool = False
    observer_gain: float = 0.3
    d_max: float = 19.6
    delay: float = 0.0
    substeps: int = 4

    def __post_init__(self) -> None:
        if not (0 < self.observer_gain <= 1):
            raise ConfigError(f"prediction.observer_gain must be in (0, 1], got {self.observer_gain!r}")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ConfigError(f"prediction.delay must be a finite time >= 0 s, got {self.delay!r}")
        if not self.d_max > 0:
            raise ConfigError(f"prediction.d_max must be positive, got {self.d_max!r}")
        if self.substeps < 1:
            raise ConfigError(f"prediction.substeps must be >= 1, got {self.substeps!r}")

    @property
    def active(self) -> bool:
        return bool(self.motor_tau) or self.offset_free or self.delay > 0


class PredictiveController:
    """An NMPC controller on an augmented model, fed with 13-state measurements.

    Args:
        inner: The controller; its NLP's dynamics carry the motor / disturbance states that
            ``options`` asks for.
        options: The estimator's settings.

    Raises:
        ConfigError: the model does not carry what the options need, or the delay is not below h.
    """

    def __init__(self, inner: NmpcController, options: PredictionOptions):
        dyn = inner.nlp.ocp.dynamics
        if bool(options.motor_tau) != bool(dyn.motor_tau) or (
            options.motor_tau and abs(options.motor_tau - dyn.motor_tau) > 1e-12
        ):
            raise ConfigError(
                f"prediction.motor_tau = {options.motor_tau!r} s does not match the model's {dyn.motor_tau!r} s"
            )
        if options.offset_free != dyn.disturbance:
            raise ConfigError("prediction.offset_free needs the model's disturbance states (and only then)")
        h = inner.nlp.h
        if options.delay >= h:
            raise ConfigError(f"prediction.delay = {options.delay!r} s must be below the control period h = {h!r} s")
        self.inner = inner
        self.nlp = inner.nlp
        self.dynamics = dyn
        self.options = options
        self.h = h
        m = options.substeps
        self._advance = rk4(dyn.f, h, m, "advance")
        self._ahead = rk4(dyn.f, options.delay, m, "ahead") if options.delay > 0 else None
        self._rest = rk4(dyn.f, h - options.delay, m, "rest") if options.delay > 0 else None
        self._span = rk4(dyn.f, ca.SX.sym("dt"), m, "span")  # a period other than h
        self.reset()

    def reset(self) -> None:
        """Forget the warm start, the motor and disturbance estimates and the input history."""
        self.inner.reset()
        self.restart_estimate()

    def restart_estimate(self) -> None:
        """Forget the motor and disturbance estimates and the input history, keep the warm start (the
        flight's warm-up solves on the ground are not measurements of the vehicle in flight)."""
        self.motors = self.dynamics.hover_input().copy()
        self.disturbance = np.zeros(3)
        self._last: np.ndarray | None = None  # the model state at the last measurement
        # The input reaching the motors at a measurement (until the new one arrives ``delay`` later):
        # the previous step's, and at the start the hover input the vehicle was holding.
        self._u_active = self.dynamics.hover_input().copy()
        self._u_old = self._u_active.copy()  # over the last period: before the new input arrived
        self._u_new: np.ndarray | None = None  # ... and after

    def estimate(self, x: np.ndarray, dt: float | None = None, observe: bool = True) -> np.ndarray:
        """Update the motor and disturbance estimates with a new measurement; the model state now.

        Args:
            x: The measured 13-state.
            dt: Time since the last measurement, s (``None``: one control period h).
            observe: Update the disturbance estimate (``False``: keep it, e.g. on the ground, where the
                ground's reaction is not a disturbance of the flying vehicle).

        Raises:
            ConfigError: ``dt`` is not a positive finite time.
        """
        dyn, o = self.dynamics, self.options
        if dt is not None and not (math.isfinite(dt) and dt > 0):
            raise ConfigError(f"the time since the last measurement must be a positive time, got {dt!r} s")
        period = self.h if dt is None else float(dt)
        if self._last is not None and self._u_new is not None:
            pred = self._predict_period(self._last, period)
            if dyn.motor_tau:
                self.motors = pred[dyn.motor_slice]
            if o.offset_free and observe:
                v_meas = rotation_matrix(x[STATE.q]) @ x[STATE.v]
                v_pred = rotation_matrix(pred[STATE.q]) @ pred[STATE.v]
                err = (v_meas - v_pred) / period
                gain = o.observer_gain if period == self.h else 1.0 - (1.0 - o.observer_gain) ** (period / self.h)
                if np.isfinite(err).all():
                    self.disturbance = np.clip(self.disturbance + gain * err, -o.d_max, o.d_max)
        return dyn.augment(x, self.motors, self.disturbance)

    def _predict_period(self, x_model: np.ndarray, period: float | None = None) -> np.ndarray:
        """The model state ``period`` (default h) after ``x_model`` under the inputs that reached the
        motors: the old input for ``delay``, then the new one."""
        if period is None or period == self.h:
            if self._ahead is None:
                return np.asarray(self._advance(x_model, self._u_new)).ravel()
            mid = self._ahead(x_model, self._u_old)
            return np.asarray(self._rest(mid, self._u_new)).ravel()
        first = min(self.options.delay, period)
        xk = self._span(x_model, self._u_old, first) if first > 0 else x_model
        if period > first:
            xk = self._span(xk, self._u_new, period - first)
        return np.asarray(xk).ravel()

    def step(
        self,
        x: np.ndarray,
        x_ref: np.ndarray,
        u_ref: np.ndarray | None = None,
        *,
        dt: float | None = None,
        observe: bool = True,
    ) -> ControlStep:
        """One step for the measured 13-state ``x`` and a 13-state reference ((13,) or (N+1, 13)),
        ``dt`` s after the last one (``None``: one control period h; see :meth:`estimate`).

        Raises:
            ConfigError: a wrongly shaped or non-finite measurement or reference.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (STATE.size,) or not np.isfinite(x).all():
            raise ConfigError(f"measured state must be 13 finite numbers, got {x.tolist()}")
        x_model = self.estimate(x, dt, observe)
        start = x_model if self._ahead is None else np.asarray(self._ahead(x_model, self._u_active)).ravel()
        # The motor and disturbance states are not weighted: their references are constant (hover,
        # zero), so a set-point's parameters do not change from step to step and the real-time
        # iteration's preparation stays valid for the next feedback.
        xr = np.asarray(x_ref, dtype=float)
        xr_model = self.dynamics.augment(xr) if xr.ndim == 1 else np.stack([self.dynamics.augment(r) for r in xr])
        st = self.inner.step(start, xr_model, u_ref)
        self._last = x_model
        self._u_old, self._u_new = self._u_active, np.asarray(st.u, dtype=float).copy()
        self._u_active = self._u_new
        return st
