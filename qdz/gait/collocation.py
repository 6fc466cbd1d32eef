"""Hermite–Simpson direct collocation (docs/design.md section 3; FROST's scheme, paper Sec. III).

One step of duration T is discretized on K = 2N + 1 nodes t_j = j T / (2N): N intervals
[t_{2i}, t_{2i+2}] of length h = T / N, each with its midpoint t_{2i+1}.  For a trajectory x with
derivative v = x' the two Hermite–Simpson defects of interval i are

    integration (Simpson's rule):      x_+ - x_- - (h / 6) (v_- + 4 v_m + v_+) = 0
    interpolation (Hermite midpoint):  x_m - (x_- + x_+) / 2 - (h / 8) (v_- - v_+) = 0

with x_-, x_m, x_+ at nodes 2i, 2i+1, 2i+2.  Both vanish exactly when x is a cubic polynomial in
t; for smooth x the integration defect is O(h^5) and the interpolation defect O(h^4).
"""

from __future__ import annotations

import jax.numpy as jnp


def node_times(T, n_nodes: int):
    """(K,) node times 0 .. T."""
    return jnp.linspace(0.0, 1.0, n_nodes) * T


def hermite_simpson_defects(x, v, T):
    """Defects of the trajectory x (K, n) with derivative v (K, n) over a step of duration T.

    Returns (integration, interpolation), each (N, n), N = (K - 1) / 2.
    """
    h = T / ((x.shape[0] - 1) // 2)
    xm, xc, xp = x[:-2:2], x[1::2], x[2::2]
    vm, vc, vp = v[:-2:2], v[1::2], v[2::2]
    integration = xp - xm - (h / 6.0) * (vm + 4.0 * vc + vp)
    interpolation = xc - 0.5 * (xm + xp) - (h / 8.0) * (vm - vp)
    return integration, interpolation
