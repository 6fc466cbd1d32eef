"""``qdz bench``: the speed of gait generation, measured side by side in one run.

Sections, each a function that returns rows and a Markdown table:

* :func:`bench_solvers`: qdz's solver against IPOPT on the same NLP (same tolerances, same exact
  derivatives), per paper gait: iterations, solve time (compile excluded), time per iteration.
* :func:`bench_formulations`: the decomposed NLP against the full-body one with qdz's solver.
* :func:`bench_cold`: time to the first gait in a fresh process
  (``python -m qdz.workflows.bench first``): without the compilation cache, filling an empty one,
  and with it warm.
* :func:`bench_nodes`: cost against the number of collocation nodes.
* :func:`bench_batch`: a vmapped batch of gait problems (one compiled program), 1 to 1,024 lanes:
  time per batch and per lane, on whatever device JAX runs on (the GPU too), smallest first, with
  each program's own device memory (XLA's memory analysis) and the process's peak where the
  backend reports it.

Times are medians over ``repeat`` runs in this process (these machines are shared and noisy; a
median of a few is robust to one slow run).  The machine, the device, the command and the commit
head the report.  ``--out FILE`` appends the report to FILE; BENCHMARKS.md's tables are taken
from such reports (its section "How to trust these numbers" says what each section measures).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from qdz.workflows.runtime import blas_thread_count, blas_threads

PAPER_GAITS = ("gait1", "gait2", "gait3", "gait4", "amble")
#: The paper's Table I: NLP time per gait with FROST + IPOPT on an i7-6820HQ (s).
PAPER_NLP_S = {"gait1": 3.54, "gait2": 5.34, "gait3": 3.72, "gait4": 1.75, "amble": 5.45}


def _median(xs):
    return float(statistics.median(xs))


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            timeout=10,
        ).stdout.strip()
        return (
            out.stdout.strip() + (" (with uncommitted changes)" if dirty else "")
            if out.returncode == 0
            else "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> str:
    """One line naming the CPU, its cores and the JAX device."""
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    dev = jax.devices()[0]
    kind = getattr(dev, "device_kind", dev.platform)
    blas = blas_thread_count()
    return (
        f"{cpu}, {os.cpu_count()} cores; JAX {jax.__version__} on {dev.platform} ({kind}); "
        "float64; "
        f"BLAS threads {'the library default' if blas is None else blas}"
    )


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _timed(call, repeat: int):
    """(wall times of ``repeat`` calls of ``call()``, each to completion, and the last result),
    under :func:`qdz.workflows.runtime.blas_threads` as :func:`qdz.workflows.pipeline.solve_spec`
    and ``run_sweep`` run."""
    import jax

    times, res = [], None
    with blas_threads():
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = jax.block_until_ready(call())
            times.append(time.perf_counter() - t0)
    return times, res


def _spec(configs: Path, name: str):
    from qdz.gait.spec import load_spec

    return load_spec(configs / f"{name}.yaml")


def _warm_qdz(spec, repeat: int, options=None):
    """(median solve s, iterations, status, compile s) of qdz's solver on one spec, compiled
    once."""
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import _qdz_program, nlp_for, robot_for

    nlp = nlp_for(spec, robot_for(spec))
    p = spec.params()
    options = options or spec.options()
    z0 = jnp.asarray(nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height)), float)
    program, compile_s = _qdz_program(nlp, z0, p, options)
    times, res = _timed(lambda: program(z0, p, options), repeat)
    from qdz.solver import status_name

    return _median(times), int(res.iterations), status_name(res.status), compile_s


def bench_solvers(configs: Path, gaits, repeat: int, ipopt: bool = True):
    """qdz against IPOPT on each gait's decomposed NLP."""
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import ipopt_gait, nlp_for, robot_for

    rows, data = [], []
    for name in gaits:
        spec = _spec(configs, name)
        q_s, q_it, q_status, _ = _warm_qdz(spec, repeat)
        row = dict(gait=name, qdz_s=q_s, qdz_it=q_it, qdz_status=q_status)
        if ipopt:
            from qdz.solver.ipopt import available

            if available():
                nlp = nlp_for(spec, robot_for(spec))
                p = spec.params()
                options = spec.options()
                z0 = jnp.asarray(
                    nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height)), float
                )
                times = []
                for _ in range(repeat):
                    out = ipopt_gait(nlp, z0, p, options)
                    times.append(out["wall_time"])
                row.update(
                    ipopt_s=_median(times),
                    ipopt_it=int(out["iterations"]),
                    ipopt_status=out["status"],
                )
        data.append(row)
        rows.append(
            [
                name,
                q_status,
                q_it,
                f"{q_s:.2f}",
                f"{1e3 * q_s / max(q_it, 1):.1f}",
                row.get("ipopt_status", "-"),
                row.get("ipopt_it", "-"),
                f"{row['ipopt_s']:.2f}" if "ipopt_s" in row else "-",
                f"{1e3 * row['ipopt_s'] / max(row['ipopt_it'], 1):.1f}"
                if "ipopt_s" in row
                else "-",
                f"{row['ipopt_s'] / q_s:.2f}" if "ipopt_s" in row else "-",
                f"{PAPER_NLP_S[name]:.2f}" if name in PAPER_NLP_S else "-",
            ]
        )
        print(
            f"  solvers {name}: qdz {q_status} {q_it} it {q_s:.2f} s"
            + (
                f"; IPOPT {row['ipopt_status']} {row['ipopt_it']} it {row['ipopt_s']:.2f} s"
                if "ipopt_s" in row
                else ""
            ),
            file=sys.stderr,
            flush=True,
        )
    header = [
        "gait",
        "qdz status",
        "qdz iterations",
        "qdz solve (s)",
        "qdz ms/iteration",
        "IPOPT status",
        "IPOPT iterations",
        "IPOPT solve (s)",
        "IPOPT ms/iteration",
        "IPOPT / qdz time",
        "paper NLP (s)",
    ]
    return data, _table(header, rows)


