"""``crazympc robustness --grid``: the shipped controller on a grid of vehicles it does not know.

Every vehicle of the grid differs from the controller's model in the ways a real Crazyflie does
(:data:`MOTOR_TAUS` x :data:`THRUST_SCALES` x :data:`MASS_SCALES` x :data:`INERTIA_SCALES`, plant /
model), and is flown the way ``crazympc fly`` flies one: through the emulated firmware's setpoint path
(``plant.command_path = setpoints``: the plan becomes roll / pitch / yaw-rate / thrust setpoints that
the firmware's PID cascade turns into motor commands) at the flight loop's 50 Hz on the plans' h =
0.05 s (``task.control_period``), with the typical linear drag and a 10 ms actuation latency, from rest
at the origin to the set-point (-0.5, 0.5, 0.5) m, for :data:`RUN_S` s.

A vehicle is **held** when, over the last :data:`LAST_S` s of the run, the mean height offset is below
:data:`HEIGHT_OFFSET_M` in magnitude, the RMS body rate below :data:`BODY_RATE_RMS`, the set-point was
reached (0.05 m), the vehicle never left the box by more than the abort margin, and no solve failed
to be replaced by a valid input (failed solves are counted, never applied).

A controller is a configuration: the preset as shipped (``default-dms``, ``default-dc``) or that
preset with extra options. A vehicle that no controller can hold is reported with the reason the data
give (:func:`thrust_to_weight`: below 1 the rotors cannot carry the vehicle).
"""

from __future__ import annotations

import itertools
import math
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from crazympc import runner
from crazympc.config import RunConfig, load_config
from crazympc.dynamics import STATE
from crazympc.errors import ConfigError
from crazympc.experiments.reporting import csv_text, read_csv
from crazympc.experiments.robustness.identified import identify_vehicle
from crazympc.experiments.robustness.trials import cached_controller
from crazympc.params import load_params
from crazympc.records import jsonable, write_atomic
from crazympc.setpoint import THRUST_COMMAND_MAX, ThrustMap
from crazympc.sim.realism import CRAZYFLIE_LINEAR_DRAG as TYPICAL_DRAG

#: The grid of issue 15's criterion (plant / model). The motor lag starts at 5 ms, not 0: the
#: setpoint path needs a motor model (``plant.motor_tau > 0``, docs/simulation.md).
MOTOR_TAUS = (0.005, 0.05, 0.1, 0.15)  # s
THRUST_SCALES = (0.75, 1.0, 1.25)
MASS_SCALES = (0.85, 1.0, 1.15)
INERTIA_SCALES = (0.7, 1.0, 1.3)
#: The run and the criterion.
RUN_S = 5.0
LAST_S = 1.0
HEIGHT_OFFSET_M = 0.01
BODY_RATE_RMS = 0.05  # rad/s
#: The flight loop's period on h = 0.05 s (50 Hz, ``fly``'s default rate), the link's latency.
CONTROL_PERIOD = 0.02  # s
LATENCY = 0.01  # s


@dataclass(frozen=True)
class GridController:
    """A configuration flown on every vehicle of the grid."""

    name: str
    method: str
    preset: str = "default"
    overrides: tuple[str, ...] = ()
    #: Calibrate and identify each vehicle first and fly it with its profile
    #: (:mod:`crazympc.experiments.robustness.identified`).
    identified: bool = False

    def config(self, plant: tuple[str, ...] = ()) -> RunConfig:
        task = (f"task.max_time={RUN_S}", "task.stop_at_tolerance=false", f"task.control_period={CONTROL_PERIOD}")
        return load_config(self.method, "setpoint", self.preset, overrides=[*self.overrides, *task, *plant])


