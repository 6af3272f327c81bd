"""The core install: reorientation's learning side runs without the planning stack ([tables]) or Ray.

The blocked packages are hidden from a subprocess by a ``sys.meta_path`` finder (they are
installed system-wide here, so a venv cannot leave them out); the shipped clouds
(`tasks.reorientation.clouds`) stand in for trimesh's surface sampling.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fapl_jax.errors import UserError
from tasks.reorientation import clouds, learning

ROOT = Path(__file__).resolve().parents[2]
PLANNING = "trimesh,manifold3d,fcl,ompl,networkx,numba,llvmlite"
BLOCKER = """
import importlib.abc, os, runpy, sys
BLOCK = set(os.environ["BLOCK"].split(","))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
sys.meta_path.insert(0, Block())
sys.argv = sys.argv[1:]
try:
    runpy.run_module(sys.argv[0], run_name="__main__") if sys.argv[0] != "evaluate.py" else \\
        runpy.run_path("evaluate.py", run_name="__main__")
finally:
    print("imported:", sorted(m for m in sys.modules if m.split(".")[0] in BLOCK))
"""


def _blocked(block: str, *args, timeout=900):
    env = dict(os.environ, BLOCK=block)
    return subprocess.run([sys.executable, "-c", BLOCKER, *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.skipif(not (ROOT / "data/reorientation/checkpoints/manifest.json").is_file(),
                    reason="no shipped reorientation checkpoints")
def test_evaluate_reorientation_without_planning_stack_or_ray(tmp_path):
    r = _blocked(PLANNING + ",ray", "evaluate.py", "--task", "reorientation", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "imported: []" in r.stdout
    res = json.loads((tmp_path / "results.json").read_text())
    man = json.loads((ROOT / "data/reorientation/checkpoints/manifest.json").read_text())
    assert res["pi0"]["top1_pass"] == pytest.approx(man["pi0"]["test_top1_pass"], abs=1e-12)
    assert {"RE", "LPRE", "SP", "FMP-1", "FMP-2", "Oracle"} <= set(res["methods"])


def test_ray_backend_without_ray_is_a_one_line_error(tmp_path):
    r = _blocked("ray", "tasks.reorientation.generate", "--split", "test", "--num-samples", "1",
                 "--backend", "ray", "--out", str(tmp_path / "o"), timeout=300)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        'error: --backend ray needs Ray: pip install -e ".[ray]" (or use --backend local)']
    assert not (tmp_path / "o").exists()


def test_shipped_clouds_equal_trimesh_sampling():
    from tasks.reorientation.pointclouds import object_points
    from tasks.reorientation.selfassess.objects import get_objects, object_set_hash

    objects = get_objects()
    stored = clouds.load({"object_set_hash": object_set_hash(objects)})
    assert stored is not None and stored.dtype == np.float32 and stored.shape == (21, 128, 3)
    assert stored.tobytes() == object_points([o.mesh for o in objects]).tobytes()


def test_clouds_of_other_objects_fall_back_and_bad_files_fail(tmp_path):
    assert clouds.load({"object_set_hash": "other meshes"}) is None
    assert clouds.load({}, tmp_path) is None                            # no file: sample the meshes
    (tmp_path / clouds.FILE).write_bytes((clouds.CLOUDS / clouds.FILE).read_bytes()[:-10])
    (tmp_path / "manifest.json").write_text((clouds.CLOUDS / "manifest.json").read_text())
    with pytest.raises(UserError, match="sha256 differs.*python -m tasks.reorientation.clouds"):
        clouds.load({}, tmp_path)


def test_missing_planning_stack_without_clouds_names_the_extra():
    r = _blocked(PLANNING, "tasks.reorientation.clouds", "--out", "/nonexistent/never", timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].endswith('pip install -e ".[tables]"')
    code = ("from tasks.reorientation import learning\n"
            "from fapl_jax.errors import UserError\n"
            "try:\n    learning.load_geometry({'object_set_hash': 'not shipped'})\n"
            "except UserError as e:\n    print('USERERROR', e)\n")
    finder = BLOCKER.split("sys.argv = ")[0]
    r = subprocess.run([sys.executable, "-c", finder + code], cwd=ROOT, env=dict(os.environ, BLOCK=PLANNING),
                       capture_output=True, text=True, timeout=300)
    assert "USERERROR" in r.stdout and 'pip install -e ".[tables]"' in r.stdout, r.stderr[-2000:]


@pytest.mark.parametrize("block, command, extras", [("numba", "generate", "tables"), ("fcl", "verify", "tables"),
                                                    ("trimesh", "stats", "tables"), ("fcl", "execute", "tables,sim"),
                                                    ("ompl", "generate", "tables")])
def test_each_command_without_its_extra_is_one_line(block, command, extras, tmp_path):
    # real runs where a package is imported late: execute's after its mujoco check, OMPL in the
    # generator's workers (it checks for OMPL before it plans or writes)
    args = {"execute": ["--split", "test", "--sample", "1"],
            "generate": ["--split", "test", "--num-samples", "1", "--out", str(tmp_path / "o")]}.get(command, ["--help"])
    r = _blocked(block, f"tasks.reorientation.{command}", *args, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines() == [
        f'error: python -m tasks.reorientation.{command} needs {block} (the [{extras}] extra): '
        f'pip install -e ".[{extras}]" -c requirements.lock']
    assert not (tmp_path / "o").exists()


def test_generate_run_directly_without_ompl_is_the_same_line(tmp_path):
    # `python -m tasks.reorientation.selfassess.generate` is the same command without the entry shim
    r = _blocked("ompl", "tasks.reorientation.selfassess.generate", "--split", "test", "--num-samples", "1",
                 "--out", str(tmp_path / "o"), timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        'error: python -m tasks.reorientation.generate needs ompl (the [tables] extra): '
        'pip install -e ".[tables]" -c requirements.lock']
    assert not (tmp_path / "o").exists()
