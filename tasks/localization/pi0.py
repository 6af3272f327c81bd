"""pi0 for localization: a DSOM-style heat-map network (Flax) and behaviour cloning.

    map [H, W] --MapEncoder--> M [H/4, W/4, c3] (+ skips and SegNet max-pool switches)
    scan [H, W] --ScanEncoder--> S [H/4, W/4, cs]; its centre crop (the lidar's reach) is a
                                 per-sample kernel
    similarity = depthwise cross-correlation of proj(M) with that kernel [H/4, W/4, cs]
    bottleneck (2 convs at H/4) -> decoder: SegNet unpooling with the map encoder's switches,
                                 skip convs at H/2 and H -> f [H, W, c1]   (= E_o(o))
    Head D(f) -> logits [H * W]   (per-pixel MLP + a coarse H/4 context branch)

Most work runs at H/4 (32 x 32 for 128 maps); full-resolution layers are c1 = 8 wide
(DESIGN section 7). FMP-1 multiplies m_t into f and trains a copy of D.
Behaviour cloning: KL(target || softmax(logits)) with target the blurred one-hot of the true
cell: ``Pi0Config.target`` "dsom" (default, the DSOM pmap: cv2.GaussianBlur((7, 7), 3), a
7 x 7 kernel of sigma 3 with reflect-101 borders) or "gaussian" (an untruncated Gaussian of
sigma ``Pi0Config.sigma`` cells, the earlier variant the shipped pi0 was cloned on).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Widths and the scan kernel radius (cells at H/4) of the pi0 network."""

    c1: int = 8
    c2: int = 16
    c3: int = 32
    cs: int = 16
    kernel_radius: int = 10  # (2r+1) cells at H/4 = 84 map cells >= 2 * max_range (40)


