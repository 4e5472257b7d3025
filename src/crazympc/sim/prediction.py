"""No plant: the closed loop as the report's authors ran it (``plant.kind = prediction``).

After each step the next state is the controller's own prediction: the state at node 1 of the
step's solution, i.e. the NLP's discretisation of the first interval (RK4 with its substeps, or the
collocation polynomial's end point) with the applied input, with no model mismatch, no finer
integrator and no quaternion renormalisation (docs/model.md, "How the report's authors actually
ran it"). This measures the optimiser, not the controller on a vehicle.

When a step's solve failed, its solution is not applied and has no trustworthy prediction; the next
state is then the controller's own discretisation (the transcription's
:meth:`~crazympc.transcription.base.Transcription.step_map`) applied to the input the controller
chose instead (its previous plan or hover). A controller without an NLP plan is handled the same way.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from crazympc.controller import ControlStep, InputSource
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError


class PredictionPlant:
    """The "plant" that returns the controller's prediction.

    Args:
        step_map: The controller's own one-interval map ``(x, u) -> x_next`` (the transcription's
            ``step_map``), used after a failed solve.
        h: The control period, s (the interval of ``step_map``).
    """

    def __init__(self, step_map: ca.Function, h: float):
        if step_map.size1_in(0) != STATE.size:
            raise ConfigError(
                f"plant.kind = 'prediction' needs the controller's 13-state model, got {step_map.size1_in(0)} states"
            )
        self.step_map = step_map
        self.h = float(h)

    def next_state(self, x: np.ndarray, step: ControlStep) -> np.ndarray:
        """The state (13,) after ``step`` from the state ``x`` (13,): the solution's node 1 when the
        solve succeeded (its input applied), else ``step_map(x, step.u)``."""
        if step.source is InputSource.SOLUTION:
            plan = np.asarray(getattr(step.solution, "x", ()), dtype=float)
            if plan.ndim == 2 and plan.shape[0] >= 2 and plan.shape[1] == STATE.size and np.isfinite(plan[1]).all():
                return plan[1].copy()
        return np.asarray(self.step_map(x, step.u), dtype=float).ravel()
