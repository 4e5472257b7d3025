"""``crazympc bench | study | robustness | docs``: the experiments and the docs rendered from their data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from crazympc.cli.app import (
    ConfigOpt,
    OutOpt,
    SetOpt,
    _fail,
    _progress,
    app,
    console,
    err_console,
)
from crazympc.errors import CrazyMpcError
from crazympc.records import prepare_out_dir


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
            "baseline-opti (its Opti/MX form), ipopt, fatrop, sqp, sqp-exact, rti, rti@casadi, rti-2threads, "
            "rti-python, rti-N80, rti@casadi-N80 (the default set), sqp-casadi-lin, baseline-inline, and the RTI's "
            "HPIPM settings rti-speed, rti-tol1e-6, rti-cond10, ... (docs/solvers.md).",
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
    grid: Annotated[
        bool,
        typer.Option("--grid", help="The grid of vehicles the shipped controller does not know (docs/robustness.md)."),
    ] = False,
    vehicle: Annotated[
        str | None, typer.Option("--vehicle", help="Vehicle profile (name or path) flown instead of drawn plants.")
    ] = None,
) -> None:
    """Monte-Carlo robustness of every controller on randomised, realistic plants (or, with --grid,
    the shipped controller on a grid of unknown vehicles)."""
    from crazympc.experiments.robustness import CONTROLLERS, run_sweep

    if grid:
        _grid_sweep(controllers, workers, executor, scheduler, out, resume)
        return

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
                vehicle=vehicle,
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


def _grid_sweep(controllers, workers, executor, scheduler, out, resume) -> None:
    """``crazympc robustness --grid``: every vehicle of the grid, a progress bar, the summary."""
    from crazympc.experiments.robustness import grid_summary, run_grid_sweep
    from crazympc.experiments.robustness.grid import DEFAULT_GRID_CONTROLLERS

    chosen = controllers or list(DEFAULT_GRID_CONTROLLERS)
    if out == Path("results/study/robustness"):
        out = Path("results/robustness-grid")
    done = {"n": 0}
    try:
        from crazympc.experiments.robustness.grid import grid_trials

        with _progress() as progress:
            bar = progress.add_task("vehicles", total=len(grid_trials(chosen)))

            def tick(rec):
                done["n"] += 1
                progress.advance(bar)

            recs = run_grid_sweep(out, chosen, workers, executor, scheduler, resume, on_trial=tick)
    except CrazyMpcError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        err_console.print(f"interrupted: {done['n']} trials are saved in {out}; run again with --resume")
        raise typer.Exit(130) from None
    table = Table(title="robustness --grid: vehicles the controller does not know")
    for col in ("controller", "held", "held (can hover)", "worst offset mm", "worst body-rate RMS rad/s"):
        table.add_column(col)
    for r in grid_summary(recs):
        table.add_row(
            r["controller"],
            f"{r['held']}/{r['vehicles']}",
            f"{r['held_of_can_hover']}/{r['can_hover']}",
            "-" if r["worst_height_offset_mm"] is None else f"{r['worst_height_offset_mm']:.2f}",
            "-" if r["worst_body_rate_rms"] is None else f"{r['worst_body_rate_rms']:.3f}",
        )
    console.print(table)
    console.print(f"results: {Path(out) / 'grid.md'}  {Path(out) / 'grid.csv'}")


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
