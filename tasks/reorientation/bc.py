"""Behaviour cloning of the reorientation pi0 on the planning tables, and feature caching.

pi0 regresses every candidate's one-trial reward (``task.trial_reward``: 0 where planning
failed, min(1, c_ref / cost) where it passed) with a mean squared error; its argmax is the
candidate it would try first. Clouds are rebuilt on the fly from object ids and poses.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from tasks.reorientation.networks import Pi0, PointEncoder
from tasks.reorientation.pointclouds import transform_points
from tasks.reorientation.task import Pi0Config


def _clouds_and_groups(points, groups, object_id, poses):
    """One sample: clouds [27, P, 3] and its object's SG indices."""
    clouds = jax.vmap(transform_points, in_axes=(0, None))(poses, points[object_id])
    return clouds, jax.tree_util.tree_map(lambda g: g[object_id], groups)


def init_pi0(key, points, groups) -> dict:
    clouds, g = _clouds_and_groups(points, groups, 0, jnp.broadcast_to(jnp.eye(4), (27, 4, 4)))
    return Pi0().init(key, clouds, g)["params"]


def pi0_apply(params, points, groups, object_id, poses, method=None):
    """pi0 (or ``Pi0.encode``) for a batch: object_id [B], poses [B, 27, 4, 4]."""

    def one(oid, pose):
        clouds, g = _clouds_and_groups(points, groups, oid, pose)
        return Pi0().apply({"params": params}, clouds, g, method=method)

    return jax.vmap(one)(object_id, poses)


def train_pi0(key, points, groups, object_id, poses, target, cfg: Pi0Config,
              progress: Callable | None = None) -> tuple[dict, np.ndarray]:
    """MSE regression of target [N, 25] in batches of ``min(cfg.batch_size, N)``. Returns
    (params, mean loss per epoch [epochs])."""
    points, groups = jnp.asarray(points), jax.tree_util.tree_map(jnp.asarray, groups)
    object_id, poses, target = (jnp.asarray(x) for x in (object_id, poses, target))
    n = object_id.shape[0]
    batch = min(cfg.batch_size, n)          # a split smaller than one batch trains on all of it per step
    steps = n // batch
    k_init, k_loop = jax.random.split(key)
    params = init_pi0(k_init, points, groups)
    tx = optax.adam(cfg.learning_rate)

    def loss_fn(params, idx):
        pred = pi0_apply(params, points, groups, object_id[idx], poses[idx])
        return jnp.mean((pred - target[idx]) ** 2)

    def epoch(carry, inp):
        key, e = inp
        perm = jax.random.permutation(key, n)[: steps * batch]

        def sgd(carry, idx):
            params, opt_state = carry
            loss, grads = jax.value_and_grad(loss_fn)(params, idx)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        carry, losses = jax.lax.scan(sgd, carry, perm.reshape(steps, batch))
        if progress is not None:
            jax.debug.callback(progress, e + 1)
        return carry, losses.mean()

    run = jax.jit(lambda c, ks: jax.lax.scan(epoch, c, (ks, jnp.arange(cfg.epochs))))
    (params, _), losses = run((params, tx.init(params)), jax.random.split(k_loop, cfg.epochs))
    return params, np.asarray(losses)


def ne_features(params, clouds, groups):
    """NE alone, with pi0's weights: clouds [27, P, 3] -> [27, F]."""
    ne = {"params": params["encoder"]["PointEncoder_0"]}
    return jax.vmap(lambda c: PointEncoder().apply(ne, c, groups))(clouds)


def _over_batches(fn, object_id, poses, batch: int):
    """fn(object_id [B], poses [B, 27, 4, 4]) -> pytree of [B, ...], jitted over every sample
    in batches of ``batch`` (the last padded by wrapping around) -> pytree of [N, ...]."""
    n = len(object_id)
    idx = np.arange(n + (-n) % batch) % n
    oid = jnp.asarray(object_id[idx].reshape(-1, batch))
    pose = jnp.asarray(poses[idx].reshape(-1, batch, *poses.shape[1:]))
    out = jax.jit(lambda o, p: jax.lax.map(lambda a: fn(*a), (o, p)))(oid, pose)
    return jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(-1, *x.shape[2:])[:n], out)


def encode_all(params, points, groups, object_id, poses,
               batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """pi0 scores [N, 25] and frozen E_o(o) embeddings [N, 25, D] for every sample."""
    points, groups = jnp.asarray(points), jax.tree_util.tree_map(jnp.asarray, groups)

    def one_batch(o, p):
        e = pi0_apply(params, points, groups, o, p, method=Pi0.encode)
        return Pi0().apply({"params": params}, e, method=lambda m, x: m.head(x)), e

    return _over_batches(one_batch, object_id, poses, batch)


def encode_ne_all(params, points, groups, object_id, poses, batch: int = 64) -> np.ndarray:
    """NE's per-cloud features [N, 27, F] for every sample (what DQN sees under freeze "ne")."""
    points, groups = jnp.asarray(points), jax.tree_util.tree_map(jnp.asarray, groups)
    one = lambda o, p: ne_features(params, *_clouds_and_groups(points, groups, o, p))  # noqa: E731
    return _over_batches(jax.vmap(one), object_id, poses, batch)
