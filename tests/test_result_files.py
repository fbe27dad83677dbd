"""Result files any tool can read: strict JSON records, TOML without made-up nulls,
the usual file mode; the CLI says where the run folder is."""

import json
import os
import stat
from pathlib import Path

from bench.cli import main
from bench.config import dump_toml, load_toml
from tests.test_portable_runs import write_pairs_dataset


def _reject(constant):
    raise ValueError(f"bare {constant} in a JSON record")


def test_run_files_are_strict_json_plain_toml_and_shareable(tmp_path, capsys):
    spec = write_pairs_dataset(tmp_path / "data")
    old = os.umask(0o022)
    try:
        rc = main(["run", "--dataset", str(spec), "--workers", "0", "--out", str(tmp_path / "res"), "--quiet"])
    finally:
        os.umask(old)
    assert rc == 0
    (run_dir,) = (tmp_path / "res").iterdir()
    assert f"run folder: {run_dir}" in capsys.readouterr().out.splitlines()
    records = [json.loads(line, parse_constant=_reject) for line in (run_dir / "pairs.jsonl").read_text().splitlines()]
    assert len(records) == 2 and all(r["qx"] is None for r in records)  # a pairs dataset has no positions
    text = (run_dir / "config.toml").read_text()
    assert '"none"' not in text
    config = load_toml(run_dir / "config.toml")
    assert "weights" not in config["transform"] and config["protocol"].get("limit") is None
    for name in ("config.toml", "pairs.jsonl", "pairs.csv", "summary.md", "provenance.json"):
        assert stat.S_IMODE((run_dir / name).stat().st_mode) == 0o644, name
    # A rerun reads the null records back and reuses them.
    assert main(["run", "--dataset", str(spec), "--workers", "0", "--out", str(tmp_path / "res"), "--quiet"]) == 0
    prov = json.loads((run_dir / "provenance.json").read_text())
    assert (prov["pairs_reused"], prov["pairs_evaluated"]) == (2, 0)


def test_dump_toml_leaves_none_out():
    assert dump_toml({"a": None, "b": 1, "t": {"c": None, "d": "x"}}) == 'b = 1\n\n[t]\nd = "x"\n'


def test_written_files_follow_the_umask(tmp_path):
    from bench.store import atomic_write

    atomic_write(Path(tmp_path / "f.txt"), "x")
    assert stat.S_IMODE((tmp_path / "f.txt").stat().st_mode) == 0o666 & ~_current_umask()


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
