"""``crazympc simulate | config | compare``: closed-loop runs from a configuration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from crazympc.cli.app import (
    RUN_METHOD,
    RUN_PRESET,
    ConfigOpt,
    MethodOpt,
    OutOpt,
    PresetOpt,
    SetOpt,
    TaskOpt,
    _fail,
    _progress,
    app,
    console,
)
from crazympc.config import DEFAULT_TASK, Method, Preset, RunConfig, load_config
from crazympc.config.schema import to_toml
from crazympc.crazyflie.profile import find_profile, plant_overrides
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.params import load_params
from crazympc.records import prepare_out_dir
from crazympc.results import write_run
from crazympc.runner import RunResult, check, simulate


def _run_with_progress(cfg: RunConfig, label: str) -> RunResult:
    total = round(cfg.task.max_time / cfg.transcription.h)
    with _progress() as progress:
        bar = progress.add_task(label, total=total)
        return simulate(cfg, on_step=lambda res: progress.update(bar, completed=res.steps))


def _summary_table(results: list[RunResult], title: str) -> Table:
    table = Table(title=title)
    for col in (
        "preset",
        "method",
        "task",
        "grid",
        "steps to tol",
        "final dev m",
        "solve ms med",
        "p95",
        "max",
        "failures",
        "in box",
        "stopped",
    ):
        table.add_column(col, justify="right" if col not in ("preset", "method", "task", "grid", "stopped") else "left")
    for r in results:
        s = r.summary()
        t = r.config.transcription
        table.add_row(
            s["preset"],
            s["method"],
            s["task"],
            f"N={t.N} h={t.h:g}",
            "-" if s["steps_to_converge"] is None else str(s["steps_to_converge"]),
            f"{s['final_deviation_m']:.3f}",
            _ms(s["solve_ms_median"]),
            _ms(s["solve_ms_p95"]),
            _ms(s["solve_ms_max"]),
            str(s["failures"]),
            "yes" if s["inside_box"] else "[red]no[/]",
            s["stopped"],
        )
    return table


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


VehicleOpt = Annotated[
    str | None,
    typer.Option(
        "--vehicle",
        help="Vehicle profile (name or path): the plant gets its thrust scale, motor lag, inertia scale and drag.",
    ),
]


def vehicle_config(
    method: Method, task: str, preset: Preset, config: Path | None, overrides: list[str], vehicle: str | None
) -> RunConfig:
    """The run's configuration; with a vehicle profile (``fly``'s ``--vehicle``: a name in the profile
    folder or a path) its plant settings (:func:`crazympc.crazyflie.profile.plant_overrides`) come
    before the ``--set`` overrides, which can still change them.

    Raises:
        ConfigError: an unknown or invalid profile, or a bad configuration.
    """
    cfg = load_config(method, task, preset, config, overrides)
    if vehicle is None:
        return cfg
    profile = find_profile(profile=vehicle, required=True)
    if profile is None:  # find_profile raises first; this keeps the type checker informed
        raise ConfigError(f"no vehicle profile {vehicle!r}")
    extra = plant_overrides(profile, load_params(cfg.plant.set or cfg.params.set))  # the plant's nominal vehicle
    return load_config(method, task, preset, config, [*extra, *overrides])


@app.command("simulate")
def simulate_cmd(
    method: MethodOpt = RUN_METHOD,
    task: TaskOpt = DEFAULT_TASK,
    preset: PresetOpt = RUN_PRESET,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    vehicle: VehicleOpt = None,
    out: OutOpt = Path("results/simulate"),
) -> None:
    """Closed-loop NMPC of one method on one task; prints a summary, writes JSON + CSV."""
    try:
        cfg = vehicle_config(method, task, preset, config, set_ or [], vehicle)
        check(cfg)
        out_dir = prepare_out_dir(out)
        result = _run_with_progress(cfg, f"{cfg.preset} {cfg.method.value} {task}")
    except CrazyMpcError as exc:
        _fail(str(exc))
    console.print(_summary_table([result], f"closed loop: {result.nlp_description}"))
    paths = write_run(result, out_dir)
    console.print(f"results: {paths['json']}  {paths['csv']}")


@app.command("config")
def config_cmd(
    method: MethodOpt = RUN_METHOD,
    task: TaskOpt = DEFAULT_TASK,
    preset: PresetOpt = RUN_PRESET,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Print the configuration a run would use, every section and key, as TOML (a --config file)."""
    try:
        cfg = load_config(method, task, preset, config, set_ or [])
    except CrazyMpcError as exc:
        _fail(str(exc))
    header = f"# crazympc simulate -m {cfg.method.value} -t {cfg.task_name} -p {cfg.preset}; config {cfg.digest()}"
    console.print(header + "\n\n" + to_toml(cfg.to_dict()), markup=False, highlight=False, soft_wrap=True)


@app.command("compare")
def compare_cmd(
    task: TaskOpt = DEFAULT_TASK,
    presets: Annotated[
        list[Preset] | None, typer.Option("--preset", "-p", help="Presets to run (default: fair and paper).")
    ] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = Path("results/compare"),
) -> None:
    """Both methods, in the fair and the paper configuration: the closed-loop comparison."""
    chosen = presets or [Preset.FAIR, Preset.PAPER]
    try:
        configs = [load_config(m, task, p, config, set_ or []) for p in chosen for m in Method]
        for cfg in configs:
            check(cfg)
        out_dir = prepare_out_dir(out)
        results = []
        for cfg in configs:
            results.append(_run_with_progress(cfg, f"{cfg.preset} {cfg.method.value} {task}"))
            write_run(results[-1], out_dir)
    except CrazyMpcError as exc:
        _fail(str(exc))
    console.print(_summary_table(results, f"closed-loop comparison, task {task}"))
    console.print(f"results in {out_dir}/")
