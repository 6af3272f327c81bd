"""Inspect one sample of a reorientation table: per-candidate outcomes, and a picture of the scene.

    python -m tasks.reorientation.inspect --split test --sample 3 --png /tmp/s3.png [--candidate J]

Prints each candidate's outcome, failure reason and cost. The PNG shows the table, the obstacles,
the object at the initial (blue), target (green) and candidate placements (orange = passed,
grey = failed), and the arm + open gripper at the grasp configurations of one passing candidate
(the cheapest, or ``--candidate``): grasp g1 at the initial placement and at the candidate,
grasp g2 at the candidate and at the target. The grasp configurations are recomputed from the
table's object, poses and grasp indices with the same code that made the table.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fapl_jax.errors import UserError

from . import feasibility as fz
from . import workcell as wc
from .kinematics import fk_frames
from .objects import get_objects
from .seeds import SPLIT_ID
from .tables import SHIPPED, TableError, load_split, load_table

SHORT = fz.REASON_NAMES


def describe(t: dict, i: int, names: list[str]) -> str:
    """Text table of sample row ``i``."""
    def at(W):  # position in metres, 3 decimals (float32 tolist() would print 17 digits)
        return "(" + ", ".join(f"{float(v):.3f}" for v in W[:3, 3]) + ") m"

    lines = [f"sample index {int(t['index'][i])}: object {names[int(t['object_id'][i])]!r}, "
             f"initial pose {int(t['initial_pose_idx'][i])} at {at(t['initial_pose'][i])}, "
             f"target pose {int(t['target_pose_idx'][i])} at {at(t['target_pose'][i])}, "
             f"direct: {'passed' if t['direct_passed'][i] else 'failed (' + SHORT[int(t['direct_reason'][i])] + ')'}",
             " j spot pose  yaw(deg) outcome          cost(rad)  g1   g2"]
    for j in range(t["passed"].shape[1]):
        c = t["cost"][i, j]
        lines.append(f"{j:2d} {j // 5:4d} {int(t['candidate_pose_idx'][i, j]):4d} {np.degrees(t['candidate_yaw'][i, j]):8.1f} "
                     f"{SHORT[int(t['reason'][i, j])]:16s} {c:9.2f} {int(t['grasp1'][i, j]):4d} {int(t['grasp2'][i, j]):4d}")
    lines.append(f"{int(t['passed'][i].sum())}/25 passed")
    return "\n".join(lines)


def _grasp_configs(od: fz.ObjectData, W: np.ndarray, pose: int, g: int) -> np.ndarray | None:
    """The (pre-grasp, grasp, lift) configuration ``[3, 6]`` the generator used for grasp ``g`` at ``W``."""
    kc = fz.key_configs(od, W, pose)
    return kc.q[g] if fz.resolve(od, kc, W, g) else None


def _box_faces(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    f = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 3, 7, 4]]
    return [v[k] for k in f]


def _draw_mesh(ax, mesh, W, color, alpha):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    v = mesh.vertices @ W[:3, :3].T + W[:3, 3]
    ax.add_collection3d(Poly3DCollection(v[mesh.faces], facecolor=color, edgecolor="none", alpha=alpha))


def _draw_arm(ax, q, color):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    F = fk_frames(q[None])[0]
    o = F[:, :3, 3]
    ax.plot(o[:, 0], o[:, 1], o[:, 2], "-o", color=color, lw=3, ms=3)
    for c, h in wc.GRIPPER_BOXES:
        corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * h + c
        pts = corners @ F[6, :3, :3].T + F[6, :3, 3]
        lo, hi = np.zeros(3), np.zeros(3)
        faces = [pts[[0, 1, 3, 2]], pts[[4, 5, 7, 6]], pts[[0, 1, 5, 4]], pts[[2, 3, 7, 6]], pts[[0, 2, 6, 4]], pts[[1, 3, 7, 5]]]
        del lo, hi
        ax.add_collection3d(Poly3DCollection(faces, facecolor=color, edgecolor="k", linewidths=0.3, alpha=0.5))


def _scene(ax, t, i, od, passed):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    ax.add_collection3d(Poly3DCollection([[(-1.0, -0.8, 0), (0.2, -0.8, 0), (0.2, 0.8, 0), (-1.0, 0.8, 0)]],
                                         facecolor="burlywood", alpha=0.25))
    for lo, hi in wc.ENV_BOXES[1:]:
        ax.add_collection3d(Poly3DCollection(_box_faces(lo, hi), facecolor="slategray", edgecolor="k",
                                             linewidths=0.3, alpha=0.25))
    for j in range(25):
        _draw_mesh(ax, od.model.mesh, t["candidate_pose"][i, j].astype(float),
                   "orange" if passed[j] else "lightgray", 0.8 if passed[j] else 0.35)
    _draw_mesh(ax, od.model.mesh, t["initial_pose"][i].astype(float), "royalblue", 0.9)
    _draw_mesh(ax, od.model.mesh, t["target_pose"][i].astype(float), "seagreen", 0.9)


def draw(t: dict, i: int, objects, png: str, cand: int | None) -> str:
    """Render sample row ``i`` to ``png``: the whole scene (two views) and, for one passing
    candidate, a close-up of each of the four grasps; returns a one-line caption."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    od = fz.object_data(objects[int(t["object_id"][i])])
    passed = t["passed"][i]
    if cand is None and passed.any():
        cand = int(np.argmin(np.where(passed, t["cost"][i], np.inf)))
    grasps = []
    caption = ""
    if cand is not None and passed[cand]:
        g1, g2 = int(t["grasp1"][i, cand]), int(t["grasp2"][i, cand])
        Wi, Wc, Wt = (t["initial_pose"][i].astype(float), t["candidate_pose"][i, cand].astype(float),
                      t["target_pose"][i].astype(float))
        pi, pc, pt = int(t["initial_pose_idx"][i]), int(t["candidate_pose_idx"][i, cand]), int(t["target_pose_idx"][i])
        for W, p, g, col, name in ((Wi, pi, g1, "navy", "g1 at initial"), (Wc, pc, g1, "darkorange", "g1 at candidate"),
                                   (Wc, pc, g2, "firebrick", "g2 at candidate"), (Wt, pt, g2, "darkgreen", "g2 at target")):
            q = _grasp_configs(od, W, p, g)
            if q is not None:
                grasps.append((W, q, col, name))
        caption = f"candidate {cand} (cost {t['cost'][i, cand]:.1f} rad): g1={g1}, g2={g2}"
    rows = 2 if grasps else 1  # no empty lower half when no candidate passes
    fig = plt.figure(figsize=(16, 4.8 * rows + 0.8))
    for view, (elev, azim, title) in enumerate(((30, 25, "side view"), (80, 0, "top view"))):
        ax = fig.add_subplot(rows, 2, view + 1, projection="3d")
        _scene(ax, t, i, od, passed)
        for _, q, col, _ in grasps:
            _draw_arm(ax, q[1], col)
        ax.set_xlim(-0.95, 0.25), ax.set_ylim(-0.7, 0.7), ax.set_zlim(0, 0.9)
        ax.set_box_aspect((1.2, 1.4, 0.9))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)", fontsize=10), ax.set_ylabel("y (m)", fontsize=10)
        if elev < 60:
            ax.set_zticks([0.0, 0.3, 0.6, 0.9])
            ax.set_zlabel("z (m)", fontsize=10)
        else:  # seen from above the z axis is edge-on: its labels would overprint
            ax.set_zticks([])
        ax.tick_params(labelsize=8)
        ax.set_title(title, fontsize=11)
    for k, (W, q, col, name) in enumerate(grasps):
        ax = fig.add_subplot(2, 4, 5 + k, projection="3d")
        _draw_mesh(ax, od.model.mesh, W, "royalblue" if "initial" in name else
                   ("seagreen" if "target" in name else "orange"), 0.9)
        _draw_arm(ax, q[1], col)
        c = W[:3, 3]
        ax.set_xlim(c[0] - 0.15, c[0] + 0.15), ax.set_ylim(c[1] - 0.15, c[1] + 0.15), ax.set_zlim(0, 0.3)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=20, azim=30 + 90 * k)
        ax.set_title(f"{name} (close-up)", fontsize=10)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (m)", fontsize=8), ax.set_ylabel("y (m)", fontsize=8)
        ax.set_zlabel("z (m)", fontsize=8)
    fig.suptitle(f"sample {int(t['index'][i])} ({od.model.name}): blue initial, green target, "
                 f"orange passed candidates, grey failed\n{caption or 'no candidate passes: no arm drawn'}",
                 fontsize=12)
    fig.tight_layout()
    from fapl_jax.files import atomic_write
    atomic_write(png, lambda f: fig.savefig(f, format="png", dpi=80))
    plt.close(fig)
    return caption


