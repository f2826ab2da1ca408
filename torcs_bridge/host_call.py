"""One ordered host call per env step: ``jax.experimental.io_callback`` or a leaner lowering.

``host_call(fn, shape, *args)`` runs ``fn(*numpy_args) -> numpy array`` on the host, in
program order, inside jit / scan / while_loop, exactly like
``io_callback(fn, shape, *args, ordered=True)``.

Two implementations, the same semantics (ordered IO effect, side effect, a token threaded
through the program so calls are never dropped, repeated or reordered):
- ``"io_callback"``: the public API. Each call costs ~100-400 us of host CPU here, mostly
  ``io_callback_impl`` turning the operands into device arrays (``jax.device_put``) before
  calling ``fn``.
- ``"direct"`` (default when available): a primitive with io_callback's own effect
  (``OrderedIOEffect``) that passes XLA's NumPy operands straight to ``fn``. On CPU it is
  lowered to the same FFI python-callback custom call as ``emit_python_callback`` (which
  io_callback uses) with a thinner Python wrapper (~2.5 us per call here, against ~6 us
  through emit_python_callback); other platforms use ``emit_python_callback`` itself. It
  uses JAX internals (``jax._src``); if they are missing or changed, importing this module
  falls back to ``"io_callback"`` (``DIRECT_AVAILABLE`` says which). Select with
  ``host_call(..., mode=...)`` (the experiment: its ``torcs_step_mode`` option).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.experimental import io_callback

MODES = ("direct", "io_callback")


def _make_direct() -> Callable[..., Any] | None:
    try:
        import dataclasses

        from jax._src import callback as jcb
        from jax._src import core as jcore
        from jax._src import dispatch, ffi
        from jax._src.interpreters import mlir

        effect = jcb._OrderedIOEffect
        emit = jcb.emit_python_callback
        token_set = mlir.TokenSet
        build_ffi = ffi.build_ffi_lowering_function
        abstract_token = jcore.abstract_token
    except (ImportError, AttributeError):
        return None

    prim = jcore.Primitive("woa_torcs_host_call")
    prim.multiple_results = True
    prim.def_impl(functools.partial(dispatch.apply_primitive, prim))

    @prim.def_effectful_abstract_eval
    def _abstract(*avals: Any, callback: Callable, result_avals: tuple) -> tuple:
        return result_avals, {effect}

    def _lower_cpu(ctx: Any, token: Any, args: list, callback: Callable, aval: Any) -> Any:
        # emit_python_callback's CPU branch with a leaner Python wrapper: its per-call
        # dtypes.canonicalize_value alone costs ~2 us; the shape and dtype are still checked
        # (XLA copies the result's bytes into its buffer as they are)
        shape, dtype = aval.shape, aval.dtype

        def _cb(tok: Any, *flat_args: np.ndarray) -> tuple:
            out = np.asarray(callback(*flat_args))
            if out.shape != shape or out.dtype != dtype:
                raise RuntimeError(f"host_call: {callback} returned {out.dtype}{list(out.shape)},"
                                   f" expected {dtype}{list(shape)}")
            return tok, out

        ctx = dataclasses.replace(ctx, avals_in=[abstract_token, *ctx.avals_in],
                                  avals_out=[abstract_token, *ctx.avals_out])
        ctx.module_context.add_host_callback(_cb)
        index = np.uint64(len(ctx.module_context.host_callbacks) - 1)
        op = build_ffi("xla_ffi_python_cpu_callback", has_side_effect=True)(
            ctx, token, *args, index=index)
        token, *results = op.results
        return results, token

    def _lowering(ctx: Any, *args: Any, callback: Callable, result_avals: tuple) -> Any:
        token = ctx.tokens_in.get(effect)
        if tuple(ctx.module_context.platforms) == ("cpu",) and len(result_avals) == 1:
            result, token = _lower_cpu(ctx, token, list(args), callback, result_avals[0])
        else:
            def _cb(*flat_args: np.ndarray) -> tuple[np.ndarray, ...]:
                return (np.asarray(callback(*flat_args)),)

            result, token, _ = emit(ctx, _cb, token, list(args), ctx.avals_in, ctx.avals_out,
                                    has_side_effect=True, returns_token=True)
        ctx.set_tokens_out(ctx.tokens_in.update_tokens(token_set({effect: token})))
        return result

    mlir.register_lowering(prim, _lowering, cacheable=False)

    def direct(fn: Callable, shape: jax.ShapeDtypeStruct, *args: Any) -> jax.Array:
        aval = jcore.ShapedArray(shape.shape, shape.dtype)
        return prim.bind(*args, callback=fn, result_avals=(aval,))[0]

    return direct


_DIRECT = _make_direct()
DIRECT_AVAILABLE = _DIRECT is not None


def default_mode() -> str:
    """"direct" when available, else "io_callback"."""
    return "direct" if DIRECT_AVAILABLE else "io_callback"


def host_call(fn: Callable, shape: jax.ShapeDtypeStruct, *args: Any,
              mode: str | None = None) -> jax.Array:
    """Ordered host call of ``fn(*numpy args)`` returning one array of ``shape``."""
    mode = mode or default_mode()
    if mode == "direct":
        if _DIRECT is None:
            raise RuntimeError("host_call mode 'direct' needs JAX internals that this JAX "
                               "version lacks; use mode 'io_callback'")
        return _DIRECT(fn, shape, *args)
    if mode == "io_callback":
        return io_callback(lambda *a: np.asarray(fn(*(np.asarray(x) for x in a))), shape,
                           *args, ordered=True)
    raise ValueError(f"host_call: mode {mode!r}; allowed {MODES}")
