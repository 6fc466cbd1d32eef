"""Experiment (not a test): IPOPT on the very gait NLP qdz builds, with qdz's node-wise Jacobians
and IPOPT's limited-memory (L-BFGS) Lagrangian Hessian, from qdz's initial guess.

    python scripts/ipopt_gait.py configs/paper/gait1.yaml [--formulation decomposed] [--max-iter 1000]

Prints IPOPT's summary, its status and wall time, and the worst violation per constraint block.
The exact-Hessian path of ``qdz.ipopt.solve_ipopt`` would need second derivatives through MJX,
whose compile time is prohibitive at gait size.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("spec")
    ap.add_argument("--formulation", choices=("decomposed", "full"), default=None)
    ap.add_argument("--max-iter", type=int, default=1000)
    ap.add_argument("--print-level", type=int, default=3)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import cyipopt

    import qdz
    from qdz.guess import initial_guess
    from qdz.nlp import GaitNLP
    from qdz.spec import load_spec

    spec = load_spec(args.spec)
    if args.formulation:
        spec = spec.replace(formulation=args.formulation)
    robot = qdz.load_robot(spec.robot)
    nlp = GaitNLP.from_spec(robot, spec)
    p = spec.params()
    opts = spec.options()
    z0 = np.asarray(nlp.layout.ravel(initial_guess(nlp, p)))
    lo, hi = (np.asarray(b) for b in nlp.bounds(p))
    t0 = time.perf_counter()
    lin = jax.jit(nlp.constraints_jac)
    val = jax.jit(nlp.constraints)
    cost = jax.jit(jax.value_and_grad(nlp.cost))
    c, g, _, _ = lin(z0, p)
    val(z0, p)
    cost(z0, p)
    print(f"compile: {time.perf_counter() - t0:.1f} s")
    pattern = np.zeros((c.size + g.size, z0.size), bool)
    for seed in range(3):  # the union of nonzeros at 3 perturbed points
        z = z0 + 1e-3 * np.random.default_rng(seed).normal(size=z0.size)
        _, _, Jc, Jg = lin(z, p)
        pattern |= np.concatenate([np.asarray(Jc), np.asarray(Jg)]) != 0
    rows, cols = np.nonzero(pattern)

    class Problem:
        def objective(self, z):
            return float(cost(z, p)[0])

        def gradient(self, z):
            return np.asarray(cost(z, p)[1])

        def constraints(self, z):
            return np.concatenate([np.asarray(a) for a in val(z, p)])

        def jacobian(self, z):
            _, _, Jc, Jg = lin(z, p)
            return np.concatenate([np.asarray(Jc), np.asarray(Jg)])[rows, cols]

        def jacobianstructure(self):
            return rows, cols

    big = 1e20
    m = c.size + g.size
    prob = cyipopt.Problem(n=z0.size, m=m, problem_obj=Problem(), lb=np.where(np.isfinite(lo), lo, -big),
                           ub=np.where(np.isfinite(hi), hi, big),
                           cl=np.concatenate([np.zeros(c.size), np.full(g.size, -big)]), cu=np.zeros(m))
    for key, value in (("hessian_approximation", "limited-memory"), ("tol", float(opts.tol_stationarity)),
                       ("constr_viol_tol", float(opts.tol_violation)), ("max_iter", args.max_iter),
                       ("print_level", args.print_level), ("sb", "yes")):
        prob.add_option(key, value)
    t0 = time.perf_counter()
    x, info = prob.solve(z0)
    print(f"IPOPT status {info['status']} ({info['status_msg'].decode(errors='replace')}), "
          f"{time.perf_counter() - t0:.1f} s, objective {info['obj_val']:.6e}")
    for name, v in nlp.violations(x, p).items():
        print(f"  {name:26s} {float(np.max(v)):.2e}")


if __name__ == "__main__":
    main()
