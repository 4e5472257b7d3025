"""Shared fixtures: parameter sets, dynamics and the seed's OCP."""

from __future__ import annotations

import os

import numpy as np
import pytest

from crazympc.config import Q_SEED_DMS
from crazympc.dynamics import Dynamics
from crazympc.ocp import Ocp, SoftConstraints
from crazympc.params import load_params

FLIGHT_SETS = ["seed_corrected", "foerster2015", "thrust_stand"]


@pytest.fixture(scope="session")
def seed_dynamics() -> Dynamics:
    return Dynamics(load_params("seed_corrected"))


def seed_box() -> tuple[np.ndarray, np.ndarray]:
    """The seed's state box (docs/model.md): |p_xy| <= 1, 0 <= pz <= 1, |v| <= 3, |w| <= 0.5."""
    inf = np.inf
    x_min = np.r_[-1.0, -1.0, 0.0, [-inf] * 4, [-3.0] * 3, [-0.5] * 3]
    x_max = np.r_[1.0, 1.0, 1.0, [inf] * 4, [3.0] * 3, [0.5] * 3]
    return x_min, x_max


def seed_ocp(dynamics: Dynamics, soft: bool = False, **kw) -> Ocp:
    Q = np.asarray(Q_SEED_DMS)
    x_min, x_max = seed_box()
    args = dict(
        dynamics=dynamics,
        Q=Q,
        R=np.full(4, 1e-2),
        QN=50 * Q,
        x_min=x_min,
        x_max=x_max,
        u_min=dynamics.u_min,
        u_max=dynamics.u_max,
        soft=SoftConstraints() if soft else None,
    )
    args.update(kw)
    return Ocp(**args)


def tiny_study_plan(N_grid: tuple[int, ...] = (5, 10)):
    """The smallest study worth running: IPOPT on the fair hover task, h = 0.05 s, one repeat."""
    from crazympc.experiments.study import StudyPlan

    return StudyPlan(
        quick=True,
        N_grid=N_grid,
        h_for_N=(0.05,),
        h_grid=(),
        repeats=1,
        backends=("ipopt",),
        presets=("fair",),
        tasks=("hover",),
        authors_backends=(),
    )


_KINDS = {"unit": "unit", "integration": "integration", "realtime": "realtime"}


def pytest_configure(config):
    """Unless only the real-time flights run: build generated code at -O0. The suite builds every
    configuration from a cold cache (CI); gcc builds it faster at -O0, the numbers bit for bit the
    same as at -O2 (test_generated_code_gives_the_same_numbers_at_o0_and_o2). The real-time flights
    keep the default flags (crazympc.solvers.codegen.default_flags): their solves must fit the
    flight's period."""
    if (config.getoption("markexpr") or "").strip() != "realtime":
        os.environ.setdefault("CRAZYMPC_CFLAGS", "-O0")


def pytest_collection_modifyitems(config, items):
    """Mark every test by its folder: ``tests/unit`` (pure functions, no solver runs), ``tests/integration``
    (solves, closed loops, the study), ``tests/realtime`` (flights of the virtual Crazyflie in real time,
    run in their own CI step: ``-m realtime``)."""
    for item in items:
        for part in item.path.parts:
            if part in _KINDS:
                item.add_marker(getattr(pytest.mark, _KINDS[part]))
    _longest_first(items)


#: Modules whose tests take the longest (the quick study runs minutes): collected first, so that on
#: several workers (pytest-xdist) they start at once and the short tests fill the other cores.
_LONGEST_FIRST = (
    "test_study.py",
    "test_mcu.py",
    "test_robustness.py",
    "test_vehicle_grid.py",
    "test_authors.py",
    "test_sqp.py",
)


def _longest_first(items) -> None:
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: modules stay contiguous
