"""A training checkpoint that does not fit the current code is refused with a clear error."""

import jax.numpy as jnp
import pytest
from flax import serialization, struct

from woa_jax.experiment.training import restore_state


@struct.dataclass
class _State:
    a: jnp.ndarray
    b: jnp.ndarray


@struct.dataclass
class _Older:
    a: jnp.ndarray


def test_a_checkpoint_of_another_version_is_named_not_a_traceback(tmp_path):
    good = tmp_path / "state.msgpack"
    good.write_bytes(serialization.to_bytes(_State(jnp.ones(2), jnp.zeros(3))))
    back = restore_state(_State(jnp.zeros(2), jnp.ones(3)), good)
    assert float(back.a.sum()) == 2.0 and float(back.b.sum()) == 0.0
    old = tmp_path / "old.msgpack"
    old.write_bytes(serialization.to_bytes(_Older(jnp.ones(2))))
    with pytest.raises(RuntimeError, match="old.msgpack: this training checkpoint does not fit"):
        restore_state(_State(jnp.zeros(2), jnp.ones(3)), old)
