"""fapl_jax: the task-agnostic engine of failure-aware policy learning.

Pure functions over arrays: episodes (`episode`), memory representations (`memory`),
baseline and learned policies (`policies`, `heads`), DQN (`dqn`), metrics (`metrics`),
batched evaluation (`evaluation`) and safe checkpoints (`checkpoint`).
"""

__version__ = "0.1.0"
