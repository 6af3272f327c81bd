"""The DSOM reader on folders written the way AdaM_MCL's writers write them (adam_writer.py:
radians, robot-frame scans at the map's native size, numbered files, blurred pmaps,
non-square maps with 1-pixel walls), not the way the reader reads them."""

import math

import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import binary_dilation

from fapl_jax.errors import UserError
from tasks.localization import dsom

import adam_writer as aw  # (pytest puts this folder on sys.path)

S = 128
NEAR = np.ones((3, 3), bool)  # one-cell tolerance: the writer truncates endpoints to pixels


def _write(folder, shape, sensor, n, seed=0, **kw):
    rng = np.random.default_rng(seed)
    grid = aw.rooms(*shape, rng)
    return grid, aw.write_folder(folder, grid, aw.draw_poses(grid, n, rng), sensor, seed + 1,
                                 **kw)


def _reference(hits, pose, p):
    """The writer's world-frame endpoints as the pooled grid's cell offsets from the pose."""
    f, (r0, c0) = p.factor, p.offset
    rows = np.floor((hits[:, 0] + r0) / f).astype(int) - (pose[0] + r0) // f + S // 2
    cols = np.floor((hits[:, 1] + c0) / f).astype(int) - (pose[1] + c0) // f + S // 2
    out = np.zeros((S, S), bool)
    out[rows, cols] = True
    return out


def _match_precision(scan, grid, pose):
    """Fraction of scan points that, placed at the pose, lie within a cell of an obstacle."""
    occ = binary_dilation(grid, NEAR)
    r, c = np.nonzero(scan)
    r, c = r - S // 2 + pose[0], c - S // 2 + pose[1]
    ok = (r >= 0) & (r < S) & (c >= 0) & (c < S)
    return float(occ[r[ok], c[ok]].sum() / len(r))


@pytest.mark.parametrize("shape,sensor,colour", [((880, 830), "UPO", False),
                                                 ((450, 400), "Bicocca", True),
                                                 ((420, 350), "Bicocca", False),
                                                 ((128, 128), "synthetic", False)])
def test_recovers_poses_and_world_frame_scans(tmp_path, shape, sensor, colour):
    grid, recs = _write(tmp_path, shape, sensor, 6 if shape[0] > 500 else 12,
                        colour_map=colour)
    split, info = dsom.read_folder(tmp_path, S)
    p = dsom.pooling_for(shape, S)
    assert split["maps"].shape == (1, S, S) and info["native_shapes"] == [list(shape)]
    assert info["native_pixels_per_cell"] == [math.ceil(max(shape) / S)]
    for k, rec in enumerate(recs):
        assert tuple(split["poses"][k]) == dsom.native_to_cell(rec["pose"], p)
        ref, got = _reference(rec["hits"], rec["pose"], p), split["scans"][k].astype(bool)
        if not ref.any():  # AdaM_MCL keeps empty scans too (its check len(np.where(..)) > 0)
            assert not got.any()
            continue
        precision = (got & binary_dilation(ref, NEAR)).sum() / got.sum()
        recall = (ref & binary_dilation(got, NEAR)).sum() / ref.sum()
        assert precision >= 0.95 and recall >= 0.95, (k, precision, recall)
        assert _match_precision(got, split["maps"][0], split["poses"][k]) >= 0.95