PROG = "python -m tasks.reorientation.inspect"


def parse(argv):
    from tasks.commands.checks import OneLineParser, show_defaults
    from tasks.commands.tool import add_tool_flags

    p = OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--split", choices=sorted(SPLIT_ID), default="test")
    p.add_argument("--tables", default=SHIPPED, help="folder with <split>.npz + manifest.json")
    p.add_argument("--file", default=None, help="a table or shard .npz to read instead of --tables/--split")
    p.add_argument("--sample", type=int, default=None, help="row of the table (default: random, from --seed)")
    p.add_argument("--seed", type=int, default=0, help="picks the random --sample")
    p.add_argument("--candidate", type=int, default=None,
                   help="candidate 0..24 whose grasps are drawn (default: the cheapest passing one)")
    p.add_argument("--png", default=None, help="write a picture of the scene to this .png file")
    p.add_argument("--animate", default=None,
                   help="play the stored plan of --candidate (default: the cheapest passing one) into this "
                        ".gif, or a strip of frames for a .png path (needs <split>.plans.npz beside the table)")
    p.add_argument("--objects", default=None,
                   help="folder of .obj/.stl meshes the table was made with (default: the 21 built-in)")
    add_tool_flags(p, writes="--png or --animate")
    show_defaults(p)
    return p.parse_args(argv)