GRID_CONTROLLERS: dict[str, GridController] = {
    c.name: c
    for c in (
        GridController("default-dms", "dms"),
        GridController("default-dc", "dc"),
        GridController("identified-dms", "dms", identified=True),
        GridController("identified-dc", "dc", identified=True),
    )
}
#: What ``crazympc robustness --grid`` flies without ``-c``: the preset as shipped.
DEFAULT_GRID_CONTROLLERS = ("default-dms", "default-dc")


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the grid: plant / model ratios and the motors' time constant (s)."""

    motor_tau: float
    thrust_scale: float
    mass_scale: float
    inertia_scale: float

    @property
    def label(self) -> str:
        return (
            f"tau {self.motor_tau:g} s, thrust x{self.thrust_scale:g}, mass x{self.mass_scale:g}, "
            f"inertia x{self.inertia_scale:g}"
        )

    def plant_overrides(self) -> tuple[str, ...]:
        d = ", ".join(f"{v!r}" for v in TYPICAL_DRAG)
        return (
            f"plant.motor_tau={self.motor_tau!r}",
            f"plant.thrust_scale={self.thrust_scale!r}",
            f"plant.mass_scale={self.mass_scale!r}",
            f"plant.inertia_scale={self.inertia_scale!r}",
            f"plant.latency={LATENCY!r}",
            f"plant.drag=[{d}]",
            "plant.command_path='setpoints'",
            "plant.dt=0.001",
        )


def vehicles() -> list[Vehicle]:
    """Every vehicle of the grid, in a fixed order."""
    return [Vehicle(*v) for v in itertools.product(MOTOR_TAUS, THRUST_SCALES, MASS_SCALES, INERTIA_SCALES)]


def thrust_to_weight(vehicle: Vehicle, cfg: RunConfig) -> float:
    """The largest total thrust the firmware can command of the vehicle over its weight (below 1 it
    cannot hover): the emulated firmware's thrust map at its clamp (:attr:`ThrustMap.max_force`, the
    map of the setpoint path) or the rotors' own limit 4 Ct Omega_max^2 if lower, times the thrust
    scale, over the model's weight times the mass scale."""
    p = load_params(cfg.plant.set or cfg.params.set)
    rotors = 4.0 * p.thrust_coefficient * p.max_motor_speed**2
    thrust = min(ThrustMap().max_force, rotors) * vehicle.thrust_scale
    return float(thrust / (p.mass * p.gravity * vehicle.mass_scale))


@dataclass(frozen=True)
class GridTrial:
    """One controller on one vehicle."""

    index: int
    controller: str
    vehicle: Vehicle

    @property
    def id(self) -> str:
        return f"{self.controller}@{self.index}"


def grid_trials(controllers: list[str]) -> list[GridTrial]:
    """Every vehicle for every controller.

    Raises:
        ConfigError: an unknown controller.
    """
    unknown = sorted(set(controllers) - set(GRID_CONTROLLERS))
    if unknown:
        raise ConfigError(f"unknown grid controller(s) {unknown}; allowed: {sorted(GRID_CONTROLLERS)}")
    return [GridTrial(i, c, v) for c in controllers for i, v in enumerate(vehicles())]


def last_second(loop) -> dict[str, Any]:
    """The criterion's measures over the last :data:`LAST_S` s of a closed-loop run, and the time the
    thrust setpoint spent at the firmware's clamp (60000) over the whole run (where the vehicle had
    no thrust left to control with)."""
    t, x, ref = np.asarray(loop.t), np.asarray(loop.x), np.asarray(loop.p_ref)
    last = t >= t[-1] - LAST_S - 1e-9
    w = x[last][:, STATE.w]
    dev = np.asarray(loop.deviation)[last]
    clamped = sum(s.thrust >= THRUST_COMMAND_MAX for s in loop.setpoints)
    return {
        "height_offset_m": float(np.mean(x[last, 2] - ref[last, 2])),
        "body_rate_rms": float(np.sqrt(np.mean(np.sum(w**2, axis=1)))),
        "max_error_m": float(dev.max()),
        "run_s": float(t[-1]),
        "thrust_clamped_s": float(clamped * loop.h),
    }


