"""``crazympc mcu build | run | cycles | sweep``: the RTI step on the Crazyflie's microcontroller (docs/mcu.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from crazympc.cli.app import PRESET_HELP, SetOpt, _fail, app, console
from crazympc.config import Preset
from crazympc.errors import CrazyMpcError

mcu_app = typer.Typer(
    no_args_is_help=True,
    rich_markup_mode=None,
    help="The RTI step as C for the STM32F405 (Cortex-M4F), run under QEMU and compared with the host.",
)
app.add_typer(mcu_app, name="mcu")

McuOut = Annotated[Path, typer.Option("--out", "-o", help="The build folder (sources, firmware.elf, mcu.json).")]

#: The lines of ``mcu.json`` the commands print, with their labels.
SHOWN = (
    ("precision", "precision"),
    ("N", "N"),
    ("h", "h s"),
    ("flash_bytes", "flash bytes"),
    ("ram_bytes", "RAM bytes (data + bss)"),
    ("ram_total_bytes", "RAM bytes with the stack peak"),
    ("steps", "steps"),
    ("instructions_per_step_median", "instructions/step median"),
    ("instructions_per_step_max", "instructions/step max"),
    ("feedback_instructions_median", "feedback instructions median"),
    ("qp_iterations_median", "QP iterations median"),
    ("max_abs_du_krpm", "max |du| vs host float64, krpm"),
    ("max_abs_du_chained_krpm", "  chained (own plans), krpm"),
    ("allocations_after_init", "allocations after init"),
)


def _show(record: dict, path: Path) -> None:
    table = Table(title=f"crazympc mcu: {record.get('nlp', '')}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    host = record.get("host_float64", {})
    rows = [(label, record.get(key)) for key, label in SHOWN]
    rows.append(("host float64 vs Python rti, krpm", host.get("max_abs_du_vs_python_krpm")))
    for label, value in rows:
        if value is not None:
            table.add_row(label, f"{value:.3g}" if isinstance(value, float) else str(value))
    console.print(table)
    console.print(f"written: {path}", highlight=False)


def _say(message: str) -> None:
    console.print(message, highlight=False)


def _or_fail(step, *args, **kwargs):
    """``step(*args, progress=..., **kwargs)`` with its progress printed; a project error is one line, exit 2."""
    try:
        return step(*args, progress=_say, **kwargs)
    except CrazyMpcError as exc:
        _fail(str(exc))


@mcu_app.command("build")
def build_cmd(
    out: McuOut = Path("results/mcu"),
    N: Annotated[int, typer.Option("--N", help="Horizon length.")] = 10,
    h: Annotated[float, typer.Option("--h", help="Interval length, s.")] = 0.05,
    precision: Annotated[str, typer.Option("--precision", help="float32 or float64.")] = "float32",
    preset: Annotated[Preset, typer.Option("--preset", "-p", help=PRESET_HELP)] = Preset.DEFAULT,
    set_: SetOpt = None,
    steps: Annotated[int, typer.Option("--steps", help="Steps of the recorded closed loop.")] = 100,
    opt: Annotated[str, typer.Option("--opt", help="Optimisation flag of the firmware: -O3, -O2 or -Os.")] = "-O3",
    fly_N: Annotated[
        int | None,
        typer.Option("--fly-N", help="Horizon of the controller that flies the recorded run (default: the preset's)."),
    ] = None,
    qp: Annotated[
        str,
        typer.Option("--qp", help="QP solver: riccati (stage-wise, dual active set) or daqp (condensed, DAQP)."),
    ] = "riccati",
) -> None:
    """Record the closed loop, generate the C, build firmware.elf and the host's float64 step; mcu.json."""
    from crazympc.mcu.build import build
    from crazympc.mcu.options import McuOptions

    given = {
        "N": N, "h": h, "precision": precision, "preset": preset, "steps": steps, "opt": opt, "fly_N": fly_N, "qp": qp
    }  # fmt: skip
    try:
        options = McuOptions(**given, overrides=tuple(set_ or []))
    except CrazyMpcError as exc:
        _fail(str(exc))
    _show(_or_fail(build, options, out), out / "mcu.json")


@mcu_app.command("run")
def run_cmd(out: McuOut = Path("results/mcu")) -> None:
    """Run a build's firmware.elf under QEMU (instructions counted), compare with the host; mcu.json."""
    from crazympc.mcu.run import run

    _show(_or_fail(run, out), out / "mcu.json")


@mcu_app.command("cycles")
def cycles_cmd(out: McuOut = Path("results/mcu")) -> None:
    """Estimate the cycles of a run build from the instruction mix of a traced 4-step build; mcu.json."""
    from crazympc.mcu.cycles import cycles

    est = _or_fail(cycles, out)
    console.print(json.dumps(est, indent=1, default=str), markup=False, highlight=False)


@mcu_app.command("sweep")
def sweep_cmd(
    out: McuOut = Path("results/mcu"),
    data: Annotated[
        Path | None, typer.Option("--data", help="Also copy each mcu.json and the table here (docs/data/mcu).")
    ] = None,
    steps: Annotated[int, typer.Option("--steps", help="Steps of the recorded closed loop.")] = 100,
) -> None:
    """Build and run the docs' table: N = 5, 10, 15, 20 in float32 and N = 10 in float64 (h = 0.05 s)."""
    from crazympc.mcu.sweep import SWEEP, sweep

    rows = _or_fail(sweep, SWEEP, out, data, steps=steps)
    console.print(json.dumps(rows, indent=1), markup=False, highlight=False)
