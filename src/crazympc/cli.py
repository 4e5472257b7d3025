"""The ``crazympc`` command line (thin: it parses, calls the library and prints).

Every user error (bad option value, unknown key, unreadable file, unwritable output folder) ends in
one line on stderr and exit code 2, before any output file is written.
"""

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
from rich.table import Table

from crazympc.config import DEFAULT_TASK, TASKS, Method, Preset, RunConfig, load_config
from crazympc.config.schema import to_toml
from crazympc.crazyflie import commands
from crazympc.errors import ConfigError, CrazyMpcError
from crazympc.params import UNITS, available_sets, load_params
from crazympc.records import prepare_out_dir
from crazympc.results import write_run
from crazympc.runner import RunResult, check, simulate
from crazympc.setpoint import ThrustMapPreset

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


@app.command("simulate")
def simulate_cmd(
    method: MethodOpt = RUN_METHOD,
    task: TaskOpt = DEFAULT_TASK,
    preset: PresetOpt = RUN_PRESET,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    out: OutOpt = Path("results/simulate"),
) -> None:
    """Closed-loop NMPC of one method on one task; prints a summary, writes JSON + CSV."""
    try:
        cfg = load_config(method, task, preset, config, set_ or [])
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


@app.command("bench")
def bench_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="Shorter closed-loop runs (for CI).")] = False,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Open-loop solves per backend.")] = 5,
    loops: Annotated[
        int, typer.Option("--loops", min=1, help="Closed-loop runs per backend, interleaved (times pooled).")
    ] = 3,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    cases: Annotated[
        list[str] | None,
        typer.Option("--case", help="Case to run (repeatable): dms-paper, dms-fair, dc-gl2; default all."),
    ] = None,
    backends: Annotated[
        list[str] | None,
        typer.Option(
            "--backend",
            help="Backend or variant to run (repeatable): baseline (the report's method as its authors ran it), "
            "baseline-opti (its Opti/MX form), ipopt, fatrop, sqp, sqp-exact, rti, rti@casadi, rti-2threads (the "
            "default set), sqp-casadi-lin, baseline-inline.",
        ),
    ] = None,
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="JSON file of the whole measurement (a folder: its bench.json)."),
    ] = Path("results/bench/bench.json"),
    markdown: Annotated[
        Path | None,
        typer.Option("--markdown", help="Render the tables of a bench JSON file, without measuring."),
    ] = None,
) -> None:
    """Every backend against the report's method as its authors ran it (SX nlpsol, IPOPT), interleaved."""
    from crazympc.experiments.bench import run_bench, select
    from crazympc.experiments.bench_report import bench_data, bench_markdown, load_bench, write_bench

    try:
        if markdown is not None:
            console.print(bench_markdown(load_bench(markdown)), markup=False, highlight=False, soft_wrap=True)
            return
        chosen_cases, chosen_backends = select(cases or [], backends or [])
        out = out if out.suffix == ".json" else out / "bench.json"
        prepare_out_dir(out.parent)
        with _progress() as progress:
            bar = progress.add_task("bench", total=len(chosen_cases) * len(chosen_backends))
            rows = run_bench(
                quick=quick,
                repeats=repeats,
                loops=loops,
                cases=chosen_cases,
                backends=chosen_backends,
                on_row=lambda r: progress.advance(bar),
                config_file=config,
                overrides=set_ or [],
            )
    except CrazyMpcError as exc:
        _fail(str(exc))
    run = {"quick": quick, "repeats": repeats, "loops": loops, "config_file": config, "overrides": set_ or []}
    data = bench_data(rows, **run, cases=[c.name for c in chosen_cases], backends=list(chosen_backends))
    path = write_bench(data, out)
    console.print(bench_markdown(data), markup=False, highlight=False, soft_wrap=True)
    console.print(f"results: {path}", highlight=False)


@app.command("study")
def study_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="The smallest grid (what CI runs).")] = False,
    full: Annotated[
        bool, typer.Option("--full", help="The whole grid: N up to 80, eight h, five repeats (docs/study.md).")
    ] = False,
    out: OutOpt = Path("results/study"),
    resume: Annotated[
        bool, typer.Option("--resume", help="Keep the finished experiments in --out, run the rest.")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Discard the experiments in --out and start again.")
    ] = False,
) -> None:
    """The report's study: open-loop sweeps, closed-loop runs, figures, tables, a fair comparison.

    The default grid makes every figure and table at fewer points than --full; off a terminal, one line
    per finished experiment with an ETA."""
    from contextlib import nullcontext

    from crazympc.experiments.study import StudyPlan, run_study
    from crazympc.experiments.study.progress import EtaLines, RichBar, rich_progress

    if quick and full:
        _fail("--quick and --full exclude each other: choose one grid")
    plan = StudyPlan.quick_plan() if quick else StudyPlan.full() if full else StudyPlan.default_plan()
    units = plan.units()
    done = {"n": 0}
    try:
        with rich_progress(console, len(units)) if console.is_terminal else nullcontext() as bar:
            if bar is None:
                console.print(f"study: {len(units)} experiments ({plan.name} grid) into {out}", highlight=False)
            shown = (
                RichBar(bar, units) if bar is not None else EtaLines(units, lambda t: console.print(t, markup=False))
            )

            def finished(unit, cost, skipped):
                done["n"] += 1
                shown.on_done(unit, cost, skipped)

            outcome = run_study(
                plan, out, resume=resume, overwrite=overwrite, on_start=shown.on_start, on_done=finished
            )
    except CrazyMpcError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        err_console.print(
            f"interrupted: {done['n']} experiments are saved in {out}; run again with --resume to finish the study"
        )
        raise typer.Exit(130) from None
    console.print(
        f"study: {len(outcome.ran)} experiments run, {len(outcome.skipped)} resumed, {len(outcome.errors)} failed"
    )
    for uid, err in outcome.errors.items():
        console.print(f"  failed: {uid}: {err}", highlight=False)
    console.print(f"report: {outcome.files['report_html']}  {outcome.files['report_md']}")


