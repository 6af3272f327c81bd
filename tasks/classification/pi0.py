"""pi0 for digits: a small Flax CNN trained by supervised learning (one jitted scan)."""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from tasks.commands import progress


class DigitsCNN(nn.Module):
    """[B, 8, 8, 1] -> logits [B, num_classes]."""

    num_classes: int = 10
    channels: tuple[int, int] = (16, 32)

    @nn.compact
    def __call__(self, x):
        for c in self.channels:
            x = nn.relu(nn.Conv(c, (3, 3))(x))
            x = nn.avg_pool(x, (2, 2), strides=(2, 2))
        x = x.reshape(x.shape[0], -1)
        return nn.Dense(self.num_classes)(x)


@dataclasses.dataclass(frozen=True)
class Pi0Config:
    epochs: int = 20
    batch_size: int = 64
    learning_rate: float = 1e-3


def train_pi0(key: jax.Array, images: np.ndarray, labels: np.ndarray,
              cfg: Pi0Config) -> tuple[dict, np.ndarray]:
    """Cross-entropy training. images [N, 8, 8, 1], labels [N] -> (params, loss per epoch)."""
    model = DigitsCNN()
    n = images.shape[0]
    steps = n // cfg.batch_size
    k_init, k_loop = jax.random.split(key)
    params = model.init(k_init, jnp.asarray(images[:1]))["params"]
    tx = optax.adam(cfg.learning_rate)
    x_all, y_all = jnp.asarray(images), jnp.asarray(labels)

    def loss_fn(params, x, y):
        logits = model.apply({"params": params}, x)
        return optax.softmax_cross_entropy_with_integer_labels(logits, y).mean()

    def epoch(carry, key):
        params, opt_state = carry
        perm = jax.random.permutation(key, n)[: steps * cfg.batch_size]
        batches = perm.reshape(steps, cfg.batch_size)

        def sgd_step(carry, idx):
            params, opt_state = carry
            loss, grads = jax.value_and_grad(loss_fn)(params, x_all[idx], y_all[idx])
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(sgd_step, (params, opt_state), batches)
        return (params, opt_state), losses.mean()

    keys = jax.random.split(k_loop, cfg.epochs)
    carry = (params, tx.init(params))
    run = progress.compile_timed(epoch, carry, keys[0], desc="pi0 epoch")
    losses = []
    with progress.bar(cfg.epochs, "pi0 epochs", "epoch") as bar:
        for key in keys:  # one jitted epoch per call: a bar with a rate, nothing else on host
            carry, loss = run(carry, key)
            losses.append(float(loss))
            bar.update(1)
    return carry[0], np.asarray(losses, np.float32)


def pi0_logits(params: dict, images: np.ndarray) -> np.ndarray:
    """[N, 8, 8, 1] -> logits [N, 10] float32."""
    return np.asarray(jax.jit(DigitsCNN().apply)({"params": params}, jnp.asarray(images)))
