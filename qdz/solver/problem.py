"""The problem the solver sees: functions of (z, p), their row groups and Jacobian structure."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qdz.solver.certificate import (
    ACTIVE_FACTOR,
    GEODESIC_PROBE,
    GEODESIC_PROBE_MIN,
    _ls_multipliers,
    _shifted,
    cholesky_factor,
    cholesky_solve_factored,
)
from qdz.solver.elimination import Elimination
from qdz.solver.lanes import lane_cond
from qdz.solver.types import Linearization


def _violation(c, g, mask):
    """Max |c| and max(g, 0) over the finite rows of g."""
    return jnp.maximum(
        jnp.max(jnp.abs(c), initial=0.0), jnp.max(jnp.where(mask, g, 0.0), initial=0.0)
    )


def _merit(f, c, g, lam, nu, mu, mask):
    """The PHR augmented Lagrangian Phi (module docstring) from f, c and g."""
    return f + 0.5 * mu * (
        jnp.sum((c + lam / mu) ** 2)
        + jnp.sum(jnp.where(mask, jnp.maximum(0.0, g + nu / mu), 0.0) ** 2)
    )


class RowGroups:
    """The row groups of one Jacobian: each group is (rows, columns) with the group's rows zero
    outside its columns, and every row in at most one group.  Groups of the same shape are
    stacked into one bucket, so that a bucket's sum_g J_g^T W_g J_g is one batched product and
    no group pays for another's padding (padded to one common shape, the gait NLP's 17 equality
    groups cost 34 MFLOP and a 411,000-entry scatter an iteration).

    Attributes:
      groups: tuple of (rows (r,), cols (c,)) int arrays, in the order given.
      buckets: tuple of (rows (nb, r), cols (nb, c)) int arrays, one per distinct shape."""

    def __init__(self, groups):
        self.groups = tuple(
            (np.asarray(r, np.int64).reshape(-1), np.asarray(c, np.int64).reshape(-1))
            for r, c in groups
            if np.size(r) > 0
        )
        shapes: dict[tuple[int, int], list] = {}
        for r, c in self.groups:
            shapes.setdefault((r.size, c.size), []).append((r, c))
        self.buckets = tuple(
            (np.stack([r for r, _ in gs]), np.stack([c for _, c in gs])) for gs in shapes.values()
        )

    def __iter__(self):
        return iter(self.groups)


class JacobianStructure:
    """Block sparsity of the constraint Jacobians: groups of rows, each with the columns outside
    of which its rows are zero (every row in exactly one group; :class:`RowGroups`).  With it the
    Gauss–Newton matrix J^T W J is assembled group by group, sum_g J_g^T W_g J_g over each group's
    columns, instead of as one dense product: for the gait NLP's 705 x 721 equality Jacobian about
    3 MFLOP instead of 370 (34 MFLOP with coarser groups, a node's rows over all of its node's and
    the shared variables' columns).  Groups of one shape form a bucket: one
    batched product and, over all buckets, one scatter-add.

    With ``residual`` groups too (the least-squares objective's Jacobian J_r), every matrix the
    solver factorizes (J_r^T J_r + mu J^T W J + diagonals, and the constraint curvature, whose
    rows' Hessians live inside their groups' columns x columns) has its nonzeros inside the
    union of the groups' column blocks, and :attr:`elimination` solves it by block elimination
    (:mod:`qdz.solver.elimination`) instead of a dense Cholesky.  The elimination is planned on
    :meth:`pattern`, which a problem may widen with ``pattern_groups`` (column sets whose squares
    are added to it): fine row groups make the Gram cheap, but would split the variables of a
    node into many supervariables of different adjacency and fragment the plan; the gait NLP
    plans on its coarse node blocks and assembles by its fine rows.

    Compared by identity (a static part of the compiled program)."""

    def __init__(self, eq, ineq, n, residual=None, pattern_groups=()):
        self.eq, self.ineq, self.n, self.residual = eq, ineq, n, residual
        self.pattern_groups = tuple(np.asarray(c, np.int64).reshape(-1) for c in pattern_groups)
        self.elimination = None
        if residual is not None:
            self.elimination = Elimination.plan(self.pattern())

    @classmethod
    def create(
        cls, eq_groups, ineq_groups, n: int, residual_groups=None, pattern_groups=()
    ) -> JacobianStructure:
        """From lists of (rows, cols) integer arrays, for the equality and inequality rows (and,
        optionally, the objective's residual rows: then the solves use block elimination, planned
        on the groups' pattern widened by ``pattern_groups``, a list of column arrays)."""
        return cls(
            RowGroups(eq_groups),
            RowGroups(ineq_groups),
            n,
            RowGroups(residual_groups) if residual_groups is not None else None,
            pattern_groups,
        )

    def pattern(self) -> np.ndarray:
        """(n, n) bool: the union of the groups' columns x columns, of ``pattern_groups``' and the
        diagonal."""
        P = np.eye(self.n, dtype=bool)
        for groups in (self.eq, self.ineq, self.residual):
            for _, c in groups or ():
                P[np.ix_(c, c)] = True
        for c in self.pattern_groups:
            P[np.ix_(c, c)] = True
        return P

    def solve(self, A, b):
        """A^-1 b for an SPD A with its nonzeros inside :meth:`pattern` (NaN where A is not
        positive definite): block elimination when planned, else a dense Cholesky."""
        return self.solve_factored(self.factor(A), b)

    def factor(self, A, shift=None):
        """The factorization of A + diag(``shift``) (shift (n,), default none) for
        :meth:`solve_factored` (block elimination when planned)."""
        if self.elimination is None:
            return cholesky_factor(_shifted(A, shift))
        return self.elimination.factor(A, cholesky_factor, cholesky_solve_factored, shift)

    def solve_factored(self, F, b):
        """A^-1 b from :meth:`factor`'s F: no factorization, a few triangular solves."""
        if self.elimination is None:
            return cholesky_solve_factored(F, b)
        return self.elimination.solve_factored(F, b, cholesky_solve_factored)

    @staticmethod
    def _blocks(J, w, groups: RowGroups):
        """[(flat indices into an (n, n) matrix, values)] of each bucket's J_g^T diag(w_g) J_g."""
        n = J.shape[1]
        out = []
        for rows, cols in groups.buckets:
            sub = J[rows[:, :, None], cols[:, None, :]]
            blocks = jnp.einsum("grc,grd->gcd", sub * w[rows][:, :, None], sub)
            out.append(((cols[:, :, None] * n + cols[:, None, :]).reshape(-1), blocks.reshape(-1)))
        return out

    def gram_sum(self, terms, n, diag):
        """sum of J^T diag(w) J over ``terms`` [(J, w, groups), ...] plus diag(``diag``), (n, n),
        assembled with one scatter-add."""
        idx, vals = [np.arange(n) * (n + 1)], [diag]
        for J, w, groups in terms:
            if groups is None or J.shape[0] == 0:
                continue
            for i, v in self._blocks(J, w, groups):
                idx.append(i)
                vals.append(v)
        flat = jnp.zeros(n * n, diag.dtype).at[np.concatenate(idx)].add(jnp.concatenate(vals))
        return flat.reshape(n, n)

    @staticmethod
    def transpose_dot(J, v, groups: RowGroups):
        """J^T v (n,) from the row groups (J zero outside them), v (rows of J,)."""
        n = J.shape[1]
        if groups is None or J.shape[0] == 0 or not groups.buckets:
            return jnp.zeros(n, J.dtype)
        idx, vals = [], []
        for rows, cols in groups.buckets:
            idx.append(cols.reshape(-1))
            vals.append(
                jnp.einsum("grc,gr->gc", J[rows[:, :, None], cols[:, None, :]], v[rows]).reshape(-1)
            )
        return jnp.zeros(n, J.dtype).at[np.concatenate(idx)].add(jnp.concatenate(vals))

    def gram(self, J, w, groups: RowGroups, n):
        """J^T diag(w) J (n, n) from the row groups (J zero outside them)."""
        return self.gram_sum([(J, w, groups)], n, jnp.zeros(n, J.dtype))


@struct.dataclass
class _Problem:
    """The problem's functions (static) and data (traced)."""

    params: Any
    lower: jax.Array
    upper: jax.Array
    typical: jax.Array
    objective: Callable | None = struct.field(pytree_node=False, default=None)
    residual: Callable | None = struct.field(pytree_node=False, default=None)
    eq: Callable | None = struct.field(pytree_node=False, default=None)
    ineq: Callable | None = struct.field(pytree_node=False, default=None)
    residual_jac: Callable | None = struct.field(pytree_node=False, default=None)
    eq_jac: Callable | None = struct.field(pytree_node=False, default=None)
    ineq_jac: Callable | None = struct.field(pytree_node=False, default=None)
    constraints: Callable | None = struct.field(pytree_node=False, default=None)
    constraints_jac: Callable | None = struct.field(pytree_node=False, default=None)
    lagrangian_hessian: Callable | None = struct.field(pytree_node=False, default=None)
    structure: JacobianStructure | None = struct.field(pytree_node=False, default=None)

    # -- pieces -------------------------------------------------------------------------------
    def f(self, z):
        if self.residual is not None:
            r = self.residual(z, self.params)
            return 0.5 * r @ r
        return self.objective(z, self.params)

    def c(self, z):
        return self.eq(z, self.params) if self.eq is not None else jnp.zeros(0, z.dtype)

    def _ineq(self, z):
        return self.ineq(z, self.params) if self.ineq is not None else jnp.zeros(0, z.dtype)

    def bound_g(self, z):
        """Finite bounds as g <= 0: (lower - z, z - upper); infinite bounds give -1 (masked)."""
        lo_ok, hi_ok = jnp.isfinite(self.lower), jnp.isfinite(self.upper)
        return jnp.concatenate(
            [jnp.where(lo_ok, self.lower - z, -1.0), jnp.where(hi_ok, z - self.upper, -1.0)]
        )

    def cg(self, z):
        """(c, g): equalities and the inequalities followed by the bounds."""
        c, gi = self._c_gi(z)
        return c, jnp.concatenate([gi, self.bound_g(z)])

    def _c_gi(self, z):
        """(c, g_ineq): the equalities and the inequalities without the bounds."""
        if self.constraints is not None:
            return self.constraints(z, self.params)
        return self.c(z), self._ineq(z)

    def g(self, z):
        return self.cg(z)[1]

    def gmask(self, z):
        m = jax.eval_shape(self._ineq, z).shape[0]
        return jnp.concatenate(
            [jnp.ones(m, bool), jnp.isfinite(self.lower), jnp.isfinite(self.upper)]
        )

    def solve(self, A, b):
        """A^-1 b for the SPD systems of the step and the certificate (see
        :meth:`JacobianStructure.solve`)."""
        return self.solve_factored(self.factor(A), b)

    def factor(self, A, shift=None):
        """The factorization of A + diag(``shift``) (block elimination when the structure has a
        plan, else Cholesky)."""
        if self.structure is not None and self.residual is not None:
            return self.structure.factor(A, shift)
        return cholesky_factor(_shifted(A, shift))

    def solve_factored(self, F, b):
        """A^-1 b from :meth:`factor`'s F."""
        if self.structure is not None and self.residual is not None:
            return self.structure.solve_factored(F, b)
        return cholesky_solve_factored(F, b)

    def jac(self, fn_jac, fn, z):
        return fn_jac(z, self.params) if fn_jac is not None else jax.jacfwd(fn)(z)

    def linear_constraints(self, z):
        """(c, g_ineq, J_c, J_g_ineq) at z; bounds are left out (their Jacobian is +-I)."""
        if self.constraints_jac is not None:
            return self.constraints_jac(z, self.params)
        c, gi = self.c(z), self._ineq(z)
        Jc = self.jac(self.eq_jac, self.c, z) if self.eq is not None else jnp.zeros((0, z.size))
        Jg = (
            self.jac(self.ineq_jac, self._ineq, z)
            if self.ineq is not None
            else jnp.zeros((0, z.size))
        )
        return c, gi, Jc, Jg

    # -- the augmented merit ------------------------------------------------------------------
    def merit(self, z, lam, nu, mu, mask, wf=1.0):
        c, g = self.cg(z)
        return _merit(wf * self.f(z), c, g, lam, nu, mu, mask)

    def _pieces(self, x):
        """(r, c, g_ineq) at x: the residual (None for a scalar objective), the equalities and the
        inequalities without the bounds: the parts of the merit's residual R that can bend."""
        r = self.residual(x, self.params) if self.residual is not None else None
        return (r, *self._c_gi(x))

    def second_directional(self, z, v):
        """(r'', c'', g_ineq'') along v: d^2/dt^2 of :meth:`_pieces` at z + t v, t = 0 (forward
        over forward mode)."""

        def tangent(x):
            return jax.jvp(self._pieces, (x,), (v,))[1]

        return jax.jvp(tangent, (z,), (v,))[1]

    def second_difference(self, z, v, at_z):
        """(r'', c'', g_ineq'') along v by a central second difference, from ``at_z`` (the pieces at
        z) and two more evaluations at z +- k v: (P(z + k v) + P(z - k v) - 2 P(z)) / k^2.

        The probe k v reaches GEODESIC_PROBE times the step's largest move in typical units, but
        at least GEODESIC_PROBE_MIN typical units.  The truncation error is k^2 / 12 times the
        fourth directional derivative along v (plus O(k^4)), the rounding ~4 eps |P| / k^2.  Only
        values: no second-order program through the dynamics
        (docs/decisions.md#solver-geodesic-difference)."""
        sigma = jnp.max(jnp.abs(v) / self.typical, initial=0.0)
        reach = jnp.maximum(GEODESIC_PROBE * sigma, GEODESIC_PROBE_MIN)
        k = reach / jnp.where(sigma > 0, sigma, 1.0)
        plus, minus = self._pieces(z + k * v), self._pieces(z - k * v)
        return jax.tree.map(lambda p, m, o: (p + m - 2.0 * o) / k**2, plus, minus, at_z)

    def constraint_curvature(self, z, w_eq, w_ineq):
        """Hessian of w_eq . c(z) + w_ineq . g_ineq(z) (the bounds are linear)."""
        if self.lagrangian_hessian is not None:
            return self.lagrangian_hessian(z, self.params, w_eq, w_ineq)
        return jax.hessian(lambda x: w_eq @ self.c(x) + w_ineq @ self._ineq(x))(z)

    def linearize(
        self, z, lam, nu, mu, mask, curvature="gauss-newton", tol_violation=0.0, wf=1.0
    ) -> Linearization:
        """Merit, its gradient and curvature, and the pieces for termination at z.

        The bounds' rows of J_g are -I (lower) and +I (upper): their contributions to the gradient
        and to J_g^T J_g (a diagonal) are added directly instead of through dense rows.  ``wf``
        weighs the objective in the merit and the step (0 in the feasibility phase); the
        stationarity is always that of the true Lagrangian."""
        n = z.size
        c, gi, Jc, Jgi = self.linear_constraints(z)
        g = jnp.concatenate([gi, self.bound_g(z)])
        mi = gi.shape[0]
        active = mask & (g + nu / mu > 0)
        lam_new = lam + mu * c
        nu_active = jnp.where(active, nu + mu * g, 0.0)
        bound_diag = active[mi : mi + n].astype(z.dtype) + active[mi + n :].astype(z.dtype)
        f, r, Jr, grad_f, H, finite = self._objective_terms(z)
        if curvature == "exact":
            # Weighted by the current multiplier estimates, not by lambda + mu c: the penalty's own
            # curvature mu c . grad^2 c vanishes at a feasible point and, kept far from one, makes
            # the feasibility part of the step an indefinite Newton step instead of Gauss–Newton.
            curv = self.constraint_curvature(z, lam, jnp.where(active[:mi], nu[:mi], 0.0))
            H = curv if H is None else H + curv
        elif curvature != "gauss-newton":
            raise ValueError(f"curvature must be 'exact' or 'gauss-newton', got {curvature!r}")
        act_i = active[:mi].astype(z.dtype)
        H, eq_gram, ineq_gram = self._curvature(H, Jc, Jgi, Jr, c, act_i, bound_diag, mu, wf)
        constraint_grad = self._constraint_gradient(Jc, Jgi, lam_new, nu_active)
        grad = wf * grad_f + constraint_grad
        viol = _violation(c, g, mask)
        finite = self._finite(finite, c, g, grad, H, Jc, Jgi, Jr, curvature)
        gscale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
        stationarity = jnp.max(jnp.abs(grad_f + constraint_grad), initial=0.0) / gscale
        ls_lam, ls_nu = jnp.zeros_like(c), jnp.zeros_like(g)
        if Jc.shape[0] + mi > 0:
            cert, ls_lam, ls_nu = self._certificate(
                z,
                grad_f,
                gscale,
                Jc,
                Jgi,
                gi,
                viol,
                tol_violation,
                eq_gram,
                ineq_gram,
                ls_lam,
                ls_nu,
            )
            stationarity = jnp.minimum(stationarity, cert)
        merit = _merit(wf * f, c, g, lam, nu, mu, mask)
        return Linearization(
            f=f,
            r=r,
            c=c,
            g=g,
            grad=grad,
            H=H,
            viol=viol,
            finite=finite,
            merit=merit,
            Jc=Jc,
            Jgi=Jgi,
            Jr=Jr,
            act_i=act_i,
            stationarity=stationarity,
            merit_gradient=jnp.max(jnp.abs(grad), initial=0.0),
            lam_new=lam_new,
            nu_new=jnp.maximum(0.0, nu + mu * g) * mask,
            ls_lam=ls_lam,
            ls_nu=ls_nu,
        )

    def _objective_terms(self, z):
        """(f, r, J_r, grad f, H_f, finite) at z: for a residual r, f = 0.5 ||r||^2 with the
        Gauss–Newton H_f = J_r^T J_r (None when the structure assembles it blockwise with the
        constraints' Gram); for a scalar objective r and J_r are None and H_f is its Hessian."""
        if self.residual is not None:
            r = self.residual(z, self.params)
            Jr = self.jac(self.residual_jac, lambda x: self.residual(x, self.params), z)
            f = 0.5 * r @ r
            grad_f = Jr.T @ r
            st = self.structure
            # With the residual's groups J_r^T J_r joins the constraints' blockwise Gram.
            H = None if st is not None and st.residual is not None else Jr.T @ Jr
            return f, r, Jr, grad_f, H, jnp.all(jnp.isfinite(r))
        f, grad_f = jax.value_and_grad(self.f)(z)
        H = jax.hessian(self.f)(z)
        return f, None, None, grad_f, H, jnp.isfinite(f) & jnp.all(jnp.isfinite(grad_f))

    def _curvature(self, H, Jc, Jgi, Jr, c, act_i, bound_diag, mu, wf):
        """(H, eq_gram, ineq_gram): the merit's curvature wf H + mu (J_c^T J_c + J_g^T A J_g +
        the active bounds' diagonal), and the Gram functions the certificate reuses, eq_gram() =
        J_c^T J_c and ineq_gram(w) = J_g^T diag(w) J_g.  With a structure every Gram is
        assembled by its row groups in one scatter (:meth:`JacobianStructure.gram_sum`)."""
        n = bound_diag.shape[0]
        st = self.structure
        if st is not None:

            def ineq_gram(w):
                return st.gram(Jgi, w, st.ineq, n)

            def eq_gram():
                return st.gram(Jc, jnp.ones_like(c), st.eq, n)

            # One scatter for every term: wf J_r^T J_r + mu (J_c^T J_c + J_g^T A J_g + bounds).
            terms = [(Jc, jnp.full_like(c, mu), st.eq), (Jgi, mu * act_i, st.ineq)]
            if self.residual is not None and st.residual is not None:
                terms.append((Jr, jnp.full((Jr.shape[0],), wf, bound_diag.dtype), st.residual))
            gram = st.gram_sum(terms, n, mu * bound_diag)
            return (gram if H is None else gram + wf * H), eq_gram, ineq_gram

        def ineq_gram(w):
            return (Jgi * w[:, None]).T @ Jgi

        def eq_gram():
            return Jc.T @ Jc

        H = wf * H + mu * (eq_gram() + ineq_gram(act_i) + jnp.diag(bound_diag))
        return H, eq_gram, ineq_gram

    def _constraint_gradient(self, Jc, Jgi, lam, nu):
        """J_c^T lam + J_g^T nu (n,), nu (m_i + 2 n,) with the bounds' rows -I and +I last."""
        mi, n = Jgi.shape
        if self.structure is not None:
            # J^T v by the row groups: ~3,000 products instead of a pass over the dense 4 MB J_c.
            tdot = self.structure.transpose_dot
            return (
                tdot(Jc, lam, self.structure.eq)
                + tdot(Jgi, nu[:mi], self.structure.ineq)
                - nu[mi : mi + n]
                + nu[mi + n :]
            )
        return Jc.T @ lam + (Jgi.T @ nu[:mi] - nu[mi : mi + n] + nu[mi + n :])

    def _finite(self, finite, c, g, grad, H, Jc, Jgi, Jr, curvature):
        """``finite`` and whether c, g, grad and the Jacobians are finite."""
        finite = (
            finite
            & jnp.all(jnp.isfinite(c))
            & jnp.all(jnp.isfinite(g))
            & jnp.all(jnp.isfinite(grad))
        )
        if self.structure is not None and curvature == "gauss-newton":
            # H is then a Gram matrix of every row of J_c, J_g and J_r, each weighted >= 0, and each
            # entry J_rc of a row's group enters H_cc as w J_rc^2 (0 inf and 0 NaN are NaN too): the
            # diagonal stands for the 4 MB of Jacobians and for H (their scans cost ~1 ms an
            # iteration).
            return finite & jnp.all(jnp.isfinite(jnp.diagonal(H)))
        finite = (
            finite
            & jnp.all(jnp.isfinite(H))
            & jnp.all(jnp.isfinite(Jc))
            & jnp.all(jnp.isfinite(Jgi))
        )
        if Jr is not None:
            finite = finite & jnp.all(jnp.isfinite(Jr))
        return finite

    def _certificate(
        self, z, grad_f, gscale, Jc, Jgi, gi, viol, tol_violation, eq_gram, ineq_gram, *zeros
    ):
        """(certificate / gscale, lambda, nu) of :func:`_ls_multipliers` where z is feasible
        (viol <= tol_violation), else (inf, ``zeros``), ``zeros`` the multipliers' (m_e,) and
        (m_i + 2 n,) zeros."""

        def certify():
            cert, lam_ls, nu_ls = _ls_multipliers(
                grad_f,
                Jc,
                Jgi,
                gi,
                z,
                self.lower,
                self.upper,
                ACTIVE_FACTOR * tol_violation,
                eq_gram(),
                ineq_gram,
                self.factor,
                self.solve_factored,
            )
            return cert / gscale, lam_ls, nu_ls

        def skip():
            return (jnp.asarray(jnp.inf, z.dtype), *zeros)

        # Under vmap only the feasible lanes are certified (qdz.solver.lanes), not every lane.
        return lane_cond(viol <= tol_violation, lambda _: certify(), lambda _: skip(), None)
