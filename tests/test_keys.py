"""`ddpg_jax.train.key_data` / `whale_keys`: the one normalisation of PRNG keys, typed or raw."""

import jax
import numpy as np
import pytest

from ddpg_jax.config import HP_NAMES, REFERENCE_HP
from ddpg_jax.train import key_data, whale_keys
from woa_jax.experiment.runstore import eval_id, key_bytes


def test_typed_and_raw_keys_give_the_same_bits():
    typed, raw = jax.random.key(5), jax.random.PRNGKey(5)
    for k in (typed, raw, np.asarray(raw)):
        out = key_data(k)
        assert isinstance(out, jax.Array) and out.dtype == np.uint32 and out.shape == (2,)
        np.testing.assert_array_equal(out, np.asarray(raw))
    batch = jax.random.split(typed, 3)
    np.testing.assert_array_equal(key_data(batch), jax.random.key_data(batch))
    assert key_bytes(typed) == key_bytes(raw) == np.asarray(raw).tobytes()


def test_whale_keys_of_one_key_or_a_batch_either_kind():
    typed = jax.random.fold_in(jax.random.key(3), 7)
    raw = jax.random.key_data(typed)
    k = np.asarray(whale_keys(typed, 5))
    assert k.shape == (5, 2) and k.dtype == np.uint32 and len({tuple(r) for r in k}) == 5
    np.testing.assert_array_equal(whale_keys(raw, 5), k)  # split like the typed key
    np.testing.assert_array_equal(k, jax.random.key_data(jax.random.split(typed, 5)))
    np.testing.assert_array_equal(whale_keys(k, 5), k)  # a raw batch is kept as is
    np.testing.assert_array_equal(whale_keys(jax.random.wrap_key_data(k), 5), k)  # typed
    with pytest.raises(ValueError, match="one PRNG key or a batch of 5 keys"):
        whale_keys(k[:4], 5)


def test_eval_id_is_the_same_for_both_key_kinds():
    values = {n: np.asarray([REFERENCE_HP[n]]) for n in HP_NAMES}
    assert eval_id(jax.random.key(1), values) == eval_id(jax.random.PRNGKey(1), values)
