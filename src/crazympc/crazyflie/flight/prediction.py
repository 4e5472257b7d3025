"""Delay compensation: the measured state carried forward to the time a new plan takes effect.

A :class:`Plan` is a solved plan anchored on the loop's clock; :class:`DelayPredictor` integrates
the project's dynamics over the inputs already sent and those of the plan being flown.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import casadi as ca
import numpy as np

from crazympc.crazyflie.link import rotation
from crazympc.dynamics import STATE, Dynamics
from crazympc.integrators import rk4
from crazympc.setpoint import SetpointOptions, inputs_for_thrust, mean_thrust, sample_inputs, total_thrust


@dataclass(frozen=True)
class Plan:
    """A solved plan anchored in time: node 0 applies at ``t0`` on the loop's clock.

    Attributes:
        t0: Time of node 0, s. x: States (N+1, nx): the model's (an augmented model's motor and
            disturbance states after the vehicle's 13). u: Inputs (N, 4). h: Interval length, s.
    """

    t0: float
    x: np.ndarray
    u: np.ndarray
    h: float


def on_the_ground(x: np.ndarray) -> np.ndarray:
    """``x`` with the position kept at z >= 0 and, at z = 0, no downward velocity (the ground stops it;
    a state on the z = 0 bound that still descends would make every NLP infeasible)."""
    if x[2] > 0.0:
        return x
    x = x.copy()
    x[2] = 0.0
    R = rotation(x[STATE.q])
    v_world = R @ x[STATE.v]
    if v_world[2] < 0.0:
        v_world[2] = 0.0
        x[STATE.v] = R.T @ v_world
    return x


def flown_input(plan: Plan, tau: float, dynamics: Dynamics, options: SetpointOptions) -> np.ndarray:
    """The input the vehicle flies when ``plan`` is sampled at ``tau``: the plan's motor-speed pattern
    (its torques), scaled to the collective actually sent (the window mean of
    :func:`~crazympc.setpoint.plan_to_setpoint`)."""
    u = sample_inputs(plan.u, plan.h, tau + options.thrust_lookahead_s)
    if options.thrust_window_s <= 0:
        return u
    wanted = mean_thrust(plan.u, plan.h, tau + options.thrust_lookahead_s, options.thrust_window_s, dynamics)
    have = total_thrust(u, dynamics)
    if have <= 1e-9:
        return inputs_for_thrust(wanted, dynamics)
    ratio = wanted / have  # forces scale with the square of motor speeds
    return u * math.sqrt(ratio) if dynamics.input_model.value == "motor_speed_krpm" else u * ratio


class DelayPredictor:
    """Carries a measured state forward with the project's dynamics (RK4, steps of at most 5 ms) over
    the inputs sent, each rotor force passed through the first-order motor lag.

    Not :class:`crazympc.estimation.PredictiveController`'s predictor: that one advances the model's
    (augmented) state by a fixed delay below one period under the last input; this one carries the
    measured 13-state over a varying horizon (state age plus solve latency, possibly several periods)
    through the history of inputs sent and then the plan being flown, with the lag outside the model.

    With the offset-free estimator (``disturbance``) the carried state also feels the estimator's
    disturbance acceleration (:attr:`disturbance`, world frame, constant over the prediction), so the
    state the NMPC starts from is the one its own model (with d) predicts; this is the flight's only
    forward prediction (``prediction.delay``, the estimator's own, is not flown).

    Args:
        dynamics: The model (its 13 vehicle states, 4 inputs; an augmented model's augmentations are
            not used: the lag is ``motor_time_constant``'s, the disturbance ``disturbance``'s).
        motor_time_constant: First-order lag of each rotor force, s (0: none).
        setpoint_options: How plans become setpoints (the collective actually sent).
        disturbance: Carry the world-frame disturbance acceleration :attr:`disturbance`.
    """

    MAX_STEP = 0.005

    def __init__(
        self,
        dynamics: Dynamics,
        motor_time_constant: float = 0.0,
        setpoint_options: SetpointOptions | None = None,
        disturbance: bool = False,
    ):
        self.dynamics = dynamics = dynamics.rigid()
        self.setpoint_options = setpoint_options or SetpointOptions()
        hs = ca.SX.sym("h")
        self._model = Dynamics(dynamics.params, dynamics.input_model, disturbance=True) if disturbance else dynamics
        self._F = rk4(self._model.f, hs, substeps=1, name="predict")
        self.disturbance = np.zeros(3)  # the estimator's, m/s^2 (world frame); used only with ``disturbance``
        self.tau = float(motor_time_constant)
        self._speed = dynamics.input_model.value == "motor_speed_krpm"
        self._ct = dynamics.params.thrust_coefficient
        self.history: deque[tuple[float, np.ndarray]] = deque(maxlen=400)  # (t sent, rotor forces N)
        #: The rotor forces (N) at each entry's send time, through the lag of every command before it.
        self._lagged: deque[np.ndarray] = deque(maxlen=400)

    def _forces(self, u: np.ndarray) -> np.ndarray:
        u = np.maximum(np.asarray(u, dtype=float), 0.0)
        return self._ct * u**2 if self._speed else u

    def _inputs(self, f: np.ndarray) -> np.ndarray:
        f = np.maximum(f, 0.0)
        return np.sqrt(f / self._ct) if self._speed else f

    def _lag(self, f: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
        if self.tau <= 0:
            return target.copy()
        return target + (f - target) * math.exp(-dt / self.tau)

    def flown_input(self, plan: Plan, tau: float) -> np.ndarray:
        """:func:`flown_input` with this predictor's model and setpoint options."""
        return flown_input(plan, tau, self.dynamics, self.setpoint_options)

    def record(self, t: float, u: np.ndarray) -> None:
        """The input ``u`` (model units) was sent at ``t`` (not before the last one recorded)."""
        target = self._forces(u)
        if self.history:  # the forces at t: the last command's target, through the lag since it
            t_last, f_last = self.history[-1]
            lagged = self._lagged[-1]
            lagged = self._lag(lagged, f_last, t - t_last) if t > t_last else lagged
        else:
            lagged = target.copy()  # the first command: the rotors taken as settled on it
        self.history.append((t, target))
        self._lagged.append(lagged)

    def predict(self, x: np.ndarray, t_from: float, t_to: float, plan: Plan | None = None) -> np.ndarray:
        """The state ``x`` measured at ``t_from`` carried to ``t_to``: with the inputs sent (each held
        until the next), and after the last one with the inputs of ``plan`` (the one being flown,
        which keeps being sampled until a new plan takes over), else the last input held."""
        if t_to <= t_from or not self.history:
            return x.copy()
        hist = list(self.history)
        times = [h[0] for h in hist]
        f = self._forces_at(times, t_from)
        pieces = self._pieces(hist, times, t_from, t_to, plan)
        xk = np.asarray(x, dtype=float).copy()
        if self._model is not self.dynamics:
            xk = self._model.augment(xk, d=self.disturbance)
        for a, b, fc in pieces:
            span = b - a
            if span <= 0:
                continue
            n = max(1, math.ceil(span / self.MAX_STEP - 1e-9))
            dt = span / n
            for _ in range(n):
                f_mid = self._lag(f, fc, dt / 2)  # the force at the middle of the step
                xk = np.asarray(self._F(xk, self._inputs(f_mid), dt)).ravel()
                f = self._lag(f, fc, dt)
            q = xk[STATE.q]
            xk[STATE.q] = q / np.linalg.norm(q)
        return on_the_ground(xk[: STATE.size])

    def _forces_at(self, times: list[float], t_from: float) -> np.ndarray:
        """The rotor forces at ``t_from``: every command sent before it through the motor lag (the
        forces at the last send time before ``t_from``, kept by :meth:`record`, lagged on to it; before
        the oldest entry kept, that entry's command). ``times``: the history's send times."""
        i = bisect.bisect_left(times, t_from) - 1  # the last command sent strictly before t_from
        if i < 0:
            return self.history[0][1].copy()
        t_i, f_i = self.history[i]
        return self._lag(self._lagged[i], f_i, t_from - t_i)

    def _pieces(
        self,
        hist: list[tuple[float, np.ndarray]],
        times: list[float],
        t_from: float,
        t_to: float,
        plan: Plan | None,
    ) -> list[tuple[float, float, np.ndarray]]:
        """``[t_from, t_to]`` cut into spans of constant commanded rotor forces (``times``: ``hist``'s)."""
        pieces: list[tuple[float, float, np.ndarray]] = []
        idx = int(np.searchsorted(times, t_from, side="right")) - 1
        t = t_from
        fc = hist[max(idx, 0)][1]
        for tk, fk in hist[idx + 1 :]:
            if tk >= t_to:
                break
            if tk > t:
                pieces.append((t, tk, fc))
                t = tk
            fc = fk
        if plan is not None and t < t_to:
            # from the last input sent on, the loop keeps sampling the current plan (node by node)
            k = math.floor(max(t - plan.t0, 0.0) / plan.h + 1e-9)
            while t < t_to:
                t_edge = max(min(plan.t0 + (k + 1) * plan.h, t_to), t + 1e-6)
                pieces.append((t, min(t_edge, t_to), self._forces(self.flown_input(plan, t - plan.t0))))
                t = t_edge
                k += 1
        else:
            pieces.append((t, t_to, fc))
        return pieces
