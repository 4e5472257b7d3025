"""``crazympc hpipm | params``: the HPIPM build and the parameter sets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from crazympc.cli.app import (
    _fail,
    app,
    console,
)
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.params import UNITS, available_sets, load_params

hpipm_app = typer.Typer(
    no_args_is_help=True,
    rich_markup_mode=None,
    help="The HPIPM/BLASFEO build of the sqp and rti backends: CasADi's (portable) or acados' (vectorised).",
)


app.add_typer(hpipm_app, name="hpipm")


@hpipm_app.command("fetch")
def hpipm_fetch_cmd() -> None:
    """Install acados' HPIPM + BLASFEO (AVX2) from the pinned PyPI wheel into the compile cache."""
    from crazympc.solvers import hpipm_lib

    try:
        hpipm_lib.fetch(progress=console.print)
    except CrazyMpcError as exc:
        _fail(str(exc))
    _hpipm_show()


@hpipm_app.command("import")
def hpipm_import_cmd(
    root: Annotated[Path, typer.Argument(help="An acados installation (e.g. $ACADOS_SOURCE_DIR).")],
) -> None:
    """Install the HPIPM + BLASFEO of an acados installation into the compile cache."""
    from crazympc.solvers import hpipm_lib

    try:
        hpipm_lib.install(root, progress=console.print)
    except CrazyMpcError as exc:
        _fail(str(exc))
    _hpipm_show()


@hpipm_app.command("show")
def hpipm_show_cmd() -> None:
    """Which HPIPM/BLASFEO each solver.hpipm value selects on this machine."""
    _hpipm_show()


def _hpipm_show() -> None:
    from crazympc.solvers import hpipm_lib

    for choice in hpipm_lib.CHOICES:
        try:
            console.print(f"solver.hpipm = {choice}: {hpipm_lib.resolve(choice).describe()}", highlight=False)
        except CrazyMpcError as exc:
            console.print(f"solver.hpipm = {choice}: not available ({exc})", highlight=False, soft_wrap=True)


@app.command("params")
def params_cmd(name: Annotated[str | None, typer.Argument(help="Set name or TOML path; omit to list.")] = None) -> None:
    """List the parameter sets, or show one with units and sources."""
    if name is None:
        for s in available_sets():
            console.print(f"{s}: {load_params(s).description}")
        return
    try:
        p = load_params(name)
    except ConfigError as exc:
        _fail(str(exc))
    table = Table(title=f"{p.name}: {p.description}")
    for col in ("quantity", "value", "unit", "source"):
        table.add_column(col)
    for key, unit in UNITS.items():
        table.add_row(key, f"{getattr(p, key):.6g}", unit, p.sources[key])
    table.add_row("hover motor speed", f"{p.hover_motor_speed:.4g}", "krpm", "derived: sqrt(m g / (4 Ct))")
    console.print(table)