def kernel_radius_for(size: int, max_range: float) -> int:
    """Scan-kernel radius at H/4 that covers the lidar range, capped inside the H/4 grid."""
    return int(min(size // 8, math.ceil(max_range / 4)))


def max_pool(x: jax.Array) -> jax.Array:
    """2x2 max pool [H, W, C] -> [H/2, W/2, C] as a reshape and a max: nn.max_pool's values,
    and its gradient wherever the maximum is unique, without its select-and-scatter backward
    (slow on XLA's CPU backend: docs/speed.md)."""
    h, w, c = x.shape
    return x.reshape(h // 2, 2, w // 2, 2, c).max(axis=(1, 3))


def max_pool_with_switches(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """2x2 max pool [H, W, C] -> ([H/2, W/2, C], switches [H, W, C] bool: where the max was)."""
    y = max_pool(x)
    up = jnp.repeat(jnp.repeat(y, 2, 0), 2, 1)
    return y, x == up


def unpool(y: jax.Array, switches: jax.Array) -> jax.Array:
    """SegNet unpooling: [H/2, W/2, C] -> [H, W, C], values placed where the max was."""
    return jnp.repeat(jnp.repeat(y, 2, 0), 2, 1) * switches.astype(y.dtype)


def upsample(x: jax.Array, f: int) -> jax.Array:
    """Nearest-neighbour upsampling [h, w, C] -> [h*f, w*f, C]."""
    return jnp.repeat(jnp.repeat(x, f, 0), f, 1)


def avg_pool(x: jax.Array, f: int) -> jax.Array:
    """[H, W, C] -> [H/f, W/f, C] mean pooling."""
    h, w, c = x.shape
    return x.reshape(h // f, f, w // f, f, c).mean(axis=(1, 3))


def conv(features: int, k: int = 3, dilation: int = 1, name: str | None = None) -> nn.Conv:
    return nn.Conv(features, (k, k), kernel_dilation=dilation, padding="SAME", name=name)


class MapEncoder(nn.Module):
    """[H, W, 1] -> (M [H/4, W/4, c3], skips ((s1, sw1), (s2, sw2)))."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, x):
        s1 = nn.relu(conv(self.cfg.c1)(x))
        p1, sw1 = max_pool_with_switches(s1)
        s2 = nn.relu(conv(self.cfg.c2)(p1))
        p2, sw2 = max_pool_with_switches(s2)
        m = nn.relu(conv(self.cfg.c3)(p2))
        return m, ((s1, sw1), (s2, sw2))


class ScanEncoder(nn.Module):
    """[H, W, 1] -> kernel [2r+1, 2r+1, cs] (centre crop of the H/4 scan features)."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, x):
        x = max_pool(nn.relu(conv(self.cfg.c1)(x)))
        x = max_pool(nn.relu(conv(self.cfg.c2)(x)))
        x = conv(self.cfg.cs)(x)
        h, w, _ = x.shape
        r = self.cfg.kernel_radius
        return x[h // 2 - r: h // 2 + r + 1, w // 2 - r: w // 2 + r + 1]


def depthwise_correlation(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """Per-channel cross-correlation, SAME size, by FFT (XLA's grouped-conv gradient with a
    per-sample kernel is ~100x slower on CPU).

    x [h, w, C], kernel [k, k, C] (k = 2r + 1) -> out [h, w, C] with
    out[i, j] = sum_{u, v} x[i + u - r, j + v - r] * kernel[u, v] / k (zeros outside x).
    """
    h, w, _ = x.shape
    k = kernel.shape[0]
    r = k // 2
    size = (1 << int(math.ceil(math.log2(h + 2 * r))), 1 << int(math.ceil(math.log2(w + 2 * r))))
    xp = jnp.pad(x, ((r, r), (r, r), (0, 0)))
    fx = jnp.fft.rfft2(xp, s=size, axes=(0, 1))
    fk = jnp.fft.rfft2(kernel, s=size, axes=(0, 1))
    out = jnp.fft.irfft2(fx * jnp.conj(fk), s=size, axes=(0, 1))[:h, :w]
    return out / k


class ObservationEncoder(nn.Module):
    """E_o: (map [H, W], scan [H, W]) -> full-resolution decoder features f [H, W, c1]."""

    cfg: NetConfig

    @nn.compact
    def __call__(self, grid, scan):
        cfg = self.cfg
        m, ((s1, sw1), (s2, sw2)) = MapEncoder(cfg)(grid[..., None])
        kernel = ScanEncoder(cfg)(scan[..., None])
        sim = depthwise_correlation(nn.Dense(cfg.cs)(m), kernel)
        b = nn.relu(conv(cfg.c3)(jnp.concatenate([sim, m], -1)))
        b = nn.relu(conv(cfg.c3, dilation=2)(b))
        d2 = unpool(nn.Dense(cfg.c2)(b), sw2)
        d2 = nn.relu(conv(cfg.c2)(jnp.concatenate([d2, s2], -1)))
        d1 = unpool(nn.Dense(cfg.c1)(d2), sw1)
        return nn.relu(conv(cfg.c1)(jnp.concatenate([d1, s1], -1)))


class Head(nn.Module):
    """D: f [H, W, c] -> logits [H * W]. Per-pixel MLP plus an H/4 context branch (3x3 and
    dilated 3x3 convs, receptive field 36 cells), upsampled and added."""

    width: int = 8

    @nn.compact
    def __call__(self, f):
        h, w, _ = f.shape
        fine = nn.Dense(1, name="fine_out")(nn.relu(nn.Dense(self.width, name="fine")(f)))
        c = avg_pool(f, 4)
        c = nn.relu(conv(self.width, name="ctx1")(c))
        c = conv(1, dilation=2, name="ctx2")(c)
        return (fine + upsample(c, 4)).reshape(h * w)


class Pi0(nn.Module):
    """pi0(map, scan) -> logits [H * W] for one sample; ``features`` gives E_o(o) alone."""

    cfg: NetConfig = NetConfig()

    def setup(self):
        self.encoder = ObservationEncoder(self.cfg)
        self.head = Head(self.cfg.c1)

    def __call__(self, grid, scan):
        return self.head(self.encoder(grid, scan))

    def features(self, grid, scan):
        return self.encoder(grid, scan)


TARGETS = ("dsom", "gaussian")
DSOM_KSIZE, DSOM_SIGMA = 7, 3.0  # AdaM_MCL: cv2.GaussianBlur(pmap, (7, 7), 3)


@dataclasses.dataclass(frozen=True)
class Pi0Config:
    """Behaviour-cloning hyper-parameters. target: "dsom" or "gaussian" (sigma: its width)."""

    epochs: int = 4
    batch_size: int = 16
    learning_rate: float = 2e-3
    sigma: float = 1.5
    target: str = "dsom"

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f"Pi0Config.target={self.target!r}: use one of {TARGETS}")


def blurred_target(poses: jax.Array, size: int, sigma: float) -> jax.Array:
    """Gaussian-blurred one-hot pose maps. poses [B, 2] -> [B, size * size] (rows sum to 1)."""
    r = jnp.arange(size, dtype=jnp.float32)
    dr = (r[None, :] - poses[:, :1].astype(jnp.float32)) ** 2  # [B, H]
    dc = (r[None, :] - poses[:, 1:].astype(jnp.float32)) ** 2  # [B, W]
    g = jnp.exp(-(dr[:, :, None] + dc[:, None, :]) / (2 * sigma ** 2)).reshape(len(poses), -1)
    return g / g.sum(-1, keepdims=True)


def _cv2_gaussian_kernel(ksize: int, sigma: float) -> np.ndarray:
    """cv2.getGaussianKernel(ksize, sigma): [ksize] float64, sums to 1."""
    x = np.arange(ksize) - (ksize - 1) / 2
    g = np.exp(-x ** 2 / (2 * sigma ** 2))
    return g / g.sum()


def _reflect101_profile(pos: jax.Array, size: int, kernel: np.ndarray) -> jax.Array:
    """1D blur of a one-hot at ``pos`` [B] with reflect-101 borders (cv2's default) -> [B, size].

    Padding index q maps to -q below 0 and 2 (size - 1) - q above size - 1, so the one-hot
    appears at q = pos and at its mirrors -pos (pos > 0) and 2 (size - 1) - pos (pos < size - 1).
    """
    r = len(kernel) // 2
    w = jnp.asarray(kernel, jnp.float32)
    idx = jnp.arange(size)[None, :]
    out = jnp.zeros((pos.shape[0], size), jnp.float32)
    for src, use in ((pos, pos >= 0), (-pos, pos > 0), (2 * (size - 1) - pos, pos < size - 1)):
        d = idx - src[:, None]
        hit = (jnp.abs(d) <= r) & use[:, None]
        out = out + jnp.where(hit, w[jnp.clip(d + r, 0, 2 * r)], 0.0)
    return out


def dsom_target(poses: jax.Array, size: int) -> jax.Array:
    """DSOM's pmap as a distribution: cv2.GaussianBlur of the one-hot pose pixel with a 7 x 7
    kernel of sigma 3 (reflect-101 borders; min-max scaling then does not change it once
    normalized). poses [B, 2] -> [B, size * size] (rows sum to 1)."""
    k = _cv2_gaussian_kernel(DSOM_KSIZE, DSOM_SIGMA)
    rows = _reflect101_profile(poses[:, 0].astype(jnp.int32), size, k)
    cols = _reflect101_profile(poses[:, 1].astype(jnp.int32), size, k)
    g = (rows[:, :, None] * cols[:, None, :]).reshape(len(poses), -1)
    return g / g.sum(-1, keepdims=True)


def bc_target(poses: jax.Array, size: int, bc: Pi0Config) -> jax.Array:
    """The behaviour-cloning target of ``bc.target``. poses [B, 2] -> [B, size * size]."""
    return dsom_target(poses, size) if bc.target == "dsom" else blurred_target(poses, size,
                                                                               bc.sigma)


def kl_loss(logits: jax.Array, target: jax.Array) -> jax.Array:
    """Mean over the batch of KL(target || softmax(logits)). [B, A], [B, A] -> []."""
    logp = jax.nn.log_softmax(logits, -1)
    ent = jnp.where(target > 0, target * jnp.log(jnp.where(target > 0, target, 1.0)), 0.0)
    cross = jnp.where(target > 0, target * logp, 0.0)
    return (ent - cross).sum(-1).mean()


def init_pi0(key: jax.Array, cfg: NetConfig, size: int) -> dict:
    z = jnp.zeros((size, size), jnp.float32)
    return Pi0(cfg).init(key, z, z)["params"]


def make_bc_train(cfg: NetConfig, bc: Pi0Config, size: int, num_samples: int,
                  progress=None):
    """Build ``train(key, maps [M,H,W], map_index [N], poses [N,2], scans [N,H,W])``
    -> (params, loss per epoch [epochs]).

    One jitted Adam step per batch, driven from Python: on XLA's CPU backend these convs run
    ~20x slower inside a ``lax.scan``/while body than as a top-level jitted call (measured:
    12 s vs 0.6 s per batch of 16), so the loop over *batches* stays in Python (never a loop
    over samples). Batches are gathered on device from the arrays given.
    """
    model = Pi0(cfg)
    steps = num_samples // bc.batch_size
    tx = optax.adam(bc.learning_rate)
    apply = jax.vmap(lambda p, g, s: model.apply({"params": p}, g, s), in_axes=(None, 0, 0))

    def loss_fn(params, grids, scans, poses):
        return kl_loss(apply(params, grids, scans), bc_target(poses, size, bc))

    @jax.jit
    def sgd_step(params, opt_state, maps_f, map_index, poses, scans, idx):
        loss, grads = jax.value_and_grad(loss_fn)(
            params, maps_f[map_index[idx]], scans[idx].astype(jnp.float32), poses[idx])
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    def train(key, maps, map_index, poses, scans):
        k_init, k_loop = jax.random.split(key)
        params = init_pi0(k_init, cfg, size)
        opt_state = tx.init(params)
        arrays = (jnp.asarray(maps, jnp.float32), jnp.asarray(map_index), jnp.asarray(poses),
                  jnp.asarray(scans))
        epoch_losses = []
        for e, k in enumerate(jax.random.split(k_loop, bc.epochs)):
            perm = jax.random.permutation(k, num_samples)[: steps * bc.batch_size]
            losses = []
            for i, idx in enumerate(perm.reshape(steps, bc.batch_size)):
                params, opt_state, loss = sgd_step(params, opt_state, *arrays, idx)
                losses.append(loss)
                if progress is not None:
                    progress(e * steps + i + 1)
            epoch_losses.append(float(jnp.mean(jnp.stack(losses))))
        return params, np.asarray(epoch_losses, np.float32)

    return train


@functools.partial(jax.jit, static_argnames=("cfg",))
def _apply_batch(params, cfg, grids, scans):
    model = Pi0(cfg)
    f = jax.vmap(lambda g, s: model.apply({"params": params}, g, s, method=Pi0.features))(
        grids, scans)
    logits = jax.vmap(lambda x: model.apply({"params": params}, x,
                                            method=lambda m, x: m.head(x)))(f)
    return f, logits


def features_and_logits(params: dict, cfg: NetConfig, split: dict,
                        chunk: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """E_o(o) [N, H, W, c1] float16 and pi0 logits [N, H*W] float32 for a split (chunked)."""
    maps_f = np.asarray(split["maps"], np.float32)
    fs, ls = [], []
    for i in range(0, len(split["poses"]), chunk):
        sl = slice(i, i + chunk)
        f, lg = _apply_batch(params, cfg, maps_f[split["map_index"][sl]],
                             np.asarray(split["scans"][sl], np.float32))
        fs.append(np.asarray(f, np.float16))
        ls.append(np.asarray(lg, np.float32))
    return np.concatenate(fs), np.concatenate(ls)


def within_k(pred: np.ndarray, poses: np.ndarray, width: int, k: int) -> np.ndarray:
    """pred [N] flat cells, poses [N, 2] -> [N] bool: max(|dr|, |dc|) <= k // 2."""
    r, c = pred // width, pred % width
    return np.maximum(np.abs(r - poses[:, 0]), np.abs(c - poses[:, 1])) <= k // 2
