"""Localization as an engine task: the k x k check, the k x k memory footprint, FA heads.

Actions are flat cells a = r * W + c of the H x W map (A = H * W).
  assess:    passed iff max(|r - r*|, |c - c*|) <= k // 2 (a pure formula; cost 1 if passed)
  footprint: the k x k neighbourhood of the failed cell (clipped at the borders)
  memory:    binary m_t [A], ones with every failed neighbourhood zeroed (Appendix A-3)
Heads (Appendix A-3 and B; E_o(o) = pi0's full-resolution decoder features f [H, W, c1],
cached once per sample; D starts as pi0's head):
  (D = CalibratedHead: sigmoid(alpha * log_softmax(Head(.)) + beta), Head from pi0)
  FMP-1    Q = D(f * m_t)                          identity (broadcast) E_m
  FMP-1.5  Q = D(f * m_t * (1 + E_m(m_t)))         E_m ("paper", default): the observation
                                                   encoder's architecture (map branch + SegNet
                                                   decoder) on m_t at H x W; "coarse": the
                                                   map-encoder convs at H/4, upsampled; both
                                                   with a zero-initialised output
  FMP-2    Q = D(GRU(e, h))  ("gru", default; L8)  e = f at t=0, E_m(m_t) after; a GRU per cell
                                                   at H x W, nothing bypasses it
           Q = D(f * (1 + G(GRU(e, h))))           "bypass": e = E_o'(f) at t=0, E_m(m_t) after,
                                                   two conv encoders of one architecture at H/4,
                                                   a per-cell GRU at H/4, G zero-initialised
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax.dqn import DQNConfig
from fapl_jax.errors import UserError
from fapl_jax.heads import FMP1
from fapl_jax.policies import Policy, QFunction, greedy_policy, q_from_module
from fapl_jax.spec import EpisodeSpec
from tasks.localization.pi0 import (Head, MapEncoder, NetConfig, avg_pool, conv, max_pool, unpool,
                                    upsample)

MAX_TRIALS = 5
KS = (5, 9, 15)
FA_METHODS = ("FMP-1", "FMP-1.5", "FMP-2")

# Appendix A-3: Adam, smooth L1 (Huber), lr 1e-3, gamma 0.2, reward 1 on a passed check.
# The paper prints the weight decay as 2^-6 = 0.015625 (coupled L2 under Adam); the earlier
# reading 2e-6 (a typeset 2e-6, as the classification task reads 2^-5) stays --weight-decay
# 2e-6. Measured on FMP-1 at k = 15: 2^-6 98.72% avg tsr (2 seeds) vs 97.90% (2e-6, 5 seeds).
# Sizes fit the 2-core CPU: 16 episodes collected and 16 replayed per update. Epsilon starts
# at 0.5, not 1: a uniform draw over 16384 cells almost never passes, and D starts from pi0.
DEFAULT_DQN = DQNConfig(
    num_updates=300, episodes_per_update=16, batch_episodes=16, buffer_episodes=4096,
    gamma=0.2, loss="huber", optimizer="adam", learning_rate=1e-3, b1=0.9, b2=0.999,
    weight_decay=2.0 ** -6, eps_start=0.5, eps_end=0.05, eps_decay_fraction=0.5,
    target_update_every=50, live_chunk=4,
)


def check_k(k: int, size: int) -> None:
    from fapl_jax.errors import UserError

    if k < 1 or k % 2 == 0 or k > size:
        raise UserError(f"--k {k}: use an odd neighbourhood size between 1 and {size} "
                        f"(the paper's are {', '.join(map(str, KS))})")


def make_assess(k: int, width: int) -> Callable:
    """(true cell [2] int32, action [] int32) -> (passed [] bool, cost [] float32)."""

    def assess(true_cell, action):
        r, c = action // width, action % width
        passed = jnp.maximum(jnp.abs(r - true_cell[0]), jnp.abs(c - true_cell[1])) <= k // 2
        return passed, jnp.where(passed, 1.0, jnp.inf).astype(jnp.float32)

    return assess


def make_footprint(k: int, height: int, width: int) -> Callable:
    """action [] int32 -> [H * W] bool, the k x k neighbourhood of the cell (border-clipped)."""
    rows = jnp.arange(height * width) // width
    cols = jnp.arange(height * width) % width

    def footprint(action):
        r, c = action // width, action % width
        return (jnp.abs(rows - r) <= k // 2) & (jnp.abs(cols - c) <= k // 2)

    return footprint


def episode_spec(k: int, size: int) -> EpisodeSpec:
    """size x size map, k x k check and footprint, binary memory, T = 5, reward 1 on pass."""
    return EpisodeSpec(num_actions=size * size, max_trials=MAX_TRIALS, memory="binary",
                       assess=make_assess(k, size), footprint=make_footprint(k, size, size))


def make_samples(features: np.ndarray, logits: np.ndarray, poses: np.ndarray) -> dict:
    """Engine samples: features [N, H, W, c] (E_o(o), float16), logits [N, H*W], poses [N, 2].

    obs = {"prior": logits, "features": features}; assess = the true cell [N, 2] int32.
    """
    return {"obs": {"prior": jnp.asarray(logits, jnp.float32),
                    "features": jnp.asarray(features)},
            "assess": jnp.asarray(poses, jnp.int32)}


class MemoryToMap(nn.Module):
    """Identity E_m: m_t [H*W] -> [H, W, 1] (broadcast over the feature channels)."""

    size: int

    @nn.compact
    def __call__(self, memory):
        return memory.reshape(self.size, self.size, 1)


class CoarseEncoder(nn.Module):
    """The map-encoder architecture (conv, pool, conv, pool, conv) on x [H/4, W/4, c_in]
    -> [H/4, W/4, out] via a nearest-upsampled, zero-initialised projection."""

    widths: tuple[int, int, int]
    out: int
    zero_out: bool = True  # False: the projection's default (LeCun normal) init

    @nn.compact
    def __call__(self, x):
        h = nn.relu(conv(self.widths[0])(x))
        h = max_pool(h) if h.shape[0] >= 8 else h
        h = nn.relu(conv(self.widths[1])(h))
        h = nn.relu(conv(self.widths[2], dilation=2)(h))
        h = upsample(h, x.shape[0] // h.shape[0])
        init = nn.initializers.zeros if self.zero_out else nn.initializers.lecun_normal()
        return nn.Dense(self.out, kernel_init=init)(h)


class LearnedMemoryEncoder(nn.Module):
    """FMP-1.5's E_m: m_t [H*W] -> m_t * (1 + z) [H, W, c], z from CoarseEncoder(m_t at H/4)."""

    size: int
    channels: int
    widths: tuple[int, int, int] = (8, 16, 32)

    @nn.compact
    def __call__(self, memory):
        m = memory.reshape(self.size, self.size, 1)
        z = CoarseEncoder(self.widths, self.channels)(avg_pool(m, 4))
        return m * (1.0 + upsample(z, 4))


