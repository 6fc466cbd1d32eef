"""The network: an MLP (flax.linen) from normalised spec features to PCA coordinates of z.

Inputs are the library's varying spec features scaled to [-1, 1] (:class:`qdz.learn.data.
Normaliser`), outputs the whitened PCA coordinates of the NLP's solution vector (:class:`qdz.learn.
data.Basis`).  tanh hidden layers: z is a smooth function of the spec between grid points, and a
smooth activation keeps the interpolant's derivatives bounded where ReLU would be piecewise linear.

The network runs in float32 (parameters and activations, whatever jax_enable_x64 says): its own
error on held-out points is 1e-2 (a smooth synthetic library) to 0.18 (the 4 x 4 library of the
5-node gait 1) of z's spread, five decades and more above float32's rounding (6e-8), and float32
halves the CPU's work and is the GPU's fast path.  Its outputs are cast to float64 before the
basis maps them to z (:meth:`qdz.learn.data.Basis.z`), so everything fed to the solver is float64.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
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
