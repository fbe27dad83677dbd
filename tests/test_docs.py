"""Every command block of the README and the docs runs or is checked as written.

The fenced blocks of README.md, CONTRIBUTING.md, datasets_spec/README.md, docs/*.md and
docs/experiments/*.md (the experiment log) are read by language:

* ``bash``: each command line is checked: ``python -m bench ...`` parses with the real
  argument parser, the files and folders it names exist, a dataset name is a known spec;
  ``make T`` names a Makefile target, ``git worktree add`` a commit that exists, a
  ``python -m MODULE`` an importable module, a pip extra one that pyproject.toml declares.
* ``python``: run as a script (in a fresh interpreter, from the repository root).
* ``toml``: parses; an experiment file (``matchers = ...``) loads as a grid.
* ``text`` and ``mermaid``: folder layouts and diagrams, not commands.

A marker in an HTML comment on the line before a block changes what is done with it
(``<!-- doc-test: MODE reason -->``), and says why:

* ``run``: also run each ``python -m bench`` line (cheap ones only: ``list``, ``--help``);
* ``synopsis``: a usage summary with placeholders (``[--seed S]``, ``M``): each
  subcommand exists and each ``--flag`` is one of its options;
* ``needs-data``: names data, runs or a cluster not in the repository (``/path/to/...``,
  ``results/<run-id>``): the lines parse, the paths are not checked;
* ``tested-by tests/FILE.py::TEST``: a test runs it (the test must exist); a python
  block is also compiled.

A block without a language fails the test, so every block says what it is. A generated
page cannot carry markers its generator does not write: ``GENERATED`` gives its mode.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from bench.config import loads_toml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "CONTRIBUTING.md", "datasets_spec/README.md",
        *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md")),
        *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "experiments").glob("*.md"))]
LANGUAGES = {"bash", "python", "toml", "text", "mermaid"}
MODES = {"check", "run", "synopsis", "needs-data", "tested-by"}
FENCE = re.compile(r"^```(?P<lang>[\w-]*)\n(?P<body>.*?)^```\s*$", re.DOTALL | re.MULTILINE)
MARKER = re.compile(r"<!--\s*doc-test:\s*(?P<mode>[\w-]+)\s*(?P<reason>.*?)\s*-->\s*$")
#: Pages written by a generator, and the mode of their blocks: the results page's
#: commands reproduce its tables from run folders that ``make results`` makes (hours of CPU).
GENERATED = {"docs/results.md": ("needs-data", "run folders made by `make results` (bench/results_page.py)"),
             "docs/learning.md": ("needs-data", "run folders made by bench/results_page.py from docs/learning.toml"),
             "docs/results-learned.md": ("needs-data", ("run folders made by `make results-learned` "
                                                        "(bench/results_page.py from docs/results-learned.toml)"))}
#: Options whose value is a file or folder that must exist when a block is checked.
PATH_OPTIONS = {"--config", "--data-root", "--weights", "--baseline"}
#: Subcommands whose positional arguments are run or grid folders.
FOLDER_ARGS = {"table", "plot"}
#: What a ``run`` block may execute: fast and without side effects beyond stdout.
CHEAP = ("list",)


@dataclass
class Block:
    file: str
    line: int
    lang: str
    body: str
    mode: str
    reason: str

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def blocks() -> list[Block]:
    found = []
    for name in DOCS:
        text = (ROOT / name).read_text()
        for m in FENCE.finditer(text):
            line = text[: m.start()].count("\n") + 1
            before = text[: m.start()].rstrip("\n").rsplit("\n", 1)[-1]
            marker = MARKER.search(before)
            mode, reason = (marker.group("mode"), marker.group("reason")) if marker else GENERATED.get(name, ("check", ""))
            found.append(Block(name, line, m.group("lang"), m.group("body"), mode, reason))
    return found


ALL = blocks()


def commands(body: str, synopsis: bool = False) -> list[list[str]]:
    """The block's command lines as argument lists: continuation lines joined (in a
    synopsis also indented ones), comments dropped, ``a ; b`` and ``( cd x && b )``
    split into their commands (in a synopsis ``|`` separates alternatives instead)."""
    joined = re.sub(r"\\\n\s*", " ", body)
    if synopsis:
        joined = re.sub(r"\n[ \t]+", " ", joined)
    separators = {";", "&&", "(", ")"} | (set() if synopsis else {"|"})
    out = []
    for raw in joined.splitlines():
        words = shlex.split(raw, comments=True)
        current: list[str] = []
        for w in [*words, ";"]:
            if w in separators:
                if current:
                    out.append(current)
                current = []
            else:
                current.append(w)
    return out


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from bench.cli import build_parser

    return build_parser()


def subcommand_parser(parser: argparse.ArgumentParser, words: list[str]) -> tuple[argparse.ArgumentParser, list[str]]:
    """The (sub)parser that the leading subcommand words of ``words`` select, and those words."""
    path: list[str] = []
    for w in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or w not in subs[0].choices:
            break
        parser = subs[0].choices[w]
        path.append(w)
    return parser, path


def test_every_block_has_a_language_and_a_known_marker():
    assert len(ALL) > 30  # the files were found and read
    bad = [f"{b.where}: language {b.lang!r}" for b in ALL if b.lang not in LANGUAGES]
    bad += [f"{b.where}: marker {b.mode!r}" for b in ALL if b.mode not in MODES]
    bad += [f"{b.where}: marker {b.mode!r} without a reason" for b in ALL if b.mode in ("needs-data", "tested-by")
            and not b.reason]
    assert not bad, "blocks must say what they are (see tests/test_docs.py):\n" + "\n".join(bad)


def _bench_argv(words: list[str]) -> list[str] | None:
    """The arguments after ``python -m bench`` (any interpreter path), else None."""
    if len(words) >= 3 and words[0].endswith("python") and words[1:3] == ["-m", "bench"]:
        return words[3:]
    return None


def check_bench_line(parser, argv: list[str], block: Block, made: set[str] = frozenset()) -> list[str]:
    """Problems of one ``python -m bench`` line; ``made``: paths an earlier line of the
    block creates (a ``git worktree add`` folder)."""
    problems = []
    if block.mode == "synopsis":
        sub, path = subcommand_parser(parser, argv)
        if not path:
            return [f"no subcommand in {argv}"]
        options = set(sub._option_string_actions)
        for w in argv:
            flag = w.strip("[]").split("=")[0]
            if flag.startswith("--") and flag not in options:
                problems.append(f"`bench {' '.join(path)}` has no option {flag}")
        return problems
    try:
        args = parser.parse_args(argv)
    except SystemExit:
        return [f"does not parse: python -m bench {shlex.join(argv)}"]
    if block.mode == "needs-data":
        return problems
    from bench.datasets import spec_paths

    for flag in PATH_OPTIONS:
        value = getattr(args, flag[2:].replace("-", "_"), None)
        if isinstance(value, str) and value not in made and not (ROOT / value).exists():
            problems.append(f"{flag} {value}: not found (mark the block needs-data if it names data to fetch)")
    for value in (args.dataset if isinstance(getattr(args, "dataset", None), list) else [getattr(args, "dataset", None)]):
        if not value:
            continue
        if value.endswith(".toml") or "/" in value:
            if not (ROOT / value).is_file():
                problems.append(f"--dataset {value}: no such spec file")
        elif value not in spec_paths():
            problems.append(f"--dataset {value}: no such spec name")
    if args.command in FOLDER_ARGS:
        problems += [f"{r}: no such run folder (needs-data?)" for r in args.runs if not (ROOT / r).exists()]
    for plugin in getattr(args, "plugin", []) or []:
        if plugin.endswith(".py") and not (ROOT / plugin).is_file():
            problems.append(f"--plugin {plugin}: not found")
    return problems


def check_other_line(words: list[str], block: Block) -> list[str]:
    head = words[0]
    if head == "make":
        targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.MULTILINE))
        return [f"make {t}: no such Makefile target" for t in words[1:] if t not in targets]
    if head == "cd":
        return []
    if head == ".ci/run":
        return [] if (ROOT / ".ci/run").is_file() else [".ci/run: missing"]
    if words[:3] == ["git", "worktree", "add"]:
        if "--detach" not in words:
            return ["git worktree add without --detach fails when that branch is checked out here"]
        rev = words[-1]
        if (ROOT / ".git").exists():
            found = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"], cwd=ROOT,
                                   capture_output=True, check=False)
            if found.returncode != 0 and rev != "main":  # a shallow CI clone may lack main's name
                return [f"git worktree add ... {rev}: no such commit"]
        return []
    if head.endswith("python") and words[1:2] == ["-m"]:
        module = words[2]
        if module == "pip":
            extras = re.findall(r"\.\[([\w,-]+)\]", " ".join(words))
            declared = set(re.findall(r"^([\w-]+) = \[", (ROOT / "pyproject.toml").read_text(), re.MULTILINE))
            return [f"pip extra {e!r} is not declared in pyproject.toml" for x in extras for e in x.split(",")
                    if e not in declared]
        return [] if importlib.util.find_spec(module) else [f"python -m {module}: no such module"]
    return [f"unchecked command {shlex.join(words)!r}: teach tests/test_docs.py what it is, or mark the block"]


BASH = [b for b in ALL if b.lang == "bash"]


@pytest.mark.parametrize("block", BASH, ids=[b.where for b in BASH])
def test_shell_block(block, parser, capsys):
    problems = []
    if block.mode == "tested-by":
        problems += _tested_by(block)
    else:
        made: set[str] = set()
        for words in commands(block.body, synopsis=block.mode == "synopsis"):
            argv = _bench_argv(words)
            found = check_bench_line(parser, argv, block, made) if argv is not None else check_other_line(words, block)
            if words[:3] == ["git", "worktree", "add"]:
                made.add(words[-2])
            problems += [f"{shlex.join(words)}: {p}" for p in found]
            if block.mode == "run" and argv is not None and not found:
                assert argv[0] in CHEAP or "--help" in argv, f"{block.where}: `run` is for cheap commands, not {argv}"
                from bench.cli import main

                rc = main(argv)
                out = capsys.readouterr().out
                if rc != 0 or not out.strip():
                    problems.append(f"{shlex.join(words)}: exit {rc}, printed {out[-300:]!r}")
    assert not problems, f"{block.where}:\n" + "\n".join(problems)


def _tested_by(block: Block) -> list[str]:
    file, _, test = block.reason.split()[0].partition("::")
    path = ROOT / file
    if not path.is_file() or not re.search(rf"^def {re.escape(test)}\(", path.read_text(), re.MULTILINE):
        return [f"tested-by {block.reason}: no such test"]
    return []


PYTHON = [b for b in ALL if b.lang == "python"]


@pytest.mark.parametrize("block", PYTHON, ids=[b.where for b in PYTHON])
def test_python_block(block, tmp_path):
    compile(block.body, block.where, "exec")
    if block.mode == "tested-by":
        assert not _tested_by(block)
        return
    assert block.mode == "check", f"{block.where}: a python block is run, or tested-by a test"
    script = tmp_path / "snippet.py"
    script.write_text(block.body)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, f"{block.where} fails as a script:\n{proc.stderr[-3000:]}"


TOML = [b for b in ALL if b.lang == "toml"]


@pytest.mark.parametrize("block", TOML, ids=[b.where for b in TOML])
def test_toml_block(block, tmp_path):
    data = loads_toml(block.body)
    if "matchers" in data:
        from bench.grid import load_spec

        path = tmp_path / "experiment.toml"
        path.write_text(block.body)
        spec = load_spec(path)
        assert spec.cells()


@pytest.mark.parametrize(("body", "mode", "problem"), [
    ("python -m bench run --matchr orb", "check", "does not parse"),
    ("python -m bench grid --config docs/no-such-experiment.toml", "check", "not found"),
    ("python -m bench run --dataset no-such-spec", "check", "no such spec name"),
    ("python -m bench run --matcher M [--sed S]", "synopsis", "has no option --sed"),
    ("git worktree add ../base main", "check", "without --detach"),
    ("make no-such-target", "check", "no such Makefile target"),
    ("python -m pip install -e '.[no-such-extra]'", "check", "is not declared"),
    ("rm -rf /", "check", "unchecked command"),
])
def test_the_checker_catches_drift(body, mode, problem, parser):
    block = Block("example.md", 1, "bash", body + "\n", mode, "")
    found = []
    for words in commands(block.body, synopsis=mode == "synopsis"):
        argv = _bench_argv(words)
        found += check_bench_line(parser, argv, block) if argv is not None else check_other_line(words, block)
    assert any(problem in p for p in found), found
