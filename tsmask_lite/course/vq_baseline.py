"""A tiny vector quantizer over whole action chunks: the compression the paper argues against.

The paper (Sec. "Uniform Quantized Action Tokenization") prefers per-scalar uniform bins to
VQ-VAE-style discretization, because a codebook over chunks "can overly compress temporal
dependencies and inter-dimensional coupling". This k-means codebook maps one (T, D) chunk to ONE
code, so notebook 01 can measure what that costs against T x D uniform tokens.
"""

from __future__ import annotations

import numpy as np


def fit_chunk_codebook(chunks: np.ndarray, num_codes: int, iters: int = 25, seed: int = 0) -> np.ndarray:
    """k-means over flattened (N, T, D) chunks; returns a (num_codes, T*D) codebook."""
    if chunks.ndim != 3:
        raise ValueError(f"chunks must have shape (N, T, D), got {chunks.shape}")
    flat = chunks.reshape(len(chunks), -1).astype(np.float64)
    if not 1 <= num_codes <= len(flat):
        raise ValueError(f"num_codes must lie in [1, {len(flat)}] (the number of chunks), got {num_codes}")
    rng = np.random.default_rng(seed)
    codebook = flat[rng.choice(len(flat), num_codes, replace=False)].copy()
    for _ in range(iters):
        codes = vq_encode(chunks, codebook)
        for k in range(num_codes):
            members = flat[codes == k]
            if len(members):
                codebook[k] = members.mean(axis=0)
    return codebook


def vq_encode(chunks: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """Index of the nearest code (squared Euclidean) for each (T, D) chunk; int64 (N,)."""
    flat = chunks.reshape(len(chunks), -1)
    d2 = (flat ** 2).sum(1)[:, None] - 2 * flat @ codebook.T + (codebook ** 2).sum(1)[None, :]
    return d2.argmin(axis=1).astype(np.int64)


def vq_decode(codes: np.ndarray, codebook: np.ndarray, T: int, D: int) -> np.ndarray:
    """Chunks (N, T, D) from codes: each code's codebook row."""
    return codebook[codes].reshape(len(codes), T, D)
