"""Tables and files of ``crazympc bench``."""

from __future__ import annotations

import json
from pathlib import Path

from crazympc.experiments.bench import BenchRow
from crazympc.records import jsonable, provenance, write_atomic


def _ms(stats: object, key: str = "median") -> str:
    if not isinstance(stats, dict) or stats.get(key) is None:
        return "-"
    v = stats[key]
    return f"{v:.3f}" if v < 10 else f"{v:.1f}"


def _num(v: object, fmt: str = "{:.0f}") -> str:
    return "-" if v is None else fmt.format(v)


def bench_markdown(rows: list[BenchRow]) -> str:
    """The benchmark as a Markdown table (per-step times in ms)."""
    head = (
        "| case | backend | HPIPM | step ms median | p95 | max | latency ms median | prepare ms median | iterations | "
        "failures | steps to 0.05 m | max violation | plant bound excursion | open-loop ms median | "
        "build s cold / cached | speed-up step | speed-up open loop |"
    )
    lines = [head, "|" + "---|" * 17]
    for r in rows:
        x = r.results
        if "error" in x:
            lines.append(f"| {r.case} | {r.backend} | error: {x['error']} |" + " |" * 15)
            continue
        closed = isinstance(x.get("latency_ms"), dict)
        viol = x.get("max_violation_applied")
        lines.append(
            "| "
            + " | ".join(
                [
                    r.case,
                    r.backend,
                    x.get("hpipm_build") or "-",
                    _ms(x.get("step_total_ms")),
                    _ms(x.get("step_total_ms"), "p95"),
                    _ms(x.get("step_total_ms"), "max"),
                    _ms(x.get("latency_ms")),
                    _ms(x.get("prepare_ms")),
                    _num(x.get("iterations_median"), "{:.0f}"),
                    _num(x.get("failures")) if closed else "-",
                    _num(x.get("steps_to_converge")) if closed else x.get("closed_loop", "-"),
                    "-" if viol is None else f"{viol:.1e}",
                    _num(x.get("plant_bound_excursion"), "{:.1e}") if closed else "-",
                    _ms(x.get("open_loop_ms")),
                    f"{x['build_cold_s']:.2f} / {x['build_cached_s']:.2f}",
                    _num(x.get("speedup_step_total"), "{:.1f}x"),
                    _num(x.get("speedup_open_loop"), "{:.1f}x"),
                ]
            )
            + " |"
        )
    return "\n".join(lines)


def write_bench(rows: list[BenchRow], out_dir: Path, quick: bool, repeats: int, loops: int = 1) -> dict[str, Path]:
    """Write ``bench.json`` (every measurement, with provenance) and ``bench.md`` atomically."""
    data = {
        "quick": quick,
        "repeats": repeats,
        "loops": loops,
        "provenance": provenance(),
        "rows": [{"case": r.case, "backend": r.backend, **r.results} for r in rows],
    }
    paths = {"json": out_dir / "bench.json", "md": out_dir / "bench.md"}
    write_atomic(paths["json"], json.dumps(jsonable(data), indent=2) + "\n")
    prov = data["provenance"]
    header = (
        f"crazympc bench{' --quick' if quick else ''} on {prov['cpu']} ({prov['cores']} cores), "
        f"CasADi {prov['versions']['casadi']}, Python {prov['python']}\n\n"
    )
    write_atomic(paths["md"], header + bench_markdown(rows) + "\n")
    return paths