class FullMemoryEncoder(nn.Module):
    """FMP-1.5's E_m with the observation encoder's architecture (Appendix B), on m_t [H*W]
    at full resolution: MapEncoder -> the two bottleneck convs -> SegNet unpooling by its own
    switches with skip convs -> z [H, W, c1] (last conv zero-initialised); returns
    m_t * (1 + z). E_o's scan branch and similarity have no counterpart (m_t is one image)."""

    size: int
    cfg: NetConfig = NetConfig()

    @nn.compact
    def __call__(self, memory):
        cfg = self.cfg
        m = memory.reshape(self.size, self.size, 1)
        enc, ((s1, sw1), (s2, sw2)) = MapEncoder(cfg)(m)
        b = nn.relu(conv(cfg.c3)(enc))
        b = nn.relu(conv(cfg.c3, dilation=2)(b))
        d2 = unpool(nn.Dense(cfg.c2)(b), sw2)
        d2 = nn.relu(conv(cfg.c2)(jnp.concatenate([d2, s2], -1)))
        d1 = unpool(nn.Dense(cfg.c1)(d2), sw1)
        z = nn.Conv(cfg.c1, (3, 3), padding="SAME", kernel_init=nn.initializers.zeros,
                    name="out")(jnp.concatenate([d1, s1], -1))
        return m * (1.0 + z)


