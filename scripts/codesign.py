"""Co-design with optax: a robot's parameters optimised for a set of its gaits, each step
re-solving the gaits warm-started and taking the envelope theorem's gradient
(qdz.workflows.codesign).

    python scripts/codesign.py configs/experiments/codesign_vision60.yaml --out out/codesign

Writes OUT/history.json, OUT/objective.png, OUT/check.json (the final gradient against central
differences), OUT/robot/ (the final robot's MJCF and config), OUT/specs/ and OUT/reproduce/ (the
gaits on the final robot solved from the guess, validated and replayed), OUT/summary.json.
"""

from __future__ import annotations

import argparse
import json
import sys

import qdz
from qdz.workflows.codesign import codesign, load_codesign


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("config", help="co-design experiment YAML")
    ap.add_argument("--out", required=True, help="directory to write (new or empty)")
    ap.add_argument(
        "--no-reproduce",
        action="store_true",
        help="skip solving, validating and replaying the final gaits",
    )
    args = ap.parse_args()
    qdz.enable_float64()
    qdz.enable_compilation_cache()
    try:
        cfg = load_codesign(args.config)
        summary = codesign(cfg, args.out, reproduce_final=not args.no_reproduce)
    except qdz.InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: summary[k] for k in ("initial", "final", "check")}, indent=1))
    return 0 if summary.get("reproduced", True) else 1


if __name__ == "__main__":
    sys.exit(main())
