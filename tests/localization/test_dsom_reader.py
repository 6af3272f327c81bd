"""The DSOM folder reader on files the test writes in that layout."""

import numpy as np
import pytest
from PIL import Image

from fapl_jax.errors import UserError
from tasks.localization import data


def _write(folder, shared_map=False, rotation=None, size=32):
    rng = np.random.default_rng(0)
    grid = np.zeros((size, size), np.uint8)
    grid[0] = grid[-1] = grid[:, 0] = grid[:, -1] = 255
    grid[10, 5:20] = 255
    for sub in ("map", "scan", "pmap", "rotation"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    poses = []
    for i in range(3):
        name = f"{i:04d}"
        if not shared_map or i == 0:
            g = grid.copy()
            if not shared_map:
                g[20, 3 + i] = 255
            Image.fromarray(g).save(folder / "map" / f"{name if not shared_map else 'map'}.png")
        scan = np.zeros((size, size), np.uint8)
        scan[size // 2, size // 2 + 5 + i] = 255
        Image.fromarray(scan).save(folder / "scan" / f"{name}.png")
        pose = (int(rng.integers(2, size - 2)), int(rng.integers(2, size - 2)))
        pmap = np.zeros((size, size), np.uint8)
        pmap[pose] = 255
        Image.fromarray(pmap).save(folder / "pmap" / f"{name}.png")
        if rotation is not None:
            (folder / "rotation" / f"{name}.txt").write_text(f"{rotation}\n")
        poses.append(pose)
    return grid, np.asarray(poses)


def test_reads_maps_scans_poses(tmp_path):
    grid, poses = _write(tmp_path)
    s = data.read_dsom(tmp_path, size=32)
    assert s["maps"].shape == (3, 32, 32) and s["maps"].dtype == bool
    np.testing.assert_array_equal(s["poses"], poses)
    np.testing.assert_array_equal(s["map_index"], [0, 1, 2])
    assert s["maps"][0][10, 5:20].all() and not s["maps"][0][5, 5]
    assert s["scans"][1][16, 22] == 1 and s["scans"].sum() == 3


def test_shared_map_is_stored_once_and_resized(tmp_path):
    _write(tmp_path, shared_map=True)
    s = data.read_dsom(tmp_path, size=64)
    assert s["maps"].shape == (1, 64, 64)
    np.testing.assert_array_equal(s["map_index"], [0, 0, 0])


def test_rotation_rotates_the_scan(tmp_path):
    _write(tmp_path, rotation=90)
    s = data.read_dsom(tmp_path, size=32)
    # a point 5 cells right of the centre ends 5 cells above or below it after 90 degrees
    ys, xs = np.nonzero(s["scans"][0])
    assert len(ys) == 1 and xs[0] in (15, 16, 17) and abs(int(ys[0]) - 16) >= 4


def test_missing_parts_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match="no map/ subfolder"):
        data.read_dsom(tmp_path)
    _write(tmp_path)
    (tmp_path / "pmap" / "0001.png").unlink()
    with pytest.raises(UserError, match="pmap/0001.png is missing"):
        data.read_dsom(tmp_path, size=32)
    _write(tmp_path)  # restores pmap/0001.png
    (tmp_path / "scan" / "0002.png").write_bytes(b"not a png")
    with pytest.raises(UserError, match="not a readable PNG"):
        data.read_dsom(tmp_path, size=32)
