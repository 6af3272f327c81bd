"""FMP-1 and FMP-2 (paper Sec. IV-B) as Flax modules built from a task's pieces.

FMP-1 (feature masking):  e = E_o'(o) * E_m(m_t);       Q = D(e)
FMP-2 (recurrent memory): e = E_o'(o) at t=0, E_m(m_t) after;  Q = D(GRU(e, h))

pi0's frozen observation encoder (or its frozen front part) runs once per sample: the engine
receives its output as ``obs["features"]``; the modules here hold only the trainable FA parts,
E_o' included (identity by default for FMP-1; any trainable rest of E_o, plus FMP-2's blocks).

Seeds are trained under ``jax.vmap``, parameter init included: an initializer that calls
LAPACK (QR, SVD, ...; Flax's orthogonal GRU init) must be wrapped with
``fapl_jax.batching.unbatched_initializer`` or it can deadlock on CPU (see
``fapl_jax.batching``). FMP2's GRU does this already.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from fapl_jax.batching import orthogonal_init
from fapl_jax.policies import QFunction, q_from_module

__all__ = ["Identity", "FMP1", "FMP2", "gru_zero_carry", "q_function"]


class Identity(nn.Module):
    """E_m or D as an identity transform (paper: classification, FMP-2 of reorientation)."""

    @nn.compact
    def __call__(self, x):
        return x


class FMP1(nn.Module):
    """Failure-aware feature-masking policy. Q = D(features * E_m(memory)).

    memory_encoder maps m_t [A] to the feature shape (identity, a replica/broadcast, or a
    learned copy of E_o for FMP-1.5); decoder maps the masked features to Q [A];
    obs_encoder (None: identity) is a trainable part of E_o applied to the cached features.
    """

    memory_encoder: nn.Module
    decoder: nn.Module
    obs_encoder: nn.Module | None = None

    @nn.compact
    def __call__(self, features, memory, first, carry):
        del first
        if self.obs_encoder is not None:
            features = self.obs_encoder(features)
        e = features * self.memory_encoder(memory)
        return self.decoder(e).astype(jnp.float32), carry


class FMP2(nn.Module):
    """Failure-aware recurrent-memory policy. Q = D(GRU(e, h)).

    obs_encoder turns the cached E_o(o) into the GRU input at the first trial (identity, or
    the paper's extra blocks); memory_encoder does the same for m_t afterwards. Both must
    produce the same shape [F]; ``hidden`` is the GRU width.
    """

    hidden: int
    obs_encoder: nn.Module
    memory_encoder: nn.Module
    decoder: nn.Module

    @nn.compact
    def __call__(self, features, memory, first, carry):
        e_obs = self.obs_encoder(features)
        e_mem = self.memory_encoder(memory)
        e = jnp.where(first, e_obs, e_mem)
        # orthogonal_init: Flax's default recurrent init, run per seed under vmap (LAPACK rule)
        carry, h = nn.GRUCell(features=self.hidden, recurrent_kernel_init=orthogonal_init())(carry, e)
        return self.decoder(h).astype(jnp.float32), carry


def gru_zero_carry(hidden: int):
    """init_carry for FMP2: a zero hidden state [hidden]."""
    return lambda: jnp.zeros((hidden,), jnp.float32)


def q_function(module: nn.Module) -> QFunction:
    """The QFunction of an FMP1 or FMP2 module, with its ``init_carry`` derived from it.

    ``init_carry()`` is the recurrent state a policy starts every episode with: ``()`` for
    FMP1 (no memory besides m_t), a zero GRU state of width ``module.hidden`` for FMP2. Use
    ``fapl_jax.policies.q_from_module(module, init_carry)`` directly only for a module of
    your own whose carry is something else (e.g. one GRU state per map cell).
    """
    if isinstance(module, FMP2):
        return q_from_module(module, gru_zero_carry(module.hidden))
    if isinstance(module, FMP1):
        return q_from_module(module, lambda: ())
    raise TypeError(f"q_function: {type(module).__name__} is not FMP1/FMP2; use "
                    "fapl_jax.policies.q_from_module(module, init_carry) for your own module")
