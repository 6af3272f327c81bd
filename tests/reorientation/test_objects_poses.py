"""Objects are deterministic closed solids; stable poses rest on the table; folder loading errors."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from tasks.reorientation.selfassess.objects import OBJECT_NAMES, builtin_objects, load_object_dir, object_set_hash
from tasks.reorientation.selfassess.stable_poses import stable_poses


def test_21_deterministic_closed_objects():
    a, b = builtin_objects(), builtin_objects()
    assert len(a) == 21 and [o.name for o in a] == list(OBJECT_NAMES)
    assert object_set_hash(a) == object_set_hash(b)
    for o in a:
        assert o.mesh.is_watertight and o.mesh.volume > 0
        assert np.allclose(o.mesh.center_mass, 0, atol=1e-9)
        assert o.mesh.extents.max() < 0.2                # tabletop-sized (grasps are tested in test_grasps)


def test_stable_poses_rest_on_table():
    for o in builtin_objects():
        S, p = stable_poses(o.mesh)
        assert len(S) >= 2 and np.isclose(p.sum(), 1) and np.all(np.diff(p) <= 1e-12)
        for T in S:
            v = o.mesh.vertices @ T[:3, :3].T + T[:3, 3]
            com = T[:3, :3] @ o.mesh.center_mass + T[:3, 3]
            assert abs(v[:, 2].min()) < 1e-9 and com[2] > 0
            assert np.allclose(com[:2], 0, atol=1e-9)
            assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
            # the centre of mass projects inside the support polygon (vertices within 1 mm of the table)
            base = v[v[:, 2] < 1e-3][:, :2]
            hull = ConvexHull(base)
            assert np.all(hull.equations[:, 2] <= 1e-9), o.name   # (0, 0) is on the inner side of every edge


def test_object_folder_loads_and_errors(tmp_path):
    trimesh.creation.box(extents=(0.05, 0.04, 0.03)).export(tmp_path / "block.stl")
    objs = load_object_dir(str(tmp_path))
    assert [o.name for o in objs] == ["block"]
    with pytest.raises(FileNotFoundError) as e:
        load_object_dir(str(tmp_path / "missing"))
    assert "--objects" in str(e.value) and "\n" not in str(e.value)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError) as e:
        load_object_dir(str(empty))
    assert "no .obj or .stl" in str(e.value)
