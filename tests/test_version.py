"""The version a user sees: ``bench --version``, provenance, and the changelog entry."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import bench

ROOT = Path(__file__).resolve().parents[1]


class TestVersion:
    def test_cli_prints_the_package_version(self):
        out = subprocess.run([sys.executable, "-m", "bench", "--version"], capture_output=True, text=True,
                             timeout=60, check=True)
        assert out.stdout.strip() == f"matchbench {bench.__version__}"

    def test_version_is_semantic(self):
        assert re.fullmatch(r"\d+\.\d+\.\d+", bench.__version__), bench.__version__

    def test_changelog_has_an_entry_for_the_version(self):
        """Bumping the version without saying what changed (or the reverse) fails here."""
        headings = re.findall(r"^## (\S+)", (ROOT / "CHANGELOG.md").read_text(), re.MULTILINE)
        released = [h for h in headings if h != "Unreleased"]
        assert released and released[0] == bench.__version__, (headings, bench.__version__)

    def test_provenance_records_the_code_version(self):
        from bench.store import provenance

        assert provenance(0)["versions"]["matchbench"] == bench.__version__
