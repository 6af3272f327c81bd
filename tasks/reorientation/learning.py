"""The reorientation learning pipeline: tables -> clouds -> pi0 (BC) -> cached E_o -> samples."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.errors import UserError
from tasks.reorientation import bc, networks, task
from tasks.reorientation.pointclouds import object_points, sample_poses
from tasks.reorientation.selfassess.tables import SHIPPED as SHIPPED_TABLES

REPO = Path(__file__).resolve().parents[2]
TABLES = REPO / SHIPPED_TABLES


def load_tables(folder: str | Path, split: str) -> tuple[dict, dict]:
    """A validated table split and the tables' manifest (one-line UserError otherwise)."""
    from tasks.reorientation.selfassess.tables import TableError, load_split

    try:
        return load_split(split, str(folder))
    except TableError as exc:
        raise UserError(f"--tables {folder}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Object-frame clouds [O, P, 3] and their sampling-and-grouping indices."""

    points: np.ndarray
    groups: dict


def load_geometry(manifest: dict) -> Geometry:
    """Clouds of the objects the tables were generated with: the shipped clouds where their
    object set hash matches (NumPy only), else sampled from the meshes (hash-checked)."""
    from tasks.reorientation import clouds

    pts = clouds.load(manifest)
    if pts is None:
        pts = _mesh_points(manifest)
    return Geometry(points=pts, groups=networks.grouping_indices(pts))


def _mesh_points(manifest: dict) -> np.ndarray:
    try:
        from tasks.reorientation.selfassess.objects import get_objects, object_set_hash
    except ModuleNotFoundError as exc:
        raise UserError(f"the tables' objects have no stored clouds and sampling their meshes needs "
                        f"{exc.name}: pip install -e \".[tables]\"") from None
    source = manifest.get("objects_source", "")
    objects = get_objects(None if str(source).startswith("built-in") else source)
    built = object_set_hash(objects)
    if built != manifest.get("object_set_hash"):
        raise UserError(f"the reorientation tables were generated from other object meshes (object-set hash "
                        f"{str(manifest.get('object_set_hash'))[:12]}) than {source!r} gives here ({built[:12]}): "
                        "install by requirements.lock, or regenerate the tables")
    return object_points([o.mesh for o in objects])


def rewards(table: dict, c_ref: float) -> np.ndarray:
    """BC target [N, 25]: the one-trial reward of every candidate."""
    return task.trial_reward(table["passed"], table["cost"], c_ref)


def train_pi0(key, geo: Geometry, table: dict, c_ref: float, cfg: task.Pi0Config,
              progress=None):
    return bc.train_pi0(key, geo.points, geo.groups, table["object_id"].astype(np.int32),
                        sample_poses(table), rewards(table, c_ref), cfg, progress)


def engine_samples(params: dict, geo: Geometry, table: dict, freeze: str = "encoder") -> dict:
    """Engine samples with pi0 scores and cached E_o(o) for a table split; under freeze "ne"
    also NE's features, obs["ne_features"] [N, 27, F] (the heads' input there)."""
    oid, poses = table["object_id"].astype(np.int32), sample_poses(table)
    prior, feats = bc.encode_all(params, geo.points, geo.groups, oid, poses)
    samples = task.make_samples(prior, feats, table["passed"], table["cost"])
    if freeze == "ne":
        samples["obs"]["ne_features"] = jnp.asarray(bc.encode_ne_all(params, geo.points, geo.groups, oid, poses))
    return samples


def pi0_template(geo: Geometry) -> dict:
    return bc.init_pi0(jax.random.PRNGKey(0), jnp.asarray(geo.points),
                       jax.tree_util.tree_map(jnp.asarray, geo.groups))


def pi0_top1_pass(samples: dict) -> float:
    """Fraction of samples whose pi0 argmax candidate passes."""
    a = np.asarray(samples["obs"]["prior"]).argmax(1)
    return float(np.asarray(samples["assess"]["passed"])[np.arange(len(a)), a].mean())
