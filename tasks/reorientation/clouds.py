"""Shipped object clouds: the learning side's geometry without the planning stack.

    python -m tasks.reorientation.clouds --out data/reorientation/clouds --seed 0

pi0 sees each object as a surface cloud sampled once with trimesh (`pointclouds.object_points`).
This command stores those clouds, ``points [O, P, 3] float32``, with the object set's hash, so
that ``train.py``/``evaluate.py --task reorientation`` load the tables' geometry with NumPy
alone: trimesh, manifold3d, python-fcl and OMPL (the ``[tables]`` extra) are needed only to
generate tables. The file is used when its object set hash, point count and seed match the
tables' manifest; otherwise the learning side samples the meshes itself (needs ``[tables]``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from fapl_jax.errors import UserError
from tasks.reorientation.pointclouds import NUM_POINTS, SURFACE_SEED

CLOUDS = Path(__file__).resolve().parents[2] / "data" / "reorientation" / "clouds"
FILE = "object_clouds.npz"
FIX = "rebuild it with python -m tasks.reorientation.clouds --out data/reorientation/clouds"


def write(folder: str | Path, objects_dir: str | None = None, seed: int = SURFACE_SEED) -> Path:
    """Sample the clouds of an object set (built-in: ``objects_dir=None``) into ``folder``."""
    import io

    from fapl_jax import artifacts
    from tasks.reorientation.pointclouds import object_points
    from tasks.reorientation.selfassess.objects import get_objects, object_set_hash

    started = time.time()
    objects = get_objects(objects_dir)
    pts = object_points([o.mesh for o in objects], NUM_POINTS, seed)
    buf = io.BytesIO()
    np.savez(buf, points=pts, object_set_hash=np.str_(object_set_hash(objects)),
             num_points=np.int32(NUM_POINTS), seed=np.int32(seed))
    folder = Path(folder)
    artifacts.atomic_write_bytes(folder / FILE, buf.getvalue())
    man = artifacts.make_manifest("reorientation", seed, {"num_points": NUM_POINTS, "objects": objects_dir},
                                  started, role="object_clouds", object_names=[o.name for o in objects],
                                  object_set_hash=object_set_hash(objects),
                                  sha256=artifacts.file_sha256(folder / FILE))
    artifacts.atomic_write_json(folder / "manifest.json", man)
    return folder / FILE


def load(tables_manifest: dict, folder: str | Path = CLOUDS) -> np.ndarray | None:
    """The stored clouds [O, P, 3] of the tables' object set, or None where none match."""
    path = Path(folder) / FILE
    if not path.is_file():
        return None
    try:
        want = json.loads((Path(folder) / "manifest.json").read_text())["sha256"]
        blob = path.read_bytes()
        if hashlib.sha256(blob).hexdigest() != want:
            raise ValueError("sha256 differs from its manifest.json")
        import io
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            pts, key = z["points"], str(z["object_set_hash"])
            num_points, seed = int(z["num_points"]), int(z["seed"])
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise UserError(f"{path}: unreadable ({str(exc).splitlines()[0][:80]}); {FIX}") from None
    if key != tables_manifest.get("object_set_hash") or (num_points, seed) != (NUM_POINTS, SURFACE_SEED):
        return None
    if pts.dtype != np.float32 or pts.ndim != 3 or pts.shape[1:] != (NUM_POINTS, 3) or not np.isfinite(pts).all():
        raise UserError(f"{path}: points are {pts.dtype}{list(pts.shape)}, expected finite float32 "
                        f"[O, {NUM_POINTS}, 3]; {FIX}")
    return pts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tasks.reorientation.clouds", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(CLOUDS), help="folder for object_clouds.npz and manifest.json")
    p.add_argument("--objects", default=None, help="folder of .obj/.stl meshes (default: the 21 built-in models)")
    p.add_argument("--seed", type=int, default=SURFACE_SEED,
                   help=f"surface sampling seed (the learning side uses {SURFACE_SEED})")
    a = p.parse_args(argv)
    try:
        path = write(a.out, a.objects, a.seed)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        print(f'error: sampling the meshes needs {exc.name}: pip install -e ".[tables]"', file=sys.stderr)
        return 2
    print(f"wrote {path} and {Path(a.out) / 'manifest.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
