"""Dense layers summed in a fixed order, so that a network's outputs do not depend on the thread count.

NumPy's ``x @ w`` hands the product to BLAS, whose kernels split the work by the number of threads
(``OPENBLAS_NUM_THREADS``, by default the number of cores) and round differently for each split: the NN
posterior's FourArm table and the surrogate's probabilities came out different under one and two threads on
the same machine, and so did every learned-update result computed from them. Here every output sums its
inputs in index order, compiled without fast-math (no reassociation, no fused multiply-add), so a product
depends on its inputs alone; the loop over the outputs is still vectorised, since those sums are independent.
:func:`dense_into` is the one-input kernel that compiled callers (the CEM and PPO policies in ``baselines``)
use inside their own loops; :func:`dense` applies it to every row of a batch (docs/design.md §4).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["dense", "dense_into"]


@numba.njit(cache=True)
def dense_into(x: np.ndarray, weights: np.ndarray, bias: np.ndarray, out: np.ndarray) -> None:
    """``out = x @ weights + bias`` for one input ``x`` (``weights`` of shape ``(inputs, outputs)``), each sum
    running over the inputs in order, then adding the bias (compiled, vectorised over the outputs)."""
    out[:] = 0.0
    for i in range(x.size):
        xi = x[i]
        for j in range(out.size):
            out[j] += xi * weights[i, j]
    for j in range(out.size):
        out[j] += bias[j]


@numba.njit(cache=True)
def _dense_rows(x: np.ndarray, weights: np.ndarray, bias: np.ndarray, out: np.ndarray) -> None:
    for r in range(x.shape[0]):
        dense_into(x[r], weights, bias, out[r])


def dense(x: np.ndarray, weights: np.ndarray, bias: np.ndarray | None = None) -> np.ndarray:
    """``x @ weights + bias`` over the last axis of ``x`` (shape ``(..., inputs)``), every row by
    :func:`dense_into`; ``weights`` of shape ``(inputs, outputs)``, ``bias`` of shape ``(outputs,)`` (default
    zero, which adds nothing: ``s + 0.0 == s``). Computed in the common dtype of the three (float32 stays
    float32); shape ``(..., outputs)``."""
    weights = np.asarray(weights)
    if weights.ndim != 2:
        raise ValueError(f"weights must have shape (inputs, outputs), got {weights.shape}")
    x = np.asarray(x)
    if x.ndim == 0 or x.shape[-1] != weights.shape[0]:
        raise ValueError(f"x must have shape (..., {weights.shape[0]}), got {x.shape}")
    bias = np.zeros(weights.shape[1], weights.dtype) if bias is None else np.asarray(bias)
    if bias.shape != (weights.shape[1],):
        raise ValueError(f"bias must have shape ({weights.shape[1]},), got {bias.shape}")
    dtype = np.result_type(x, weights, bias)
    if dtype not in (np.float32, np.float64):
        dtype = np.dtype(np.float64)
    rows = np.ascontiguousarray(x.reshape(-1, weights.shape[0]), dtype=dtype)
    out = np.empty((rows.shape[0], weights.shape[1]), dtype)
    _dense_rows(rows, np.ascontiguousarray(weights, dtype=dtype), np.ascontiguousarray(bias, dtype=dtype), out)
    return out.reshape((*x.shape[:-1], weights.shape[1]))