def bench_formulations(configs: Path, gait: str, repeat: int):
    """qdz's solver on the decomposed and the full-body NLP of one gait."""
    spec = _spec(configs, gait)
    out = {}
    for form in ("decomposed", "full"):
        s, it, status, _ = _warm_qdz(spec.replace(formulation=form), repeat)
        out[form] = (s, it, status)
        print(f"  formulation {form}: {status} {it} it {s:.2f} s", file=sys.stderr, flush=True)
    rows = [
        [f, st, it, f"{s:.2f}", f"{1e3 * s / max(it, 1):.1f}"] for f, (s, it, st) in out.items()
    ]
    per_iteration = {f: s / max(it, 1) for f, (s, it, _) in out.items()}
    rows.append(
        [
            "full / decomposed",
            "",
            "",
            f"{out['full'][0] / out['decomposed'][0]:.2f}",
            f"{per_iteration['full'] / per_iteration['decomposed']:.2f}",
        ]
    )
    return out, _table(["formulation", "status", "iterations", "solve (s)", "ms/iteration"], rows)


def first_gait(spec_path: str) -> float:
    """Solve one spec in this process from nothing; the seconds from the start of the process."""
    from qdz.gait.spec import load_spec
    from qdz.workflows.pipeline import solve_spec

    solve_spec(load_spec(spec_path))
    return time.time()


def bench_cold(configs: Path, gait: str):
    """Time to the first gait in a fresh process: no cache, an empty cache, a warm cache."""
    spec_path = str(configs / f"{gait}.yaml")
    out = {}
    with tempfile.TemporaryDirectory(prefix="qdz-bench-cache-") as cache:
        for label, args in (
            ("no compilation cache", ["--no-cache"]),
            ("empty cache (filled by this run)", ["--cache-dir", cache]),
            ("warm cache", ["--cache-dir", cache]),
        ):
            t0 = time.time()
            proc = subprocess.run(
                [sys.executable, "-m", "qdz.workflows.bench", "first", spec_path, *args],
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                raise RuntimeError(f"first-gait process failed: {proc.stderr[-2000:]}")
            out[label] = time.time() - t0
            print(f"  cold start, {label}: {out[label]:.1f} s", file=sys.stderr, flush=True)
    rows = [[k, f"{v:.1f}"] for k, v in out.items()]
    return out, _table(["fresh process", "time to the first gait (s)"], rows)


def bench_nodes(configs: Path, gait: str, nodes, repeat: int):
    spec = _spec(configs, gait)
    rows, out = [], {}
    for K in nodes:
        s, it, status, c = _warm_qdz(spec.replace(nodes=K), repeat)
        out[K] = (s, it, status, c)
        rows.append([K, status, it, f"{s:.2f}", f"{1e3 * s / max(it, 1):.1f}", f"{c:.0f}"])
        print(
            f"  nodes {K}: {status} {it} it {s:.2f} s (compile {c:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    return out, _table(
        ["nodes", "status", "iterations", "solve (s)", "ms/iteration", "compile (s)"], rows
    )


def batch_problem(spec, lanes: int, spread: float = 0.1):
    """(z0 (lanes, size), params (batched)) for ``lanes`` variants of ``spec``: clearances spread
    by +-``spread`` (relative) around the spec's, all from the spec's initial guess."""
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import nlp_for, robot_for

    nlp = nlp_for(spec, robot_for(spec))
    p = spec.params()
    z0 = jnp.asarray(nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height)), float)
    factors = jnp.linspace(1.0 - spread, 1.0 + spread, lanes) if lanes > 1 else jnp.ones(1)
    params = jax.tree.map(lambda a: jnp.full(lanes, a, float), p)
    params = params.replace(
        clearance_min=p.clearance_min * factors, clearance_max=p.clearance_max * factors
    )
    return nlp, jnp.tile(z0, (lanes, 1)), params


