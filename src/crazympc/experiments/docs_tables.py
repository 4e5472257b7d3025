"""Tables in the docs, rendered from committed data files (``crazympc docs``).

A measured number in ``docs/*.md`` stands inside a block that names the data file it comes from::

    <!-- begin csv docs/data/robustness/summary.csv provenance=docs/data/robustness/sweep.json -->
    ...the table, written by ``crazympc docs``...
    <!-- end -->

``crazympc docs`` rewrites every block's body from its file; ``crazympc docs --check`` changes nothing
and fails when a body differs from what its file renders (a test runs it on the repository), so a table
in the docs is always the one its data file gives. Kinds:

* ``csv PATH [provenance=JSON]``: the CSV as a Markdown table; with ``provenance=``, a line naming the
  run's date, CPU, core count and library versions read from that JSON (its ``provenance`` key, and
  ``started``/``date`` where present).
* ``bench PATH``: a ``crazympc bench --out`` JSON file, rendered as ``crazympc bench --markdown`` does.
* ``section PATH HEADING``: the section of a Markdown file under ``## HEADING`` (up to the next
  heading of that level), e.g. the conclusions of a study's ``report.md``.

Paths are relative to the repository root (the folder that holds ``docs/``).
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from crazympc.errors import ConfigError
from crazympc.experiments.bench_report import bench_markdown, load_bench
from crazympc.records import write_atomic

BEGIN = re.compile(r"^<!-- begin (?P<kind>[a-z]+) (?P<args>[^>]*?) -->$")
END = "<!-- end -->"


@dataclass(frozen=True)
class Block:
    """One rendered block of a docs page: its kind, arguments and where its body stands (line numbers)."""

    page: Path
    kind: str
    args: tuple[str, ...]
    options: dict[str, str]
    begin: int
    end: int


def find_blocks(page: Path) -> list[Block]:
    """The blocks of one Markdown page, in order.

    Raises:
        ConfigError: a block without its end, or of an unknown kind.
    """
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = BEGIN.match(lines[i].strip())
        if m:
            j = next((k for k in range(i + 1, len(lines)) if lines[k].strip() == END), None)
            if j is None:
                raise ConfigError(f"{page}:{i + 1}: '<!-- begin {m['kind']} ...' has no '{END}'")
            if m["kind"] not in RENDERERS:
                raise ConfigError(f"{page}:{i + 1}: unknown block kind {m['kind']!r}; allowed: {sorted(RENDERERS)}")
            words = m["args"].split()
            args = tuple(w for w in words if "=" not in w)
            options = dict(w.split("=", 1) for w in words if "=" in w)
            blocks.append(Block(page, m["kind"], args, options, i, j))
            i = j
        i += 1
    return blocks


def _read(root: Path, rel: str) -> Path:
    path = root / rel
    if not path.is_file():
        raise ConfigError(f"data file {rel!r} named in the docs does not exist (under {root})")
    return path


def provenance_line(root: Path, rel: str) -> str:
    """'Measured <date> on <CPU> (<n> cores), Python x, casadi y, ...' from a JSON file with provenance."""
    data = json.loads(_read(root, rel).read_text(encoding="utf-8"))
    prov = data.get("provenance", {})
    versions = prov.get("versions", {})
    libs = ", ".join(f"{k} {v}" for k, v in versions.items() if v and k != "crazympc")
    date = prov.get("date") or data.get("date") or data.get("started") or "an unrecorded date"
    return (
        f"Measured {date} on {prov.get('cpu', 'an unnamed CPU')} ({prov.get('cores', '?')} cores), "
        f"Python {prov.get('python', '?')}, {libs} (`{rel}`)."
    )


def render_csv(root: Path, block: Block) -> str:
    (rel,) = block.args
    with _read(root, rel).open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ConfigError(f"data file {rel!r} is empty")
    head, body = rows[0], rows[1:]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in body]
    if "provenance" in block.options:
        lines = [provenance_line(root, block.options["provenance"]), "", *lines]
    return "\n".join(lines)


def render_bench(root: Path, block: Block) -> str:
    (rel,) = block.args
    return bench_markdown(load_bench(_read(root, rel))).rstrip("\n")


def render_section(root: Path, block: Block) -> str:
    rel, *heading = block.args
    title = " ".join(heading)
    text = _read(root, rel).read_text(encoding="utf-8").splitlines()
    start = next((i for i, line in enumerate(text) if line.strip() == f"## {title}"), None)
    if start is None:
        raise ConfigError(f"data file {rel!r} has no section '## {title}'")
    end = next((i for i in range(start + 1, len(text)) if text[i].startswith("## ")), len(text))
    return "\n".join(text[start + 1 : end]).strip("\n")


RENDERERS: dict[str, Callable[[Path, Block], str]] = {
    "csv": render_csv,
    "bench": render_bench,
    "section": render_section,
}


def render_page(root: Path, page: Path) -> str:
    """The page's text with every block's body rendered from its data file."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out, last = [], 0
    for block in find_blocks(page):
        out += lines[last : block.begin + 1]
        out += RENDERERS[block.kind](root, block).splitlines()
        last = block.end
    out += lines[last:]
    return "\n".join(out) + "\n"


def render_docs(root: Path, check: bool = False) -> list[Path]:
    """Render every block of ``root/docs/*.md`` and ``root/README.md``; returns the pages that changed
    (with ``check``, that would change; nothing is written)."""
    pages = [p for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))] if p.is_file()]
    changed = []
    for page in pages:
        text = render_page(root, page)
        if text != page.read_text(encoding="utf-8"):
            changed.append(page)
            if not check:
                write_atomic(page, text)
    return changed