class RecurrentMemoryPolicy(nn.Module):
    """FMP-2 for heat maps: Q = D(f * (1 + G(h'))), (h', carry) = GRU(e, h) per H/4 cell.

    e = E_o'(avgpool(f)) at t = 0, E_m(avgpool(m_t)) after (one architecture, two sets of
    weights). carry: [H/4 * W/4, hidden]. G is zero-initialised, so training starts at pi0.
    """

    size: int
    channels: int
    hidden: int = 8

    @nn.compact
    def __call__(self, features, memory, first, carry):
        f = features.astype(jnp.float32)
        m = memory.reshape(self.size, self.size, 1)
        e_obs = CoarseEncoder((8, 16, self.hidden), self.hidden, name="obs_encoder")(
            avg_pool(f, 4))
        e_mem = CoarseEncoder((8, 16, self.hidden), self.hidden, name="memory_encoder")(
            avg_pool(m, 4))
        e = jnp.where(first, e_obs, e_mem).reshape(-1, self.hidden)
        carry, h = nn.GRUCell(features=self.hidden, name="gru")(carry, e)
        g = nn.Dense(self.channels, kernel_init=nn.initializers.zeros, name="gate")(h)
        g = upsample(g.reshape(self.size // 4, self.size // 4, self.channels), 4)
        q = CalibratedHead(self.channels, name="decoder")(f * (1.0 + g))
        return q.astype(jnp.float32), carry


# L8 (`NoBypassPolicy`): f is scaled into the GRU's near-linear range and back for D.
F_REF = 24.0      # about the largest E_o(o) value (f reaches ~22)
GRU_GAIN = 0.3    # n = tanh(GRU_GAIN * f / F_REF) ~ GRU_GAIN * f / F_REF within 3% up to F_REF
GATE_LOGIT = 4.0  # update gate at init: sigmoid(-4) = 0.02 at t = 0 (take e), 0.98 after (keep h;
                  # 2% flows from E_m, so its gradient is not zero at the start)


def _narrow_sum(x, w):
    """x [..., I] @ w [I, O] as I broadcast multiply-adds (fused elementwise by XLA)."""
    y = x[..., 0:1] * w[0]
    for i in range(1, x.shape[-1]):
        y = y + x[..., i:i + 1] * w[i]
    return y


@jax.custom_vjp
def narrow_matmul(x, w):
    """x [..., I] @ w [I, O] for a handful of features I, O on many rows: the product and the
    input gradient as broadcast multiply-adds, which XLA fuses with the elementwise ops around
    them (a [rows, 8] x [8, 8] dot runs far slower on CPU), the weight gradient as one dot
    over the rows. Equal to x @ w to float rounding, not bit for bit
    (`benchmarks/localization_costs.py` measures it against nn.Dense)."""
    return _narrow_sum(x, w)


def _narrow_fwd(x, w):
    return _narrow_sum(x, w), (x, w)


def _narrow_bwd(res, dy):
    x, w = res
    dw = jnp.einsum("...i,...o->io", x, dy)
    return _narrow_sum(dy, w.T).astype(x.dtype), dw.astype(w.dtype)


narrow_matmul.defvjp(_narrow_fwd, _narrow_bwd)


class NarrowDense(nn.Module):
    """nn.Dense (same parameter names and shapes) by `narrow_matmul`: x [..., I] -> [..., H]."""

    features: int
    kernel_init: Callable = nn.initializers.lecun_normal()
    bias_init: Callable = nn.initializers.zeros

    @nn.compact
    def __call__(self, x):
        w = self.param("kernel", self.kernel_init, (x.shape[-1], self.features), jnp.float32)
        return narrow_matmul(x, w) + self.param("bias", self.bias_init, (self.features,), jnp.float32)


class CellGRU(nn.Module):
    """A GRU applied to every cell: x [N, I], h [N, H] -> (h', h'). Initialised so that on a
    first step (x's last channel 1, h = 0) h' ~ tanh(GRU_GAIN * x[:, :H]) and afterwards
    (that channel 0) h' ~ h: the state starts as the observation and is mostly kept until
    the memory inputs learn to change it. Other weights start at zero."""

    hidden: int

    @nn.compact
    def __call__(self, h, x):
        zeros = nn.initializers.zeros

        def gain_init(key, shape, dtype=jnp.float32):  # [I, H]: GRU_GAIN on e, 0 on the flag
            return GRU_GAIN * jnp.eye(shape[0], shape[1], dtype=dtype)

        def gate_kernel(key, shape, dtype=jnp.float32):
            return jnp.zeros(shape, dtype).at[-1].set(-2.0 * GATE_LOGIT)

        dense = lambda name, kinit=zeros, binit=zeros: NarrowDense(  # noqa: E731
            self.hidden, kernel_init=kinit, bias_init=binit, name=name)
        r = nn.sigmoid(dense("ir")(x) + dense("hr")(h))
        z = nn.sigmoid(dense("iz", gate_kernel, nn.initializers.constant(GATE_LOGIT))(x) + dense("hz")(h))
        n = jnp.tanh(dense("in", gain_init)(x) + r * dense("hn")(h))
        h = (1.0 - z) * n + z * h
        return h, h


class NoBypassPolicy(nn.Module):
    """FMP-2 as the paper writes it (L8): Q = D(GRU(e, h)), nothing bypasses the GRU.

    e = f / F_REF at t = 0 (pi0's E_o(o) at full resolution), E_m(m_t) after (the coarse
    encoder at H/4, nearest-upsampled: the paper's full-resolution E_m costs ~30x, see L7);
    one `CellGRU` per map cell, width c; D = pi0's head on h * F_REF / GRU_GAIN, so training
    starts within the GRU's tanh distortion of pi0. carry: [H * W, c].
    """

    size: int
    channels: int

    @nn.compact
    def __call__(self, features, memory, first, carry):
        f = features.astype(jnp.float32)
        c = self.channels
        m = memory.reshape(self.size, self.size, 1)
        e_mem = upsample(CoarseEncoder((8, 16, c), c, zero_out=False, name="memory_encoder")(
            avg_pool(m, 4)), 4)  # not zero: the update gate's input weights need a gradient
        e = jnp.where(first, f / F_REF, e_mem).reshape(-1, c)
        x = jnp.concatenate([e, jnp.broadcast_to(first, (e.shape[0], 1)).astype(e.dtype)], -1)
        carry, h = CellGRU(c, name="gru")(carry, x)
        q = CalibratedHead(c, name="decoder")(h.reshape(self.size, self.size, c) * (F_REF / GRU_GAIN))
        return q.astype(jnp.float32), carry


Q_OFFSET = 3.0  # initial beta: sigmoid(log p + 3) ~ 0.5 at a typical pi0 peak (p ~ 0.05)


class CalibratedHead(nn.Module):
    """D for the FA heads: Q = sigmoid(alpha * log_softmax(Head(e)) + beta) [H * W].

    Head starts as pi0's head, alpha = 1, beta = Q_OFFSET: the Q-values start in [0, 1] (the
    range of the 0/1 rewards) and rank cells exactly as pi0's heat map renormalized over what
    the masked features leave -- DQN then starts from pi0's ranking instead of first having to
    shrink logits of scale ~10 onto 0/1 targets (measured: with raw logits as Q, lr 1e-3
    made FMP-1 collect worse while epsilon fell, 0.95 -> 0.82 success at k = 15).
    """

    width: int

    @nn.compact
    def __call__(self, e):
        z = jax.nn.log_softmax(Head(self.width, name="head")(e))
        alpha = self.param("alpha", nn.initializers.ones, ())
        beta = self.param("beta", nn.initializers.constant(Q_OFFSET), ())
        return jax.nn.sigmoid(alpha * z + beta)


# FMP-1.5's memory encoder: "paper" (FullMemoryEncoder) or "coarse" (LearnedMemoryEncoder).
# A head's run manifest records it as "arch"; heads from before it was recorded are "coarse".
FMP15_ENCODERS = ("paper", "coarse")
# FMP-2's decoder input (L8): "gru" (D(GRU(e)) alone, `NoBypassPolicy`, the paper's) or
# "bypass" (D(f * (1 + G(h))), `RecurrentMemoryPolicy`; heads without an arch are these).
FMP2_DECODERS = ("gru", "bypass")
DEFAULT_ARCH = {"FMP-1": None, "FMP-1.5": "paper", "FMP-2": "gru"}
LEGACY_ARCH = {"FMP-1": None, "FMP-1.5": "coarse", "FMP-2": "bypass"}


ARCHS = {"FMP-1": (None,), "FMP-1.5": FMP15_ENCODERS, "FMP-2": FMP2_DECODERS}


def head_arch(method: str, info: dict) -> str | None:
    """The architecture variant of a trained head from its run-manifest entry (one-line
    error for a variant this code does not build)."""
    arch = info.get("arch", LEGACY_ARCH[method])
    if arch not in ARCHS[method]:
        raise UserError(f"the run manifest's {method} head has arch {arch!r}; this code builds "
                        f"{[a for a in ARCHS[method] if a]}: retrain it with python train.py --task localization")
    return arch


@functools.cache
def fa_qfunction(method: str, size: int, channels: int, arch: str | None = None) -> QFunction:
    """The QFunction of FMP-1 / FMP-1.5 / FMP-2 for size x size maps, c = channels, ``arch``
    the variant (None: `DEFAULT_ARCH`); one object per arguments, so jitted functions keyed
    on it compile once for every k."""
    arch = arch or DEFAULT_ARCH[method]
    if method == "FMP-1":
        module = FMP1(memory_encoder=MemoryToMap(size), decoder=CalibratedHead(channels))
        return q_from_module(module, lambda: ())
    if method == "FMP-1.5":
        if arch not in FMP15_ENCODERS:
            raise ValueError(f"FMP-1.5 memory encoder {arch!r}: use one of {FMP15_ENCODERS}")
        encoder = (FullMemoryEncoder(size, NetConfig(c1=channels)) if arch == "paper"
                   else LearnedMemoryEncoder(size, channels))
        module = FMP1(memory_encoder=encoder, decoder=CalibratedHead(channels))
        return q_from_module(module, lambda: ())
    if method == "FMP-2":
        if arch not in FMP2_DECODERS:
            raise ValueError(f"FMP-2 decoder input {arch!r}: use one of {FMP2_DECODERS}")
        if arch == "gru":
            module = NoBypassPolicy(size, channels)
            return q_from_module(module, lambda: jnp.zeros((size * size, channels), jnp.float32))
        module = RecurrentMemoryPolicy(size, channels)
        hidden, cells = module.hidden, (size // 4) ** 2
        return q_from_module(module, lambda: jnp.zeros((cells, hidden), jnp.float32))
    raise ValueError(f"unknown FA method {method!r}: use one of {FA_METHODS}")


@functools.cache
def fa_greedy(method: str, size: int, channels: int, arch: str | None = None) -> Policy:
    """The greedy (evaluation) policy of `fa_qfunction`, one object per arguments."""
    return greedy_policy(fa_qfunction(method, size, channels, arch))


def init_from_pi0(qf: QFunction, obs0: dict, head_params: Any) -> Callable:
    """init_params(key) for DQN: fresh params with the decoder's Head set to pi0's head."""

    def init_params(key):
        params = dict(qf.init(key, obs0))
        params["decoder"] = dict(params["decoder"], head=head_params)
        return params

    return init_params
