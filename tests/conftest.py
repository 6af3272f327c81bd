"""Shared tiny fixtures for the engine and classification tests (fast, CPU only)."""

from __future__ import annotations

import functools
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite is dominated by XLA compile time of many small jitted functions (each DQN train
# compiles for 10-25 s on this 2-core CPU); LLVM optimization level 0 cuts compile time
# ~40% and the tiny test workloads run no slower overall. A user's own XLA_FLAGS wins.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
# One XLA compilation cache for this run, shared by every test process (xdist workers and the
# CLIs the tests start inherit the variable): many tests compile the same programs in separate
# processes (a run and its resume, train then evaluate). Fresh per run, removed at the end by
# the process that made it; a user's own JAX_COMPILATION_CACHE_DIR wins.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_XLA_CACHE = tempfile.mkdtemp(prefix="fapl-jax-tests-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_XLA_CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
else:
    _OWN_XLA_CACHE = None

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
# the variables are read when jax is first imported, which a plugin may have done before us
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")))


def pytest_unconfigure(config):
    if _OWN_XLA_CACHE is not None:
        shutil.rmtree(_OWN_XLA_CACHE, ignore_errors=True)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def table_samples(key: jax.Array, n: int, a: int, num_passing: int = 1,
                  logit_scale: float = 1.0) -> dict:
    """n engine samples of an a-action table task with exactly ``num_passing`` passing actions.

    obs: prior [n, a] logits (normal * logit_scale), features = softmax(prior) [n, a];
    assess: passed [n, a] bool, cost [n, a] float32 (1 where passed, inf elsewhere).
    """
    k_logits, k_pass = jax.random.split(key)
    logits = logit_scale * jax.random.normal(k_logits, (n, a), jnp.float32)
    ranks = jnp.argsort(jnp.argsort(jax.random.uniform(k_pass, (n, a)), axis=1), axis=1)
    passed = ranks < num_passing
    return {"obs": {"prior": logits, "features": jax.nn.softmax(logits, axis=-1)},
            "assess": {"passed": passed, "cost": jnp.where(passed, 1.0, jnp.inf)}}


def one_sample(samples: dict, i: int = 0) -> dict:
    return jax.tree_util.tree_map(lambda x: x[i], samples)


def load_script(name: str):
    """Import train.py / evaluate.py from the repository root as a module."""
    spec = importlib.util.spec_from_file_location(f"_fapl_script_{name}", ROOT / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def train_script():
    return load_script("train")


@pytest.fixture(scope="session")
def evaluate_script():
    return load_script("evaluate")


@pytest.fixture(scope="session")
def logits_npz(tmp_path_factory):
    """Train/test .npz logits files: 64 samples, 20 classes, pi0 right ~60% of the time."""
    folder = tmp_path_factory.mktemp("logits")
    rng = np.random.default_rng(0)
    paths = {}
    for split in ("train", "test"):
        labels = rng.integers(0, 20, size=64).astype(np.int64)
        logits = rng.normal(size=(64, 20)) + 2.0 * np.eye(20)[labels]
        paths[split] = folder / f"{split}.npz"
        np.savez(paths[split], logits=logits.astype(np.float64), labels=labels)
    return paths


@functools.partial(jax.jit, static_argnums=(0, 1))
def run_batch(spec, policy, params, samples, key):
    """Jitted ``batch_rollout`` (spec and policy static: build each once per module)."""
    from fapl_jax.episode import batch_rollout

    return batch_rollout(spec, policy, params, samples, key)
