"""The network: an MLP (flax.linen) from normalised spec features to PCA coordinates of z.

Inputs are the library's varying spec features scaled to [-1, 1] (:class:`qdz.learn.data.
Normaliser`), outputs the whitened PCA coordinates of the NLP's solution vector, and of its
multipliers where the library has them (:class:`qdz.learn.data.Basis`). tanh hidden layers: z is a
smooth function of the spec between grid points, and a smooth activation keeps the interpolant's
derivatives bounded where ReLU would be piecewise linear.

The network runs in float32 (parameters and activations, whatever jax_enable_x64 says): its own
error on held-out points is 1e-2 (a smooth synthetic library) to 0.18 (the 4 x 4 library of the
5-node gait 1) of z's spread, five decades and more above float32's rounding (6e-8), and float32
halves the CPU's work and is the GPU's fast path.  Its outputs are cast to float64 before the
basis maps them to z (:meth:`qdz.learn.data.Basis.z`), so everything fed to the solver is float64.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

#: The network's dtype (the module docstring says why).
DTYPE = jnp.float32


class MLP(nn.Module):
    """Dense layers of ``hidden`` widths with tanh, then a linear layer of ``outputs`` units."""

    hidden: Sequence[int]
    outputs: int

    @nn.compact
    def __call__(self, x):
        x = jnp.asarray(x, DTYPE)
        for width in self.hidden:
            x = nn.tanh(nn.Dense(width, dtype=DTYPE, param_dtype=DTYPE)(x))
        return nn.Dense(self.outputs, dtype=DTYPE, param_dtype=DTYPE)(x)


#: Rows of one block of :func:`network_z`: every call runs the same (ROWS, ...) products, so a
#: spec's z is the same to the bit in any batch.  XLA's CPU dot rounds a row differently by the
#: batch's row count (measured: 1 to 37 rows differ from 1,024 by up to 9e-5 of z, 64 and more
#: agree), and in a block of fixed shape a row's place and its neighbours do not matter.  64 is
#: the smallest measured count that agrees with 1,024; one spec then costs a 64-row block
#: (64 x 53 x 721 multiply-adds, ~0.1 ms).
ROWS = 64


@functools.partial(jax.jit, static_argnames="hidden")
def network_z(params, sigma, components, mean, scale, x, *, hidden: tuple[int, ...]):
    """(B, size) z of normalised inputs ``x`` (B, inputs) float32, B a multiple of :data:`ROWS`:
    one compiled program from the inputs to z = mean + scale * ((MLP(x) * sigma) @ components),
    block by block of ROWS rows (``lax.map``).

    The (B, k) @ (k, size) product of the basis is float32 like the network (``sigma`` and
    ``components`` float32): it is the program's bulk (1,024 x 53 x 721 multiply-adds for the
    8 x 8 library's model), its rounding (6e-8 of z's spread) is five decades below the network's
    own error, and float32 halves its work.  ``mean`` and ``scale`` are float64 (with
    jax_enable_x64, as qdz runs), so that rounding is relative to each entry's spread over the
    library, not to its size."""
    net = MLP(tuple(hidden), int(sigma.shape[0]))

    def block(xb):
        delta = (net.apply(params, xb) * sigma) @ components
        return mean + scale * delta.astype(mean.dtype)

    blocks = x.reshape(x.shape[0] // ROWS, ROWS, x.shape[1])
    return jax.lax.map(block, blocks).reshape(x.shape[0], -1)
