"""Block elimination for the solver's symmetric positive definite systems with a known sparsity.

The LM system of the gait NLP, H + delta D with H = J^T J (Gauss–Newton), is 721 x 721 but
sparse: a node's torques and contact forces (u, lambda, lambda_c) touch only that node's rows, and
Hermite–Simpson couples a midpoint node only to its interval's two end nodes (eqs. 19-21).  Its
dense Cholesky (125 MFLOP) is the largest single part of a CPU iteration
(docs/decisions.md#solver-block-elimination).  An :class:`Elimination` solves the same system
by Schur complements, level by level:

* at each level, groups of variables with identical adjacency (supervariables) that are pairwise
  non-adjacent are eliminated: each group's diagonal block A_b is factorized (small, one after
  another) and its Schur update B_b^T A_b^-1 B_b is added into the remaining variables' matrix;
* what remains after the last level is solved densely.

For the decomposed gait at 11 nodes (planned on the pattern
:meth:`qdz.gait.nlp.GaitNLP.jacobian_structure` declares): level 1 removes the 11 nodes' 24 (u,
lambda, lambda_c) and the impulses (Lambda, Lambda_c), level 2 the (q, q', q'') of the five
midpoint nodes and q'+, and the dense remainder is 253 of the 721 variables: the six end nodes'
states, alpha and T.  The arithmetic is block Gaussian elimination in another order: the same
solution, with the rounding of a Cholesky in that order (backward stable for any order on an SPD
matrix).  The plan is built once in numpy from the declared pattern (static) and applied with
gathers, small factorizations and scatter-adds (traced).

The pattern must contain every nonzero of the matrices solved: :class:`qdz.solver.JacobianStructure`
builds it from its row groups (the Hessian of a row, and J_r^T J_r, live inside its group's columns
x columns), and a test checks it against dense matrices at random points.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

#: A group of variables is eliminated only when it has at most this fraction of the remaining
#: variables as neighbours: its Schur update is dense over its neighbours, so a group adjacent to
#: most of the rest (the shared gait parameters) saves nothing.
MAX_NEIGHBOUR_FRACTION = 0.5
#: A level is kept only if it shrinks the dense remainder's Cholesky by at least this many
#: floating-point operations ((r^3 - r'^3) / 3): each level costs a gather, a run of small
#: factorizations and a scatter-add, about 1 ms on the project's 2-core CPU for the gait NLP's
#: first level, where the dense Cholesky runs at ~15-20 GFLOP/s.  For the decomposed gait at 11
#: nodes this keeps two levels (721 -> 445 -> 253); a third costs more than it saves (253 -> 145:
#: factor and solve 2.90 ms against 2.63; with coarser row groups 241 -> 181, 2.7 MFLOP;
#: docs/decisions.md#solver-elimination-levels).
MIN_LEVEL_SAVING_FLOP = 2e7
#: At most this many levels.
MAX_LEVELS = 6


class Level:
    """One elimination level over the current remaining variables (positions within them).

    Attributes:
      blocks (nb, e) int, bmask (nb, e) bool: the eliminated groups, padded.
      neighbours (nb, m) int, nmask (nb, m) bool: each group's neighbours, as positions in the
        current set (for gathering B_b).
      next_neighbours (nb, m) int: the same neighbours as positions in the next set (for the
        scatter-add); padding points past the end (dropped).
      keep (r',) int: the next set's positions in the current one.
      size: the current set's size."""

    def __init__(self, blocks, neighbours, keep, size):
        self.size = size
        self.keep = np.asarray(keep, np.int64)
        where = np.full(size, -1, np.int64)
        where[self.keep] = np.arange(len(self.keep))
        e = max(len(b) for b in blocks)
        m = max(max(len(nb) for nb in neighbours), 1)
        nb = len(blocks)
        self.blocks = np.zeros((nb, e), np.int64)
        self.bmask = np.zeros((nb, e), bool)
        self.neighbours = np.zeros((nb, m), np.int64)
        self.nmask = np.zeros((nb, m), bool)
        self.next_neighbours = np.full((nb, m), len(self.keep), np.int64)
        for i, (b, ngh) in enumerate(zip(blocks, neighbours)):
            self.blocks[i, : len(b)], self.bmask[i, : len(b)] = b, True
            self.neighbours[i, : len(ngh)], self.nmask[i, : len(ngh)] = ngh, True
            assert np.all(where[ngh] >= 0), "a neighbour of an eliminated group was eliminated"
            self.next_neighbours[i, : len(ngh)] = where[ngh]
        # Padded block entries scatter to an extra last slot, cut off after the scatter.
        self.block_targets = np.where(self.bmask, self.blocks, size)


class Elimination:
    """A static elimination plan for SPD matrices with a given sparsity pattern (see the module
    docstring).  Compared by identity.

    Attributes:
      levels: the :class:`Level` s, outermost first.
      remainder: size of the dense system left after the last level.
      n: the matrices' size."""

    def __init__(self, levels, remainder, n):
        self.levels, self.remainder, self.n = levels, remainder, n

    @classmethod
    def plan(cls, pattern: np.ndarray, min_saving: float = MIN_LEVEL_SAVING_FLOP) -> Elimination:
        """The plan for matrices whose nonzeros lie in ``pattern`` (n, n) bool (symmetric; the
        diagonal is added).  Greedy, level by level: supervariables (identical adjacency) sorted
        by their number of neighbours, each taken unless adjacent to one already taken or
        adjacent to more than :data:`MAX_NEIGHBOUR_FRACTION` of the remaining variables; a level
        is kept if it saves ``min_saving`` (default :data:`MIN_LEVEL_SAVING_FLOP`)."""
        P = np.asarray(pattern, bool)
        P = P | P.T | np.eye(P.shape[0], dtype=bool)
        n = P.shape[0]
        levels = []
        while len(levels) < MAX_LEVELS:
            r = P.shape[0]
            groups: dict[bytes, list[int]] = {}
            for i in range(r):
                groups.setdefault(np.packbits(P[i]).tobytes(), []).append(i)
            order = sorted(groups.values(), key=lambda g: (int(P[g[0]].sum()), g[0]))
            near = np.zeros(r, bool)  # the groups taken so far and their neighbours
            blocks, neighbours = [], []
            for g in order:
                adj = np.flatnonzero(P[g[0]])
                ngh = np.setdiff1d(adj, g)
                # A group next to one taken would make A non-block-diagonal (and eliminate a
                # neighbour of that group): skipped, as is one adjacent to most of the rest.
                if near[g].any() or len(ngh) > MAX_NEIGHBOUR_FRACTION * r:
                    continue
                near[adj] = True
                blocks.append(np.asarray(g))
                neighbours.append(ngh)
            if not blocks:
                break
            gone = np.zeros(r, bool)
            gone[np.concatenate(blocks)] = True
            keep = np.flatnonzero(~gone)
            if keep.size == 0:  # nothing would remain: that is the dense solve itself
                break
            if (r**3 - keep.size**3) / 3 < min_saving:
                break
            level = Level(blocks, neighbours, keep, r)
            Q = P[np.ix_(keep, keep)].copy()
            for nn, m in zip(level.next_neighbours, level.nmask):  # the fill of each Schur update
                Q[np.ix_(nn[m], nn[m])] = True
            levels.append(level)
            P = Q
        return cls(levels, P.shape[0], n)

    def solve(self, A, b, dense_factor: Callable, dense_solve: Callable):
        """A^-1 b for A (n, n) SPD with nonzeros inside the plan's pattern, b (n,): :meth:`factor`,
        then :meth:`solve_factored`.  NaN where A is not positive definite, as a Cholesky gives."""
        return self.solve_factored(self.factor(A, dense_factor, dense_solve), b, dense_solve)

    def factor(self, A, dense_factor: Callable, dense_solve: Callable, shift=None):
        """The factorization of A + diag(``shift``) (A (n, n) SPD with nonzeros inside the plan's
        pattern; shift (n,) or None) for :meth:`solve_factored`: per level the blocks' factors,
        B_b and A_b^-1 B_b, and the remainder's factor (a list of arrays).  The shift is added
        to the diagonal blocks as they are gathered (the sum A + diag(shift) itself is never
        formed: the same additions, on the entries that are read).  ``dense_factor(M)``
        factorizes one dense SPD matrix (its Cholesky factor) and ``dense_solve(L, rhs)`` solves
        with it (rhs a vector or a matrix); both are called on each small block, one after
        another (``lax.map``), and on the remainder."""
        factors = []
        M = A
        d = shift  # the shift still to add (on the first level, or on the remainder)
        for lv in self.levels:
            E, em, N, nm = lv.blocks, lv.bmask, lv.neighbours, lv.nmask
            eye = jnp.eye(E.shape[1], dtype=M.dtype)
            Ab = M[E[:, :, None], E[:, None, :]]
            if d is not None:
                Ab = Ab.at[:, np.arange(E.shape[1]), np.arange(E.shape[1])].add(d[E])
            Ab = jnp.where(em[:, :, None] & em[:, None, :], Ab, eye)
            Bb = jnp.where(em[:, :, None] & nm[:, None, :], M[E[:, :, None], N[:, None, :]], 0.0)
            Lb = jax.lax.map(dense_factor, Ab)
            X = jax.lax.map(lambda lb: dense_solve(*lb), (Lb, Bb))  # (nb, e, m): A_b^-1 B_b
            S = jnp.matmul(jnp.swapaxes(Bb, 1, 2), X)  # (nb, m, m): B_b^T A_b^-1 B_b
            Lb, X, S = _barrier((Lb, X, S))
            keep, nn = lv.keep, lv.next_neighbours
            Mk = M[keep[:, None], keep[None, :]]
            if d is not None:
                Mk = Mk.at[np.arange(keep.size), np.arange(keep.size)].add(d[keep])
                d = None
            M = _barrier(Mk.at[nn[:, :, None], nn[:, None, :]].add(-S, mode="drop"))
            factors.append((Lb, Bb, X))
        if d is not None:  # no levels: the dense solve of A + diag(shift)
            M = M.at[np.arange(M.shape[0]), np.arange(M.shape[0])].add(d)
        return factors + [dense_factor(M)]

    def solve_factored(self, factors, b, dense_solve: Callable):
        """A^-1 b from :meth:`factor`'s result, b (n,): block forward elimination level by level,
        the remainder's solve, then back substitution.  Costs a few small triangular solves, no
        factorization."""
        ys = []
        v = b
        for lv, (Lb, Bb, _) in zip(self.levels, factors[:-1]):
            vb = jnp.where(lv.bmask, v[lv.blocks], 0.0)
            yb = jax.lax.map(lambda lb: dense_solve(*lb), (Lb, vb))  # (nb, e): A_b^-1 v_b
            v = _barrier(
                v[lv.keep]
                .at[lv.next_neighbours]
                .add(-jnp.einsum("bem,be->bm", Bb, yb), mode="drop")
            )
            ys.append(yb)
        x = dense_solve(factors[-1], v)
        for lv, (_, _, X), yb in zip(reversed(self.levels), reversed(factors[:-1]), reversed(ys)):
            nn, nm = lv.next_neighbours, lv.nmask
            xn = jnp.where(nm, jnp.concatenate([x, jnp.zeros(1, x.dtype)])[nn], 0.0)
            xe = yb - jnp.einsum("bem,bm->be", X, xn)
            x = _barrier(
                jnp.zeros(lv.size + 1, x.dtype).at[lv.keep].set(x).at[lv.block_targets].set(xe)[:-1]
            )
        return x


def _barrier(x):
    # XLA's CPU fusion otherwise merges a level's gathers and scatter-adds with the next level's
    # and recomputes them per element (a 1-level solve took 0.7 s instead of milliseconds).
    return jax.lax.optimization_barrier(x)
