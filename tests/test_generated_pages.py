"""The generated results pages cannot drift: every figure of their summary matrix, of the
README's headline blocks and of their Tables I is recomputed from the CSV that the page's
build wrote beside it (committed with it), and the pages keep the layout a reader scans.

These run in CI, which has no run folders: a hand-edited figure in README.md or in a page
fails here. Against the run folders themselves, ``tests/test_docs.py`` rebuilds a page
where they exist (its ``needs-data`` pages).
"""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from bench import results_page

ROOT = Path(__file__).resolve().parent.parent
#: page -> the README block its build writes
PAGES = {"docs/results.md": "headline", "docs/results-learned.md": "headline-learned"}
MAX_HEAD = 24
MAX_WIDTH = 200


def _numbers(page: str) -> pd.DataFrame:
    csv = (ROOT / page).with_suffix(".csv")
    if not csv.is_file():
        pytest.fail(f"{csv.relative_to(ROOT)} is missing: the page's build writes it beside the page; rebuild the page")
    return pd.read_csv(csv, dtype={"sequence": str, "conditions": str, "column": str, "section": str})


def _block(text: str, name: str) -> str:
    match = re.search(rf"<!-- generated:{re.escape(name)}\b[^>]*-->\n(.*?)<!-- /generated:{re.escape(name)} -->", text, re.DOTALL)
    assert match, f"no generated block {name!r}"
    return match.group(1)


def _tables(text: str) -> list[tuple[str, list[str]]]:
    """``(caption, lines)`` of every markdown table: the caption is the last non-empty line before it."""
    out, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            caption = next((ln for ln in reversed(lines[:i]) if ln.strip()), "")
            out.append((caption, lines[i:j]))
            i = j
        else:
            i += 1
    return out


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


@pytest.mark.parametrize("page", PAGES)
def test_the_summary_matrix_is_the_csv_s(page):
    numbers = _numbers(page)
    text = (ROOT / page).read_text()
    want = results_page.summary_matrix(results_page.summary_rows(numbers), list(dict.fromkeys(numbers["section"])))
    summary = text[text.index("## Summary"):]
    assert want in summary, "the page's summary matrix differs from its CSV: rebuild the page, never edit it"
    assert text.index("## Summary") < min(m.start() for m in re.finditer(r"^## (?!Summary)", text, re.MULTILINE))


@pytest.mark.parametrize("page", PAGES)
def test_the_readme_headline_block_is_the_csv_s(page):
    block = _block((ROOT / "README.md").read_text(), PAGES[page])
    assert block == results_page.headline(_numbers(page), page), (
        f"README.md's generated:{PAGES[page]} block differs from {page}'s CSV: rebuild the page "
        "(its build rewrites the block), never edit the block by hand")


def test_the_readme_holds_no_measured_table_outside_generated_blocks():
    text = (ROOT / "README.md").read_text()
    outside = re.sub(r"<!-- generated:(\S+)\b[^>]*-->.*?<!-- /generated:\1 -->", "", text, flags=re.DOTALL)
    figures = [ln for _, lines in _tables(outside) for ln in lines[2:] if re.search(r"\|\s*\**\d+(\.\d+)?", ln)]
    assert not figures, f"README.md has measured figures outside its generated blocks: {figures[:3]}"


@pytest.mark.parametrize("page", PAGES)
def test_every_table_one_cell_is_the_csv_s(page):
    numbers = _numbers(page).set_index(["section", "table", "sequence", "conditions", "column", "figure"])["value"]
    text = (ROOT / page).read_text()
    sections = re.split(r"^## ", text, flags=re.MULTILINE)
    labels = list(dict.fromkeys(_numbers(page)["section"]))
    bodies = [s for s in sections if s.startswith(("Synthetic", "Transfer"))]
    assert len(bodies) == len(labels)
    checked = 0
    for label, body in zip(labels, bodies):
        for caption, lines in _tables(body):
            kind = "I" if caption.startswith("Table I:") else "I verified" if caption.startswith("Table I (verified)") else None
            if kind is None:
                continue
            heads = _cells(lines[0])[1:]
            for line in lines[2:]:
                name, *cells = _cells(line)
                sequence, conditions = name.split(" / ", 1)
                for head, cell in zip(heads, cells):
                    if head == "pairs" or cell == "-":
                        continue
                    mean, std = re.fullmatch(r"\**(\d+) \((\d+)\)\**†?", cell).groups()
                    key = (label, kind, sequence, conditions, head)
                    assert int(mean) == round(numbers[(*key, "mean")]), (page, key, cell)
                    assert int(std) == round(numbers[(*key, "std")]), (page, key, cell)
                    checked += 1
    assert checked > 50


@pytest.mark.parametrize("page", PAGES)
def test_tables_are_narrow_and_their_heads_short(page):
    text = (ROOT / page).read_text()
    for caption, lines in _tables(text):
        wide = max(lines, key=len)
        assert len(wide) <= MAX_WIDTH, f"{page}: a table {len(wide)} characters wide under {caption[:60]!r}"
        if caption.startswith(("Table I", "Table II")):
            long = [h for h in _cells(lines[0]) if len(h) > MAX_HEAD]
            assert not long, f"{page}: header cells longer than {MAX_HEAD} characters: {long}"
