"""Identify the inertia scale from the attitude response to the setpoints sent (attitude steps).

**The model** is the emulated firmware behind the radio (:class:`crazympc.firmware.firmware.Firmware`:
the commander, the attitude and rate PID cascade at 500 Hz with the firmware's default gains, the
legacy mixer, the flight's thrust map and a first-order motor lag ``tau``) driving the project's rigid
body (:mod:`crazympc.dynamics`, rotor thrusts in N) in closed loop, fed with the setpoints the flight
sent, each taking effect ``latency`` after it was sent. The vehicle's rotor forces are the map's times
the thrust scale ``k`` (:mod:`crazympc.crazyflie.identify`) and its inertia ``s J0``; the body rates
obey ``J w_dot = tau_rotors - w x J w``, whose gyroscopic term does not change when J is scaled, so a
vehicle with the inertia ``s J0`` and the forces ``k F`` turns exactly as the model's inertia ``J0``
with the forces ``(k / s) F`` does. The attitude response therefore determines ``g = k / s``; with
``k`` from the translational fit, ``s = k / g``.

``s`` is the vehicle's ``J / m`` relative to the model's ``J0 / m0`` (``k`` being its force per
command over its mass relative to the map over the model's mass): the inertia scale of a plant that
keeps the model's mass and scales its thrust by ``k``, the plant :func:`crazympc.crazyflie.profile.
plant_overrides` builds. The three axes are scaled alike; roll and pitch steps excite the roll and
pitch axes only.

**The windows**: every stretch in which a roll or pitch setpoint changes faster than
:data:`STEP_RATE` (the attitude steps of ``calibrate --attitude-steps``: 5 deg in one 20 ms period;
the NMPC's smooth plans mostly stay below it), from :data:`BEFORE` before to :data:`AFTER` after,
merged, inside one airborne stretch (above ``MIN_HEIGHT``). Each window is simulated from its first
measured state: the firmware is booted, flown for :data:`SETTLE` on the window's first setpoint
(motor forces and PID states in their steady state), then the state is set to the measured one and the
setpoints of the window are delivered at their times.

**The residual**, per state sample in a window: the measured minus the simulated roll and pitch
(weighted by :data:`ANGLE_WEIGHT`) and body rates x and y. ``scipy.optimize.least_squares`` fits ``g``
and the windows' timing (the latency of the module's setpoints and samples) together, from the
translational fit's latency: a step response fixes its own timing far better than the slow height
response does, and ``g`` moves with it (held at the translational estimate, the inertia through the
real cflib came out well below the truth: docs/flying.md, "The inertia scale").
The timing may come out below zero: the emulated firmware's tick phase against the vehicle's, and a
sample's reception time against its measurement, are not physical delays. A latency *given* to
``identify`` is held. The deviation of ``g`` is the fit's (``s^2 (J^T J)^-1``, the residual variance
``s^2``, over both parameters), plus what the motor lag's uncertainty (held at its estimate) moves it by
(``dz/dtau = -(J^T J)^-1 J^T dr/dtau``), plus the thrust scale's relative deviation in ``s = k / g``.
A log without such windows does not excite it: its deviation is infinite.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from crazympc.crazyflie.identify_log import LogData
from crazympc.dynamics import STATE, Dynamics, InputModel, quat_to_euler
from crazympc.firmware.firmware import Firmware
from crazympc.firmware.rates import CONTROL_DT
from crazympc.integrators import rk4
from crazympc.params import QuadParams

__all__ = ["AFTER", "ANGLE_WEIGHT", "BEFORE", "SETTLE", "STEP_RATE", "AttitudeFit", "attitude_windows", "fit_inertia"]

#: A roll or pitch setpoint changing faster than this marks an attitude excitation, deg/s.
STEP_RATE = 20.0
#: A window starts this long before the first such change and ends this long after the last, s.
BEFORE, AFTER = 0.3, 0.7
#: The firmware is flown this long on a window's first setpoint before the window starts, s.
SETTLE = 0.5
#: Weight of the roll and pitch errors (rad) against the body-rate errors (rad/s), 1/s.
ANGLE_WEIGHT = 10.0
_BOUNDS = (0.1, 10.0)  # of g = k / s
DIFF_STEP = 2e-3  # relative step of the finite differences in g
#: Forward-difference step of the timing (one firmware period), s.
TIMING_STEP = CONTROL_DT
#: Bounds of the fitted timing, s: below zero too, where the emulated firmware's tick phase or the
#: samples' times lead the vehicle's (module docstring).
TIMING_BOUNDS = (-0.02, 0.05)
#: Central-difference step of the motor lag, s.
NUISANCE_STEP = 0.001


@dataclass(frozen=True)
class AttitudeFit:
    """What :func:`fit_inertia` found.

    Attributes:
        value: The inertia scale ``s = k / g`` (NaN without windows).
        std: Its standard deviation (the fit's, the nuisances', the thrust scale's; ``inf``: not seen).
        g, g_std: The fitted torque-per-inertia scale ``k / s`` and the fit's own deviation of it.
        timing, timing_std: The latency that aligns the attitude windows (fitted with ``g`` unless it
            was given), s, and its deviation (0: held).
        windows: Windows simulated; ``samples``: state samples in them.
        residual_rms: RMS of the weighted residual (rad/s).
    """

    value: float
    std: float
    g: float
    g_std: float
    timing: float
    timing_std: float
    windows: int
    samples: int
    residual_rms: float


@dataclass(frozen=True)
class _Window:
    """One window of one log: its samples and the setpoints that fly it."""

    t_samples: np.ndarray  # measurement times (n,), s
    target: np.ndarray  # (n, 4): roll, pitch (rad), wx, wy (rad/s) measured
    x0: np.ndarray  # the first measured state (13,)
    t_setpoints: np.ndarray  # arrival times (m,), s
    setpoints: np.ndarray  # (m, 4) as sent
    first: np.ndarray  # the setpoint in effect at the window's start (4,)
    data: LogData


def attitude_windows(data: LogData, latency: float, min_height: float) -> list[tuple[int, int]]:
    """Sample index ranges ``[i0, i1]`` of the attitude excitations of one log (module docstring)."""
    t_arr = data.setpoints[:, :2]
    rate = np.abs(np.diff(t_arr, axis=0)) / np.maximum(np.diff(data.t_sent), 1e-3)[:, None]
    marks = data.t_sent[1:][(rate > STEP_RATE).any(axis=1)] + latency
    s = data.t_arrived - latency
    airborne = data.x[:, 2] > min_height
    spans: list[tuple[float, float]] = []
    for tm in marks:
        if spans and tm - BEFORE <= spans[-1][1]:
            spans[-1] = (spans[-1][0], tm + AFTER)
        else:
            spans.append((tm - BEFORE, tm + AFTER))
    out = []
    for a, b in spans:
        idx = np.flatnonzero((s >= a) & (s <= b))
        if len(idx) < 5:
            continue
        mid = idx[len(idx) // 2]
        if not airborne[mid]:
            continue
        lo, hi = mid, mid  # the airborne run around the middle, inside the span
        while lo > idx[0] and airborne[lo - 1]:
            lo -= 1
        while hi < idx[-1] and airborne[hi + 1]:
            hi += 1
        if hi - lo >= 4:
            out.append((int(lo), int(hi)))
    return out


def _window(data: LogData, i0: int, i1: int, latency: float) -> _Window:
    xs = data.x[i0 : i1 + 1]
    target = np.array([[*quat_to_euler(x[STATE.q])[:2], x[STATE.w][0], x[STATE.w][1]] for x in xs])
    t_sp = data.t_sent + latency
    t0 = float(data.t_arrived[i0] - latency)
    j = max(int(np.searchsorted(t_sp, t0, side="right")) - 1, 0)
    return _Window(
        data.t_arrived[i0 : i1 + 1] - latency, target, xs[0].copy(), t_sp, data.setpoints, data.setpoints[j], data
    )


class _Simulator:
    """The firmware and the model's rigid body stepped together at 2 ms (one RK4 step each)."""

    def __init__(self, params: QuadParams):
        step = rk4(Dynamics(params, InputModel.MOTOR_THRUST_N).f, CONTROL_DT, name="attitude_step")
        self._buf, self._trigger = step.buffer()
        self._x, self._u, self._out = np.zeros(STATE.size), np.zeros(4), np.zeros(STATE.size)
        self._buf.set_arg(0, memoryview(self._x))
        self._buf.set_arg(1, memoryview(self._u))
        self._buf.set_res(0, memoryview(self._out))

    def _step(self, fw: Firmware, gain: float) -> None:
        x = self._x
        roll, pitch, yaw = quat_to_euler(x[STATE.q])
        w = x[STATE.w]
        forces = fw.step(
            (math.degrees(roll), math.degrees(pitch), math.degrees(yaw)),
            (math.degrees(w[0]), math.degrees(w[1]), math.degrees(w[2])),
        )
        self._u[:] = gain * forces
        self._trigger()
        x[:] = self._out
        x[STATE.q] /= np.linalg.norm(x[STATE.q])

    def run(self, win: _Window, gain: float, tau: float) -> np.ndarray:
        """The simulated (roll, pitch, wx, wy) at the window's sample times (n, 4)."""
        fw = Firmware(win.data.thrust_map, tau)
        _deliver(fw, np.zeros(4))  # the thrust lock
        self._x[:] = win.x0
        self._x[STATE.v] = 0.0
        for _ in range(500):
            if fw.motors_allowed:
                break
            self._step(fw, 0.0)
        _deliver(fw, win.first)
        for _ in range(round(SETTLE / CONTROL_DT)):
            self._step(fw, gain)
        self._x[:] = win.x0
        t0, t_end = float(win.t_samples[0]), float(win.t_samples[-1])
        j = int(np.searchsorted(win.t_setpoints, t0, side="right"))
        # the ticks on the setpoints' phase (they are sent a period apart), the first at most a tick
        # before the first sample: moving the timing then slides the samples along a fixed response
        # (a smooth residual) instead of moving setpoints across ticks (a staircase)
        anchor = float(win.t_setpoints[j]) if j < len(win.t_setpoints) else t0
        t = anchor - CONTROL_DT * math.ceil((anchor - t0) / CONTROL_DT - 1e-9)
        n = math.ceil((t_end - t) / CONTROL_DT) + 2
        ts, out = t + CONTROL_DT * np.arange(n), np.empty((n, 4))
        for i in range(n):
            while j < len(win.t_setpoints) and win.t_setpoints[j] <= ts[i] + 0.5 * CONTROL_DT:
                _deliver(fw, win.setpoints[j])
                j += 1
            out[i, :2] = quat_to_euler(self._x[STATE.q])[:2]
            out[i, 2:] = self._x[STATE.w][:2]
            self._step(fw, gain)
        return np.column_stack([np.interp(win.t_samples, ts, out[:, c]) for c in range(4)])


def _deliver(fw: Firmware, sp: np.ndarray) -> None:
    """A setpoint as ``send_setpoint`` puts it on the wire (cflib negates the pitch)."""
    fw.handle_rpyt(float(sp[0]), -float(sp[1]), float(sp[2]), round(float(sp[3])))


def _residual(g: float, tau: float, windows: Sequence[_Window], sims: dict[int, _Simulator]) -> np.ndarray:
    out = []
    for win in windows:
        sim = sims.get(id(win.data))
        if sim is None:
            sim = sims[id(win.data)] = _Simulator(win.data.params)
        err = win.target - sim.run(win, g, tau)
        err[:, :2] *= ANGLE_WEIGHT
        out.append(err[1:].ravel())
    return np.concatenate(out)


def fit_inertia(
    data: Sequence[LogData],
    thrust_scale: tuple[float, float],
    motor_tau: tuple[float, float],
    latency: tuple[float, float],
    min_height: float,
) -> AttitudeFit:
    """Fit the inertia scale to the attitude windows of the logs (module docstring).

    Args:
        data: The logs.
        thrust_scale, motor_tau: (estimate, standard deviation) of each, held fixed in the fit.
        latency: (estimate, standard deviation): the start of the timing fitted with ``g``; a deviation
            of 0 (a latency given) holds it.
        min_height: The lowest height a window's samples may have, m.
    """
    (k, k_std), (tau, tau_std), (lat, lat_std) = thrust_scale, motor_tau, latency
    spans = [(d, i0, i1) for d in data for i0, i1 in attitude_windows(d, lat, min_height)]
    if not spans:
        return AttitudeFit(math.nan, math.inf, math.nan, math.inf, lat, 0.0, 0, 0, math.nan)
    sims: dict[int, _Simulator] = {}
    free_timing = lat_std != 0
    steps = np.array([DIFF_STEP * k, TIMING_STEP])[: 2 if free_timing else 1]

    last: dict[str, np.ndarray] = {}

    def fun(z: np.ndarray, tau_: float = tau) -> np.ndarray:
        timing = float(z[1]) if free_timing else lat
        r = _residual(float(z[0]), tau_, [_window(d, i0, i1, timing) for d, i0, i1 in spans], sims)
        if tau_ == tau:
            last["z"], last["r"] = np.array(z, dtype=float), r
        return r

    def jac(z: np.ndarray) -> np.ndarray:  # forward differences, from the residual least_squares just took
        r0 = last["r"] if "z" in last and np.array_equal(last["z"], z) else fun(z)
        cols = []
        for i, d in enumerate(steps):
            e = np.zeros(len(z))
            e[i] = d
            cols.append((fun(z + e) - r0) / d)
        return np.column_stack(cols)

    z0 = np.array([k, lat])[: len(steps)]
    lo, hi = np.array([_BOUNDS[0], TIMING_BOUNDS[0]]), np.array([_BOUNDS[1], TIMING_BOUNDS[1]])
    scale = np.array([0.05, TIMING_STEP])[: len(steps)]
    sol = least_squares(fun, z0, jac=jac, bounds=(lo[: len(steps)], hi[: len(steps)]), x_scale=scale, xtol=1e-4)
    g = float(sol.x[0])
    timing = float(sol.x[1]) if free_timing else lat
    r, J = sol.fun, np.atleast_2d(sol.jac)
    s2 = float(r @ r) / max(r.size - len(steps), 1)
    info = J.T @ J
    try:
        cov = s2 * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        cov = np.full((len(steps), len(steps)), math.inf)
    g_std = math.sqrt(cov[0, 0]) if np.isfinite(cov[0, 0]) and cov[0, 0] >= 0 else math.inf
    var = g_std**2
    if tau_std != 0 and math.isfinite(var):
        if not math.isfinite(tau_std):
            var = math.inf
        else:  # dz/dtau = -(J^T J)^-1 J^T dr/dtau
            d = NUISANCE_STEP
            dr = (fun(sol.x, tau + d) - fun(sol.x, tau - d)) / (2 * d)
            dz = -np.linalg.solve(info, J.T @ dr)
            var += (float(dz[0]) * tau_std) ** 2
    s = k / g
    rel = var / g**2 + (k_std / k) ** 2 if math.isfinite(var) and math.isfinite(k_std) else math.inf
    timing_std = math.sqrt(cov[1, 1]) if free_timing and np.isfinite(cov[1, 1]) and cov[1, 1] >= 0 else 0.0
    return AttitudeFit(
        s,
        abs(s) * math.sqrt(rel),
        g,
        g_std,
        timing,
        timing_std,
        len(spans),
        sum(i1 - i0 + 1 for _, i0, i1 in spans),
        float(np.sqrt(np.mean(r**2))),
    )
