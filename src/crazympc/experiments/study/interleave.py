"""Interleaved speed-ups: the report's method and every backend timed at the same states, in turn.

One :class:`~crazympc.experiments.study.plan.SpeedupUnit` flies the set-point task with the reference
(the report's method) against the plant; at every step each other backend solves the same measured
state right after it, warm-started from its own previous solve (its input is not applied). The order
is reversed every other step (A B C, C B A, ...), so no backend always runs straight after another.
A ratio is taken within one run, where a change of the machine's load moves both of its terms; the
unit repeats the run from rest, and the report gives the spread of the ratios over those repeats.

Beside the wall time each step's CPU time (``time.process_time`` around the controller's step, every
thread of the process) is kept: time spent waiting for a core while other processes run counts in the
first and not in the second.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from crazympc import runner
from crazympc.controller import ControlStep
from crazympc.experiments.study.plan import SpeedupUnit
from crazympc.solvers.hpipm_lib import build_label

Build = Callable[[Any, str], tuple[Any, Any]]


class InterleavedControllers:
    """Wraps the reference controller: every step, the reference and each other controller solve at
    the measured state, one after the other; the reference's step is the one applied.

    Attributes:
        wall_ms: Per controller, the wall time of each step (the controller's own latency plus the
            real-time iteration's preparation), ms.
        cpu_ms: Per controller, the CPU time of the process during each step, ms.
        ok: Per controller, whether each step's solve succeeded.
    """

    def __init__(self, reference: str, controllers: dict[str, Any]):
        self.reference = reference
        self.controllers = controllers
        self.inner = controllers[reference]
        self.nlp = self.inner.nlp
        self.wall_ms: dict[str, list[float]] = {name: [] for name in controllers}
        self.cpu_ms: dict[str, list[float]] = {name: [] for name in controllers}
        self.ok: dict[str, list[bool]] = {name: [] for name in controllers}
        self._k = 0

    @property
    def h(self) -> float:
        return self.nlp.h

    def reset(self) -> None:
        for ctrl in self.controllers.values():
            ctrl.reset()
        for log in (self.wall_ms, self.cpu_ms, self.ok):
            for name in log:
                log[name] = []
        self._k = 0

    def step(self, x: np.ndarray, x_ref: np.ndarray) -> ControlStep:
        names = list(self.controllers)
        if self._k % 2:
            names.reverse()
        self._k += 1
        applied: ControlStep | None = None
        for name in names:
            c0 = time.process_time()
            st = self.controllers[name].step(x, x_ref)
            self.cpu_ms[name].append(1e3 * (time.process_time() - c0))
            self.wall_ms[name].append(1e3 * (st.t_wall + st.t_prepare))
            self.ok[name].append(bool(st.success))
            if name == self.reference:
                applied = st
        assert applied is not None
        return applied


def run_speedup(unit: SpeedupUnit, cache_dir, build: Build) -> dict[str, Any]:
    """Build the reference and every backend of ``unit`` (``build(cfg, backend) -> (nlp, controller)``),
    then fly ``unit.repeats`` interleaved runs; per run and controller, the step times (wall, CPU) and
    successes. The first (cold) step of every run is recorded but left out of the ratios."""
    names = (unit.reference, *unit.backends)
    controllers, hashes, build_s, hpipm = {}, {}, {}, {}
    nlp = cfg = None
    for name in names:
        c = unit.backend_config(name, cache_dir)
        t0 = time.perf_counter()
        n, ctrl = build(c, name)
        build_s[name] = time.perf_counter() - t0
        controllers[name], hashes[name], hpipm[name] = ctrl, c.digest(), build_label(ctrl)
        if name == unit.reference:
            nlp, cfg = n, c
    assert nlp is not None and cfg is not None
    both = InterleavedControllers(unit.reference, controllers)
    runs = []
    for _ in range(unit.repeats):
        both.reset()
        plant = runner.build_loop_plant(cfg, nlp.ocp)
        loop = runner.run_task(cfg, both, plant, (nlp.ocp.x_min, nlp.ocp.x_max))
        runs.append(
            {
                "steps": loop.steps,
                "wall_ms": {k: list(v) for k, v in both.wall_ms.items()},
                "cpu_ms": {k: list(v) for k, v in both.cpu_ms.items()},
                "ok": {k: list(v) for k, v in both.ok.items()},
            }
        )
    return {
        "reference": unit.reference,
        "grid": f"N={nlp.N} h={nlp.h:g}",
        "config_hashes": hashes,
        "build_s": build_s,
        "hpipm_builds": hpipm,
        "runs": runs,
    }
