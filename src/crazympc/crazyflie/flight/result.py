"""What a flight did: the counters kept while flying and the :class:`FlightResult` made of them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crazympc.crazyflie.supervisor import Phase, Supervisor, Transition


@dataclass(frozen=True)
class FlightResult:
    """What a flight did (also written as the log's summary record).

    Attributes:
        uri, method, task, log_path: What flew where, and its log.
        phase: Final phase (STOPPED unless the loop was cut short by an error).
        stop_reason: Why the motors stopped.
        transitions: Every phase change with its reason.
        reached: The task target (a path task: the path's start point) was within the tolerance at
            some point; ``time_to_reach``: s after the take-off started.
        held: The vehicle stayed within the tolerance (a path task: of the path's end point) for the
            full hold time.
        hold_max_deviation: Largest deviation during the completed hold, m.
        deviation_at_land: Deviation from the target when the landing began, m.
        landed: A landing ended near the ground (or after a full blind descent) with the motors cut.
        link_lost: The link was lost.
        cycles: Control periods flown; ``duration``: s from take-off to motors off.
        solves, failures, overruns: Solver calls, failed solves, solves that missed their deadline.
        solve_ms: (median, p95, max) solve wall time, ms.
        sources: Count of each input source.
        thrust_correction: Final online thrust correction; ``thrust_map``: the map used.
        final_position: Last measured position, m.
        path: A path task's reference (``circle``, ``figure8``, ``helix``); ``None``: a set-point task.
        tracked: A path task tracked its path for the full ``path_time`` (two periods).
        path_time: How long the path is tracked, s.
        tracking_from_s: The tracking error is taken over the path times from this on, s (one period
            unless ``task.settle_time`` says otherwise) up to ``path_time``.
        tracking_rmse_m, tracking_max_error_m: RMS and largest |p - p_ref| over that window, m, the
            measured position against the reference at the sample's time (``None`` without samples).
        tracking_samples: Cycles in that window.
        tracking_bound_m: A path task succeeds only with ``tracking_rmse_m`` at most this (the task
            tolerance ``task.tol``), m.
    """

    uri: str
    method: str
    task: str
    log_path: Path
    phase: Phase
    stop_reason: str | None
    transitions: tuple[Transition, ...]
    reached: bool
    time_to_reach: float | None
    held: bool
    hold_max_deviation: float | None
    deviation_at_land: float | None
    landed: bool
    link_lost: bool
    cycles: int
    duration: float
    solves: int
    failures: int
    overruns: int
    solve_ms: tuple[float | None, float | None, float | None]
    sources: dict[str, int]
    thrust_correction: float
    thrust_map: str
    final_position: tuple[float, ...] | None
    path: str | None = None
    tracked: bool = False
    path_time: float | None = None
    tracking_from_s: float | None = None
    tracking_rmse_m: float | None = None
    tracking_max_error_m: float | None = None
    tracking_samples: int = 0
    tracking_bound_m: float | None = None

    @property
    def tracked_within_bound(self) -> bool:
        """A path task: tracked for the full path time with an RMSE at most the bound (set-point: True)."""
        if self.path is None:
            return True
        rmse, bound = self.tracking_rmse_m, self.tracking_bound_m
        return self.tracked and rmse is not None and bound is not None and rmse <= bound

    @property
    def succeeded(self) -> bool:
        """Reached, held, landed, link intact; a path task also tracked its path within the bound."""
        return self.reached and self.held and self.landed and not self.link_lost and self.tracked_within_bound

    @property
    def exit_code(self) -> int:
        """0: succeeded (reached, held and landed; a path task also tracked both periods with the RMSE
        after the first within the bound); 1: stopped safely otherwise; 2: the link was lost."""
        if self.link_lost:
            return 2
        return 0 if self.succeeded else 1

    def summary(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "transitions"}
        d["transitions"] = [tr.to_dict() for tr in self.transitions]
        d["tracked_within_bound"] = self.tracked_within_bound
        d["succeeded"] = self.succeeded
        d["exit_code"] = self.exit_code
        return d


@dataclass(frozen=True)
class PathWindow:
    """What a path task flies and how its tracking is judged.

    Attributes:
        name: The path (``circle``, ``figure8``, ``helix``).
        path_time: How long the path is tracked, s (two periods).
        tracking_from: The error window starts at this path time, s, and ends at ``path_time``.
        bound: The largest tracking RMSE that counts as success, m.
    """

    name: str
    path_time: float
    tracking_from: float
    bound: float

    def counts(self, path_t: float) -> bool:
        """A sample at path time ``path_t`` s is in the error window."""
        return self.tracking_from - 1e-9 <= path_t <= self.path_time + 1e-9


@dataclass
class FlightStats:
    """The counters of a flight, kept by the loop.

    Attributes:
        cycles: Control periods logged.
        solve_times: Wall time of every collected solve, s.
        failures, overruns: Failed solves; solves that missed their period's deadline.
        sources: Count of each input source.
        hold_devs: Deviations during the current hold, m.
        deviation_at_land: Deviation from the target when the landing after a hold began, m.
        tracking_errors: A path task's |p - p_ref| in the tracking window, m.
    """

    cycles: int = 0
    solve_times: list[float] = field(default_factory=list)
    failures: int = 0
    overruns: int = 0
    sources: dict[str, int] = field(default_factory=dict)
    hold_devs: list[float] = field(default_factory=list)
    deviation_at_land: float | None = None
    tracking_errors: list[float] = field(default_factory=list)

    def tracking(self) -> tuple[float | None, float | None]:
        """(RMS, largest) of the tracking errors, m (``None`` without any)."""
        if not self.tracking_errors:
            return (None, None)
        e = np.asarray(self.tracking_errors)
        return (float(np.sqrt(np.mean(e**2))), float(np.max(e)))

    def solve_ms(self) -> tuple[float | None, float | None, float | None]:
        """(median, p95, max) solve wall time, ms (``None`` without solves)."""
        if not self.solve_times:
            return (None, None, None)
        ms = 1e3 * np.asarray(self.solve_times)
        return (float(np.median(ms)), float(np.percentile(ms, 95)), float(np.max(ms)))

    def result(
        self,
        sup: Supervisor,
        identity: tuple[str, str, str, Path],
        t_takeoff: float | None,
        t_end: float,
        thrust: tuple[float, str],
        final_position: np.ndarray | None,
        path: PathWindow | None = None,
    ) -> FlightResult:
        """The result of a flight supervised by ``sup``.

        Args:
            sup: The flight's supervisor (phases, transitions, reached, held, landed).
            identity: (uri, method, task, log path).
            t_takeoff: Take-off time (``None``: never took off), s; ``t_end``: now, s.
            thrust: (final thrust correction, the thrust map's description).
            final_position: The last measured position, m.
            path: A path task's window (``None``: a set-point task).
        """
        trs = tuple(sup.transitions)
        reach = None if sup.reached_at is None or t_takeoff is None else sup.reached_at - t_takeoff
        uri, method, task, log_path = identity
        return FlightResult(
            uri=uri,
            method=method,
            task=task,
            log_path=log_path,
            phase=sup.phase,
            stop_reason=sup.stop_reason,
            transitions=trs,
            reached=sup.reached_at is not None,
            time_to_reach=reach,
            held=sup.held,
            hold_max_deviation=float(max(self.hold_devs)) if sup.held and self.hold_devs else None,
            deviation_at_land=self.deviation_at_land,
            landed=sup.landed,
            link_lost=any(tr.reason.startswith("link lost") for tr in trs),
            cycles=self.cycles,
            duration=0.0 if t_takeoff is None else t_end - t_takeoff,
            solves=len(self.solve_times),
            failures=self.failures,
            overruns=self.overruns,
            solve_ms=self.solve_ms(),
            sources=dict(self.sources),
            thrust_correction=thrust[0],
            thrust_map=thrust[1],
            final_position=None if final_position is None else tuple(float(v) for v in final_position),
            **self._path_fields(sup, path),
        )

    def _path_fields(self, sup: Supervisor, path: PathWindow | None) -> dict[str, Any]:
        if path is None:
            return {}
        rmse, worst = self.tracking()
        return {
            "path": path.name,
            "tracked": sup.tracked,
            "path_time": path.path_time,
            "tracking_from_s": path.tracking_from,
            "tracking_rmse_m": rmse,
            "tracking_max_error_m": worst,
            "tracking_samples": len(self.tracking_errors),
            "tracking_bound_m": path.bound,
        }
