"""Online estimate and correction of a slow thrust-map or mass error (the vertical axis only).

The controller plans with the model's mass m; the thrust map turns a planned force F into a command.
If the vehicle is heavier (m_true) or its map is off by a factor kappa, the real vertical acceleration
is ``a_z + g = rho * c F cos_tilt / m`` with ``rho = kappa m / m_true`` unknown and ``c`` the correction
that multiplies every planned force before the map. Over a sliding window,

    rho_hat = (vz(t_end) - vz(t_start) + g (t_end - t_start)) / sum(c F cos_tilt / m dt)

(velocities lagged by ``lag_s`` behind the forces, for the motor and attitude lag), and ``c`` moves
toward ``1 / rho_hat`` with time constant ``time_constant_s``, clipped to ``bounds``. It adapts only
while airborne (above ``min_height``) and is reset at every take-off. This is a disturbance estimate
on the vertical axis: it makes the vehicle's vertical response match the model the NMPC plans with.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from crazympc.flight_options import AdaptationOptions

__all__ = ["AdaptationOptions", "ThrustAdaptation"]


class ThrustAdaptation:
    """The correction factor ``c`` and its estimator.

    Args:
        mass: The model's mass, kg.
        gravity: m/s^2.
        options: :class:`AdaptationOptions`.
    """

    def __init__(self, mass: float, gravity: float = 9.81, options: AdaptationOptions | None = None):
        self.mass = float(mass)
        self.gravity = float(gravity)
        self.options = options or AdaptationOptions()
        self.reset()

    def reset(self, correction: float = 1.0) -> None:
        """Back to ``correction`` (1 at take-off) with an empty window."""
        lo, hi = self.options.bounds
        self.correction = float(np.clip(correction, lo, hi))
        self.estimate: float | None = None
        self._samples: deque[tuple[float, float, float, float]] = deque()  # t, vz, z, c F cos / m
        self._last_t: float | None = None

    def update(self, t: float, z: float, vz_world: float, cos_tilt: float, commanded_force: float) -> float:
        """Add the sample of one control period and return the correction to use next.

        Args:
            t: Time of the measurement, s.
            z: Measured height, m.
            vz_world: Measured world vertical velocity, m/s.
            cos_tilt: R33 of the measured attitude (cos roll cos pitch).
            commanded_force: The force the thrust map was asked for in the period that starts now
                (correction already applied, after the firmware's clamp), N.
        """
        opts = self.options
        if not opts.enabled:
            return self.correction
        if not all(math.isfinite(v) for v in (t, z, vz_world, cos_tilt, commanded_force)):
            return self.correction
        samples = self._samples
        samples.append((float(t), float(vz_world), float(z), float(commanded_force) * float(cos_tilt) / self.mass))
        horizon = opts.window_s + opts.lag_s
        while len(samples) > 2 and samples[-1][0] - samples[1][0] >= horizon:
            samples.popleft()
        dt_update = 0.0 if self._last_t is None else t - self._last_t
        self._last_t = float(t)
        if samples[-1][0] - samples[0][0] < horizon * 0.999 or dt_update <= 0:
            return self.correction
        if min(s[2] for s in samples) < opts.min_height:
            return self.correction
        arr = np.asarray(samples)
        ts, vz, acc = arr[:, 0], arr[:, 1], arr[:, 3]
        t_end = ts[-1] - opts.lag_s  # forces up to here produced the velocities up to ts[-1]
        t_start = t_end - opts.window_s
        # integral of the commanded specific force over [t_start, t_end] (piecewise constant from each sample)
        edges = np.clip(np.r_[ts[1:], np.inf], t_start, t_end)
        starts = np.clip(ts, t_start, t_end)
        integral = float(np.sum(acc * (edges - starts)))
        if integral < opts.min_force_fraction * self.gravity * opts.window_s:
            return self.correction
        dv = float(np.interp(t_end + opts.lag_s, ts, vz) - np.interp(t_start + opts.lag_s, ts, vz))
        rho = (dv + self.gravity * opts.window_s) / integral
        if not rho > 0:
            return self.correction
        lo, hi = opts.bounds
        target = float(np.clip(1.0 / rho, lo, hi))
        self.estimate = target
        alpha = 1.0 - math.exp(-dt_update / opts.time_constant_s)
        self.correction = float(np.clip(self.correction + alpha * (target - self.correction), lo, hi))
        return self.correction