@app.command("robustness")
def robustness_cmd(
    trials: Annotated[
        int, typer.Option("--trials", "-n", help="Randomised plants (each flown by every controller).")
    ] = 200,
    workers: Annotated[int, typer.Option("--workers", "-k", help="Parallel worker processes.")] = 2,
    executor: Annotated[str, typer.Option("--executor", help="local (process pool) or dask.")] = "local",
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Dask scheduler address (default: a LocalCluster).")
    ] = None,
    controllers: Annotated[
        list[str] | None, typer.Option("--controller", "-c", help="Controllers to run (default: all).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the plant draws.")] = 0,
    report_trials: Annotated[
        int, typer.Option("--report-trials", help="Plants flown by the report's (slow) configurations.")
    ] = 30,
    out: OutOpt = Path("results/study/robustness"),
    resume: Annotated[bool, typer.Option("--resume", help="Keep the finished trials in --out, run the rest.")] = False,
) -> None:
    """Monte-Carlo robustness of every controller on randomised, realistic plants."""
    from crazympc.experiments.robustness import CONTROLLERS, run_sweep

    chosen = controllers or list(CONTROLLERS)
    n_total = sum(min(trials, report_trials) if c.startswith("report-") else trials for c in chosen)
    done = {"n": 0}
    try:
        with _progress() as progress:
            bar = progress.add_task("trials", total=n_total)

            def tick(rec):
                done["n"] += 1
                progress.advance(bar)

            recs = run_sweep(
                out,
                trials,
                chosen,
                workers,
                executor,
                scheduler,
                seed,
                resume,
                on_trial=tick,
                report_trials=report_trials,
            )
    except CrazyMpcError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        err_console.print(f"interrupted: {done['n']} trials are saved in {out}; run again with --resume")
        raise typer.Exit(130) from None
    from crazympc.experiments.robustness import summarise

    table = Table(title=f"robustness: {trials} randomised plants per controller")
    for col in ("controller", "success", "rate", "left box", "RMSE median m", "step ms median"):
        table.add_column(col)
    for r in summarise(recs):
        table.add_row(
            r["controller"],
            f"{r['successes']}/{r['trials']}",
            f"{100 * r['success_rate']:.1f} %",
            str(r["left_box"]),
            "-" if r["rmse_median_m"] is None else f"{r['rmse_median_m']:.3f}",
            "-" if r["step_ms_median"] is None else f"{r['step_ms_median']:.2f}",
        )
    console.print(table)
    console.print(f"results: {Path(out) / 'robustness.html'}  {Path(out) / 'summary.csv'}")


_FLY, _CALIBRATE, _VIRTUAL_CF = commands.fly_command, commands.calibrate_command, commands.virtual_cf_command


def _owned(command: Callable[..., Any], param: str, *names: str, help: str) -> Any:
    """An option whose default ``command`` owns: None here, its default named in the help."""
    return typer.Option(*names, help=help + _shown(command, param))


