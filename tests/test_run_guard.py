"""``bench.run`` never waits forever on its own run folder: a script without a main
guard is refused with advice, and the run lock has a timeout naming its holder."""

import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

import bench
from bench.config import ConfigError
from bench.store import RunStore
from tests.conftest import ROOT
from tests.test_portable_runs import write_pairs_dataset


def test_script_without_main_guard_runs_in_this_process_and_says_so(tmp_path):
    """Issue 39: a script calling bench.run at its top level works; its workers would
    re-run it, so the run goes on in this process, with one warning naming the script."""
    spec = write_pairs_dataset(tmp_path / "data")
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        import bench
        df = bench.run("orb", "gray", {str(spec)!r}, workers=2, out={str(tmp_path / "res")!r}, progress=False)
        print("finished", len(df))
    """))
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert "finished" in proc.stdout and "Traceback" not in proc.stderr
    note = f'{script} has no `if __name__ == "__main__":` guard, so each would run it again: running in this process'
    assert proc.stderr.count(note) == 1, proc.stderr
    assert time.monotonic() - t0 < 200


def test_a_guard_that_a_top_level_call_escapes_is_still_refused_with_advice(tmp_path):
    """A script with a guard that also calls bench.run above it: the workers' own check stops
    the re-run with advice instead of nesting pools or waiting on the lock."""
    spec = write_pairs_dataset(tmp_path / "data")
    script = tmp_path / "half_guarded.py"
    script.write_text(textwrap.dedent(f"""
        import bench
        bench.run("orb", "gray", {str(spec)!r}, workers=1, out={str(tmp_path / "res")!r}, progress=False)
        if __name__ == "__main__":
            print("finished")
    """))
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode != 0 and "finished" not in proc.stdout
    assert 'Put the call under `if __name__ == "__main__":`' in proc.stderr
    assert str(script) in proc.stderr
    # The same script with the guard runs.
    script.write_text(textwrap.dedent(f"""
        import bench
        if __name__ == "__main__":
            bench.run("orb", "gray", {str(spec)!r}, workers=1, out={str(tmp_path / "res")!r}, progress=False)
            print("finished")
    """))
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert "finished" in proc.stdout


def test_run_lock_times_out_naming_its_holder(tmp_path):
    spec = write_pairs_dataset(tmp_path / "data")
    df = bench.run("orb", "gray", str(spec), workers=0, out=tmp_path / "res", progress=False, verbose=False)
    run_dir = Path(df.attrs["run_dir"])
    held, release = threading.Event(), threading.Event()

    def hold():
        with RunStore(run_dir.parent, run_dir.name, {}, "").lock():
            held.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        held.wait(10)
        t0 = time.monotonic()
        with pytest.raises(ConfigError, match=r"another run of this config is writing here \(pid \d+ on .*still "
                                              r"after 0\.5 s.*--lock-timeout"):
            bench.run("orb", "gray", str(spec), workers=0, out=tmp_path / "res", progress=False, verbose=False,
                      lock_timeout=0.5)
        assert 0.4 < time.monotonic() - t0 < 20
    finally:
        release.set()
        holder.join()
    # Released: the same run goes through and reuses every pair.
    again = bench.run("orb", "gray", str(spec), workers=0, out=tmp_path / "res", progress=False, verbose=False,
                      lock_timeout=0.5)
    assert again["inliers"].tolist() == df["inliers"].tolist()
    assert not (run_dir / ".lock-holder").exists()
