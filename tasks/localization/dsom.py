"""Reader for folders written by the DSOM authors' code (GitHub ``Runjian-Chen/AdaM_MCL``).

Each convention below is cited (file and line) in tasks/localization/README.md, "DSOM folders".
A *sample folder* holds, for N = 0, 1, 2, ... (ordered numerically: 2 before 10):
  map/N.png       occupancy, 8-bit, 0 = free, 255 = occupied; grey > 230 counts as occupied
                  (a single map/*.png shared by all samples is also accepted: our extension)
  scan/N.png      the scan in the ROBOT frame, at the map's size and resolution, the robot at
                  pixel (H // 2, W // 2) facing +column, 255 at every beam endpoint
  pmap/N.png      the ground-truth heat map (a blurred impulse); the true cell is its argmax
  rotation/N.txt  the heading in radians, in [-pi, pi], counterclockwise from +column, y up
A *dataset folder* is a sample folder, or holds ``train/`` and/or ``val/`` sample folders
(AdaM_MCL's ``Data_Transformed/N``), or several sample folders (Bicocca's ``1/``, ``2/``).

Into the project's S x S grid (S = 128): f = ceil(max(H, W) / S) native pixels per cell; the
map is padded with free space (centred) to S*f x S*f and max-pooled f x f, so a 1-pixel wall
stays a wall and a non-square map is not distorted; the pose is the pooled cell of the pmap's
argmax; every scan endpoint is rotated into the map frame as a continuous offset at native
resolution, then divided by f and rounded to a cell offset from (S // 2, S // 2). No endpoint
is lost to a resize, and the result is the world-aligned scan image the project's pi0 reads.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import time
from pathlib import Path

import numpy as np

from fapl_jax.errors import UserError

GRAY_THRESHOLD = 230  # AdaM_MCL cfg.gray_threshold: a pixel > 230 is an obstacle
HEADING_LIMIT = math.pi + 1e-3  # rotations are drawn from uniform(-3.14159, 3.14159)
PARTS = ("map", "scan", "pmap", "rotation")
LAYOUT = ("a DSOM sample folder holds map/, scan/, pmap/ (N.png) and rotation/ (N.txt), "
          "N = 0, 1, 2, ...")


@dataclasses.dataclass(frozen=True)
class Pooling:
    """How a native H x W image maps onto the S x S grid: ``factor`` native pixels per cell,
    ``offset`` (rows, cols) of free padding before the image (centred)."""

    factor: int
    offset: tuple[int, int]
    size: int


def pooling_for(shape: tuple[int, int], size: int) -> Pooling:
    h, w = shape
    f = max(1, -(-max(h, w) // size))
    return Pooling(f, ((size * f - h) // 2, (size * f - w) // 2), size)


def pool_map(occupied: np.ndarray, p: Pooling) -> np.ndarray:
    """[H, W] bool -> [S, S] bool: any occupied native pixel makes its cell occupied."""
    n = p.size * p.factor
    canvas = np.zeros((n, n), bool)
    r0, c0 = p.offset
    canvas[r0:r0 + occupied.shape[0], c0:c0 + occupied.shape[1]] = occupied
    return canvas.reshape(p.size, p.factor, p.size, p.factor).any(axis=(1, 3))


def native_to_cell(rc: tuple[int, int], p: Pooling) -> tuple[int, int]:
    """A native pixel (row, col) -> its cell (row, col) in the S x S grid."""
    return (rc[0] + p.offset[0]) // p.factor, (rc[1] + p.offset[1]) // p.factor


def world_scan(endpoints: np.ndarray, heading: float, factor: int, size: int) -> np.ndarray:
    """Robot-frame endpoint offsets -> world-aligned robot-centred scan image.

    endpoints [n, 2] (row, col) native-pixel offsets from the robot pixel (H // 2, W // 2);
    heading in radians, counterclockwise from +column with y up. Returns [size, size] uint8,
    1 at each endpoint's cell offset from (size // 2, size // 2).
    """
    # AdaM_MCL draws an endpoint at int(H // 2 + d): pixel p holds offsets [p, p + 1), so
    # take its centre. The pose is the integer pixel (i, j) (pmap[i, j] = 255): a world
    # offset d lies in native pixel floor(d) from it, and in cell floor((u + d) / f) of the
    # pooled grid, u = the pose's unknown place in its cell, taken as the middle (f - 1) / 2.
    x = endpoints[:, 1].astype(np.float64) + 0.5  # forward (+column)
    y = -(endpoints[:, 0].astype(np.float64) + 0.5)  # left (up)
    c, s = math.cos(heading), math.sin(heading)
    xw, yw = c * x - s * y, s * x + c * y
    mid = (factor - 1) / 2
    rows = size // 2 + np.floor((-yw + mid) / factor).astype(np.int64)
    cols = size // 2 + np.floor((xw + mid) / factor).astype(np.int64)
    ok = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
    out = np.zeros((size, size), np.uint8)
    out[rows[ok], cols[ok]] = 1
    return out


# ------------------------------------------------------------------------------ files

def decode_png(raw: bytes, path: Path) -> np.ndarray:
    """PNG bytes -> [H, W] uint8: grey as is; colour as cv2.imread(...)[:, :, 0] (blue)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(raw)) as im:
            im.load()
            mode = im.mode
            if mode in ("L", "1"):
                return np.asarray(im.convert("L"), np.uint8)
            if mode == "LA":
                return np.asarray(im, np.uint8)[..., 0]
            if mode in ("P", "RGB", "RGBA"):
                return np.asarray(im.convert("RGB"), np.uint8)[..., 2]
    except Exception as exc:
        raise UserError(f"{path}: not a readable PNG ({type(exc).__name__}); {LAYOUT}")
    raise UserError(f"{path}: a {mode} image, not 8-bit; AdaM_MCL writes 8-bit PNGs "
                    "(0 = free, 255 = occupied)")


