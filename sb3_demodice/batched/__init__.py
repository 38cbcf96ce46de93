"""Batched training: K runs of one algorithm in one process, one batched update per step (see docs/batched.md)."""

from sb3_demodice.batched.runs import BatchedRuns, batch_key, check_batchable, train_members

__all__ = ["BatchedRuns", "batch_key", "check_batchable", "train_members"]
