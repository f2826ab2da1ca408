"""torcs_bridge.host_call: ordered, never dropped or repeated, in jit/scan/while/cond; both
implementations agree. No TORCS needed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from torcs_bridge import host_call as hc

MODES = [m for m in hc.MODES if m != "direct" or hc.DIRECT_AVAILABLE]


class Recorder:
    """A stateful host function: returns its call count, records the operands."""

    def __init__(self) -> None:
        self.seen: list[float] = []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        assert isinstance(x, np.ndarray)
        self.seen.append(float(x[0]))
        return np.full((2,), len(self.seen), np.float32)


SHAPE = jax.ShapeDtypeStruct((2,), jnp.float32)


@pytest.mark.parametrize("mode", MODES)
def test_ordered_in_scan_and_while(mode):
    rec = Recorder()

    @jax.jit
    def scan(x):
        def body(c, _):
            r = hc.host_call(rec, SHAPE, c, mode=mode)
            return c + 1.0, r[0]

        return jax.lax.scan(body, x, None, length=500)[1]

    out = np.asarray(scan(jnp.zeros((2,))))
    assert rec.seen == [float(i) for i in range(500)]  # in order, once each
    np.testing.assert_array_equal(out, np.arange(1, 501))

    @jax.jit
    def loop(x):
        def body(c):
            r = hc.host_call(rec, SHAPE, c[0], mode=mode)
            return c[0] + r * 0 + 1.0, c[1] + 1

        return jax.lax.while_loop(lambda c: c[1] < 50, body, (x, 0))

    rec.seen.clear()
    loop(jnp.zeros((2,)))
    assert rec.seen == [float(i) for i in range(50)]


@pytest.mark.parametrize("mode", MODES)
def test_unused_result_is_still_called_and_cond_branches(mode):
    rec = Recorder()

    @jax.jit
    def f(x, flag):
        hc.host_call(rec, SHAPE, x, mode=mode)  # result unused: must not be dropped
        return jax.lax.cond(flag, lambda: hc.host_call(rec, SHAPE, x + 10, mode=mode),
                            lambda: x)

    f(jnp.zeros((2,)), True)
    f(jnp.ones((2,)), False)
    assert rec.seen == [0.0, 10.0, 1.0]


def test_modes_agree_and_bad_mode(monkeypatch):
    results = []
    for mode in MODES:
        rec = Recorder()
        results.append(np.asarray(jax.jit(lambda x, m=mode, r=rec: hc.host_call(
            r, SHAPE, x, mode=m))(jnp.arange(2.0))))
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])
    with pytest.raises(ValueError, match="allowed"):
        hc.host_call(Recorder(), SHAPE, jnp.zeros(2), mode="fast")
    # no environment variable: the mode is an argument (the experiment's torcs_step_mode)
    monkeypatch.setenv("WOA_TORCS_HOST_CALL", "io_callback" if hc.DIRECT_AVAILABLE else "direct")
    assert hc.default_mode() == ("direct" if hc.DIRECT_AVAILABLE else "io_callback")