def run_grid_trial(trial: GridTrial) -> dict[str, Any]:
    """Fly one trial; its record (never raises: an exception is a failed trial with its reason)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"id": trial.id, "spec": jsonable(asdict(trial)), "error": None}
    try:
        spec = GRID_CONTROLLERS[trial.controller]
        cfg = spec.config(trial.vehicle.plant_overrides())
        thrust_map = None
        if spec.identified:
            ident = identify_vehicle(cfg)
            out["identified"], thrust_map = ident.record, ident.thrust_map
        ctrl, box = cached_controller(spec.name, cfg)
        loop = runner.run_task(cfg, ctrl, runner.build_plant(cfg), box, thrust_map=thrust_map)
        m = last_second(loop)
        left = loop.stopped.startswith("left the box")
        reached = loop.steps_to_converge is not None
        checks = {
            "reached": reached,
            "in_box": not left and m["run_s"] >= RUN_S - 1e-9,
            "height_offset": abs(m["height_offset_m"]) < HEIGHT_OFFSET_M,
            "body_rate": m["body_rate_rms"] < BODY_RATE_RMS,
            "finite": bool(np.isfinite(np.asarray(loop.x)).all()),
        }
        out.update(m)
        out.update(
            {
                "held": all(checks.values()),
                "failed_checks": [k for k, ok in checks.items() if not ok],
                "time_to_reach_s": None if not reached else loop.steps_to_converge * loop.h,
                "thrust_to_weight": thrust_to_weight(trial.vehicle, cfg),
                "failures": loop.failures,
                "stopped": loop.stopped,
            }
        )
    except Exception as exc:  # a trial that raises is a failed trial, with its reason
        out.update(
            {
                "held": False,
                "failed_checks": ["error"],
                "error": f"{type(exc).__name__}: {exc}"[:500],
                "trace": traceback.format_exc()[-2000:],
            }
        )
    out["elapsed_s"] = time.perf_counter() - t0
    return out


#: Columns of a grid sweep's ``grid.csv``: one row per trial.
GRID_COLUMNS = (
    "controller",
    "motor_tau",
    "thrust_scale",
    "mass_scale",
    "inertia_scale",
    "thrust_to_weight",
    "thrust_clamped_s",
    "held",
    "failed_checks",
    "height_offset_mm",
    "body_rate_rms",
    "max_error_mm",
    "time_to_reach_s",
    "failures",
    "error",
    "calibrated",
    "thrust_scale_error_pct",
    "motor_lag_error_ms",
    "inertia_scale_error_pct",
)


def _mm(metres: float | None) -> float | None:
    return None if metres is None else 1e3 * metres


def identification_errors(trial: dict[str, Any]) -> dict[str, Any]:
    """An identified trial's calibration outcome and estimate errors against the vehicle's truth
    (thrust and inertia scale in %, the motor lag in ms; empty for a trial flown without a profile)."""
    ident = trial.get("identified")
    if not ident:
        return dict.fromkeys(("calibrated", *(key for key, _ in _ERRORS.values())))
    out: dict[str, Any] = {"calibrated": ident.get("error") is None}
    for name, (key, relative) in _ERRORS.items():
        est, truth = ident.get(name), ident["truth"][name]
        err = None if est is None else est["value"] - truth
        out[key] = None if err is None else (100.0 * err / truth if relative else 1e3 * err)
    return out


#: Each compared estimate's error column, relative (%) or absolute (ms).
_ERRORS = {
    "thrust_scale": ("thrust_scale_error_pct", True),
    "motor_time_constant": ("motor_lag_error_ms", False),
    "inertia_scale": ("inertia_scale_error_pct", True),
}


def grid_rows(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per trial, in the grid's order."""
    rows = []
    for t in sorted(trials, key=lambda r: (r["spec"]["controller"], r["spec"]["index"])):
        v = t["spec"]["vehicle"]
        rows.append(
            {
                "controller": t["spec"]["controller"],
                **{k: v[k] for k in ("motor_tau", "thrust_scale", "mass_scale", "inertia_scale")},
                "thrust_to_weight": t.get("thrust_to_weight"),
                "thrust_clamped_s": t.get("thrust_clamped_s"),
                "held": bool(t.get("held")),
                "failed_checks": " ".join(t.get("failed_checks") or []),
                "height_offset_mm": _mm(t.get("height_offset_m")),
                "body_rate_rms": t.get("body_rate_rms"),
                "max_error_mm": _mm(t.get("max_error_m")),
                "time_to_reach_s": t.get("time_to_reach_s"),
                "failures": t.get("failures"),
                "error": t.get("error") or (t.get("identified") or {}).get("error") or "",
                **identification_errors(t),
            }
        )
    return rows