def _program_bytes(program) -> int:
    """The device memory one compiled program needs (bytes): its arguments, outputs and
    temporaries by XLA's memory analysis (aliased buffers counted once), 0 where the backend does
    not say.  Unlike the runtime's peak, it is the program's own, whatever ran before it."""
    try:
        m = program.compiled.memory_analysis()
        return int(
            m.argument_size_in_bytes
            + m.output_size_in_bytes
            + m.temp_size_in_bytes
            - m.alias_size_in_bytes
        )
    except Exception:  # noqa: BLE001  (no analysis on this backend)
        return 0


def bench_batch(configs: Path, gait: str, sizes, repeat: int, max_iter: int | None = None):
    """A vmapped batch of ``gait`` variants, one compiled program per batch size, smallest first
    (each time is compared with the smallest batch's, and the runtime's peak memory, which never
    goes down in a process, is then the peak of the largest program so far); ``max_iter`` caps
    the iterations (the per-iteration cost of a batch without solving it to the end)."""
    import jax

    from qdz.workflows.pipeline import batch_program

    spec = _spec(configs, gait)
    options = spec.options()
    if max_iter is not None:
        options = options.replace(max_iter=max_iter)
    sizes = sorted(set(int(b) for b in sizes))
    rows, out = [], {}
    base = None
    for B in sizes:
        nlp, z0, params = batch_problem(spec, B)
        try:
            program, compile_s = batch_program(nlp, z0, params, options, lanes="vmap")
            times, res = _timed(lambda: program(z0, params, options), repeat)
        except jax.errors.JaxRuntimeError as e:
            if "RESOURCE_EXHAUSTED" not in str(e):
                raise
            # A size past the device's memory ends the curve; the smaller sizes' rows stand.
            print(
                f"  batch {B}: out of device memory ({str(e).splitlines()[0][:160]}); "
                "the curve stops here",
                file=sys.stderr,
                flush=True,
            )
            break
        peak = _peak_bytes()
        need = _program_bytes(program)
        t = _median(times)
        base = base or t
        status = np.asarray(res.status)
        ok = int(np.sum(status == 0))
        out[B] = dict(
            seconds=t,
            per_lane=t / B,
            compile_s=compile_s,
            converged=ok,
            max_iterations=int(np.max(np.asarray(res.iterations))),
            peak_bytes=peak,
            program_bytes=need,
        )
        slowest = int(np.max(np.asarray(res.iterations)))
        rows.append(
            [
                B,
                f"{t:.2f}",
                f"{1e3 * t / B:.1f}",
                f"{t / base:.2f}",
                f"{ok}/{B}",
                slowest,
                f"{1e6 * t / B / max(slowest, 1):.0f}",
                f"{compile_s:.0f}",
                f"{need / B / 2**20:.1f}" if need else "-",
                f"{peak / 2**30:.2f}" if peak else "-",
            ]
        )
        print(
            f"  batch {B}: {t:.2f} s ({1e3 * t / B:.1f} ms/lane), {ok}/{B} converged, "
            f"compile {compile_s:.0f} s, "
            f"program {need / 2**20:.0f} MiB, process peak {peak / 2**30:.2f} GiB",
            file=sys.stderr,
            flush=True,
        )
    return out, _table(
        [
            "lanes",
            "batch solve (s)",
            "ms per lane",
            f"time / time of {sizes[0]} lane(s)",
            "converged",
            "iterations (slowest lane)",
            "us per lane-iteration",
            "compile (s)",
            "program MiB per lane",
            "process peak GiB",
        ],
        rows,
    )


