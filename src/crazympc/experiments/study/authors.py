"""The report's numbers beside ours: the ``authors`` preset's table and the report's claims per configuration.

The configuration behind the report's numbers (``authors``: N = 20, h = 0.1 s for both methods, their
weights, bounds, tolerance 0.01 m, stage cost and input reference; docs/model.md, "The authors'
problem in crazympc") is flown twice: against the NLP's own predicted next state, as
the report measured, and against the real plant. Table D puts its solves to 0.05 m and 0.01 m, their
stopping rule's "converged in N steps" and their "average solution time" (the sum of whole step times
over solves + 1) beside what the authors' code gives and what the report prints. Table E regenerates
the report's two claims, "collocation converges in fewer steps" and "collocation is faster", in each
configuration (``authors`` both ways, ``paper``, ``fair``), from the rows of ``data/closed_loop.csv``.

Every value is read with ``.get``: a study written before the run summaries had the authors' metrics
shows "-" there.
"""

from __future__ import annotations

from crazympc.experiments.reporting import ReportTable, num
from crazympc.experiments.study.plan import AUTHORS_CODE, AUTHORS_TABLE_II, REPORT_CLOSED_LOOP

Rows = list[dict[str, str]]

_PLANT_LABEL = {"prediction": "NLP's prediction (as the report)", "real": "real plant"}
_BACKEND_LABEL = {"baseline": "report's method", "baseline-opti": "report's method (Opti form)"}


def _cell(v: str | None, spec: str = ".0f") -> str:
    x = num(v)
    return "-" if x is None else format(x, spec)


def _steps_cell(r: dict[str, str], key: str) -> str:
    """A count, or 'never' when the run ended without it (a run that errored: '-')."""
    if r.get("error"):
        return "-"
    x = num(r.get(key))
    return "never" if x is None and key in r else _cell(r.get(key))


def authors_rows(cl_rows: Rows) -> Rows:
    """The ``authors`` preset's set-point runs, in table order (plant, method, backend)."""
    order = {"prediction": 0, "real": 1}
    rows = [r for r in cl_rows if r.get("preset") == "authors" and r.get("task", "setpoint") == "setpoint"]
    return sorted(
        rows,
        key=lambda r: (order.get(r.get("plant_kind") or "real", 2), r["method"] != "dms", r["backend"] != "ipopt"),
    )


def authors_table(cl_rows: Rows) -> ReportTable:
    """Table D: the ``authors`` configuration's runs, the authors' code's counts and the report's figures."""
    dms = AUTHORS_TABLE_II["dms"]
    t = ReportTable(
        "Table D",
        "The configuration behind the report's numbers ('authors': N = 20, h = 0.1 s for both methods, "
        f"tolerance {dms['tol_m']:g} m), flown against the NLP's own predicted next state (as the report "
        "measured) and against the real plant. Their stopping rule ends a run once the position error has "
        "been below the tolerance on more than 50 steps; 'converged in' is the step count it prints. "
        "Their average: the sum of whole step times over (solves + 1), ms. 'their code': what the "
        "authors' published code gives on this configuration; 'report': the report's printed figures. "
        f"The report's Table II DMS timestep of {dms['substep_s']:g} s is the RK4 substep: h = "
        f"{dms['h_s']:g} s with {dms['substeps']} substeps.",
        [
            "method",
            "backend",
            "plant",
            "grid",
            "solves to 0.05 m",
            "solves to 0.01 m",
            "converged in (steps)",
            "their average ms",
            "median step ms",
            "failed solves",
            "their code: solves to 0.05 / 0.01 m",
            "their code: converged in",
            "report average ms",
            "report steps",
        ],
    )
    for r in authors_rows(cl_rows):
        code, rep = AUTHORS_CODE[r["method"]], REPORT_CLOSED_LOOP[r["method"]]
        measured = (
            ["error: " + r["error"][:60], "-", "-", "-", "-", "-"]
            if r.get("error")
            else [
                _steps_cell(r, "solves_to_0.05m"),
                _steps_cell(r, "solves_to_0.01m"),
                _steps_cell(r, "converged_in_steps"),
                _cell(r.get("authors_average_ms"), ".2f"),
                _cell(r.get("step_ms_median"), ".2f"),
                r.get("failures") or "-",
            ]
        )
        t.rows.append(
            [
                r["method"],
                _BACKEND_LABEL.get(r["backend"], r["backend"]),
                _PLANT_LABEL.get(r.get("plant_kind") or "real", r.get("plant_kind") or ""),
                r.get("grid") or "-",
                *measured,
                f"{code['solves_to_0.05m']} / {code['solves_to_0.01m']}",
                str(code["converged_in_steps"]),
                f"{rep['mean_ms']:.2f}",
                str(rep["steps"]),
            ]
        )
    return t


# ---- the report's claims, per configuration ----------------------------------------------------------

#: The configurations the claims are checked in: (label, preset, plant kind or None).
CONFIGURATIONS = (
    ("authors (NLP's prediction as plant)", "authors", "prediction"),
    ("authors (real plant)", "authors", "real"),
    ("paper", "paper", None),
    ("fair", "fair", None),
)


