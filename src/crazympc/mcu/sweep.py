"""``crazympc mcu sweep``: the horizon/precision table of docs/mcu.md, built, run and written.

Each configuration is built and run into its own folder (float32 builds also get the cycle estimate of
:mod:`crazympc.mcu.cycles`); its ``mcu.json`` is copied to the data folder as ``<label>.json`` and one
row of ``table.csv`` is written from it (a build whose firmware does not fit the STM32F405's RAM is
counted on QEMU's mps2-an386, and its row says so).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import shutil
from pathlib import Path

from crazympc.mcu.build import build, read_record
from crazympc.mcu.cycles import cycles
from crazympc.mcu.options import McuOptions, Precision
from crazympc.mcu.run import run
from crazympc.records import prepare_out_dir, write_atomic
from crazympc.solvers.sqp_options import QpMethod

#: The table of docs/mcu.md: the Riccati QP in float32 at N = 5, 10, 15, 20 and float64 at N = 10
#: (h = 0.05 s, preset ``default``: soft state bounds), N = 10 float32 compiled with -O2 and -Os (the
#: flag's choice), and DAQP's condensed QP at N = 10 and 20 (the other QP solver).
SWEEP = (
    McuOptions(N=5),
    McuOptions(N=10),
    McuOptions(N=15),
    McuOptions(N=20),
    McuOptions(N=10, precision=Precision.FLOAT64),
    McuOptions(N=10, opt="-O2"),
    McuOptions(N=10, opt="-Os"),
    McuOptions(N=10, qp=QpMethod.DAQP),
    McuOptions(N=20, qp=QpMethod.DAQP),
)

COLUMNS = (
    "QP", "N", "h s", "precision", "flag", "instructions/step median", "instructions/step max", "feedback median",
    "QP iterations median", "cycles/step max (est.)", "ms at 168 MHz", "flash KB", "RAM KB", "RAM KB with stack",
    "max du krpm", "chained max du krpm", "failed steps", "100 Hz", "500 Hz", "64 KB",
)  # fmt: skip


def sweep(
    options: tuple[McuOptions, ...], out: Path, data: Path | None, steps: int = 100, progress=print
) -> list[dict]:
    """Build and run every configuration into ``out/<label>``; write ``table.csv`` (and copy the
    records) into ``data`` (default ``out``). Returns the table's rows."""
    out = prepare_out_dir(out)
    data = prepare_out_dir(data) if data is not None else out
    rows = []
    for opts in options:
        opts = dataclasses.replace(opts, steps=steps)
        folder = out / opts.label()
        build(opts, folder, progress=progress)
        record = run(folder, progress=progress)
        if opts.precision is Precision.FLOAT32:
            cycles(folder, progress=progress)
            record = read_record(folder)
        shutil.copyfile(folder / "mcu.json", data / f"{opts.label()}.json")
        rows.append(table_row(record))
        write_table(rows, data / "table.csv")
    return rows


def table_row(record: dict) -> dict:
    """One row of the table from an ``mcu.json`` record."""
    kb = lambda key: round(record[key] / 1024, 1)  # noqa: E731
    yes = lambda key: "yes" if record[key] else "no"  # noqa: E731
    return {
        "QP": record.get("qp", "daqp"),
        "N": record["N"],
        "h s": record["h"],
        "precision": record["precision"],
        "flag": record["compile"]["opt"],
        "instructions/step median": _k(record["instructions_per_step_median"]),
        "instructions/step max": _k(record["instructions_per_step_max"]),
        "feedback median": _k(record["feedback_instructions_median"]),
        "QP iterations median": record["qp_iterations_median"],
        "cycles/step max (est.)": _range(record.get("cycles_per_step_max"), 1e6, "{:.1f}-{:.1f} M"),
        "ms at 168 MHz": _range(record.get("ms_per_step_max_at_168MHz"), 1, "{:.1f}-{:.1f}"),
        "flash KB": kb("flash_bytes"),
        "RAM KB": kb("ram_bytes") if record["fits_stm32f405_ram"] else f"{kb('ram_bytes')} (> 192)",
        "RAM KB with stack": kb("ram_total_bytes"),
        "max du krpm": _g(record["max_abs_du_krpm"]),
        "chained max du krpm": _g(record["max_abs_du_chained_krpm"]),
        "failed steps": f"{record['failed_steps']} + {record['failed_steps_chained']}",
        "100 Hz": yes("fits_100Hz"),
        "500 Hz": yes("fits_500Hz"),
        "64 KB": yes("fits_ram_64KB"),
    }


def _range(v: list[float] | None, scale: float, fmt: str) -> str:
    return "-" if v is None else fmt.format(v[0] / scale, v[1] / scale)


def _k(v: float) -> str:
    return f"{v / 1e6:.2f} M"


def _g(v: float) -> str:
    return f"{v:.2g}"


def write_table(rows: list[dict], path: Path) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())
