"""The 21 procedural object models (trimesh + manifold3d booleans) and a loader for mesh folders.

Every model is built from code with fixed parameters, so its geometry is a pure function of its
name; `object_set_hash` fingerprints a set so that tables can record which geometry they used.
Meshes are in metres, centred on their centre of mass, and sized for a 0.085 m parallel gripper
(every model has at least one dimension below 0.08 m).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh


@dataclass(frozen=True)
class ObjectModel:
    """A named watertight mesh ``mesh`` (object frame = centre-of-mass frame)."""

    name: str
    mesh: trimesh.Trimesh


def _box(x: float, y: float, z: float, at=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(x, y, z), transform=trimesh.transformations.translation_matrix(at))


def _cyl(r: float, h: float, at=(0.0, 0.0, 0.0), sections: int = 32) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=r, height=h, sections=sections,
                                     transform=trimesh.transformations.translation_matrix(at))


def _union(*parts: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(parts), engine="manifold")


def _diff(a: trimesh.Trimesh, *b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *b], engine="manifold")


def _prism(polygon_xy: np.ndarray, height: float) -> trimesh.Trimesh:
    """Right prism over a convex polygon ``[K, 2]`` (convex hull of its two caps)."""
    p = np.asarray(polygon_xy, dtype=np.float64)
    pts = np.concatenate([np.c_[p, np.full(len(p), -height / 2)], np.c_[p, np.full(len(p), height / 2)]])
    return trimesh.convex.convex_hull(pts)


def _regular(n: int, r: float) -> np.ndarray:
    a = np.arange(n) * 2 * np.pi / n
    return np.c_[r * np.cos(a), r * np.sin(a)]


def _mug() -> trimesh.Trimesh:
    body = _diff(_cyl(0.04, 0.09), _cyl(0.034, 0.09, at=(0, 0, 0.007)))
    ring = trimesh.creation.torus(major_radius=0.025, minor_radius=0.007, major_sections=24, minor_sections=12)
    ring.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    ring.apply_translation((0.045, 0.0, 0.0))
    return _union(body, _diff(ring, _cyl(0.037, 0.2)))


def _bottle() -> trimesh.Trimesh:
    """A solid of revolution: body, shoulder, neck (profile in (r, z))."""
    profile = np.array([[0, -0.06], [0.033, -0.06], [0.033, 0.05], [0.014, 0.08], [0.014, 0.11], [0, 0.11]])
    return trimesh.creation.revolve(profile, sections=32)


_BUILDERS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "cube": lambda: _box(0.06, 0.06, 0.06),
    "box_flat": lambda: _box(0.13, 0.07, 0.03),
    "box_long": lambda: _box(0.17, 0.05, 0.045),
    "box_tall": lambda: _box(0.055, 0.07, 0.15),
    "cylinder_short": lambda: _cyl(0.035, 0.06),
    "cylinder_tall": lambda: _cyl(0.028, 0.16),
    "disk": lambda: _cyl(0.039, 0.032),
    "bottle": _bottle,
    "mug": _mug,
    "z_bracket": lambda: _union(_box(0.05, 0.05, 0.015, at=(-0.0325, 0, -0.035)), _box(0.015, 0.05, 0.085),
                                _box(0.05, 0.05, 0.015, at=(0.0325, 0, 0.035))),
    "cone": lambda: trimesh.creation.revolve(np.array([[0, -0.05], [0.04, -0.05], [0.025, 0.05], [0, 0.05]]), sections=32),
    "l_bracket": lambda: _union(_box(0.12, 0.05, 0.02, at=(0, 0, -0.03)), _box(0.02, 0.05, 0.08, at=(-0.05, 0, 0.01))),
    "t_bracket": lambda: _union(_box(0.12, 0.04, 0.02, at=(0, 0, 0.04)), _box(0.02, 0.04, 0.10, at=(0, 0, -0.01))),
    "u_channel": lambda: _diff(_box(0.12, 0.07, 0.06), _box(0.13, 0.045, 0.05, at=(0, 0, 0.015))),
    "tri_prism": lambda: _prism(_regular(3, 0.045), 0.07),
    "hex_prism": lambda: _prism(_regular(6, 0.035), 0.10),
    "pyramid": lambda: trimesh.convex.convex_hull(np.array(
        [[sx * w, sy * w, z] for (w, z) in ((0.035, -0.03), (0.025, 0.03)) for sx in (-1, 1) for sy in (-1, 1)])),
    "wedge": lambda: _prism(np.array([[-0.06, -0.03], [0.06, -0.03], [-0.06, 0.03]]), 0.06),
    "cross": lambda: _union(_box(0.14, 0.04, 0.03), _box(0.04, 0.14, 0.03)),
    "tube": lambda: trimesh.creation.annulus(r_min=0.024, r_max=0.032, height=0.14, sections=32),
    "step_block": lambda: _union(_box(0.12, 0.06, 0.03, at=(0, 0, -0.015)), _box(0.06, 0.06, 0.03, at=(-0.03, 0, 0.015))),
}
OBJECT_NAMES: tuple[str, ...] = tuple(_BUILDERS)
assert len(OBJECT_NAMES) == 21


def _centre(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """Move a mesh so its centre of mass is the origin; refuse non-watertight meshes."""
    mesh = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, np.float64), faces=np.asarray(mesh.faces), process=True)
    if not mesh.is_watertight or mesh.volume <= 0:
        raise ValueError(f"object {name!r}: mesh is not a closed solid (watertight, positive volume); repair it or drop it")
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def builtin_objects() -> list[ObjectModel]:
    """The 21 built-in models, in the fixed order of `OBJECT_NAMES` (object_id = index)."""
    return [ObjectModel(n, _centre(_BUILDERS[n](), n)) for n in OBJECT_NAMES]


def load_object_dir(path: str) -> list[ObjectModel]:
    """Load every ``.obj``/``.stl`` mesh in ``path`` (sorted by file name; metres expected)."""
    if not os.path.isdir(path):
        raise FileNotFoundError(f"--objects {path!r}: not a folder; pass a folder of .obj/.stl meshes")
    files = sorted(f for f in os.listdir(path) if f.lower().endswith((".obj", ".stl")))
    if not files:
        raise FileNotFoundError(f"--objects {path!r}: no .obj or .stl files in it; put mesh files there")
    out = []
    for f in files:
        m = trimesh.load(os.path.join(path, f), force="mesh")
        if float(np.max(m.extents)) > 1.0:
            raise ValueError(f"--objects {path!r}: {f} is {np.max(m.extents):.2f} units long; meshes must be in metres")
        out.append(ObjectModel(os.path.splitext(f)[0], _centre(m, f)))
    return out


def get_objects(objects_dir: str | None = None) -> list[ObjectModel]:
    """The built-in set (``objects_dir=None``) or the meshes of a folder."""
    return builtin_objects() if objects_dir is None else load_object_dir(objects_dir)


def object_set_hash(objects: list[ObjectModel]) -> str:
    """sha256 over names, vertices (rounded to 1e-9 m) and faces of a model set, in order."""
    h = hashlib.sha256()
    for o in objects:
        h.update(o.name.encode())
        h.update(np.round(o.mesh.vertices, 9).astype("<f8").tobytes())
        h.update(np.asarray(o.mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()
