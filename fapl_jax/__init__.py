"""fapl_jax: the task-agnostic engine of failure-aware policy learning.

Pure functions over arrays: episodes (`episode`), memory representations (`memory`),
baseline and learned policies (`policies`, `heads`), DQN (`dqn`) and its chunked driver with
curves, checkpoints and resume (`training`, `curves`), the LAPACK-under-vmap guard
(`batching`), metrics (`metrics`), batched evaluation (`evaluation`), atomic artifacts and
validated checkpoints (`artifacts`).
"""

__version__ = "0.1.0"