def read_png(path: Path) -> np.ndarray:
    return decode_png(path.read_bytes(), path)


def numbered(folder: Path, ext: str) -> dict[int, Path]:
    """{N: folder/N.ext} in numeric order (hidden files skipped); one-line errors."""
    out: dict[int, Path] = {}
    for p in folder.iterdir():
        if p.name.startswith(".") or not p.name.endswith(ext) or not p.is_file():
            continue
        try:
            n = int(p.name[: -len(ext)])
        except ValueError:
            raise UserError(f"{p}: file names must be numbers (0{ext}, 1{ext}, ...): AdaM_MCL's "
                            "loaders pair the files of map/, scan/, pmap/, rotation/ by number")
        if n in out:
            raise UserError(f"{p} and {out[n]} have the same number {n}: keep one")
        out[n] = p
    return dict(sorted(out.items()))


def read_heading(path: Path) -> float:
    """rotation/N.txt (np.savetxt of one number) -> heading in radians; one-line errors."""
    try:
        values = path.read_text().split()
        heading = float(values[0]) if len(values) == 1 else float("nan")
    except (OSError, ValueError, UnicodeDecodeError):
        heading = float("nan")
    if not math.isfinite(heading):
        raise UserError(f"{path}: expected one number, the heading in radians")
    if abs(heading) > HEADING_LIMIT:
        raise UserError(f"{path}: heading {heading:g} is outside [-pi, pi]: rotation/*.txt "
                        "holds radians (AdaM_MCL draws them uniform in [-pi, pi]); convert "
                        "degrees with math.radians")
    return heading


def _paired(folder: Path) -> tuple[list[int], dict[int, Path] | Path, dict, dict, dict]:
    """Numbers, map files (or the one shared map), scan, pmap, rotation files, all checked."""
    for sub in PARTS:
        if not (folder / sub).is_dir():
            raise UserError(f"DSOM folder {folder}: no {sub}/ subfolder; {LAYOUT}")
    scans = numbered(folder / "scan", ".png")
    if not scans:
        raise UserError(f"DSOM folder {folder}: scan/ holds no .png files; {LAYOUT}")
    pngs = [p for p in (folder / "map").glob("*.png") if not p.name.startswith(".")]
    maps = pngs[0] if len(pngs) == 1 and len(scans) > 1 else numbered(folder / "map", ".png")
    pmaps = numbered(folder / "pmap", ".png")
    rots = numbered(folder / "rotation", ".txt")
    for sub, files, ext in (("map", maps, ".png"), ("pmap", pmaps, ".png"),
                            ("rotation", rots, ".txt")):
        if isinstance(files, Path) or set(files) == set(scans):
            continue
        odd = min(set(files) ^ set(scans))
        where = f"{sub}/{odd}{ext} is missing" if odd in scans else f"scan/{odd}.png is missing"
        raise UserError(f"DSOM folder {folder}: {len(scans)} scans but {len(files)} {sub} files "
                        f"({where}); every sample needs map/, scan/, pmap/ and rotation/ files "
                        "of the same number")
    return list(scans), maps, scans, pmaps, rots


