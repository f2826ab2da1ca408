"""Chunking whales keeps each whale's computation: the XLA CPU rule the Ray executor relies
on (row sums are bitwise per row on the same side of XLA_CPU_ROW_BLOCK) and its predicate.
Needs no Ray."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from woa_jax import executors as X

_rowsum = jax.jit(lambda a: jnp.sum(a * a, axis=1))  # a loss over the minibatch, per whale


def _chunked(x, size):
    return np.concatenate([np.asarray(_rowsum(x[s])) for s in X.chunk_slices(len(x), size)])


def test_xla_cpu_row_sums_are_per_row_on_one_side_of_the_threshold():
    k1, k2 = jax.random.split(jax.random.key(0))
    x = jax.random.normal(k1, (16, 512)) * jnp.exp(jax.random.normal(k2, (16, 512)))
    b = X.XLA_CPU_ROW_BLOCK
    for n in range(2, b):  # small populations: any chunking is bitwise
        full = np.asarray(_rowsum(x[:n]))
        for size in range(1, n):
            assert X.bitwise_chunking(n, X.chunk_slices(n, size))
            np.testing.assert_array_equal(_chunked(x[:n], size), full, err_msg=f"{n}/{size}")
    full = np.asarray(_rowsum(x[:2 * b]))  # large ones: chunks of >= b whales are bitwise
    assert X.bitwise_chunking(2 * b, X.chunk_slices(2 * b, b))
    np.testing.assert_array_equal(_chunked(x[:2 * b], b), full)


def test_bitwise_chunking_predicate():
    b = X.XLA_CPU_ROW_BLOCK
    assert X.bitwise_chunking(b, X.chunk_slices(b, b))
    assert not X.bitwise_chunking(b, X.chunk_slices(b, b // 2))  # 8 whales on 2 workers
    assert not X.bitwise_chunking(b + 2, X.chunk_slices(b + 2, b))  # a tail chunk of 2
    assert X.bitwise_chunking(4, X.chunk_slices(4, 1))