def bench_step(configs: Path, gait: str, sizes, repeat: int):
    """Where one solver iteration's time goes, for a vmapped batch of ``gait`` variants at its
    initial guess (a batch of 1: the unbatched functions, as a single solve runs them): the
    linearization (constraint values and Jacobians, the blockwise Gauss–Newton matrix, the
    merit's gradient), the KKT certificate (:func:`qdz.solver.kkt_certificate`'s
    multipliers, computed when an iterate is feasible; under vmap, on every lane and every
    iteration), one factorization and solve of the LM system, and one merit evaluation (each
    damping tried costs the last two)."""
    import jax
    import jax.numpy as jnp

    from qdz import solver
    from qdz.workflows.pipeline import gait_problem

    spec = _spec(configs, gait)
    options = spec.options()
    rows, out = [], {}
    for B in sizes:
        nlp, z0, params = batch_problem(spec, B)

        problem = functools.partial(gait_problem, nlp)

        def lin(z, p, tol):
            prob = problem(z, p)
            s = solver.init(prob, z, options)
            return prob.linearize(z, s.lam, s.nu, s.mu, prob.gmask(z), options.curvature, tol, 1.0)

        def pieces(z, p):  # what the linearization hands the certificate
            prob = problem(z, p)
            c, gi, Jc, Jg = prob.linear_constraints(z)
            grad_f = prob.jac(
                prob.residual_jac, lambda x: prob.residual(x, p), z
            ).T @ prob.residual(z, p)
            st = prob.structure
            return grad_f, Jc, Jg, gi, st.gram(Jc, jnp.ones_like(c), st.eq, z.size)

        def certificate(z, p, grad_f, Jc, Jg, gi, gram_eq):
            prob = problem(z, p)
            st = prob.structure
            return solver._ls_multipliers(
                grad_f,
                Jc,
                Jg,
                gi,
                z,
                prob.lower,
                prob.upper,
                1e-4,
                gram_eq,
                lambda w: st.gram(Jg, w, st.ineq, z.size),
            )

        def factor(
            H, g
        ):  # the step's solve: block elimination for the gait NLP (qdz.solver.elimination)
            return nlp.jacobian_structure().solve(H, g)

        def merit(z, p):
            prob = problem(z, p)
            s = solver.init(prob, z, options)
            return prob.merit(z, s.lam, s.nu, s.mu, prob.gmask(z), 1.0)

        # One lane is solved unbatched (as :func:`qdz.workflows.pipeline.solve_spec` does), so it
        # is timed unbatched: a vmapped batch of one costs ~2.4-3x as much per iteration on the CPU
        # (docs/decisions.md#pool-lanes).
        lanes = (lambda fn: fn) if B == 1 else jax.vmap
        if B == 1:
            z0, params = jax.tree.map(lambda x: x[0], (z0, params))
        lin_b = jax.jit(lanes(lambda z, p: lin(z, p, -1.0)))
        t0 = time.perf_counter()
        L = jax.block_until_ready(lin_b(z0, params))
        first = {"linearize": time.perf_counter() - t0}
        H = L.H + 1e-3 * jnp.eye(z0.shape[-1])
        parts = [
            ("linearize", lin_b, (z0, params)),
            (
                "certificate",
                jax.jit(lanes(certificate)),
                (z0, params) + tuple(jax.block_until_ready(jax.jit(lanes(pieces))(z0, params))),
            ),
            ("LM solve (block elimination)", jax.jit(lanes(factor)), (H, L.grad)),
            ("merit", jax.jit(lanes(merit)), (z0, params)),
        ]
        out[B] = {}
        for name, fn, args in parts:
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            compile_s = first.get(name, time.perf_counter() - t0)
            times, _ = _timed(lambda: fn(*args), repeat)
            t = _median(times)
            out[B][name] = t
            rows.append([B, name, f"{1e3 * t:.2f}", f"{1e6 * t / B:.1f}", f"{compile_s:.0f}"])
            print(f"  batch {B} {name}: {1e3 * t:.2f} ms", file=sys.stderr, flush=True)
    return out, _table(
        ["lanes", "part of an iteration", "batch (ms)", "us per lane", "first call (s)"], rows
    )