def read_folder(folder: str | Path, size: int = 128) -> tuple[dict, dict]:
    """Read one sample folder into a split (maps, map_index, poses, scans; see data.py).

    Returns (split, info); info: folder, numbers [N] (sample i is file numbers[i]), native
    shapes, cells per native pixel, read seconds. Identical map files are stored once.
    """
    started = time.time()
    folder = Path(folder)
    numbers, maps, scans, pmaps, rots = _paired(folder)
    cache: dict[str, tuple[int, np.ndarray, Pooling]] = {}
    grids, index, poses, images = [], [], [], []
    for n in numbers:
        mpath = maps if isinstance(maps, Path) else maps[n]
        raw = mpath.read_bytes()
        key = hashlib.sha1(raw).hexdigest()
        if key not in cache:
            grey = decode_png(raw, mpath)
            p = pooling_for(grey.shape, size)
            cache[key] = (len(grids), grey.shape, p)
            grids.append(pool_map(grey > GRAY_THRESHOLD, p))
        mi, shape, p = cache[key]
        scan, pmap = read_png(scans[n]), read_png(pmaps[n])
        for name, img in (("scan", scan), ("pmap", pmap)):
            if img.shape != shape:
                raise UserError(f"{folder}/{name}/{n}.png is {img.shape[0]}x{img.shape[1]} but "
                                f"its map is {shape[0]}x{shape[1]}: AdaM_MCL writes scans and "
                                "pmaps at the map's size and resolution")
        if pmap.max() == 0:
            raise UserError(f"{pmaps[n]}: blank pose map (no pixel above 0)")
        pose = np.unravel_index(int(np.argmax(pmap)), pmap.shape)
        ends = np.argwhere(scan > GRAY_THRESHOLD) - np.array([shape[0] // 2, shape[1] // 2])
        index.append(mi)
        poses.append(native_to_cell(pose, p))
        images.append(world_scan(ends, read_heading(rots[n]), p.factor, size))
    split = {"maps": np.stack(grids), "map_index": np.asarray(index, np.int32),
             "poses": np.asarray(poses, np.int32), "scans": np.stack(images)}
    shapes = sorted({v[1] for v in cache.values()})
    info = {"folder": str(folder), "numbers": numbers,
            "native_shapes": [list(s) for s in shapes],
            "native_pixels_per_cell": sorted({v[2].factor for v in cache.values()}),
            "read_seconds": round(time.time() - started, 2)}
    return split, info


# ----------------------------------------------------------------------------- layout

def _is_sample_folder(p: Path) -> bool:
    return (p / "scan").is_dir()


def _sort_key(p: Path):
    return (0, int(p.name), "") if p.name.isdigit() else (1, 0, p.name)


def dataset_parts(root: str | Path, role: str) -> list[tuple[str, Path]]:
    """The sample folders of a dataset folder for a role, as [(name, path)].

    role "evaluate": a sample folder itself; else val/ (train/ if there is no val/); else every
    sample subfolder (one sequence each). role "train": the folder itself, its train/, or all
    its sample subfolders. role "fa": its val/ ([] if it has none).
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"DSOM folder {root}: the folder is missing")
    if _is_sample_folder(root):
        return [(root.name or "dsom", root)] if role != "fa" else []
    halves = {n: root / n for n in ("train", "val") if (root / n).is_dir()}
    if halves:
        pick = {"train": "train", "fa": "val",
                "evaluate": "val" if "val" in halves else "train"}[role]
        if pick not in halves:
            if role == "fa":
                return []
            raise UserError(f"DSOM folder {root}: has val/ but no train/ to train on")
        return [(f"{root.name}/{pick}", halves[pick])]
    subs = sorted((d for d in root.iterdir() if d.is_dir() and _is_sample_folder(d)),
                  key=_sort_key)
    if subs:
        return [(d.name, d) for d in subs] if role != "fa" else []
    raise UserError(f"DSOM folder {root}: no scan/ subfolder, no train/ or val/, and no sample "
                    f"subfolders; {LAYOUT}")


def concat(splits: list[dict]) -> dict:
    """Several splits -> one (map indices shifted)."""
    offsets = np.cumsum([0] + [len(s["maps"]) for s in splits[:-1]])
    return {"maps": np.concatenate([s["maps"] for s in splits]),
            "map_index": np.concatenate([s["map_index"] + o for s, o in zip(splits, offsets)]
                                        ).astype(np.int32),
            "poses": np.concatenate([s["poses"] for s in splits]).astype(np.int32),
            "scans": np.concatenate([s["scans"] for s in splits])}


def subset(split: dict, keep: np.ndarray) -> dict:
    """The samples ``keep`` [n] int of a split, its maps renumbered to those used."""
    used, inverse = np.unique(split["map_index"][keep], return_inverse=True)
    return {"maps": split["maps"][used], "map_index": inverse.astype(np.int32),
            "poses": split["poses"][keep], "scans": split["scans"][keep]}


def hold_out(split: dict, fraction: float, seed: int) -> tuple[dict, dict]:
    """(rest, held out): whole maps held out where there are >= 2 maps (so the FA heads train
    on maps pi0 never saw, as the procedural splits do), else a random fraction of samples."""
    rng = np.random.default_rng([seed, 7])
    m = len(split["maps"])
    if m >= 2:
        held_maps = rng.permutation(m)[: max(1, int(round(fraction * m)))]
        held = np.isin(split["map_index"], held_maps)
    else:
        n = len(split["poses"])
        held = np.zeros(n, bool)
        held[rng.permutation(n)[: max(1, int(round(fraction * n)))]] = True
    if held.all() or not held.any():
        raise UserError("a DSOM training folder needs at least 2 samples to hold some out for "
                        "the FA heads; or give --dsom-fa DIR")
    return subset(split, np.flatnonzero(~held)), subset(split, np.flatnonzero(held))


def read_parts(root: str | Path, role: str, size: int) -> tuple[list[tuple[str, dict]], list]:
    """[(name, split)] and the reader's info of every sample folder of ``root`` for ``role``."""
    out, infos = [], []
    for name, path in dataset_parts(root, role):
        split, info = read_folder(path, size)
        out.append((name, split))
        infos.append(info)
    return out, infos


def training_splits(train_dir: str | Path, fa_dir: str | Path | None, size: int, seed: int,
                    fa_cap: int) -> tuple[dict, dict]:
    """The ``pi0`` and ``fa`` splits of DSOM training, and a record for the run manifest.

    pi0: ``train_dir`` (its train/ if it has one; every sample subfolder otherwise). fa:
    ``fa_dir`` read the same way if given, else train_dir's val/, else a held-out quarter of
    train_dir (whole maps where it has >= 2, see ``hold_out``); at most ``fa_cap`` samples
    (a seeded subset: the DQN caches E_o(o) for each, 256 kB at 128 x 128).
    """
    started = time.time()
    parts, infos = read_parts(train_dir, "train", size)
    pi0_split = concat([s for _, s in parts])
    how = f"{fa_dir} (read like --dsom-train)"
    if fa_dir is not None:
        fa_parts, fa_infos = read_parts(fa_dir, "train", size)
    else:
        fa_parts, fa_infos = read_parts(train_dir, "fa", size)
        how = f"{train_dir}/val"
    if fa_parts:
        fa_split = concat([s for _, s in fa_parts])
    else:
        pi0_split, fa_split = hold_out(pi0_split, 0.25, seed)
        how = f"a held-out quarter of {train_dir} (seed {seed}; whole maps where it has >= 2)"
    total = len(fa_split["poses"])
    if total > fa_cap:
        rng = np.random.default_rng([seed, 11])
        fa_split = subset(fa_split, np.sort(rng.choice(total, fa_cap, replace=False)))
    read_s = time.time() - started
    n_read = sum(len(i["numbers"]) for i in infos + fa_infos)
    record = {"train": [i["folder"] for i in infos], "fa": how,
              "fa_samples_available": int(total),
              "native_shapes": sorted({tuple(s) for i in infos + fa_infos
                                       for s in i["native_shapes"]}),
              "native_pixels_per_cell": sorted({f for i in infos + fa_infos
                                                for f in i["native_pixels_per_cell"]}),
              "read_seconds": round(read_s, 2),
              "read_ms_per_sample": round(1000 * read_s / max(1, n_read), 3)}
    record["native_shapes"] = [list(s) for s in record["native_shapes"]]
    return {"pi0": pi0_split, "fa": fa_split}, record
