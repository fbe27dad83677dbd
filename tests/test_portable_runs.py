"""Results travel: a run's id depends on what decides its numbers (config, image
content, plugin code), not on where the spec, the data or the plugin file lie."""

import shutil
from pathlib import Path

import cv2
import numpy as np

import bench
from tests.conftest import COUNT_BRIGHT_PLUGIN as PLUGIN
from tests.conftest import textured_rgb


def write_pairs_dataset(folder: Path, seed: int = 1) -> Path:
    """Two pairs of PNGs and a pairs spec beside them, all paths relative."""
    folder.mkdir(parents=True)
    base = textured_rgb(96, 160, seed=seed)
    for k in range(3):
        cv2.imwrite(str(folder / f"{k}.png"), cv2.cvtColor(np.ascontiguousarray(base[:, 8 * k: 8 * k + 128]),
                                                           cv2.COLOR_RGB2BGR))
    spec = folder / "tiny-pairs.toml"
    spec.write_text('name = "tiny-pairs"\nkind = "pairs"\ndescription = "test"\nroot = "."\n'
                    '[[pairs]]\nimage1 = "0.png"\nimage2 = "1.png"\n[[pairs]]\nimage1 = "0.png"\nimage2 = "2.png"\n')
    return spec


def test_same_spec_and_images_in_two_folders_give_one_run_id(tmp_path):
    spec_a = write_pairs_dataset(tmp_path / "checkout-a" / "data")
    spec_b = tmp_path / "elsewhere" / "deeper" / "copy" / "tiny-pairs.toml"
    shutil.copytree(spec_a.parent, spec_b.parent)
    df_a = bench.run("orb", "gray", str(spec_a), workers=0, out=tmp_path / "res-a", progress=False, verbose=False)
    df_b = bench.run("orb", "gray", str(spec_b), workers=0, out=tmp_path / "res-b", progress=False, verbose=False)
    assert df_a.attrs["run_id"] == df_b.attrs["run_id"]
    assert df_a["inliers"].tolist() == df_b["inliers"].tolist()
    # The run folder still says where this copy's data lay, for the reader.
    assert str(spec_b.parent) in (Path(df_b.attrs["run_dir"]) / "config.toml").read_text()

    # Other pixels are another run, even under the same file names and spec.
    edited = cv2.imread(str(spec_b.parent / "2.png"))
    edited[:10] = 0
    cv2.imwrite(str(spec_b.parent / "2.png"), edited)
    df_c = bench.run("orb", "gray", str(spec_b), workers=0, out=tmp_path / "res-b", progress=False, verbose=False)
    assert df_c.attrs["run_id"] != df_a.attrs["run_id"]


def test_a_plugin_file_in_two_folders_gives_one_run_id_and_its_edit_another(tmp_path):
    spec = write_pairs_dataset(tmp_path / "data")
    ids = []
    for where, code in (("a", PLUGIN), ("b/c", PLUGIN), ("d", PLUGIN + "\n# edited\n")):
        plugin = tmp_path / where / "my_matcher.py"
        plugin.parent.mkdir(parents=True)
        plugin.write_text(code)
        df = bench.run("count-bright", "gray", str(spec), workers=0, out=tmp_path / "res", progress=False,
                       verbose=False, plugins=(str(plugin),))
        ids.append(df.attrs["run_id"])
    assert ids[0] == ids[1] != ids[2]


def test_two_checkouts_give_one_run_id(tmp_path):
    """The shipped sample evaluated from two copies of the code (another folder, as a
    second clone or worktree of the same commit would be) gets one run id."""
    import os
    import subprocess
    import sys

    from tests.conftest import ROOT

    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    ids = []
    for name in ("clone-a", "deeper/clone-b"):
        checkout = tmp_path / name
        for part in ("bench", "matchers", "transforms", "datasets_spec"):
            shutil.copytree(ROOT / part, checkout / part, ignore=skip)
        env = {**os.environ, "PYTHONPATH": str(checkout), "BENCH_CACHE": str(tmp_path / f"cache-{len(ids)}")}
        proc = subprocess.run([sys.executable, "-m", "bench", "run", "--dataset", "robotcar-pairs", "--limit", "1",
                               "--height", "96", "--workers", "0", "--quiet", "--out", str(tmp_path / "res")],
                              cwd=checkout, env=env, capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 0, proc.stderr[-2000:]
        line = next(x for x in proc.stdout.splitlines() if x.startswith("run folder: "))
        assert line.startswith(f"run folder: {tmp_path / 'res'}")
        ids.append(Path(line.removeprefix("run folder: ")).name)
    assert ids[0] == ids[1]
