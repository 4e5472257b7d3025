"""The command line's shared pieces: the typer app, consoles, option types, errors, progress."""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from crazympc.config import TASKS, Method, Preset

# Help texts are plain text: rich markup would eat every [bracketed] word ("[ocp]", "[default: ...]").
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, help="NMPC for the Crazyflie 2.1.")


# Tables are wide: off a terminal (CI logs, pipes) render them at 160 columns, not rich's 80.
console = Console(width=None if sys.stdout.isatty() else 160)


err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 160)


MethodOpt = Annotated[
    Method, typer.Option("--method", "-m", help="Transcription: dms (multiple shooting) or dc (collocation).")
]


TaskOpt = Annotated[str, typer.Option("--task", "-t", help=f"Task: {', '.join(TASKS)}.")]


PRESET_HELP = "default: soft constraints, RTI; fair: same grid, hard bounds, IPOPT; paper: the report's settings."


PresetOpt = Annotated[Preset, typer.Option("--preset", "-p", help=PRESET_HELP)]


ConfigOpt = Annotated[
    Path | None, typer.Option("--config", "-c", help="TOML file with [ocp], [transcription], ... sections.")
]


SetOpt = Annotated[
    list[str] | None, typer.Option("--set", "-s", help="Override: section.key=value (TOML value), repeatable.")
]


OutOpt = Annotated[Path, typer.Option("--out", "-o", help="Folder for the JSON and CSV results.")]


#: What ``simulate`` runs unless told (``config`` shows that run's configuration).
RUN_METHOD, RUN_PRESET = Method.DMS, Preset.DEFAULT


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _given(**options: Any) -> dict[str, Any]:
    """The options given on the command line (not None): the command function owns the defaults."""
    return {name: value for name, value in options.items() if value is not None}


def _shown(command: Callable[..., Any], name: str) -> str:
    """`` (default: ...)`` of ``command``'s parameter ``name``, for the help (the function states it once)."""
    parameter = inspect.signature(command).parameters.get(name)
    return "" if parameter is None or parameter.default is None else f" (default: {parameter.default})"


def _progress() -> Progress:
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    return Progress(*cols, console=console, transient=True)