def _peak_bytes() -> int:
    """The runtime's peak device memory in use so far in this process (bytes), where the backend
    reports it (GPUs do; CPUs do not: 0)."""
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001  (backends without memory statistics)
        stats = {}
    return int(stats.get("peak_bytes_in_use", 0))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``qdz bench``."""
    parser.add_argument(
        "--configs", default="configs/paper", help="directory of the paper's gait specs"
    )
    parser.add_argument(
        "--quick", action="store_true", help="2 repeats, nodes 11 and 21, batches up to 16 lanes"
    )
    parser.add_argument(
        "--repeat", type=int, default=None, help="timed runs per measurement (default 5, quick 2)"
    )
    parser.add_argument(
        "--sections",
        default="solvers,formulations,cold,nodes,batch",
        help="comma-separated subset of solvers,formulations,cold,nodes,batch,step "
        "(step: where one iteration's time goes, at the batch sizes; not in the default)",
    )
    parser.add_argument(
        "--gaits", default=",".join(PAPER_GAITS), help="gaits of the solver section"
    )
    parser.add_argument(
        "--batch", default=None, help="comma-separated batch sizes (default 1..1024, quick 1..16)"
    )
    parser.add_argument(
        "--max-iter",
        type=int,
        default=None,
        help="cap the solver's iterations in the batch section (per-iteration costs)",
    )
    parser.add_argument(
        "--nodes", default=None, help="comma-separated node counts (default 11,21,41, quick 11,21)"
    )
    parser.add_argument("--no-ipopt", action="store_true", help="leave IPOPT out")
    parser.add_argument(
        "--out", default=None, help="append the report to this Markdown file (e.g. BENCHMARKS.md)"
    )


def run(args: argparse.Namespace, command: str = "qdz bench") -> str:
    """Run the sections of ``args`` (see :func:`add_arguments`); print and return the report."""
    configs = Path(args.configs)
    repeat = args.repeat or (2 if args.quick else 5)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = set(sections) - {"solvers", "formulations", "cold", "nodes", "batch", "step"}
    if unknown:
        from qdz.errors import InputError

        raise InputError(
            None,
            "--sections",
            args.sections,
            "must be among solvers, formulations, cold, nodes, batch, step",
        )
    gaits = [g.strip() for g in args.gaits.split(",") if g.strip()]
    sizes = [
        int(b)
        for b in (args.batch or ("1,4,16" if args.quick else "1,4,16,64,256,1024")).split(",")
    ]
    nodes = [int(k) for k in (args.nodes or ("11,21" if args.quick else "11,21,41")).split(",")]
    parts = [
        f"## `{command.strip()}` ({datetime.date.today().isoformat()})",
        "",
        f"- machine: {machine()}",
        f"- commit: {_commit()}",
        f"- medians of {repeat} runs in one process",
        "",
    ]
    if "solvers" in sections:
        _, t = bench_solvers(configs, gaits, repeat, ipopt=not args.no_ipopt)
        parts += [
            "### qdz against IPOPT (decomposed NLP, same tolerances and derivatives; "
            "compile excluded)",
            "",
            t,
            "",
        ]
    if "formulations" in sections:
        _, t = bench_formulations(configs, "gait4", repeat)
        parts += ["### Decomposed against full-body (gait 4, qdz)", "", t, ""]
    if "cold" in sections:
        _, t = bench_cold(configs, "gait4")
        parts += ["### Cold start (gait 4, fresh processes)", "", t, ""]
    if "nodes" in sections:
        _, t = bench_nodes(configs, "gait4", nodes, repeat)
        parts += ["### Nodes (gait 4, decomposed, qdz)", "", t, ""]
    if "batch" in sections:
        _, t = bench_batch(configs, "gait4", sizes, repeat, args.max_iter)
        parts += [
            "### Batch (gait 4 with clearances spread by +-10 %, vmapped, one program per size)",
            "",
            t,
            "",
        ]
    if "step" in sections:
        _, t = bench_step(configs, "gait4", sizes, repeat)
        parts += ["### One iteration's parts (gait 4, vmapped at its initial guess)", "", t, ""]
    report = "\n".join(parts)
    print(report)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write("\n" + report + "\n")
    return report


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from qdz.workflows.runtime import enable_compilation_cache, enable_float64

    enable_float64()
    if argv and argv[0] == "first":  # the child process of bench_cold
        parser = argparse.ArgumentParser(prog="qdz.workflows.bench first")
        parser.add_argument("spec")
        parser.add_argument("--cache-dir", default=None)
        parser.add_argument("--no-cache", action="store_true")
        a = parser.parse_args(argv[1:])
        if not a.no_cache:
            enable_compilation_cache(a.cache_dir)
        first_gait(a.spec)
        return 0
    parser = argparse.ArgumentParser(prog="python -m qdz.workflows.bench")
    add_arguments(parser)
    run(parser.parse_args(argv), "python -m qdz.workflows.bench " + " ".join(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
