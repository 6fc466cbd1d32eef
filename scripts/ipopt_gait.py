"""Experiment (not a test): IPOPT on the very gait NLP qdz builds, with qdz's node-wise Jacobians,
from qdz's initial guess; the Lagrangian Hessian exact (qdz's node-wise one) or L-BFGS.

    python scripts/ipopt_gait.py configs/paper/gait1.yaml [--formulation decomposed]
        [--max-iter 1000] [--hessian limited-memory] [--print-level 3]

Prints IPOPT's summary, its status and wall time, and the worst violation per constraint block.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("spec")
    ap.add_argument("--formulation", choices=("decomposed", "full"), default=None)
    ap.add_argument("--max-iter", type=int, default=1000)
    ap.add_argument("--hessian", choices=("exact", "limited-memory"), default="exact")
    ap.add_argument("--print-level", type=int, default=3)
    args = ap.parse_args()

    import qdz
    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import ipopt_gait, nlp_for

    qdz.enable_float64()
    spec = qdz.load_spec(args.spec)
    if args.formulation:
        spec = spec.replace(formulation=args.formulation)
    nlp = nlp_for(spec)
    p = spec.params()
    z0 = nlp.layout.ravel(initial_guess(nlp, p))
    out = ipopt_gait(
        nlp,
        z0,
        p,
        spec.options(),
        max_iter=args.max_iter,
        print_level=args.print_level,
        hessian=args.hessian,
    )
    print(f"compile: {out['compile_time']:.1f} s")
    print(
        f"IPOPT status {out['ipopt_status']} ({out['status']}), {out['iterations']} iterations, "
        f"{out['wall_time']:.1f} s, objective {out['objective']:.6e}"
    )
    for name, v in nlp.violations(out["z"], p).items():
        print(f"  {name:26s} {float(np.max(v)):.2e}")


if __name__ == "__main__":
    main()
