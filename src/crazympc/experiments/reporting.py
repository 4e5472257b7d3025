"""What the experiments' reports share: report tables, CSV cells, embedded figures, and the robustness
sweep's summary as a file.

The lowest module of :mod:`crazympc.experiments`: the study (:mod:`crazympc.experiments.study`) and the
robustness sweep (:mod:`crazympc.experiments.robustness`) both build on it, and neither needs the other
to read the other's results. The sweep writes ``summary.csv`` (columns :data:`SUMMARY_COLUMNS`) and
``sweep.json``; :func:`read_robustness` turns such a folder into Table R, for the sweep's own report and
for a study report whose folder holds a sweep (``DIR/robustness``).
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crazympc.records import write_atomic

# ---- CSV files -------------------------------------------------------------------------------------


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a study or sweep CSV as dicts of strings."""
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def num(v: str | None) -> float | None:
    """A CSV cell as a float (None when empty)."""
    if v is None or v == "":
        return None
    try:
        return float(v)
    except ValueError:
        return None


def csv_cell(v: Any) -> str:
    """One value of a results CSV: empty for None or a non-finite number, ``true``/``false``, a float
    to 6 significant digits, anything else as ``str``."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else ""
    return str(v)


def csv_text(columns: Iterable[str], rows: Iterable[dict[str, Any]], cell: Callable[[Any], str] = csv_cell) -> str:
    """``rows`` as CSV text with a header: the given columns (other keys are ignored), each value
    written by ``cell``."""
    cols = list(columns)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: cell(r.get(c)) for c in cols})
    return buf.getvalue()


# ---- report tables and figures ---------------------------------------------------------------------


@dataclass
class ReportTable:
    """A table of a report, rendered to Markdown and HTML from the same cells."""

    title: str
    caption: str
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)

    def markdown(self) -> str:
        lines = [
            f"**{self.title}.** {self.caption}",
            "",
            "| " + " | ".join(self.header) + " |",
            "|" + "|".join("---" for _ in self.header) + "|",
        ]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in self.rows)
        return (
            f"<table><caption><b>{html.escape(self.title)}.</b> {html.escape(self.caption)}</caption>"
            f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        )


def write_table_csv(table: ReportTable, path: Path) -> None:
    """The cells of ``table`` (header and rows, as shown) as a CSV file."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(table.header)
    w.writerows(table.rows)
    write_atomic(path, buf.getvalue())


def png_data(path: Path) -> str:
    """A PNG file as base64 text, to embed in a self-contained HTML report."""
    return base64.b64encode(path.read_bytes()).decode()


# ---- the robustness sweep's summary ----------------------------------------------------------------

#: The columns of a sweep's ``summary.csv``, one row per controller.
SUMMARY_COLUMNS = (
    "controller",
    "trials",
    "successes",
    "success_rate",
    "left_box",
    "errors",
    "trials_with_failed_solves",
    "failed_solves",
    "rmse_median_m",
    "rmse_p95_m",
    "time_to_reach_median_s",
    "step_ms_median",
    "step_ms_p95",
)
#: The sweep's box plots, beside its ``summary.csv``.
BOXPLOTS_PNG = "robustness_boxplots.png"


def summary_table(rows: list[dict[str, str]], meta: dict[str, Any]) -> ReportTable:
    """Table R from the rows of a sweep's ``summary.csv`` and its ``sweep.json`` (``meta``)."""
    n = meta.get("trials", "?")
    t = ReportTable(
        "Table R",
        f"Monte-Carlo robustness, {n} randomised plants per controller (mass +-15 %, inertia +-20 %, thrust "
        "coefficient +-10 %, motor lag 0.1 s, latency 10 ms, drag, gusts up to about 0.5 m/s), set-point "
        "task reached within 0.05 m and held 1 s. Success: reached, held, never left the box, nothing raised. "
        "Failed solves are never applied (counted). Step time: per control step, median and p95 over all "
        "steps (the PID baseline: one 2 ms firmware tick).",
        [
            "controller",
            "success",
            "rate",
            "left box",
            "errors",
            "trials with failed solves",
            "RMSE median m",
            "RMSE p95 m",
            "reach median s",
            "step ms median",
            "step ms p95",
        ],
    )
    for r in rows:

        def f(key: str, spec: str = ".3f", r: dict[str, str] = r) -> str:
            return "-" if r[key] == "" else format(float(r[key]), spec)

        t.rows.append(
            [
                r["controller"],
                f"{r['successes']}/{r['trials']}",
                f"{100 * float(r['success_rate']):.1f} %",
                r["left_box"],
                r["errors"],
                r["trials_with_failed_solves"],
                f("rmse_median_m"),
                f("rmse_p95_m"),
                f("time_to_reach_median_s", ".2f"),
                f("step_ms_median", ".2f"),
                f("step_ms_p95", ".2f"),
            ]
        )
    return t


def sweep_meta(folder: Path) -> dict[str, Any]:
    """A sweep folder's ``sweep.json`` (empty when absent)."""
    path = folder / "sweep.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def read_robustness(folder: Path) -> tuple[ReportTable, Path | None] | None:
    """Table R and the box plots (None if not drawn) of the sweep in ``folder``; None without a
    ``summary.csv`` there."""
    if not (folder / "summary.csv").is_file():
        return None
    fig = folder / BOXPLOTS_PNG
    return summary_table(read_csv(folder / "summary.csv"), sweep_meta(folder)), fig if fig.is_file() else None
