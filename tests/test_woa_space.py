"""Search space: encoding, decoding, presets and bound errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import HP_NAMES, REFERENCE_HP
from woa_jax.experiment.hparams import search_space
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform

TABLE5 = {"actor_lr": 7e-4, "critic_lr": 4.6e-3, "gamma": 0.96, "tau": 6.7e-3, "batch_size": 50}


def test_paper_preset_is_table_2():
    sp = search_space("paper")
    assert sp.names == HP_NAMES
    assert sp.dims["actor_lr"] == LogUniform(1e-5, 1e-4)
    assert sp.dims["critic_lr"] == LogUniform(1e-4, 1e-3)
    assert sp.dims["gamma"] == Uniform(0.0, 1.0)
    assert sp.dims["tau"] == Uniform(0.0, 1e-2)
    assert sp.dims["batch_size"] == Integer(32, 512)


def test_paper_preset_excludes_table_5_optimum():
    with pytest.raises(ValueError, match="actor_lr"):
        search_space("paper").bounds_check(TABLE5)


@pytest.mark.parametrize("values", [REFERENCE_HP, TABLE5], ids=["reference", "table5"])
def test_wide_preset_contains_reference_and_table_5_away_from_bounds(values):
    sp = search_space()
    assert sp.names == HP_NAMES
    sp.bounds_check(values)
    u = sp.encode(values)
    assert not any(sp.at_bound(u).values())
    back = sp.decode(u)
    for name, v in values.items():
        np.testing.assert_allclose(back[name], v, rtol=1e-9)
    assert back["batch_size"].dtype == np.int32


def test_unknown_preset_lists_allowed():
    with pytest.raises(ValueError, match=r"'paper', 'wide'"):
        search_space("huge")


@pytest.mark.parametrize(
    "dim, rule",
    [
        (Uniform(1.0, 1.0), "lo < hi"),
        (Uniform(2.0, 1.0), "lo < hi"),
        (LogUniform(0.0, 1.0), "lo > 0"),
        (LogUniform(-1e-3, 1.0), "lo > 0"),
        (Integer(1.5, 8), "integer bounds"),
        (Integer(1, 8.2), "integer bounds"),
        (Integer(8, 8), "lo < hi"),
        (Uniform(0.0, float("inf")), "finite"),
    ],
)
def test_bad_bounds_name_dimension_and_rule(dim, rule):
    with pytest.raises(ValueError, match=rule) as err:
        SearchSpace({"ok": Uniform(0, 1), "bad_dim": dim})
    assert "bad_dim" in str(err.value)


def test_integer_cells_have_equal_share():
    sp = SearchSpace({"n": Integer(3, 7)})
    u = np.linspace(0.0, 1.0, 100001)[:, None]
    counts = np.bincount(sp.decode(u)["n"] - 3)
    assert len(counts) == 5
    np.testing.assert_allclose(counts / counts.sum(), 0.2, atol=1e-3)
    assert sp.decode(np.array([1.0]))["n"] == 7
    assert sp.decode(np.array([0.0]))["n"] == 3
    for v in range(3, 8):
        assert sp.decode(sp.encode({"n": v}))["n"] == v


def test_log_uniform_is_log_linear():
    sp = SearchSpace({"lr": LogUniform(1e-5, 1e-1)})
    np.testing.assert_allclose(sp.decode(np.array([0.5]))["lr"], 1e-3, rtol=1e-12)
    np.testing.assert_allclose(sp.encode({"lr": 1e-4}), [0.25], rtol=1e-12)


def test_decode_traceable_and_matches_numpy():
    sp = search_space()
    u = np.random.default_rng(0).random((4, 6, 5)).astype(np.float32)
    jitted = jax.jit(jax.vmap(sp.decode))(jnp.asarray(u))
    plain = sp.decode(u)
    assert isinstance(plain["gamma"], np.ndarray)
    for n in sp.names:
        assert jitted[n].shape == (4, 6)
        np.testing.assert_allclose(np.asarray(jitted[n]), plain[n], rtol=2e-6)
    np.testing.assert_array_equal(np.asarray(jitted["batch_size"]), plain["batch_size"])


def test_decode_clips_and_checks_width():
    sp = search_space("paper")
    out = sp.decode(np.array([-0.5, 1.5, 0.5, 2.0, -1.0]))
    assert out["actor_lr"] == pytest.approx(1e-5)
    assert out["critic_lr"] == pytest.approx(1e-3)
    assert out["tau"] == pytest.approx(1e-2)
    assert out["batch_size"] == 32
    with pytest.raises(ValueError, match="5 entries"):
        sp.decode(np.zeros((3, 4)))


def test_bounds_check_names_dimension():
    sp = search_space("paper")
    with pytest.raises(ValueError, match="batch_size"):
        sp.bounds_check({**REFERENCE_HP, "actor_lr": 5e-5, "critic_lr": 5e-4, "batch_size": 1000})
    with pytest.raises(ValueError, match="missing"):
        sp.bounds_check({"actor_lr": 5e-5})


def test_encode_missing_name():
    with pytest.raises(ValueError, match="missing"):
        search_space().encode({"actor_lr": 1e-4})


def test_bound_share_counts_a_constructed_case():
    sp = SearchSpace({"a": Uniform(0.0, 1.0), "b": Uniform(0.0, 1.0)})
    # 10 points: a has 3 at the lower bound (0, 0.005, 0.01) and 1 at the upper (0.995);
    # b has none below and 2 at the upper (0.99, 1.0); 0.011 and 0.989 are outside the 1 %
    a = [0.0, 0.005, 0.01, 0.011, 0.5, 0.5, 0.5, 0.5, 0.989, 0.995]
    b = [0.5, 0.5, 0.5, 0.5, 0.5, 0.011, 0.2, 0.989, 0.99, 1.0]
    u = np.stack([a, b], axis=-1).reshape(2, 5, 2)  # any leading shape ([T, N, D])
    share = sp.bound_share(u)
    assert share == {"a": {"lower": 0.3, "upper": 0.1}, "b": {"lower": 0.0, "upper": 0.2}}
    assert sp.bound_share(u, tol=0.2)["b"] == {"lower": 0.2, "upper": 0.3}  # 0.011, 0.2 | 0.989..
    # the same test as at_bound, point by point
    for row in u.reshape(-1, 2):
        one = sp.bound_share(row)
        for n, flag in sp.at_bound(row).items():
            assert flag == bool(one[n]["lower"] + one[n]["upper"])
    with pytest.raises(ValueError, match="at least one point"):
        sp.bound_share(np.zeros((0, 2)))