def _worst(key: str, group: list[dict[str, Any]]) -> float | None:
    """The largest |value| of ``key`` over ``group`` (None when none has one)."""
    vals = [abs(t[key]) for t in group if t.get(key) is not None and math.isfinite(t[key])]
    return max(vals) if vals else None


def grid_summary(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per controller: vehicles held, and the worst last-second |height offset| and body-rate RMS over
    the vehicles that can hover (thrust-to-weight >= 1, flown the whole run) and over those held."""
    out = []
    for name in [n for n in GRID_CONTROLLERS if any(t["spec"]["controller"] == n for t in trials)]:
        ts = [t for t in trials if t["spec"]["controller"] == name]
        can = [t for t in ts if (t.get("thrust_to_weight") or 0.0) >= 1.0]
        flown = [t for t in can if not t.get("error") and t.get("run_s", 0.0) >= RUN_S - 1e-9]
        held = [t for t in ts if t.get("held")]
        errs = [identification_errors(t) for t in ts if t.get("identified")]
        calibrated = [e for e in errs if e["calibrated"]]

        out.append(
            {
                "controller": name,
                "vehicles": len(ts),
                "can_hover": len(can),
                "held": sum(bool(t.get("held")) for t in ts),
                "held_of_can_hover": sum(bool(t.get("held")) for t in can),
                "worst_height_offset_mm": _mm(_worst("height_offset_m", flown)),
                "worst_body_rate_rms": _worst("body_rate_rms", flown),
                "held_worst_height_offset_mm": _mm(_worst("height_offset_m", held)),
                "held_worst_body_rate_rms": _worst("body_rate_rms", held),
                "left_box": sum("in_box" in (t.get("failed_checks") or []) for t in ts),
                "errors": sum(bool(t.get("error")) for t in ts),
                "failed_solves": int(sum(t.get("failures") or 0 for t in ts)),
                "calibrated": len(calibrated) if errs else None,
                "worst_thrust_scale_error_pct": _worst("thrust_scale_error_pct", calibrated),
                "worst_motor_lag_error_ms": _worst("motor_lag_error_ms", calibrated),
                "worst_inertia_scale_error_pct": _worst("inertia_scale_error_pct", calibrated),
            }
        )
    return out


GRID_SUMMARY_COLUMNS = (
    "controller",
    "vehicles",
    "can_hover",
    "held",
    "held_of_can_hover",
    "worst_height_offset_mm",
    "worst_body_rate_rms",
    "held_worst_height_offset_mm",
    "held_worst_body_rate_rms",
    "left_box",
    "errors",
    "failed_solves",
    "calibrated",
    "worst_thrust_scale_error_pct",
    "worst_motor_lag_error_ms",
    "worst_inertia_scale_error_pct",
)
GRID_FIGURE = "grid_criteria.png"
#: Columns of ``grid_not_held.csv`` (and the report's list): the vehicles a controller did not hold.
NOT_HELD_COLUMNS = tuple(
    c
    for c in GRID_COLUMNS[: GRID_COLUMNS.index("calibrated") + 1]
    if c not in ("held", "max_error_mm", "time_to_reach_s", "failures", "error")
)


def _figure(trials: list[dict[str, Any]], path: Path) -> Path | None:
    """Per controller, every vehicle's last-second |height offset| against its body-rate RMS, coloured
    by motor lag, the criterion's box drawn: a point inside the lower left box is held."""
    names = [n for n in GRID_CONTROLLERS if any(t["spec"]["controller"] == n for t in trials)]
    if not names:
        return None
    fig, axes = plt.subplots(1, len(names), figsize=(5.8 * len(names), 4.4), squeeze=False)
    fig.subplots_adjust(wspace=0.32)
    cmap = plt.get_cmap("viridis")
    for ax, name in zip(axes[0], names, strict=True):
        for t in trials:
            if t["spec"]["controller"] != name or t.get("height_offset_m") is None:
                continue
            tau = t["spec"]["vehicle"]["motor_tau"]
            off, rate = max(abs(t["height_offset_m"]), 1e-6), max(t["body_rate_rms"], 1e-5)
            marker = "o" if (t.get("thrust_to_weight") or 0) >= 1.0 else "x"
            ax.scatter(off * 1e3, rate, color=cmap(tau / max(MOTOR_TAUS)), marker=marker, s=22, alpha=0.8)
        ax.axvline(HEIGHT_OFFSET_M * 1e3, color="k", lw=0.8, ls="--")
        ax.axhline(BODY_RATE_RMS, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("|height offset|, last second, mm")
        ax.set_ylabel("body-rate RMS, last second, rad/s")
        ax.set_title(f"{name}: held inside the dashed box")
        ax.grid(True, which="both", alpha=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, max(MOTOR_TAUS)))
    fig.colorbar(sm, ax=axes[0].tolist(), label="motor time constant, s")
    fig.suptitle("Vehicles the controller does not know (o: can hover, x: thrust-to-weight < 1)")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_grid_report(out: Path, trials: list[dict[str, Any]]) -> dict[str, Path]:
    """``grid.csv`` (every trial), ``grid_summary.csv``, the figure and ``grid.md`` in ``out``."""
    rows = grid_rows(trials)
    write_atomic(out / "grid.csv", csv_text(GRID_COLUMNS, rows))
    write_atomic(out / "grid_summary.csv", csv_text(GRID_SUMMARY_COLUMNS, grid_summary(trials)))
    fig = _figure(trials, out / GRID_FIGURE)
    summary = read_csv(out / "grid_summary.csv")
    missed = [r for r in read_csv(out / "grid.csv") if r["held"] != "true"]
    write_atomic(out / "grid_not_held.csv", csv_text(NOT_HELD_COLUMNS, missed))
    md = ["# crazympc robustness --grid", "", f"{len(trials)} trials; held: {HELD_RULE}", ""]
    md += ["| " + " | ".join(GRID_SUMMARY_COLUMNS) + " |", "|" + "---|" * len(GRID_SUMMARY_COLUMNS)]
    md += ["| " + " | ".join(r[c] for c in GRID_SUMMARY_COLUMNS) + " |" for r in summary]
    if missed:
        cols = NOT_HELD_COLUMNS
        md += ["", "Not held:", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        md += ["| " + " | ".join(r[c] for c in cols) + " |" for r in missed]
    if fig is not None:
        md += ["", f"![grid]({fig.name})"]
    write_atomic(out / "grid.md", "\n".join(md) + "\n")
    paths = {"csv": out / "grid.csv", "summary": out / "grid_summary.csv", "md": out / "grid.md"}
    paths["not_held"] = out / "grid_not_held.csv"
    if fig is not None:
        paths["figure"] = fig
    return paths


HELD_RULE = (
    f"over the last {LAST_S:g} s of a {RUN_S:g} s run, |height offset| < {HEIGHT_OFFSET_M * 1e3:g} mm and "
    f"body-rate RMS < {BODY_RATE_RMS:g} rad/s, the set-point reached, the box never left"
)