@app.command("fly")
def fly_cmd(
    uri: Annotated[
        str, typer.Option("--uri", help="Crazyflie URI: radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850.")
    ],
    method: Annotated[Method | None, _owned(_FLY, "method", "--method", "-m", help="Transcription: dms or dc.")] = None,
    task: Annotated[str | None, _owned(_FLY, "task", "--task", "-t", help=f"Task: {', '.join(TASKS)}.")] = None,
    preset: Annotated[Preset | None, _owned(_FLY, "preset", "--preset", "-p", help=PRESET_HELP)] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    rate_hz: Annotated[float | None, _owned(_FLY, "rate_hz", "--rate", help="Control rate, Hz.")] = None,
    log_dir: Annotated[Path | None, _owned(_FLY, "log_dir", "--log-dir", help="Folder of the flight logs.")] = None,
    vehicle: Annotated[str | None, typer.Option("--vehicle", help="Vehicle profile name or path.")] = None,
    thrust_preset: Annotated[
        ThrustMapPreset | None,
        typer.Option(
            "--thrust-preset", help="Thrust map (default: calibrated with a vehicle profile, else fw_2025_09)."
        ),
    ] = None,
    hold_time: Annotated[
        float | None, _owned(_FLY, "hold_time", "--hold", help="Hold the target this long, s.")
    ] = None,
    timeout: Annotated[float | None, _owned(_FLY, "timeout", "--timeout", help="Connection timeout, s.")] = None,
    report: Annotated[bool, typer.Option("--report", help="Write the flight's figures after landing.")] = False,
) -> None:
    """Fly a real or virtual Crazyflie with the NMPC, behind the safety supervisor.

    The controller is the real-time iteration backend (condensed collocation for dc) unless --config
    or --set choose another (IPOPT cannot keep 50 Hz).
    """
    given = _given(
        method=None if method is None else method.value,
        task=task,
        preset=None if preset is None else preset.value,
        config=config,
        overrides=set_,
        rate_hz=rate_hz,
        log_dir=log_dir,
        vehicle_profile=vehicle,
        thrust_preset=None if thrust_preset is None else thrust_preset.value,
        hold_time=hold_time,
        timeout=timeout,
    )
    raise typer.Exit(_FLY(uri, **given, report=report))


@app.command("calibrate")
def calibrate_cmd(
    uri: Annotated[str, typer.Option("--uri", help="Crazyflie URI.")],
    name: Annotated[str | None, typer.Option("--name", help="Profile name (default: from the URI).")] = None,
    params_set: Annotated[
        str | None, _owned(_CALIBRATE, "params_set", "--params", help="Parameter set of the vehicle model.")
    ] = None,
    height: Annotated[
        float | None, _owned(_CALIBRATE, "height", "--height", help="Hover height above the start, m.")
    ] = None,
    timeout: Annotated[float | None, _owned(_CALIBRATE, "timeout", "--timeout", help="Connection timeout, s.")] = None,
) -> None:
    """Measure the vehicle's hover thrust command and store it in its profile (read by fly)."""
    raise typer.Exit(_CALIBRATE(uri, **_given(name=name, params_set=params_set, height=height, timeout=timeout)))


@app.command("virtual-cf")
def virtual_cf_cmd(
    port: Annotated[int | None, _owned(_VIRTUAL_CF, "port", "--port", help="UDP port.")] = None,
    host: Annotated[
        str | None, _owned(_VIRTUAL_CF, "host", "--host", help="Address to bind (loopback unless told otherwise).")
    ] = None,
    params_set: Annotated[
        str | None, _owned(_VIRTUAL_CF, "params", "--params", help="Parameter set of the vehicle.")
    ] = None,
    mass: Annotated[float | None, typer.Option("--mass", help="Vehicle mass, kg (default: the set's).")] = None,
    thrust_preset: Annotated[
        str | None, _owned(_VIRTUAL_CF, "thrust_preset", "--thrust-preset", help="Firmware thrust map.")
    ] = None,
    thrust_max: Annotated[
        float | None, _owned(_VIRTUAL_CF, "thrust_max", "--thrust-max", help="Per-motor THRUST_MAX, N.")
    ] = None,
    motor_tau: Annotated[
        float | None, _owned(_VIRTUAL_CF, "motor_time_constant", "--motor-tau", help="Motor time constant, s.")
    ] = None,
    noise: Annotated[
        float | None, _owned(_VIRTUAL_CF, "noise_position", "--noise", help="Std of the logged position noise, m.")
    ] = None,
) -> None:
    """Serve a virtual Crazyflie that cflib flies over UDP (udp://HOST:PORT) until Ctrl-C."""
    given = _given(
        port=port,
        host=host,
        params=params_set,
        mass=mass,
        thrust_preset=thrust_preset,
        thrust_max=thrust_max,
        motor_time_constant=motor_tau,
        noise_position=noise,
    )
    raise typer.Exit(_VIRTUAL_CF(**given))


@app.command("report-flight")
def report_flight_cmd(
    log: Annotated[Path, typer.Argument(help="Flight log (JSON lines).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for the figures.")] = None,
) -> None:
    """Turn a flight log into figures."""
    raise typer.Exit(commands.report_flight_command(log, out))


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


@app.command("docs")
def docs_cmd(
    check: Annotated[
        bool, typer.Option("--check", help="Change nothing; exit 1 if a table differs from its data file.")
    ] = False,
    root: Annotated[Path, typer.Option("--root", help="The repository (the folder that holds docs/).")] = Path("."),
) -> None:
    """Render the tables of README.md and docs/*.md from the data files their blocks name."""
    from crazympc.experiments.docs_tables import render_docs

    try:
        changed = render_docs(root, check=check)
    except CrazyMpcError as exc:
        _fail(str(exc))
    for page in changed:
        console.print(f"{'out of date' if check else 'rendered'}: {page}", highlight=False)
    if check and changed:
        raise typer.Exit(1)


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


def main() -> None:
    """Entry point of the ``crazympc`` console script."""
    try:
        app()
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
