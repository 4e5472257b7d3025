"""The flight's delay predictor (``crazyflie/flight/prediction.py``): the rotor forces at a time are
every command sent before it through the first-order motor lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crazympc.crazyflie.flight.prediction import DelayPredictor
from crazympc.dynamics import Dynamics
from crazympc.params import load_params

TAU = 0.05  # s


def _chain(sent: list[tuple[float, np.ndarray]], t: float) -> np.ndarray:
    """The definition: from the first command (its rotors settled on it) each command's force target
    approached as target + (f - target) exp(-dt / tau) until the next command, or until ``t``."""
    f = sent[0][1].copy()
    for (ta, fa), (tb, _) in zip(sent, [*sent[1:], (math.inf, None)], strict=True):
        if ta >= t:
            break
        f = fa + (f - fa) * math.exp(-(min(tb, t) - ta) / TAU)
    return f


def _forces_at(predictor: DelayPredictor, t: float) -> np.ndarray:
    return predictor._forces_at([h[0] for h in predictor.history], t)


@pytest.fixture
def predictor() -> DelayPredictor:
    return DelayPredictor(Dynamics(load_params("seed_corrected")), motor_time_constant=TAU)


def test_the_forces_at_any_time_are_every_command_before_it_through_the_lag(predictor) -> None:
    rng = np.random.default_rng(4)
    t, sent = 0.0, []
    for k in range(300):  # fewer than the 400 kept: the definition over the same commands
        t += 0.02 if k % 7 else 0.0  # some commands at the same time as the one before
        u = rng.uniform(10.0, 22.0, size=4)
        predictor.record(t, u)
        sent.append((t, predictor.history[-1][1]))
        for q in (t - 0.031, t - 0.02, t, t + 0.013):  # between, at and after send times
            np.testing.assert_allclose(_forces_at(predictor, q), _chain(sent, q), rtol=1e-13, atol=0)
    np.testing.assert_array_equal(_forces_at(predictor, -1.0), sent[0][1])  # before the first: settled on it


def test_the_forces_are_carried_past_the_commands_no_longer_kept(predictor) -> None:
    rng = np.random.default_rng(5)
    sent = []
    for k in range(1000):
        u = rng.uniform(10.0, 22.0, size=4)
        predictor.record(0.02 * k, u)
        sent.append((0.02 * k, predictor.history[-1][1]))
    assert len(predictor.history) == 400  # the oldest dropped, their lag carried on
    np.testing.assert_allclose(_forces_at(predictor, 0.02 * 999 + 0.01), _chain(sent, 0.02 * 999 + 0.01), rtol=1e-13)
