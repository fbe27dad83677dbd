"""The run store: ``results/<run-id>/`` with the resolved config, provenance, per-pair
records and summaries. Files are written atomically (temporary file, then rename) so
an interrupted run never leaves a half-written summary; per-pair records are appended
to ``pairs.jsonl`` as they finish so a rerun of the same config resumes."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

from bench.config import ConfigError, dump_toml, load_toml

PACKAGES = ("matchbench", "numpy", "torch", "opencv-contrib-python-headless", "kornia", "pandas", "scipy", "numba")


def atomic_write(path: Path, text: str | bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode() if isinstance(text, str) else text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def git_state() -> dict[str, Any]:
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        if commit.returncode == 0:
            return {"commit": commit.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.TimeoutExpired):
        pass
    return {"commit": "unknown", "dirty": None}


def provenance(seed: int, extra: dict | None = None) -> dict[str, Any]:
    import cv2

    from bench import __version__

    versions: dict[str, str | None] = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    # An editable install's metadata keeps the version it was installed with; the code's own is current.
    versions["matchbench"] = __version__
    build = next((ln.strip() for ln in cv2.getBuildInformation().splitlines() if "General configuration" in ln), cv2.__version__)
    device = {"platform": platform.platform(), "machine": platform.machine(), "python": sys.version.split()[0],
              "cpus": os.cpu_count()}
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        device["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"git": git_state(), "versions": versions, "opencv_build": build, "device": device, "seed": seed,
            "argv": sys.argv, **(extra or {})}


class RunStore:
    """One run's folder. ``open`` refuses a folder whose stored config differs."""

    def __init__(self, root: Path, run_id: str, config: dict, config_hash: str) -> None:
        self.dir = Path(root) / run_id
        self.run_id = run_id
        self.config = config
        self.config_hash = config_hash

    @property
    def records_path(self) -> Path:
        return self.dir / "pairs.jsonl"

    def open(self) -> None:
        cfg_path = self.dir / "config.toml"
        if cfg_path.is_file():
            stored = load_toml(cfg_path).get("config_hash")
            if stored != self.config_hash:
                raise ConfigError(
                    f"{cfg_path}: this run folder holds results of a different config (hash {stored}, "
                    f"now {self.config_hash}); remove the folder or choose another --out"
                )
        else:
            atomic_write(cfg_path, dump_toml({"config_hash": self.config_hash, **self.config}))

    def finished(self) -> dict[str, dict]:
        """Records of pairs already evaluated by an earlier (possibly interrupted) run."""
        done: dict[str, dict] = {}
        if self.records_path.is_file():
            with open(self.records_path) as fh:
                for line in fh:
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:  # a line cut by an interruption
                        continue
                    done[rec["pair_id"]] = rec
        return done

    def append(self, records: Iterable[dict]) -> None:
        with open(self.records_path, "a") as fh:
            for rec in records:
                fh.write(json.dumps(rec) + "\n")
                fh.flush()

    def write(self, name: str, text: str) -> None:
        atomic_write(self.dir / name, text)
