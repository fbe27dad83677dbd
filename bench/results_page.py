"""``docs/results.md`` from run folders: ``make results`` / ``python -m bench.results_page``.

The page is generated, never edited by hand. ``docs/results.toml`` lists its tables
(dataset, matcher, transforms) and the paper's figures they are compared with; for each
table this module runs the missing runs through :func:`bench.evaluate.run` (finished
run folders are reused by the run store), merges them with :func:`bench.report.tables`
(the Tables I and II of ``bench table``), adds each transform's mean inliers as a ratio
to Gray's (a table of the same module), and writes the page with the
commit, the commands and the machine that produced every table.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd

from bench.config import ConfigError, load_toml
from bench.store import atomic_write, git_state

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "docs" / "results.toml"
DEFAULT_OUTPUT = ROOT / "docs" / "results.md"
TABLE_FIELDS = {"heading", "dataset", "matcher", "transforms", "text", "paper"}


def _tables(config: dict, path: Path) -> list[dict[str, Any]]:
    tables = config.get("table")
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{path}: no [[table]] entries; each needs heading, dataset, matcher, transforms")
    for i, t in enumerate(tables):
        unknown = set(t) - TABLE_FIELDS
        if unknown:
            raise ConfigError(f"{path}: table[{i}] has unknown fields {sorted(unknown)}; allowed: {sorted(TABLE_FIELDS)}")
        for key in ("heading", "dataset", "matcher", "transforms"):
            if key not in t:
                raise ConfigError(f"{path}: table[{i}] is missing '{key}'")
        if "gray" not in t["transforms"]:
            raise ConfigError(f"{path}: table[{i}] must include 'gray' (the ratios are to Gray)")
    return tables


def run_command(table: dict, transform: str) -> str:
    """The ``bench run`` command line that produces one column of ``table``."""
    return (f"python -m bench run --dataset {shlex.quote(table['dataset'])} --matcher {shlex.quote(table['matcher'])} "
            f"--transform {shlex.quote(transform)}")


def ratios_to_gray(runs: list[tuple[str, pd.DataFrame]]) -> str:
    """Markdown table: each transform's mean inliers / Gray's, per (sequence, conditions),
    from the means of Table I (:func:`bench.report.table_one`)."""
    from bench.report import render, table_one

    means = table_one(runs)[0]
    gray = means["gray"]
    ratio = means.drop(columns="gray").div(gray.where(gray > 0), axis=0)
    cells = ratio.map(lambda v: "-" if pd.isna(v) else f"{v:.2f}x")
    return render(cells, cells.map(lambda _: False), "md", "Mean inliers relative to Gray (same pairs, same matcher)")


def build_table(table: dict, results: Path, workers: int | None, run_missing: bool) -> str:
    from bench.evaluate import run
    from bench.report import column_labels, load_run, tables

    dirs: list[Path] = []
    for transform in table["transforms"]:
        if run_missing:
            df = run(table["matcher"], transform, table["dataset"], out=results, workers=workers, progress=False,
                     no_train=False)
            dirs.append(Path(df.attrs["run_dir"]))
        else:
            found = sorted(results.glob(f"{table['dataset']}-{table['matcher']}-{transform}-*"),
                           key=lambda p: p.stat().st_mtime)
            if not found:
                raise ConfigError(f"no run folder for {run_command(table, transform)} under {results}; "
                                  "run without --no-run to create it")
            dirs.append(found[-1])
    loaded = [load_run(d) for d in dirs]
    runs = [(label, pairs) for label, (_, _, pairs) in zip(column_labels([c for _, c, _ in loaded]), loaded)]
    commits, reused, total = [], 0, 0
    for d in dirs:
        prov = json.loads((d / "provenance.json").read_text())
        git = prov.get("git", {})
        commits.append(f"{git.get('commit', 'unknown')[:12]}{' (dirty)' if git.get('dirty') else ''}")
        reused += int(prov.get("pairs_reused", 0))
        total += int(prov.get("pairs_reused", 0)) + int(prov.get("pairs_evaluated", 0))
    cmd_runs = "\n".join(run_command(table, t) for t in table["transforms"])
    cmd_table = "python -m bench table " + " ".join(shlex.quote(str(d.relative_to(results.parent)) if d.is_relative_to(results.parent) else str(d)) for d in dirs)
    parts = [f"## {table['heading']}\n"]
    if table.get("text"):
        parts.append(table["text"].strip() + "\n")
    parts.append(tables(runs, "md"))
    parts.append(ratios_to_gray(runs))
    if table.get("paper"):
        parts.append("The paper's figures for comparison (Clement et al., RA-L 2020):\n\n" + table["paper"].strip() + "\n")
    # A run folder is keyed by its config, not by the code: pairs reused from an earlier
    # run were computed by whatever commit wrote them, so say how many there are.
    reuse = f"; {reused} of {total} pairs reused from earlier runs of the same configs" if reused else ""
    parts.append("Produced by (runs at commit " + ", ".join(sorted(set(commits))) + reuse + "):\n\n```bash\n"
                 + cmd_runs + "\n" + cmd_table + "\n```\n")
    return "\n".join(parts)


def build_page(config_path: Path, results: Path, workers: int | None, run_missing: bool) -> str:
    config = load_toml(config_path)
    tables = _tables(config, config_path)
    git = git_state()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    head = [
        "# Results",
        "",
        ("<!-- Generated by `make results` (python -m bench.results_page) from docs/results.toml and the run "
         "folders it lists. Do not edit by hand: edit docs/results.toml and regenerate. -->"),
        "",
        (f"Generated {started} at commit `{git['commit'][:12]}`{' (uncommitted changes)' if git.get('dirty') else ''} "
         f"on {platform.machine()} ({platform.python_implementation()} {platform.python_version()}) by "
         "`make results`."),
        "",
    ]
    if config.get("intro"):
        head += [config["intro"].strip(), ""]
    body = [build_table(t, results, workers, run_missing) for t in tables]
    tail = [config["outro"].strip() + "\n"] if config.get("outro") else []
    return "\n".join(head) + "\n" + "\n".join(body) + ("\n" + "\n".join(tail) if tail else "")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.results_page", description=__doc__.splitlines()[0])
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="tables to show (default docs/results.toml)")
    p.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="page to write (default docs/results.md)")
    p.add_argument("--results", type=Path, default=ROOT / "results", help="run folders (default results/)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--no-run", action="store_true", help="only read existing run folders (newest per column)")
    args = p.parse_args(argv)
    try:
        text = build_page(args.config, args.results.resolve(), args.workers, not args.no_run)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    atomic_write(args.output, text)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
