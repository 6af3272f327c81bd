"""Old vs new collision checker on the same reorientation table samples, in one run.

    python benchmarks/tables.py --num-samples 10                       # built-in objects, test split
    python benchmarks/tables.py --num-samples 6 --scan runs/scan16k   # a ~16k-face "scanned" mesh

Each sample is generated twice in this process, once with the reference checker (NumPy:
`robot.robot_hits`, `kinematics.fk_frames` and the mesh prefilter's own code, i.e.
`workcell.REFERENCE_CHECKER = True`) and once with the planner's (`jitcheck`, compiled), alternating
so that both see the same machine load; CPU time is `time.process_time` of the job (the
per-object setup, stable poses and grasp sets, is built once before and not counted, and so is
compiling the Numba kernels, ~10 s once per source change, or loading them from their cache:
both reported apart). The table and plans arrays of the two runs must be equal (timings aside:
CPU seconds and the count of OMPL's wall-clock guard, which a loaded machine can trip), or the
benchmark fails. ``--scan DIR`` writes
a subdivided, noise-perturbed mug with open UV seams (duplicated seam vertices, as a
scanner's OBJ export has them) to ``DIR/scan16k.obj`` and uses that folder as ``--objects``. The
last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from tasks.reorientation.selfassess import feasibility as fz  # noqa: E402
from tasks.reorientation.selfassess import jitcheck as jc  # noqa: E402
from tasks.reorientation.selfassess import workcell as wc  # noqa: E402
from tasks.reorientation.selfassess.objects import OBJECT_NAMES, get_objects  # noqa: E402
from tasks.reorientation.selfassess.tables import samples_to_plans, samples_to_table  # noqa: E402


def write_scan(folder: str, seed: int = 0) -> str:
    """A ~16k-face closed mesh as a scan exports it: the built-in mug subdivided to 7 mm edges
    (16,364 faces), every vertex moved by 0.3 mm noise along its normal, written as OBJ with
    cylindrical UV coordinates whose seam duplicates vertices (the file itself is open along it;
    the loader welds it). Returns the file path."""
    import trimesh

    from tasks.reorientation.selfassess.objects import builtin_objects
    mug = builtin_objects()[OBJECT_NAMES.index("mug")].mesh
    v, f = trimesh.remesh.subdivide_to_size(mug.vertices, mug.faces, max_edge=0.007)
    m = trimesh.Trimesh(v, f, process=True)
    v = m.vertices + m.vertex_normals * np.random.default_rng(seed).normal(0.0, 0.0003, (len(m.vertices), 1))
    u = (np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi)) % 1.0
    w = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in v]
    uvs = [f"vt {a:.6f} {b:.6f}" for a, b in zip(u, w)]            # one UV per vertex, except at the seam
    faces = []
    for face in m.faces:
        fu = u[face]
        idx = []
        for vi, uu in zip(face, fu):
            if fu.max() - fu.min() > 0.5 and uu < 0.5:   # a corner across the seam: its own UV (u + 1)
                uvs.append(f"vt {uu + 1.0:.6f} {w[vi]:.6f}")
                idx.append(f"{vi + 1}/{len(uvs)}")
            else:
                idx.append(f"{vi + 1}/{vi + 1}")
        faces.append("f " + " ".join(idx))
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "scan16k.obj")
    with open(path, "w") as fh:
        fh.write("\n".join(lines + uvs + faces) + "\n")
    return path


# timings: CPU seconds, and the OMPL wall-clock guard (20 s, `PlannerConfig.time_guard`) that a loaded
# machine can trip in one run and not the other (reported, not compared)
TIMINGS = ("cpu_seconds", "guard_hits")


def _equal(a: list, b: list) -> list[str]:
    """Names of the table / plans arrays that differ between sample lists ``a`` and ``b`` (timings aside)."""
    bad = []
    for conv in (samples_to_table, lambda s: samples_to_plans(s, fz.NUM_SEGMENTS)):
        x, y = conv(a), conv(b)
        bad += [k for k in x if k not in TIMINGS and not np.array_equal(x[k], y[k])]
    return bad


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-samples", type=int, default=10)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split-id", type=int, default=1, help="0 train, 1 test (default)")
    p.add_argument("--objects", default=None, help="folder of .obj/.stl meshes (default: the built-in set)")
    p.add_argument("--scan", default=None, help="write the ~16k-face scan mesh into this folder and use it as --objects")
    p.add_argument("--cache", default="runs/reorientation/cache", help="grasp-set cache folder")
    a = p.parse_args()
    if a.num_samples < 1:
        p.error("--num-samples must be >= 1")
    if a.scan:
        write_scan(a.scan)
        a.objects = a.scan
    fz.GRASP_CACHE_DIR = a.cache
    objects = get_objects(a.objects)
    t0 = time.process_time()
    used = {(a.start + k) % len(objects) for k in range(a.num_samples)}
    for k in sorted(used):
        fz.object_data(objects[k])
    setup = time.process_time() - t0
    t0 = time.process_time()
    jc.warm()                                     # once per process (a cache load once the cache exists)
    compile_s = time.process_time() - t0
    runs = {"old": [], "new": []}
    for i in range(a.start, a.start + a.num_samples):
        for name, ref in (("old", True), ("new", False)):
            with wc.reference_checker(ref):
                runs[name].append(fz.run_sample(a.seed, i, objects, split=a.split_id))
    bad = _equal(runs["old"], runs["new"])
    cpu = {k: float(np.mean([s.seconds for s in v])) for k, v in runs.items()}
    out = {"benchmark": "tables.old_vs_new_checker", "objects": a.objects or "builtin",
           "faces": [int(len(objects[k].mesh.faces)) for k in sorted(used)], "num_samples": a.num_samples,
           "start": a.start, "seed": a.seed, "split_id": a.split_id,
           "cpu_s_per_sample_old": cpu["old"], "cpu_s_per_sample_new": cpu["new"], "ratio": cpu["old"] / cpu["new"],
           "per_sample_old": [round(s.seconds, 3) for s in runs["old"]],
           "per_sample_new": [round(s.seconds, 3) for s in runs["new"]],
           "guard_hits_old": sum(s.stats.guard_hits for s in runs["old"]),
           "guard_hits_new": sum(s.stats.guard_hits for s in runs["new"]),
           "object_setup_cpu_s": setup, "jit_compile_or_load_cpu_s": compile_s, "arrays_equal": not bad, "differing_arrays": bad}
    print(json.dumps(out))
    sys.stdout.flush()
    if bad:
        raise SystemExit(f"error: old and new checker tables differ in {bad}")


if __name__ == "__main__":
    main()
