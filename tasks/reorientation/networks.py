"""pi0 for reorientation (after Xu et al. 2022) and its split into FMP pieces (Appendix A-2).

    NE   point-cloud feature extractor: two sampling-and-grouping (SG) layers as in PCT,
         over the object cloud at the initial, target and each candidate pose
    E_o  NE + a token MLP over (initial, target, candidate) + self-attention across the 25
         candidates                                  -> [25, D]  (after BC: all of it frozen,
         or NE alone, the paper's set, with the rest trained by DQN: ``task.FREEZE``)
    D    evaluation head: self-attention + MLP      -> [25] predicted one-trial reward

Sampling and grouping indices (farthest points, k nearest neighbours) are computed once per
object in its own frame: a rigid motion keeps every distance, so they hold at every pose.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

SG1 = (24, 8)  # centroids, neighbours of the first SG layer (over the P points)
SG2 = (6, 6)  # centroids, neighbours of the second SG layer (over the SG1 centroids)
EMBED = 64


def farthest_point_indices(points: np.ndarray, num: int) -> np.ndarray:
    """Greedy farthest-point sampling from index 0. points [P, 3] -> [num] int32."""
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    for _ in range(num - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.asarray(chosen, np.int32)


def knn_indices(points: np.ndarray, centres: np.ndarray, k: int) -> np.ndarray:
    """k nearest points of each centre (itself included). [P, 3], [M, 3] -> [M, k] int32."""
    d = np.linalg.norm(centres[:, None] - points[None], axis=-1)
    return np.argsort(d, axis=1, kind="stable")[:, :k].astype(np.int32)


def grouping_indices(object_points: np.ndarray) -> dict[str, np.ndarray]:
    """SG indices per object. object_points [O, P, 3] -> c1 [O, M1], n1 [O, M1, k1],
    c2 [O, M2] (into c1), n2 [O, M2, k2] (into c1)."""
    out = {"c1": [], "n1": [], "c2": [], "n2": []}
    for pts in object_points:
        c1 = farthest_point_indices(pts, SG1[0])
        sub = pts[c1]
        c2 = farthest_point_indices(sub, SG2[0])
        out["c1"].append(c1)
        out["n1"].append(knn_indices(pts, pts[c1], SG1[1]))
        out["c2"].append(c2)
        out["n2"].append(knn_indices(sub, sub[c2], SG2[1]))
    return {k: np.stack(v) for k, v in out.items()}


class MLP(nn.Module):
    widths: tuple[int, ...]
    final_act: bool = True

    @nn.compact
    def __call__(self, x):
        for i, w in enumerate(self.widths):
            x = nn.Dense(w)(x)
            if self.final_act or i < len(self.widths) - 1:
                x = nn.relu(x)
        return x


class PointEncoder(nn.Module):
    """NE: one cloud [P, 3] with its object's SG indices -> feature [F]."""

    features: int = 128

    @nn.compact
    def __call__(self, xyz, groups):
        c1 = xyz[groups["c1"]]  # [M1, 3]
        rel1 = xyz[groups["n1"]] - c1[:, None]  # [M1, k1, 3]
        h1 = MLP((32, 64))(jnp.concatenate([rel1 * 10.0, jnp.broadcast_to(
            c1[:, None], rel1.shape)], -1)).max(axis=1)  # [M1, 64]
        c2 = c1[groups["c2"]]
        rel2 = c1[groups["n2"]] - c2[:, None]  # [M2, k2, 3]
        h2 = MLP((128,))(jnp.concatenate([rel2 * 10.0, h1[groups["n2"]]], -1)).max(axis=1)
        pooled = jnp.concatenate([h2.max(axis=0), xyz.mean(axis=0)])
        return MLP((self.features,))(pooled)


class AttentionBlock(nn.Module):
    """Pre-norm self-attention + MLP over the candidate axis. [K, D] -> [K, D]."""

    heads: int = 4

    @nn.compact
    def __call__(self, x):
        d = x.shape[-1]
        x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads)(nn.LayerNorm()(x))
        return x + MLP((2 * d, d), final_act=False)(nn.LayerNorm()(x))


def _candidate_tokens(f):
    """E_o above NE, built in the calling module's scope (so ObservationEncoder and
    CandidateEncoder share parameter names): NE features [27, F] -> [25, EMBED]."""
    f_init, f_tgt, f_cand = f[0], f[1], f[2:]
    k = f_cand.shape[0]
    tokens = jnp.concatenate([jnp.broadcast_to(f_init, f_cand.shape),
                              jnp.broadcast_to(f_tgt, f_cand.shape), f_cand], -1)
    x = MLP((EMBED, EMBED), final_act=False)(tokens) + nn.Embed(k, EMBED)(jnp.arange(k))
    return AttentionBlock()(x)


class ObservationEncoder(nn.Module):
    """E_o: clouds [27, P, 3] (initial, target, 25 candidates) -> embeddings [25, EMBED]."""

    @nn.compact
    def __call__(self, clouds, groups):
        f = jax.vmap(PointEncoder().__call__, in_axes=(0, None))(clouds, groups)  # [27, F]
        return _candidate_tokens(f)


class CandidateEncoder(nn.Module):
    """E_o without NE: NE features [27, F] -> [25, EMBED]. Its parameters are
    ObservationEncoder's minus ``PointEncoder_0`` (the part DQN trains under ``freeze="ne"``)."""

    @nn.compact
    def __call__(self, f):
        return _candidate_tokens(f)


class EvaluationHead(nn.Module):
    """D: embeddings [25, EMBED] -> predicted reward per candidate [25] (PCEN's role)."""

    @nn.compact
    def __call__(self, e):
        return MLP((EMBED, 1), final_act=False)(AttentionBlock()(e))[..., 0]


class Pi0(nn.Module):
    """pi0 = D(E_o(o)): clouds [27, P, 3] -> [25] predicted one-trial reward."""

    def setup(self):
        self.encoder = ObservationEncoder()
        self.head = EvaluationHead()

    def __call__(self, clouds, groups):
        return self.head(self.encoder(clouds, groups))

    def encode(self, clouds, groups):
        return self.encoder(clouds, groups)


class Replicate(nn.Module):
    """FMP-1's E_m: m_t [25] -> [25, EMBED] (each candidate's embedding masked by its m)."""

    @nn.compact
    def __call__(self, m):
        return jnp.broadcast_to(m[:, None], (m.shape[0], EMBED))


class CandidateConv(nn.Module):
    """A width-3 'SAME' convolution along the candidate axis, as one Dense over each
    candidate's (previous, own, next) features (zero-padded); XLA's CPU matmuls beat its
    small convolutions here. [K, C] -> [K, features]."""

    features: int

    @nn.compact
    def __call__(self, x):
        padded = jnp.pad(x, ((1, 1), (0, 0)))
        window = jnp.concatenate([padded[:-2], padded[1:-1], padded[2:]], axis=-1)
        return nn.Dense(self.features)(window)


class ConvBlocks(nn.Module):
    """FMP-2's extra blocks on E_o: convolutions along the candidate index (neighbouring
    indices are similar poses) down to one value per candidate. [25, EMBED] -> [25]."""

    @nn.compact
    def __call__(self, e):
        x = nn.relu(CandidateConv(32)(e))
        x = nn.relu(CandidateConv(16)(x))
        return nn.Dense(1)(x)[..., 0]
