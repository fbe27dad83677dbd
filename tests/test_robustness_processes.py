"""Process-level robustness of `bench run` (issue 12), end to end in subprocesses:
SIGTERM stops a run as Ctrl-C does (workers gone, records kept, rerun resumes), and
a plugin that cannot start in the worker processes fails the run once, clearly,
instead of being blamed on every pair."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import bench
from tests.test_robustness import write_pairs

ROOT = Path(__file__).resolve().parents[1]

# Every test here runs `bench run` in a child process with its own worker pool and waits on
# sleeping pairs: seconds each, on any machine.
pytestmark = pytest.mark.slow

SLOW = '''
import multiprocessing, os, time
import numpy as np
from bench.matching import Matcher, MatchResult
from bench.registry import register

@register("matcher", "sleepy")
class Sleepy(Matcher):
    """Sleeps per pair and leaves its pid in pid_dir; with fail_in_workers it cannot start in a worker."""
    description = "test plugin"
    default_conf = {"seconds": 0.5, "pid_dir": "", "fail_in_workers": False, "done_dir": ""}

    def __init__(self, seed=0, **conf):
        super().__init__(seed, **conf)
        if self.conf["fail_in_workers"] and multiprocessing.current_process().name != "MainProcess":
            raise RuntimeError("this plugin cannot start in a worker")

    def _match(self, img1, img2):
        if self.conf["pid_dir"]:
            open(os.path.join(self.conf["pid_dir"], str(os.getpid())), "w").close()
        time.sleep(self.conf["seconds"])
        if self.conf["done_dir"]:  # one file per finished pair
            open(os.path.join(self.conf["done_dir"], f"{os.getpid()}-{time.monotonic_ns()}"), "w").close()
        pts = np.zeros((3, 2), np.float32)
        return MatchResult.from_point_matches(pts, pts, np.ones(3, bool))
'''


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] != "Z"
    except OSError:
        return False


def _start_sleepy_run(plugin: Path, spec: Path, out: Path, *matcher_opts: str) -> subprocess.Popen:
    """``bench run`` of the sleepy plugin on 2 workers in a child process, to be signalled."""
    cmd = [sys.executable, "-m", "bench", "run", "--plugin", str(plugin), "--matcher", "sleepy",
           *(a for opt in matcher_opts for a in ("--matcher-opt", opt)), "--dataset", str(spec), "--workers", "2",
           "--out", str(out), "--quiet"]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_sigterm_stops_workers_keeps_records_and_resumes(tmp_path):
    plugin = tmp_path / "sleepy.py"
    plugin.write_text(SLOW)
    spec = write_pairs(tmp_path / "data", n=12, bad=-1)
    pids = tmp_path / "pids"
    pids.mkdir()
    out = tmp_path / "out"
    proc = _start_sleepy_run(plugin, spec, out, f"pid_dir={str(pids)!r}")
    deadline = time.time() + 180
    records = None
    while time.time() < deadline:
        found = list(out.glob("*/pairs.jsonl"))
        if found and found[0].read_text().count("\n") >= 2:
            records = found[0]
            break
        time.sleep(0.2)
    assert records is not None, proc.communicate(timeout=30)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted: finished pairs are kept" in err and "Traceback" not in err
    workers = [int(p.name) for p in pids.iterdir()]
    assert len(workers) == 2 and proc.pid not in workers
    time.sleep(1.0)
    assert not any(_alive(p) for p in workers)
    kept = [json.loads(line) for line in records.read_text().splitlines()]
    assert 2 <= len(kept) < 12 and not (records.parent / "summary.md").exists()
    df = bench.run("sleepy", "gray", str(spec), workers=0, out=out, progress=False, verbose=False,
                   plugins=(str(plugin),), matcher_conf={"pid_dir": str(pids)})
    prov = json.loads((records.parent / "provenance.json").read_text())
    assert prov["pairs_reused"] == len(kept) and len(df) == 12


def test_plugin_that_cannot_start_in_workers_fails_once(tmp_path):
    from bench.executor import WorkerDied

    plugin = tmp_path / "sleepy.py"
    plugin.write_text(SLOW)
    spec = write_pairs(tmp_path / "data", n=4, bad=-1)
    t0 = time.perf_counter()
    with pytest.raises(WorkerDied, match="the worker processes could not start: their initializer failed"):
        bench.run("sleepy", "gray", str(spec), workers=2, out=tmp_path / "out", progress=False, verbose=False,
                  plugins=(str(plugin),), matcher_conf={"fail_in_workers": True, "seconds": 0.0})
    assert time.perf_counter() - t0 < 120
    (run_dir,) = (tmp_path / "out").iterdir()
    assert not (run_dir / "pairs.jsonl").exists() or not (run_dir / "pairs.jsonl").read_text()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["TERM", "INT", "KILL"])
def test_finished_pairs_of_units_in_flight_are_kept(tmp_path, sig):
    """24 pairs in affinity units of 8 on 2 workers, 1 s each: no unit is finished when the
    run is stopped, yet every pair finished by then is in pairs.jsonl."""
    plugin = tmp_path / "sleepy.py"
    plugin.write_text(SLOW)
    spec = write_pairs(tmp_path / "data", n=24, bad=-1)
    done = tmp_path / "done"
    done.mkdir()
    out = tmp_path / "out"
    proc = _start_sleepy_run(plugin, spec, out, f"done_dir={str(done)!r}", "seconds=1.0")
    deadline = time.time() + 180
    while time.time() < deadline and len(list(done.iterdir())) < 4:
        time.sleep(0.05)
    finished = len(list(done.iterdir()))
    assert finished >= 4, proc.communicate(timeout=30)
    time.sleep(0.3)  # the last finished pair's record on its way
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == (-9 if sig == signal.SIGKILL else 130), err
    (records,) = out.glob("*/pairs.jsonl")
    kept = [json.loads(line)["pair_id"] for line in records.read_text().splitlines()]
    assert len(set(kept)) == len(kept) and finished <= len(kept) < 16, (finished, kept)
    # (before: records came back per unit of 8 pairs, so none of these was kept)


@pytest.mark.parametrize("fault, message", [("raise", "RuntimeError: plugin bug on this pair"),
                                            ("exit", "SystemExit: 3")])
def test_an_early_stop_of_the_pool_prints_one_error_line(tmp_path, fault, message):
    """Issue 39: when a worker-pool run stopped early, the closed result generator yielded
    again, and "Exception ignored ... RuntimeError: generator ignored GeneratorExit" came
    before the error line."""
    from tests.test_robustness import FAULTY

    plugin = tmp_path / "faulty.py"
    plugin.write_text(FAULTY)
    spec = write_pairs(tmp_path / "data", n=6, bad=1)
    proc = subprocess.run([sys.executable, "-m", "bench", "run", "--plugin", str(plugin), "--matcher", "faulty",
                           "--matcher-opt", f"fault={fault}", "--dataset", str(spec), "--workers", "2", "--quiet",
                           "--fail-fast", "--out", str(tmp_path / "out")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 1, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("[bench] ")]  # the run's header line
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and "stopped at the first failed pair (--fail-fast)" in lines[0]
    assert message in lines[0] and "Traceback" not in proc.stderr


API_SCRIPT = """import bench
df = bench.run("orb", "gray", {spec!r}, workers=2, out={out!r}, progress=False, verbose=False)
print("pairs", len(df))
"""


@pytest.mark.parametrize("how", ["stdin", "stdin-guarded", "-c"])
def test_the_python_api_from_a_script_that_cannot_be_reimported(tmp_path, how):
    """Issue 39: from stdin (``python - < script.py``), guarded or not, every worker failed
    to re-import ``<stdin>``, with two tracebacks ending in "worker processes died while
    starting". Such a run goes on in this process and says so; ``-c`` keeps its workers."""
    spec = write_pairs(tmp_path / "data", n=3, bad=-1)
    code = API_SCRIPT.format(spec=str(spec), out=str(tmp_path / "out"))
    if how == "stdin-guarded":
        code = "def main():\n" + "".join(f"    {line}\n" for line in code.splitlines()) + \
            'if __name__ == "__main__":\n    main()\n'
    argv, stdin = ([sys.executable, "-c", code], None) if how == "-c" else ([sys.executable, "-"], code)
    proc = subprocess.run(argv, input=stdin, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("pairs 3") and "Traceback" not in proc.stderr
    note = "[bench] warning: worker processes re-import the main script, and <stdin> is not a file they can read"
    if how == "-c":
        assert "re-import" not in proc.stderr  # nothing to re-import: real worker processes
    else:
        assert proc.stderr.count(note) == 1 and "running in this process, as --workers 0" in proc.stderr
