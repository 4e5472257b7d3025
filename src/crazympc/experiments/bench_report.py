"""The files and tables of ``crazympc bench``.

A run is written as one JSON file (:func:`bench_data`, :func:`write_bench`):

``schema``
    ``"crazympc-bench/2"`` (``/1`` files, whose speed-ups were one ratio of medians, still render).
``date``
    UTC time the run finished, ISO 8601.
``provenance``
    :func:`crazympc.records.provenance`: CPU name, core count, Python, platform, library versions.
``quick``, ``repeats``, ``loops``, ``config_file``, ``overrides``, ``cases``, ``backends``
    How it was run (the command line's options).
``rows``
    One per case and backend: ``case`` (label), ``case_name``, ``backend``, and the measurements of
    :mod:`crazympc.experiments.bench` (times in ms: ``step_total_ms``, ``latency_ms``,
    ``prepare_ms``, ``solver_ms``, ``open_loop_ms`` as median / p95 / max, ...). For the compiled
    backends ``split`` holds per step (after the first of each run) ``step_ms``,
    ``linearisation_ms``, ``qp_ms``, ``glue_other_ms``, ``python_ms`` (the four add up to
    ``step_ms``), ``qp_iterations`` and ``solves``; ``split_ms`` their medians and
    ``us_per_qp_iteration``. ``step_cpu_ms``: the closed-loop steps' CPU time of the stepping thread
    (median / p95 / max; a load on the machine does not inflate it as it inflates wall time), and
    ``N`` the horizon. A row that failed has ``error``.

    ``per_repeat``: the row's value of each interleaved repeat, ``open_loop_ms`` (one cold solve
    each), ``step_total_ms`` and ``step_cpu_ms`` (the median step of each closed-loop repeat, after
    its first step, in wall and in CPU time).
    ``speedup_step_total`` and ``speedup_open_loop``: against the ``baseline`` row of the case (the
    report's method as its authors ran it), ``{"per_pair", "min", "median", "max"}``, where
    ``per_pair[i]`` is the baseline's ``per_repeat`` value i over the row's (the two ran back to
    back); ``speedup_step_total_vs_opti`` and ``speedup_open_loop_vs_opti`` the same against the
    ``baseline-opti`` row (the Opti/MX form); ``None`` without that reference in the run. The
    report's method's rows also have ``authors_time_ms`` (``time.time()`` around each solve, as the
    authors timed it) and ``x0_projections``.
``ratios``
    What the speed-ups are against and how they are formed (:data:`RATIO_METHOD`).

:func:`bench_markdown` renders the tables from such a file, with its date, CPU and versions in the
heading, so that a committed file is enough to regenerate them.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from crazympc.errors import ConfigError
from crazympc.experiments.bench import BenchRow, pair_ratios
from crazympc.records import jsonable, provenance, write_atomic

SCHEMA = "crazympc-bench/2"
#: Older schemas :func:`load_bench` still reads (and :func:`bench_markdown` renders).
READABLE = (SCHEMA, "crazympc-bench/1")
#: How the speed-ups of a run are formed (recorded in every file, printed under its tables).
RATIO_METHOD = {
    "reference": "baseline",
    "opti_reference": "baseline-opti",
    "pairing": "interleaved repeats: per case, every backend's repeat i runs before any backend's repeat i + 1; "
    "ratio i = reference repeat i / backend repeat i; min, median and max over the repeats",
}


def _ms(stats: object, key: str = "median") -> str:
    if not isinstance(stats, dict) or stats.get(key) is None:
        return "-"
    v = stats[key]
    return f"{v:.3f}" if v < 10 else f"{v:.1f}"


def _num(v: object, fmt: str = "{:.0f}") -> str:
    return "-" if v is None else fmt.format(v)


def bench_data(rows: list[BenchRow], **run: Any) -> dict[str, Any]:
    """The JSON document of a run: schema, date, provenance, ``run`` (how it was run), rows."""
    return jsonable(
        {
            "schema": SCHEMA,
            "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "provenance": provenance(),
            **run,
            "ratios": RATIO_METHOD,
            "rows": [{"case": r.case, "backend": r.backend, **r.results} for r in rows],
        }
    )


def write_bench(data: dict[str, Any], path: Path) -> Path:
    """Write the JSON document atomically; returns the path."""
    write_atomic(Path(path), json.dumps(data, indent=2) + "\n")
    return Path(path)


def load_bench(path: Path) -> dict[str, Any]:
    """Read a file written by ``crazympc bench --out``.

    Raises:
        ConfigError: the file cannot be read, is not JSON, or is not a benchmark file.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ConfigError(f"{str(path)!r} is not JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("schema") not in READABLE or not isinstance(data.get("rows"), list):
        raise ConfigError(f"{str(path)!r} is not a crazympc bench file (schema {SCHEMA!r})")
    return data


def heading(data: dict[str, Any]) -> str:
    """One line: the command's options, date, CPU, core count and versions of a run."""
    prov = data.get("provenance", {})
    versions = prov.get("versions", {})
    flags = " --quick" if data.get("quick") else ""
    flags += "".join(f" --set {o}" for o in data.get("overrides", []))
    return (
        f"crazympc bench{flags}, {data.get('date')}, on {prov.get('cpu')} ({prov.get('cores')} cores); "
        f"crazympc {versions.get('crazympc')}, CasADi {versions.get('casadi')}, Python {prov.get('python')}"
    )


def bench_markdown(data: dict[str, Any]) -> str:
    """The heading, the tables (per-step results; the split of the compiled backends' steps and the
    cost in the horizon, when the run has any) and how the speed-ups were formed."""
    rows = data["rows"]
    parts = [heading(data), results_table(rows), split_table(rows), horizon_table(rows), ratio_note(data)]
    return "\n\n".join(p for p in parts if p) + "\n"


def ratio_note(data: dict[str, Any]) -> str:
    """One line under the tables: what the speed-up columns divide."""
    if data.get("schema") != SCHEMA:
        return "Speed-ups: the baseline's median over the backend's, one run each (schema /1)."
    return (
        "Speed-ups: `baseline` (the report's method as its authors ran it: SX nlpsol, bounds in lbx/ubx, "
        "unshifted warm start) over the backend, per pair of interleaved repeats, median (min-max) over the "
        'repeats; "vs Opti form": the same against `baseline-opti` (the report\'s method on Opti/MX).'
    )


def speedup(value: object) -> str:
    """A speed-up cell: ``median x (min-max)`` of the per-pair ratios, or a /1 file's single ratio."""
    if isinstance(value, (int, float)):
        return f"{value:.1f}x"
    if not isinstance(value, dict) or value.get("median") is None:
        return "-"
    return f"{value['median']:.1f}x ({value['min']:.1f}-{value['max']:.1f})"


_RESULTS = (
    "case",
    "backend",
    "HPIPM",
    "step ms median",
    "p95",
    "max",
    "step CPU ms median",
    "latency ms median",
    "prepare ms median",
    "iterations",
    "failures",
    "steps to 0.05 m",
    "max violation",
    "plant bound excursion",
    "open-loop ms median",
    "build s cold / cached",
    "speed-up step",
    "speed-up open loop",
    "speed-up step vs Opti form",
)


def _table(head: tuple[str, ...], lines: list[list[str]]) -> str:
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(rows + ["| " + " | ".join(cells) + " |" for cells in lines])


def results_table(rows: list[dict[str, Any]]) -> str:
    """The benchmark as a Markdown table (per-step times in ms)."""
    lines = []
    for x in rows:
        if "error" in x:
            lines.append([x["case"], x["backend"], f"error: {x['error']}", *[""] * (len(_RESULTS) - 3)])
            continue
        closed = isinstance(x.get("latency_ms"), dict)
        viol = x.get("max_violation_applied")
        lines.append(
            [
                x["case"],
                x["backend"],
                x.get("hpipm_build") or "-",
                _ms(x.get("step_total_ms")),
                _ms(x.get("step_total_ms"), "p95"),
                _ms(x.get("step_total_ms"), "max"),
                _ms(x.get("step_cpu_ms")),
                _ms(x.get("latency_ms")),
                _ms(x.get("prepare_ms")),
                _num(x.get("iterations_median"), "{:.0f}"),
                _num(x.get("failures")) if closed else "-",
                _num(x.get("steps_to_converge")) if closed else x.get("closed_loop", "-"),
                "-" if viol is None else f"{viol:.1e}",
                _num(x.get("plant_bound_excursion"), "{:.1e}") if closed else "-",
                _ms(x.get("open_loop_ms")),
                f"{x['build_cold_s']:.2f} / {x['build_cached_s']:.2f}",
                speedup(x.get("speedup_step_total")),
                speedup(x.get("speedup_open_loop")),
                speedup(x.get("speedup_step_total_vs_opti")),
            ]
        )
    return _table(_RESULTS, lines)


_SPLIT = (
    "case",
    "backend",
    "HPIPM",
    "step ms",
    "linearisation ms",
    "QP ms",
    "QP iterations",
    "µs per QP iteration",
    "other glue ms",
    "Python and call ms",
)


def split_table(rows: list[dict[str, Any]]) -> str:
    """Medians of the split of the compiled backends' steps (ms; see
    :class:`~crazympc.experiments.bench.StepSplit`); empty when no row has a split."""
    lines = []
    for x in rows:
        med = x.get("split_ms")
        if not med:
            continue
        lines.append(
            [
                x["case"],
                x["backend"],
                x.get("hpipm_build") or "-",
                _ms(med, "step_ms"),
                _ms(med, "linearisation_ms"),
                _ms(med, "qp_ms"),
                _num(med.get("qp_iterations"), "{:g}"),
                _num(med.get("us_per_qp_iteration"), "{:.1f}"),
                _ms(med, "glue_other_ms"),
                _ms(med, "python_ms"),
            ]
        )
    return _table(_SPLIT, lines) if lines else ""


_HORIZON = (
    "case",
    "backend",
    "HPIPM",
    "N",
    "step ms",
    "QP iterations",
    "N long",
    "step ms long",
    "QP iterations long",
    "ratio long / short (wall)",
    "ratio long / short (CPU)",
)

#: The suffix of a row that runs its backend on the longer horizon (``rti-N80`` beside ``rti``).
LONG_SUFFIX = "-N80"


def horizon_table(rows: list[dict[str, Any]]) -> str:
    """The cost in the horizon: each ``<backend>-N80`` row beside its ``<backend>`` row of the same
    case, median step times and QP iterations, and the ratio of the two steps per pair of
    interleaved closed-loop repeats, ``median (min-max)``, in wall time and in CPU time (of the
    stepping thread: what a load on the machine does not inflate); empty when no row has a partner."""
    lines = []
    by_key = {(x["case"], x["backend"]): x for x in rows if "error" not in x}
    for (case, backend), long in by_key.items():
        short = by_key.get((case, backend.removesuffix(LONG_SUFFIX))) if backend.endswith(LONG_SUFFIX) else None
        if short is None:
            continue
        ratio = pair_ratios(short, long, "step_total_ms", inverse=True)
        cpu = pair_ratios(short, long, "step_cpu_ms", inverse=True)
        lines.append(
            [
                case,
                short["backend"],
                short.get("hpipm_build") or "-",
                _num(short.get("N")),
                _ms(short.get("step_total_ms")),
                _num((short.get("split_ms") or {}).get("qp_iterations"), "{:g}"),
                _num(long.get("N")),
                _ms(long.get("step_total_ms")),
                _num((long.get("split_ms") or {}).get("qp_iterations"), "{:g}"),
                speedup(ratio),
                speedup(cpu),
            ]
        )
    return _table(_HORIZON, lines) if lines else ""
