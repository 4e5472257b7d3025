"""The docs say what the repository shows: tables rendered from committed data, tests that exist."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from crazympc.errors import ConfigError
from crazympc.experiments.docs_tables import render_docs, render_page

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_table_in_the_docs_is_the_one_its_data_file_renders():
    assert render_docs(ROOT, check=True) == [], "run `crazympc docs` and commit the pages"


def test_every_test_the_docs_cite_exists():
    defined = set()
    for path in (ROOT / "tests").rglob("test_*.py"):
        defined |= set(re.findall(r"^\s*def (test_\w+)", path.read_text(encoding="utf-8"), flags=re.M))
    cited = {name for page in PAGES for name in re.findall(r"`(test_\w+)`", page.read_text(encoding="utf-8"))}
    assert cited - defined == set()


def test_every_relative_link_in_the_docs_resolves():
    broken = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert broken == []


def _repo(tmp_path: Path, page: str) -> Path:
    (tmp_path / "docs" / "data").mkdir(parents=True)
    (tmp_path / "docs" / "data" / "t.csv").write_text("case,ms\ndms,0.5\ndc,1.25\n")
    (tmp_path / "docs" / "data" / "run.json").write_text(
        json.dumps(
            {
                "date": "2026-12-16T00:00:00Z",
                "provenance": {"cpu": "Test CPU", "cores": 2, "python": "3.11.7", "versions": {"casadi": "3.8.2"}},
            }
        )
    )
    (tmp_path / "docs" / "data" / "report.md").write_text("# R\n\n## Conclusions\n\n- one\n- two\n\n## Next\n\nx\n")
    (tmp_path / "docs" / "page.md").write_text(page)
    return tmp_path


def test_blocks_are_rendered_from_their_files_and_a_stale_one_is_found(tmp_path):
    page = (
        "# P\n<!-- begin csv docs/data/t.csv provenance=docs/data/run.json -->\nold\n<!-- end -->\n"
        "text\n<!-- begin section docs/data/report.md Conclusions -->\n<!-- end -->\n"
    )
    root = _repo(tmp_path, page)
    assert render_docs(root, check=True) == [root / "docs" / "page.md"]
    assert (root / "docs" / "page.md").read_text() == page  # --check writes nothing
    render_docs(root)
    text = (root / "docs" / "page.md").read_text()
    assert "| case | ms |\n|---|---|\n| dms | 0.5 |\n| dc | 1.25 |" in text
    assert "Measured 2026-12-16T00:00:00Z on Test CPU (2 cores), Python 3.11.7, casadi 3.8.2" in text
    assert "- one\n- two\n<!-- end -->" in text and "x\n" not in text.split("Conclusions")[1]
    assert render_docs(root, check=True) == []  # rendering is idempotent
    (root / "docs" / "data" / "t.csv").write_text("case,ms\ndms,0.6\n")  # new data: the page is stale
    assert render_docs(root, check=True) == [root / "docs" / "page.md"]


@pytest.mark.parametrize(
    ("page", "message"),
    [
        ("<!-- begin csv docs/data/t.csv -->\n", "has no '<!-- end -->'"),
        ("<!-- begin plot docs/data/t.csv -->\n<!-- end -->\n", "unknown block kind 'plot'"),
        (
            "<!-- begin csv docs/data/none.csv -->\n<!-- end -->\n",
            "'docs/data/none.csv' named in the docs does not exist",
        ),
        ("<!-- begin section docs/data/report.md Results -->\n<!-- end -->\n", "has no section '## Results'"),
    ],
)
def test_a_bad_block_is_an_error_naming_it(tmp_path, page, message):
    root = _repo(tmp_path, page)
    with pytest.raises(ConfigError, match=re.escape(message)):
        render_page(root, root / "docs" / "page.md")