def check_args(a) -> None:
    """Every flag and path before the table is drawn (one-line UserError)."""
    from tasks.commands import checks as cc

    from .mesh_input import check_object_dir

    cc.seed("--seed", a.seed)
    cc.at_least("--sample", a.sample, 0)
    if a.candidate is not None and not 0 <= a.candidate < fz.NUM_CANDIDATES:
        raise UserError(f"--candidate {a.candidate}: out of range 0..{fz.NUM_CANDIDATES - 1}")
    if a.file:
        cc.input_file("--file", a.file)
    else:
        cc.input_dir("--tables", a.tables, (f"{a.split}.npz", "manifest.json"),
                     "pass a folder written by python -m tasks.reorientation.generate")
    cc.input_dir("--objects", a.objects, (), "pass the folder of .obj/.stl meshes the table was made with")
    check_object_dir("--objects", a.objects)
    if a.png:
        cc.output_file("--png", a.png, a.force, suffixes=(".png",))
    if a.animate:
        cc.output_file("--animate", a.animate, a.force, suffixes=(".gif", ".png"))


def _body(a) -> int:
    check_args(a)
    try:
        t = load_table(a.file) if a.file else load_split(a.split, a.tables)[0]
        objects = get_objects(a.objects)
    except (TableError, FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    n = len(t["index"])
    i = int(np.random.default_rng(a.seed).integers(n)) if a.sample is None else a.sample
    if not 0 <= i < n:
        raise UserError(f"--sample {i}: out of range; the table has rows 0..{n - 1}")
    print(describe(t, i, [o.name for o in objects]))
    if a.png:
        print(draw(t, i, objects, a.png, a.candidate) or "no passing candidate: no arm drawn")
        print(f"wrote {a.png}")
    if a.animate:
        try:
            print(animate_plan(t, i, objects, a.file or f"{a.tables}/{a.split}.npz", a.candidate, a.animate))
        except (TableError, ValueError) as e:
            raise UserError(str(e)) from None
    return 0


def main(argv=None) -> int:
    from tasks.commands.tool import run_tool

    a = parse(argv)
    return run_tool(PROG, lambda: _body(a), kept=lambda: "files written before the stop are whole; nothing else",
                    disk_hint=lambda: "free disk space where --png / --animate live, or write them elsewhere",
                    debug=a.debug)


def animate_plan(t: dict, i: int, objects, table_path: str, cand: int | None, out: str) -> str:
    """Render the stored plan of candidate ``cand`` (default: the cheapest passing) of row ``i``."""
    from .animate import plan_states, render
    from .tables import load_plans, plans_path
    passed = t["passed"][i]
    if cand is None:
        if not passed.any():
            raise ValueError(f"sample row {i} has no passing candidate: no plan to animate; pick another --sample")
        cand = int(np.argmin(np.where(passed, t["cost"][i], np.inf)))
    if not passed[cand]:
        raise ValueError(f"--candidate {cand} of sample row {i} did not pass: it has no plan; pick a passing one")
    plans = load_plans(plans_path(table_path), t)
    k = int(np.flatnonzero((plans["plan_index"] == t["index"][i]) & (plans["plan_candidate"] == cand))[0])
    poses = {"init": t["initial_pose"][i].astype(float), "cand": t["candidate_pose"][i, cand].astype(float),
             "target": t["target_pose"][i].astype(float)}
    q, W, labels = plan_states(plans, k, poses)
    mesh = objects[int(t["object_id"][i])].mesh
    placements = [(poses["init"], "royalblue"), (poses["cand"], "orange"), (poses["target"], "seagreen")]
    title = (f"sample {int(t['index'][i])} ({objects[int(t['object_id'][i])].name}), candidate {cand}, "
             f"cost {t['cost'][i, cand]:.1f} rad")
    n = render(q, W, labels, mesh, placements, out, title)
    return f"wrote {out} ({n} frames of {len(q)} states)"


if __name__ == "__main__":
    sys.exit(main())
