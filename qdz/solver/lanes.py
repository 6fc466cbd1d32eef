"""Branches and loops that, under ``vmap``, work only on the lanes that need them.

Under ``vmap`` a ``lax.cond`` whose predicate differs between lanes becomes a select that
evaluates both branches on every lane, and a ``lax.while_loop`` whose predicate differs runs its
body on every lane until the last lane is done.  On the GPU sweep that made the solver's rare and
expensive work the common cost: the KKT certificate (due only at feasible iterates) ran on every
lane at every iteration, and each lane's LM retries (more damping until a step is accepted) ran
the whole batch's factorizations as long as one lane of 512 was still retrying
(docs/decisions.md#solver-lanes).

:func:`lane_cond` and :func:`lane_while` are ``lax.cond`` and ``lax.while_loop`` everywhere
except under ``vmap`` with a batched predicate, where the lanes that need the expensive branch
(or another loop step) are gathered, in chunks of ``ceil(CHUNK * lanes)``, run as a smaller
vmapped batch, and scattered back (a loop's first step, which nearly every lane takes, runs on
the whole batch).  Each lane's result is the unbatched function's.  Implemented with
:func:`jax.custom_batching.custom_vmap`; values the functions close over are hoisted into
operands first (``custom_vmap`` refuses closures over batched values).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import ClosedJaxpr, jaxpr_as_fun

#: Lanes per chunk, as a fraction of the batch: the gait sweep's certificate is due on a few per
#: cent of the lane-iterations and its retries on fewer, so one chunk of an eighth of the lanes
#: serves most iterations.
CHUNK = 1 / 8


def _hoist(fn: Callable, *example):
    """``fn`` as a function of ``(args, hoisted)`` and the tracers it closes over (``hoisted``, a
    list): values of an enclosing transformation become explicit operands; concrete constants
    stay constants of the program (where XLA can fold them)."""
    closed, shape = jax.make_jaxpr(fn, return_shape=True)(*example)
    out_tree = jax.tree.structure(shape)
    jaxpr, consts = closed.jaxpr, list(closed.consts)
    traced = [isinstance(c, jax.core.Tracer) for c in consts]

    def run(args, hoisted):
        it = iter(hoisted)
        merged = [next(it) if t else c for c, t in zip(consts, traced)]
        out = jaxpr_as_fun(ClosedJaxpr(jaxpr, merged))(*jax.tree.leaves(args))
        return jax.tree.unflatten(out_tree, out)

    return run, [c for c, t in zip(consts, traced) if t]


def _chunking(axis_size: int):
    k = max(1, min(axis_size, int(np.ceil(CHUNK * axis_size))))
    return k, -(-axis_size // k)


def _batched(fn, in_batched):
    """``(args, size) -> fn`` vmapped over the leading axis (of length ``size``) of the batched
    leaves of its one pytree argument (broadcast when none is batched)."""
    axes = jax.tree.map(lambda b: 0 if b else None, in_batched)
    if not any(jax.tree.leaves(in_batched)):
        return lambda args, size: jax.tree.map(lambda x: _broadcast(x, size), fn(args))
    return lambda args, size: jax.vmap(fn, in_axes=(axes,))(args)


def _broadcast(x, axis_size):
    return jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))


def _on_lanes(active, fn, args, in_batched, axis_size, out):
    """``out`` with the lanes where ``active`` holds replaced by ``fn`` of theirs (``fn`` from
    :func:`_batched`), computed in chunks of the active lanes (none when no lane is active)."""
    k, n_chunks = _chunking(axis_size)
    order = jnp.argsort(~active, stable=True)  # the active lanes first
    order = jnp.concatenate([order, jnp.zeros(n_chunks * k - axis_size, order.dtype)])
    count = jnp.sum(active.astype(jnp.int32))

    def body(carry):
        i, out = carry
        lanes = jax.lax.dynamic_slice(order, (i * k,), (k,))
        sub = jax.tree.map(lambda x, b: x[lanes] if b else x, args, in_batched)
        res = fn(sub, k)
        where = jnp.where(i * k + jnp.arange(k) < count, lanes, axis_size)  # out of range: dropped
        return i + 1, jax.tree.map(lambda o, r: o.at[where].set(r, mode="drop"), out, res)

    return jax.lax.while_loop(lambda c: c[0] * k < count, body, (jnp.zeros((), jnp.int32), out))[1]


def _select(active, new, old):
    return jax.tree.map(
        lambda n, o: jnp.where(active.reshape((-1,) + (1,) * (o.ndim - 1)), n, o), new, old
    )


def lane_cond(pred, true_fn: Callable, false_fn: Callable, operands: Any):
    """``lax.cond(pred, true_fn, false_fn, operands)``; under ``vmap`` ``true_fn`` runs only on
    the lanes whose ``pred`` holds (module docstring).  Worth it when ``true_fn`` is expensive and
    rarely due."""
    t_run, t_consts = _hoist(true_fn, operands)
    f_run, f_consts = _hoist(false_fn, operands)

    @jax.custom_batching.custom_vmap
    def cond(pred, args):
        ops, tc, fc = args
        return jax.lax.cond(pred, lambda: t_run(ops, tc), lambda: f_run(ops, fc))

    @cond.def_vmap
    def _rule(axis_size, in_batched, pred, args):
        pred_b, (ops_b, tc_b, fc_b) = in_batched
        ops, tc, fc = args
        t_fn = _batched(lambda a: t_run(a[0], a[1]), (ops_b, tc_b))
        f_fn = _batched(lambda a: f_run(a[0], a[1]), (ops_b, fc_b))
        if not pred_b:
            out = jax.lax.cond(
                pred, lambda: t_fn((ops, tc), axis_size), lambda: f_fn((ops, fc), axis_size)
            )
        else:
            out = _on_lanes(
                pred, t_fn, (ops, tc), (ops_b, tc_b), axis_size, f_fn((ops, fc), axis_size)
            )
        return out, jax.tree.map(lambda _: True, out)

    return cond(pred, (operands, t_consts, f_consts))


def lane_while(cond_fun: Callable, body_fun: Callable, init_val: Any):
    """``lax.while_loop(cond_fun, body_fun, init_val)``; under ``vmap`` each step runs the body
    only on the lanes whose ``cond_fun`` still holds (module docstring).  Worth it when a few
    lanes loop much longer than the rest."""
    c_run, c_consts = _hoist(cond_fun, init_val)
    b_run, b_consts = _hoist(body_fun, init_val)

    @jax.custom_batching.custom_vmap
    def loop(args):
        val, cc, bc = args
        return jax.lax.while_loop(lambda v: c_run(v, cc), lambda v: b_run(v, bc), val)

    @loop.def_vmap
    def _rule(axis_size, in_batched, args):
        val_b, cc_b, bc_b = in_batched[0]
        val, cc, bc = args
        val = jax.tree.map(lambda x, b: x if b else _broadcast(x, axis_size), val, val_b)
        val_b = jax.tree.map(lambda _: True, val_b)
        c_fn = _batched(lambda a: c_run(a[0], a[1]), (val_b, cc_b))
        b_fn = _batched(lambda a: b_run(a[0], a[1]), (val_b, bc_b))

        def active(v):
            return c_fn((v, cc), axis_size)

        def step(v):
            return _on_lanes(active(v), b_fn, (v, bc), (val_b, bc_b), axis_size, v)

        # The first step on the whole batch (every lane usually takes it), the rest in chunks of
        # the lanes still looping: two copies of the body in the program, not one per case.
        first = active(val)
        val = jax.lax.cond(
            jnp.any(first), lambda v: _select(first, b_fn((v, bc), axis_size), v), lambda v: v, val
        )
        out = jax.lax.while_loop(lambda v: jnp.any(active(v)), step, val)
        return out, jax.tree.map(lambda _: True, out)

    return loop((init_val, c_consts, b_consts))