def test_the_heading_matters_radians_counterclockwise(tmp_path):
    """The same files read as degrees, clockwise, or not rotated at all misplace the scan."""
    shape = (450, 400)
    _, recs = _write(tmp_path, shape, "Bicocca", 8)
    split, _ = dsom.read_folder(tmp_path, S)
    p = dsom.pooling_for(shape, S)
    grid = split["maps"][0]
    for k, rec in enumerate(recs):
        scan = np.asarray(Image.open(tmp_path / "scan" / f"{rec['number']}.png"))
        ends = np.argwhere(scan > 230) - np.array([shape[0] // 2, shape[1] // 2])
        pose = split["poses"][k]
        if len(ends) < 20:
            continue
        right = _match_precision(dsom.world_scan(ends, rec["heading"], p.factor, S), grid, pose)
        assert right >= 0.95
        if abs(rec["heading"]) > 0.5:  # a small turn misplaces few points
            for wrong in (0.0, -rec["heading"], math.radians(rec["heading"])):
                assert _match_precision(dsom.world_scan(ends, wrong, p.factor, S), grid,
                                        pose) < right - 0.1


def test_numeric_order_in_train_val_layout(tmp_path):
    root = tmp_path / "Data_Transformed" / "2"
    _, train = _write(root / "train", (128, 128), "synthetic", 12, seed=3)
    _, val = _write(root / "val", (128, 128), "synthetic", 3, seed=5)
    names = sorted(p.name for p in (root / "train" / "scan").iterdir())
    assert names[:4] == ["0.png", "1.png", "10.png", "11.png"]  # text order differs
    [(name, path)] = dsom.dataset_parts(root, "train")
    split, info = dsom.read_folder(path, S)
    assert name == "2/train" and info["numbers"] == list(range(12))
    np.testing.assert_array_equal(split["poses"], [r["pose"] for r in train])
    assert dsom.dataset_parts(root, "evaluate") == [("2/val", root / "val")]
    assert dsom.dataset_parts(root, "fa") == [("2/val", root / "val")]
    assert dsom.dataset_parts(root / "train", "fa") == []


def test_sample_subfolders_are_sequences(tmp_path):
    for i, shape in ((1, (450, 400)), (2, (420, 350))):
        _write(tmp_path / str(i), shape, "Bicocca", 3, seed=i)
    parts = dsom.dataset_parts(tmp_path, "evaluate")
    assert [n for n, _ in parts] == ["1", "2"]
    splits, _ = dsom.read_parts(tmp_path, "train", S)
    both = dsom.concat([s for _, s in splits])
    np.testing.assert_array_equal(both["map_index"], [0, 0, 0, 1, 1, 1])


def test_grey_cutoff_thin_walls_and_padding(tmp_path):
    g = np.zeros((300, 260), np.uint8)
    g[100, 10:250] = 255  # a 1-pixel wall
    g[200, 10:20] = 230  # free for AdaM_MCL (gray_threshold 230)
    g[200, 30:40] = 231  # an obstacle
    p = dsom.pooling_for(g.shape, S)
    assert p.factor == 3 and p.offset == ((384 - 300) // 2, (384 - 260) // 2)
    pooled = dsom.pool_map(g > dsom.GRAY_THRESHOLD, p)
    row = (100 + p.offset[0]) // 3
    cols = [(c + p.offset[1]) // 3 for c in range(10, 250)]
    assert pooled[row, cols].all() and pooled.sum() == len(set(cols)) + 4
    assert not pooled[(200 + p.offset[0]) // 3, (15 + p.offset[1]) // 3]
    assert pooled[(200 + p.offset[0]) // 3, (35 + p.offset[1]) // 3]


def test_world_scan_identity_and_quarter_turn():
    ends = np.array([[0, 10], [-5, 0], [3, -7]])
    np.testing.assert_array_equal(dsom.world_scan(ends, 0.0, 1, S), _image(ends + S // 2))
    (r, c), = np.argwhere(dsom.world_scan(ends[:1], math.pi / 2, 1, S))
    assert c == S // 2 and r < S // 2 - 9  # straight ahead, turned left, is up (y up)


def _image(cells):
    out = np.zeros((S, S), np.uint8)
    out[cells[:, 0], cells[:, 1]] = 1
    return out


def test_hold_out_keeps_whole_maps(tmp_path):
    for i in range(3):
        _write(tmp_path / str(i), (128, 128), "synthetic", 4, seed=10 + i)
    splits, _ = dsom.read_parts(tmp_path, "train", S)
    rest, held = dsom.hold_out(dsom.concat([s for _, s in splits]), 0.25, 0)
    assert len(held["maps"]) == 1 and len(rest["maps"]) == 2
    assert len(held["poses"]) == 4 and len(rest["poses"]) == 8


def _err(folder, match):
    with pytest.raises(UserError, match=match) as exc:
        dsom.read_parts(folder, "evaluate", S)
    assert "\n" not in str(exc.value)


def test_bad_folders_are_one_line_errors(tmp_path):
    _err(tmp_path / "nope", "the folder is missing")
    _err(tmp_path, "no scan/ subfolder, no train/ or val/")
    _write(tmp_path, (140, 130), "synthetic", 11)
    (tmp_path / "pmap" / "7.png").unlink()
    _err(tmp_path, r"11 scans but 10 pmap files \(pmap/7.png is missing\)")
    _write(tmp_path, (140, 130), "synthetic", 11)
    (tmp_path / "rotation" / "3.txt").write_text("90.0\n")
    _err(tmp_path, "heading 90 is outside .-pi, pi.: rotation/.*txt holds radians")
    (tmp_path / "rotation" / "3.txt").write_text("north\n")
    _err(tmp_path, "expected one number")
    _write(tmp_path, (140, 130), "synthetic", 11)
    (tmp_path / "scan" / "2.png").write_bytes(b"not a png")
    _err(tmp_path, "scan/2.png: not a readable PNG")
    Image.fromarray(np.zeros((64, 64), np.uint8)).save(tmp_path / "scan" / "2.png")
    _err(tmp_path, "scan/2.png is 64x64 but its map is 140x130")
    Image.fromarray(np.zeros((140, 130), np.uint16)).save(tmp_path / "scan" / "2.png")
    _err(tmp_path, "not 8-bit")
    Image.fromarray(np.zeros((140, 130), np.uint8)).save(tmp_path / "scan" / "2.png")
    Image.fromarray(np.zeros((140, 130), np.uint8)).save(tmp_path / "pmap" / "2.png")
    _err(tmp_path, "blank pose map")
    Image.fromarray(np.zeros((140, 130), np.uint8)).save(tmp_path / "scan" / "two.png")
    _err(tmp_path, "file names must be numbers")
    (tmp_path / "scan" / "two.png").unlink()
    (tmp_path / "rotation" / "3.txt").unlink()
    (tmp_path / "rotation").rename(tmp_path / "rot")
    _err(tmp_path, "no rotation/ subfolder")
