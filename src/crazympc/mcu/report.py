"""``mcu.json``: what a build and its run measured, with the provenance, written atomically.

Instructions are QEMU's (``-icount shift=0``: the harness's TIM2 counts one per instruction); cycles on
the chip are estimated from them by ``crazympc mcu cycles`` (:mod:`crazympc.mcu.cycles`: the dynamic
instruction mix priced with the Cortex-M4's timing, a lower and an upper bound). The budgets are the
issue's: <= 1.0 M instructions per step at 100 Hz (168 MHz gives 1.68 M cycles per period, so a CPI
up to 1.68 fits), the same margin at 500 Hz (0.2 M), and 64 KB of RAM left to the controller.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from crazympc.mcu.harness import PHASES, HarnessRun
from crazympc.mcu.options import McuOptions
from crazympc.mcu.sequence import Sequence
from crazympc.records import jsonable, provenance, write_atomic

#: Instructions per step that fit a rate with the issue's margin.
BUDGET = {"100Hz": 1.0e6, "500Hz": 0.2e6}
#: The RAM the firmware leaves the controller (the issue's budget), bytes.
RAM_BUDGET = 64 * 1024


def host_comparison(host: HarnessRun, seq: Sequence) -> dict:
    """The host's float64 C step against the Python RTI step on the same states: from each step's
    recorded plan (one step), and chained (each carrying its own plan)."""
    u_python = seq.u_python[seq.first :]
    chained = np.abs(host.u - u_python).max(axis=1)
    return {
        "max_abs_du_vs_python_krpm": float(np.abs(host.u_planned - u_python).max()),
        "max_abs_du_vs_python_chained_krpm": float(chained.max()),
        "chained_du_vs_python_by_step_krpm": chained,
        "cold_start": {"status": host.cold["status"], "qp_iterations": host.cold["qp_iterations"]},
        "statuses": sorted({int(s) for s in host.status} | {int(s) for s in host.planned_status}),
        "qp_iterations_median": float(np.median(host.qp_iterations)),
        "step_ns_median": float(np.median(host.total)),
        "faults": _faults(host),
        "arena_bytes": host.arena_used,
        "qp_resolves": host.qp_resolves,
    }


def _faults(run: HarnessRun) -> dict:
    return {
        name: {"status": f.status, "source": f.source, "applied_expected": bool(np.array_equal(f.u, f.u_expected))}
        for name, f in run.faults.items()
    }


def mcu_summary(mcu: HarnessRun, host: HarnessRun, record: dict) -> dict:
    """The run's figures: instructions per step, the comparison with the host's float64 step, memory."""
    total = mcu.total
    med, mx = float(np.median(total)), float(np.max(total))
    both = (mcu.planned_status == 0) & (host.planned_status == 0)  # steps both solved
    both_chained = (mcu.status == 0) & (host.status == 0)
    ram_total = record["ram_bytes"] + mcu.stack_peak
    return {
        "instructions_per_step_median": med,
        "instructions_per_step_max": mx,
        "feedback_instructions_median": float(np.median(mcu.feedback)),
        "feedback_instructions_max": float(np.max(mcu.feedback)),
        "prepare_instructions_median": float(np.median(mcu.prepare)),
        "phases_instructions_median": {p: float(np.median(mcu.phases[:, i])) for i, p in enumerate(PHASES)},
        "qp_iterations_median": float(np.median(mcu.qp_iterations)),
        "qp_iterations_max": int(np.max(mcu.qp_iterations)),
        "statuses": sorted({int(s) for s in mcu.status} | {int(s) for s in mcu.planned_status}),
        "max_abs_du_krpm": float(np.max(np.abs(mcu.u_planned - host.u_planned)[both], initial=0.0)),
        "max_abs_du_chained_krpm": float(np.max(np.abs(mcu.u - host.u)[both_chained], initial=0.0)),
        "failed_steps": int(np.sum(mcu.planned_status != 0)),
        "failed_steps_chained": int(np.sum(mcu.status != 0)),
        "chained_du_by_step_krpm": np.abs(mcu.u - host.u).max(axis=1),
        "instruction_clock_check": {"counted": mcu.clock_check[0], "instructions": mcu.clock_check[1]},
        "cold_start": {
            "status": mcu.cold["status"],
            "qp_iterations": mcu.cold["qp_iterations"],
            "instructions": mcu.cold["clocks"],
            "max_abs_du_vs_host_krpm": float(np.max(np.abs(mcu.cold["u"] - host.cold["u"]))),
        },
        "faults": _faults(mcu),
        "stack_bytes_peak": mcu.stack_peak,
        "ram_total_bytes": ram_total,
        "qp_arena_bytes_used": mcu.arena_used,
        "allocations_after_init": mcu.late_allocations,
        "qp_resolves": mcu.qp_resolves,
        "fits_100Hz": mx <= BUDGET["100Hz"],
        "fits_500Hz": mx <= BUDGET["500Hz"],
        "fits_ram_64KB": ram_total <= RAM_BUDGET,
        "fits_stm32f405_ram": record.get("fits_stm32f405_ram", True),
    }


def write_report(out: Path, record: dict, options: McuOptions) -> Path:
    """Write ``record`` with the provenance as ``out/mcu.json`` (atomically)."""
    record = {**record, "provenance": {**provenance(), "options": options.label()}}
    path = Path(out) / "mcu.json"
    write_atomic(path, json.dumps(jsonable(record), indent=2) + "\n")
    return path
