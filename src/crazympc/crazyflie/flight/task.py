"""What of a run configuration a flight can fly: the checks before take-off and a path task's window.

The flight path flies the configuration's controller (``[params]``, ``[ocp]``, ``[transcription]``,
``[solver]``) and its task's target or path (``task.path`` and the ``path_*`` keys, ``task.tol``,
``task.settle_time``, the start height). It cannot fly, and refuses with a one-line error before
anything is built or connected:

* ``prediction.delay``: the estimator's fixed delay step would predict a second time what the flight's
  own delay compensation (``flight.delay_compensation``: the measured state carried over its age and
  the measured loop latency) predicts already; ``prediction.motor_tau`` and ``prediction.offset_free``
  fly (:mod:`.planning`: the augmented plan's first 13 states and its motor commands become the
  setpoint, the estimator is stepped at the flight's rate);
* ``task.start_rpy_deg`` other than level (``hover-perturbed``): a flight starts on the ground, level;
* ``task.hold_time`` > 0: the flight's hold is ``flight.supervisor.hold_time`` (``--hold``).

The other ``[task]`` keys (``max_time``, ``stop_at_tolerance``, ``stop_rule``, ``stop_count``,
``abort_outside``, the start's x and y) and ``[plant]`` describe the simulated closed loop and are
not read by a flight: its vehicle is the real (or virtual) one, its end the supervisor's.
"""

from __future__ import annotations

import dataclasses

from crazympc.config import RunConfig
from crazympc.crazyflie.flight.result import PathWindow
from crazympc.errors import ConfigError
from crazympc.ocp import Ocp
from crazympc.references import PathKind
from crazympc.runner import check_reference

#: A path task tracks its path for this many periods.
PATH_PERIODS = 2


def check_flyable(cfg: RunConfig) -> None:
    """Refuse what the flight path cannot fly (see the module docstring).

    Raises:
        ConfigError: naming the key, its value and what to do instead.
    """
    pr, t = cfg.prediction, cfg.task
    if pr.delay > 0:
        raise ConfigError(
            f"prediction.delay = {pr.delay!r}: the flight path cannot fly it (a flight compensates its delay "
            "with flight.delay_compensation; predicting it twice would double it): remove it for fly"
        )
    if any(abs(v) > 0 for v in t.start_rpy_deg):
        raise ConfigError(
            f"task.start_rpy_deg = {list(t.start_rpy_deg)} deg (task {cfg.task_name!r}): a flight starts "
            "level on the ground and cannot start tilted or turned; fly --task hover instead"
        )
    if t.hold_time > 0:
        raise ConfigError(
            f"task.hold_time = {t.hold_time:g} s is the simulation's hold: a flight holds for "
            "flight.supervisor.hold_time (fly --hold)"
        )


def path_window(cfg: RunConfig) -> PathWindow | None:
    """A path task's tracking: two periods, the error taken from ``task.tracking_from()`` (one period
    unless ``task.settle_time`` says otherwise), judged against ``task.tol``; ``None`` for a set-point task.

    Raises:
        ConfigError: the error window would be empty.
    """
    t = cfg.task
    if t.path is PathKind.SETPOINT:
        return None
    path_time = PATH_PERIODS * t.path_period
    start = t.path_period if t.settle_time is None else t.settle_time  # task.tracking_from()
    if not start < path_time:
        raise ConfigError(
            f"task.settle_time = {start:g} s: a flight tracks the path for {PATH_PERIODS} periods "
            f"({path_time:g} s); the tracking error is taken after task.settle_time, so it must be below that"
        )
    return PathWindow(t.path.value, path_time, float(start), float(t.tol))


def check_path(cfg: RunConfig, ocp: Ocp, window: PathWindow) -> None:
    """The path within the flight's OCP (its input bound lowered to the thrust map) over the flight's
    tracking time plus the horizon.

    Raises:
        ConfigError: naming the path's keys and the bound it breaks.
    """
    check_reference(dataclasses.replace(cfg, task=dataclasses.replace(cfg.task, max_time=window.path_time)), ocp)