def _run(cl_rows: Rows, preset: str, plant: str | None, method: str, backend: str) -> dict[str, str] | None:
    for r in cl_rows:
        if (r.get("preset"), r.get("task"), r.get("method"), r.get("backend")) != (preset, "setpoint", method, backend):
            continue
        if plant is not None and (r.get("plant_kind") or "real") != plant:
            continue
        if plant is None and r.get("plant_kind"):
            continue
        return None if r.get("error") else r
    return None


def _steps_claim(dms: dict[str, str], dc: dict[str, str], key: str, what: str) -> tuple[str, str]:
    """Verdict and evidence of "collocation converges in fewer steps" from one count column."""
    sd, sc = num(dms.get(key)), num(dc.get(key))
    show = lambda v: "never" if v is None else f"{v:.0f}"  # noqa: E731
    evidence = f"{what}: DMS {show(sd)}, DC {show(sc)}"
    if sc is None:
        return "does not survive", evidence
    if sd is None or sc < sd:
        return "survives", evidence
    return "does not survive", evidence


#: DMS and DC step times come from separate runs (not interleaved: the methods fly different states
#: and grids), which the machine's load can move apart; a speed verdict needs a ratio beyond this.
SEPARATE_RUNS_MARGIN = 1.25


def _speed_claim(dms: dict[str, str], dc: dict[str, str], key: str, what: str) -> tuple[str, str] | None:
    a, b = num(dms.get(key)), num(dc.get(key))
    if not (a and b):
        return None
    ratio = a / b
    if ratio >= SEPARATE_RUNS_MARGIN:
        verdict = "survives"
    elif ratio <= 1 / SEPARATE_RUNS_MARGIN:
        verdict = "does not survive"
    else:
        verdict = "not shown"
    return verdict, f"{what}: DMS {a:.2f} ms, DC {b:.2f} ms (DMS/DC {ratio:.2f})"


def _claim_rows(cl_rows: Rows, label: str, preset: str, plant: str | None, backend: str) -> list[list[str]]:
    dms, dc = _run(cl_rows, preset, plant, "dms", backend), _run(cl_rows, preset, plant, "dc", backend)
    if not (dms and dc):
        return []
    who = _BACKEND_LABEL.get(backend, backend)
    if preset == "authors":
        steps = [
            _steps_claim(dms, dc, "solves_to_0.01m", "solves to 0.01 m"),
            _steps_claim(dms, dc, "converged_in_steps", "their 'converged in'"),
        ]
        speed = _speed_claim(dms, dc, "authors_average_ms", "their average")
    else:
        # the report's method flies the paper and fair tasks briefly (a speed reference): its steps
        # to 0.05 m say nothing, IPOPT's do
        steps = [_steps_claim(dms, dc, "steps_to_converge", "steps to 0.05 m")] if backend == "ipopt" else []
        speed = _speed_claim(dms, dc, "step_ms_median", "median step")
    out = [[label, who, "collocation converges in fewer steps", v, e] for v, e in steps]
    if speed is not None:
        out.append([label, who, "collocation is faster", *speed])
    return out


def claims_table(cl_rows: Rows, backends: tuple[str, ...] = ("ipopt", "baseline")) -> ReportTable:
    """Table E: the report's two claims checked in every configuration, per backend."""
    t = ReportTable(
        "Table E",
        "The report's claims, regenerated in each configuration from the closed-loop runs: 'collocation "
        "converges in fewer steps' (report: 84 DMS, 15 DC) and 'collocation is faster' (report: 75.80 ms "
        "against 31.39 ms). In 'authors' the steps are counted as the authors did (solves to their 0.01 m "
        "tolerance; their stopping rule's count) and the time is their average; in 'paper' and 'fair', "
        "steps to 0.05 m and the median step time. The two methods' times come from separate runs, which "
        f"the machine's load can move: 'not shown' when their ratio is within {SEPARATE_RUNS_MARGIN:g}x.",
        ["configuration", "solver", "claim", "verdict", "evidence"],
    )
    for label, preset, plant in CONFIGURATIONS:
        for backend in backends:
            t.rows += _claim_rows(cl_rows, label, preset, plant, backend)
    return t


def claim_sentences(table: ReportTable) -> list[str]:
    """One sentence per configuration and claim: where it survives and where not."""
    out = []
    for label, _, _ in CONFIGURATIONS:
        for claim in ("collocation converges in fewer steps", "collocation is faster"):
            rows = [r for r in table.rows if r[0] == label and r[2] == claim]
            if not rows:
                continue
            held = sum(r[3] == "survives" for r in rows)
            failed = sum(r[3] == "does not survive" for r in rows)
            verdict = (
                "survives"
                if held == len(rows)
                else "does not survive"
                if failed == len(rows)
                else "is not shown"
                if held == failed == 0
                else "survives partly"
            )
            evidence = "; ".join(f"{r[1]}, {r[4]}" for r in rows)
            out.append(f"The report's claim that {claim} {verdict} in the {label} configuration ({evidence}).")
    return out
