"""``qdz reproduce``: the paper's results end to end (Table I, Fig. 5, Table II, Fig. 7).

For every gait spec of a directory (``configs/paper``: the five gaits of Table I), and for each
requested formulation: solve the NLP (21), compose and write the gait directory, validate it in the
full quadruped's equations with MuJoCo C, and replay it for ``seconds`` under the PD law (22) with
figures.  ``OUT/report.md`` puts qdz's numbers beside the paper's; ``OUT/summary.json`` holds them
all for scripts.
"""

from __future__ import annotations

import datetime
import json
import os
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from qdz.errors import InputError
from qdz.gait.spec import load_spec

#: The paper's Table I: frequency (Hz), clearance (cm), IPOPT iterations, IPOPT time (s), NLP time
#: (s).
TABLE_I = {
    "gait1": (2.5, 11, 96, 1.60, 3.54),
    "gait2": (2.3, 12, 122, 2.10, 5.34),
    "gait3": (2.2, 15, 98, 1.62, 3.72),
    "gait4": (2.6, 13, 46, 0.81, 1.75),
    "amble": (2.83, 13, 147, 2.59, 5.45),
}
#: The paper's Table II, mean |u| (N m) for hip roll, hip pitch, knee: MuJoCo and experiments.
TABLE_II_MUJOCO = {
    "gait1": (7.80, 6.78, 18.49),
    "gait2": (9.23, 9.14, 18.38),
    "gait3": (10.27, 10.71, 18.45),
    "gait4": (8.68, 6.64, 18.61),
    "amble": (8.06, 7.27, 19.03),
}
TABLE_II_EXPERIMENT = {
    "gait1": (5.04, 3.65, 16.45),
    "gait2": (4.83, 5.24, 16.50),
    "gait3": (4.16, 5.26, 16.86),
    "gait4": (5.14, 3.77, 16.95),
    "amble": (7.11, 6.28, 18.36),
}
PAPER_ORDER = ("gait1", "gait2", "gait3", "gait4", "amble", "gait4_full")
#: The amble's speed must be reproduced within this fraction (the reproduction's acceptance).
SPEED_TOLERANCE = 0.10


def find_specs(configs) -> list[Path]:
    """The gait specs of a directory (or one file), in Table I's order when the names are the
    paper's."""
    configs = Path(configs)
    if configs.is_file():
        return [configs]
    if not configs.is_dir():
        raise InputError(configs, None, None, "not found")
    files = sorted(configs.glob("*.yaml")) + sorted(configs.glob("*.yml"))
    if not files:
        raise InputError(configs, None, None, "no gait specs (*.yaml) in this directory")
    rank = {n: i for i, n in enumerate(PAPER_ORDER)}
    return sorted(files, key=lambda f: (rank.get(f.stem, len(rank)), f.stem))


def reproduce(
    configs,
    out,
    *,
    force: bool = False,
    seconds: float = 20.0,
    solver: str = "qdz",
    formulations: str | list[str] | None = None,
    video: bool = False,
    overlap: bool = True,
) -> bool:
    """Run the whole reproduction (see the module docstring).  Returns True when every gait
    converged, validated and survived the replay (and the amble kept its speed).  ``overlap``:
    validate and replay each gait on a second thread while the next one is solved (False: one
    stage after another, for solve times measured with nothing else running)."""
    from tqdm.auto import tqdm

    from qdz.sim.plots import plot_all
    from qdz.sim.replay import replay
    from qdz.sim.validation import validate
    from qdz.workflows.pipeline import (
        full_start,
        machine_info,
        nlp_for,
        robot_for,
        solve_spec,
        write_solution,
    )

    if isinstance(formulations, str):
        formulations = [f.strip() for f in formulations.split(",") if f.strip()]
    for f in formulations or []:
        if f not in ("decomposed", "full"):
            raise InputError(None, "--formulations", f, "must be 'decomposed' or 'full'")
    if not seconds > 0:
        raise InputError(None, "--seconds", seconds, "must be positive")
    specs = [load_spec(f) for f in find_specs(configs)]  # every spec is checked before any compute
    out = Path(out)
    if formulations:  # every spec with each formulation given
        jobs = [
            (s.replace(formulation=f), out / (s.name if f == s.formulation else f"{s.name}-{f}"))
            for s in specs
            for f in formulations
        ]
    else:  # every spec with its own formulation
        jobs = [(s, out / s.name) for s in specs]
    # Decomposed gaits first: a full-body spec with the same gait as a decomposed one is solved
    # twice, from qdz's guess (the paper's baseline, ref. [22]) and refined from the decomposed
    # solution (qdz.workflows.pipeline.full_start), which is feasible for it.
    jobs.sort(key=lambda j: j[0].formulation != "decomposed")
    decomposed = {_gait_key(s): d.name for s, d in jobs if s.formulation == "decomposed"}
    refined = {
        d.name: (decomposed[_gait_key(s)], out / f"{d.name}-from-{decomposed[_gait_key(s)]}")
        for s, d in jobs
        if s.formulation == "full" and _gait_key(s) in decomposed
    }
    if not force:
        for path in (
            [d for _, d in jobs]
            + [d for _, d in refined.values()]
            + [out / "report.md", out / "summary.json"]
        ):
            if path.exists():
                raise InputError(
                    path, None, None, "already exists; pass --force to replace the results"
                )
    out.mkdir(parents=True, exist_ok=True)

    gaits = {}
    bar = tqdm(
        total=3 * (len(jobs) + len(refined)), desc="reproduce", unit="task", dynamic_ncols=True
    )

    def check(spec, robot, gait_dir, sol, start, baseline):
        """Validate, replay and plot one solved gait; its row of the report."""
        label = gait_dir.name
        val = validate(sol.gait, robot)
        (gait_dir / "validation.json").write_text(json.dumps(val.to_dict(), indent=2) + "\n")
        bar.update()
        bar.set_postfix_str(f"{label}: replay {seconds:g} s")
        rep = replay(sol.gait, robot, seconds, video=gait_dir / "replay.mp4" if video else None)
        figures = plot_all(sol.gait, rep, gait_dir / "replay")
        (gait_dir / "replay.json").write_text(
            json.dumps({**rep.to_dict(), "figures": figures}, indent=2) + "\n"
        )
        bar.update()
        speed_ok = True
        if abs(spec.speed) > 0:
            speed_ok = abs(rep.speed - spec.speed) <= SPEED_TOLERANCE * abs(spec.speed)
        tqdm.write(
            f"{label}: {sol.status} in {sol.iterations} it ({sol.timings['solve_s']:.2f} s), "
            f"validation {'passed' if val.passed else 'FAILED'}, replay "
            f"{'no fall' if not rep.fell else f'FELL at {rep.survived:.2f} s'}, speed "
            f"{rep.speed:+.3f} m/s"
        )
        return {
            "name": spec.name,
            "label": label,
            "formulation": spec.formulation,
            "dir": gait_dir.name,
            "start": start,
            "baseline": baseline,
            "robot": robot.name,
            "paper_robot": robot.config.paper,
            # The solved gait-cycle frequency (a spec may give a range for the solver to choose).
            "frequency": 1.0 / (2.0 * sol.gait.period),
            "period": sol.gait.period,
            "clearance": spec.clearance_min,
            "speed": spec.speed,
            "status": sol.status,
            "converged": sol.converged,
            "iterations": sol.iterations,
            "max_violation": sol.max_violation,
            "stationarity": sol.stationarity,
            "tol_violation": sol.gait.solver_options.get("tol_violation"),
            "objective": sol.objective,
            **{k: sol.timings[k] for k in ("compile_s", "solve_s", "total_s")},
            "validated": val.passed,
            "failed_checks": [c.name for c in val.checks if not c.passed],
            "dynamics_residual": next(c.value for c in val.checks if c.name == "dynamics"),
            "impact_map_error": val.impact.dq_plus_error,
            "off_ansatz": None if np.isnan(val.impact.off_ansatz) else val.impact.off_ansatz,
            "planned_torque_mean": val.torque_mean.tolist(),
            "planned_torque_peak": float(np.max(val.torque_peak)),
            "survived": rep.survived,
            "fell": rep.fell,
            "fall_reason": rep.reason,
            "replay_speed": rep.speed,
            "speed_ok": speed_ok,
            "height_band": list(rep.height_band),
            "roll_band": list(rep.roll_band),
            "pitch_band": list(rep.pitch_band),
            "replay_torque_mean": rep.torque_mean.tolist(),
            "touchdown_ms": rep.touchdown_summary()["mean_ms"],
            "contact_timeconst": rep.contact_timeconst,
            "gains": {"kp": list(rep.kp), "kd": list(rep.kd)},
            "figures": {k: os.path.relpath(v, out) for k, v in figures.items()},
        }

    # The solves run here one after another (one compiled program serves them); each solved gait's
    # validation, replay and figures run on one worker thread while the next gait is solved
    # (``overlap``): the solve is one XLA call that releases the GIL, and the replay is MuJoCo and
    # NumPy, so on two cores they take about the time of the longer of the two.  A video is
    # rendered on the main thread (an OpenGL context may be bound to it).
    overlap = overlap and not video
    rows = []
    with (
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="qdz-replay")
        if overlap
        else nullcontext() as pool
    ):

        def run(spec, gait_dir, start="guess", z0=None, baseline=False):
            label = gait_dir.name
            bar.set_postfix_str(f"{label}: solve")
            sol = solve_spec(spec, solver=solver, z0=z0)
            write_solution(sol, gait_dir, force=True)
            gaits[label] = sol.gait
            bar.update()
            for r in rows:  # a failed check stops the run at once, not after the last solve
                if isinstance(r, Future) and r.done() and r.exception() is not None:
                    r.result()
            job = (spec, robot_for(spec), gait_dir, sol, start, baseline)
            rows.append(pool.submit(check, *job) if pool is not None else check(*job))

        for spec, gait_dir in jobs:
            # A gait with a refined full-body solve below is judged by that one.
            run(spec, gait_dir, baseline=gait_dir.name in refined)
            if gait_dir.name in refined:
                source, refined_dir = refined[gait_dir.name]
                z0 = full_start(nlp_for(spec), gaits[source], source)
                run(spec, refined_dir, start=f"from {source}", z0=z0)
        rows = [r.result() if isinstance(r, Future) else r for r in rows]
    bar.close()
    ok = all(
        r["converged"] and r["validated"] and not r["fell"] and r["speed_ok"]
        for r in rows
        if not r["baseline"]
    )
    summary = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "solver": solver,
        "seconds": seconds,
        "passed": ok,
        "gaits": rows,
    }
    _write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    _write(out / "report.md", report_markdown(summary))
    print(f"report: {out / 'report.md'}  ({'all gaits passed' if ok else 'SOME GAITS FAILED'})")
    return ok


def _gait_key(spec) -> str:
    """What a spec asks for, apart from its name and formulation (the same gait in both)."""
    d = {
        k: v
        for k, v in spec.to_dict().items()
        if k not in ("name", "description", "formulation", "file")
    }
    return json.dumps(d, sort_keys=True, default=str)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _paper_name(name: str) -> str:
    """The Table I gait a spec reproduces (``gait4_full`` is gait 4 with the full-body NLP)."""
    return name[: -len("_full")] if name.endswith("_full") else name


def _paper(table: dict, row: dict):
    """The paper's numbers for this row's gait, or None: another robot than the paper's (its robot
    config's ``paper: true``), or not a paper gait.  Rows written before robots were recorded are
    the paper's."""
    if not row.get("paper_robot", True):
        return None
    return table.get(_paper_name(row["name"]))


def _gains(row: dict) -> str:
    """The PD gains a row was replayed with, 'k_p a/b/c, k_d d/e/f' (hip roll, hip pitch, knee)."""
    g = row.get("gains")
    if g is None:
        return "-"
    return (
        "k_p "
        + "/".join(f"{v:g}" for v in g["kp"])
        + ", k_d "
        + "/".join(f"{v:g}" for v in g["kd"])
    )


def _violation(row: dict) -> str:
    """A Table I cell: the largest violation and, where recorded, the tolerance it was held to."""
    tol = row.get("tol_violation")
    return f"{row['max_violation']:.1e}" + ("" if tol is None else f" ({tol:.0e})")


def report_markdown(summary: dict) -> str:
    """report.md from the summary (Tables I and II beside the paper's)."""
    rows = summary["gaits"]
    m = summary["machine"]
    lines = [
        "# qdz reproduction of Ma & Ames (ICRA 2020)",
        "",
        f"Date {summary['date']}; machine: {m['processor']}, {m['cpu_count']} CPUs, "
        f"{m['platform']}, "
        f"Python {m['python']}, jax {m['jax']} ({m['backend']}), BLAS threads "
        f"{m.get('blas_threads') or 'default'}; "
        f"solver: {summary['solver']}; replay "
        f"{summary['seconds']:g} s per gait. Overall: "
        f"**{'PASSED' if summary['passed'] else 'FAILED'}**.",
        "",
        "Frequency is the gait-cycle frequency: a cycle is two steps, so the step lasts "
        "T = 1 / (2 f) (see `qdz.gait.spec`).",
        "",
        "## Table I: gait generation",
        "",
        "| gait | formulation | start | frequency (Hz) | T (s) | clearance (cm) | speed (m/s) | "
        "status | "
        "max violation (tolerance) | iterations | solve (s) | compile (s) | paper: IPOPT "
        "iterations | "
        "paper: IPOPT (s) | paper: NLP (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = _paper(TABLE_I, r)
        paper = f"{p[2]} | {p[3]:.2f} | {p[4]:.2f}" if p else "- | - | -"
        lines.append(
            f"| {r['label']} | {r['formulation']} | {r.get('start', 'guess')} | "
            f"{r['frequency']:.3g} | {r['period']:.4f} | "
            f"{100 * r['clearance']:.3g} | {r['speed']:g} | {r['status']} | {_violation(r)} | "
            f"{r['iterations']} | "
            f"{r['solve_s']:.2f} | {r['compile_s']:.1f} | {paper} |"
        )
    lines += [
        "",
        "Max violation: the largest constraint violation in the NLP's scaled rows (forces by m g, "
        "momenta by m sqrt(g l)), and the tolerance the gait was solved to: qdz's gait default "
        "1e-6, or "
        "the spec's own (the amble: the paper's 1e-5, Sec. IV; configs/paper/amble.yaml says why).",
        "",
        "Solve time excludes compilation; the compile column is 0 when a compiled program was "
        "reused "
        "(same formulation, node count and iteration caps). A full-body spec whose gait a "
        "decomposed spec also asks for "
        "is solved twice: from qdz's guess (the paper's full-body baseline, ref. [22], for the "
        "timing "
        "comparison) and refined from the decomposed solution (start 'from ...'), which is "
        "feasible for "
        "the full-body NLP; the refined gait is the one the overall verdict judges.",
        "",
        "## Validation against the full quadruped (MuJoCo C, Fig. 5)",
        "",
        "Impact map: eq. (2) solved for the post-impact velocity from the plan's pre-impact state "
        "(qdz.sim.validation.ImpactMap): its largest difference from the plan's, and for a "
        "decomposed gait how "
        "far it takes the rear legs off the ansatz q_r = A q_f (m/s or rad/s; reported, not a "
        "check).",
        "",
        "| gait | formulation | eq. (1) residual / (m g) | max planned \\|u\\| (N m) | impact map: "
        "q'+ against "
        "the plan | off the ansatz | checks |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        checks = "all passed" if r["validated"] else "failed: " + ", ".join(r["failed_checks"])
        imp = r.get("impact_map_error")
        off = r.get("off_ansatz")
        lines.append(
            f"| {r['label']} | {r['formulation']} | {r['dynamics_residual']:.1e} | "
            f"{r['planned_torque_peak']:.1f} | {'-' if imp is None else f'{imp:.1e}'} | "
            f"{'-' if off is None else f'{off:.1e}'} | {checks} |"
        )
    timeconsts = sorted(
        {f"{r['contact_timeconst']:g}" for r in rows if r.get("contact_timeconst") is not None}
    )
    lines += [
        "",
        "## Replay under the PD law (22), Table II",
        "",
        "Gains: each robot config's (`replay:`; the paper's k_p = 230, 230, 300 and k_d = 5 for "
        "hip roll, hip pitch, knee where it sets none), per row below. Mean |u| in N m as qdz / "
        "paper's MuJoCo / paper's experiment (the paper's robot only).",
        "",
        "Touchdown: the striking toes' mean touchdown time less the planned strike k T (ms; - is "
        "early; "
        "qdz.sim.replay).",
        "",
        "Contact: the robot's scene"
        + (f" (time constant {', '.join(timeconsts)} s)" if timeconsts else "")
        + ". The plans assume a rigid contact and impact; a moving gait's replayed speed depends "
        "on the contact's softness (`qdz replay --contact-timeconst`; "
        "docs/decisions.md#replay-contact-softness).",
        "",
        "| gait | formulation | survived (s) | speed (m/s) | touchdown (ms) | base height (m) | "
        "roll (rad) | "
        "pitch (rad) | gains | HR | HP | K |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sim, exp = _paper(TABLE_II_MUJOCO, r), _paper(TABLE_II_EXPERIMENT, r)
        cells = []
        for k in range(3):
            ours = f"{r['replay_torque_mean'][k]:.2f}"
            cells.append(ours + (f" / {sim[k]:.2f} / {exp[k]:.2f}" if sim else ""))
        fell = (
            f"{r['survived']:.2f} (fell: {r['fall_reason']})"
            if r["fell"]
            else f"{r['survived']:.1f}"
        )
        td = "n/a" if r.get("touchdown_ms") is None else f"{r['touchdown_ms']:+.1f}"
        lines.append(
            f"| {r['label']} | {r['formulation']} | {fell} | {r['replay_speed']:+.3f} | {td} | "
            f"{r['height_band'][0]:.3f}..{r['height_band'][1]:.3f} | "
            f"{r['roll_band'][0]:+.3f}..{r['roll_band'][1]:+.3f} | "
            f"{r['pitch_band'][0]:+.3f}..{r['pitch_band'][1]:+.3f} | {_gains(r)} | "
            f"{' | '.join(cells)} |"
        )
    lines += ["", "## Figures", ""]
    for r in rows:
        figs = ", ".join(f"[{k}]({v})" for k, v in r["figures"].items())
        lines.append(f"* {r['label']}: {figs}")
    return "\n".join(lines) + "\n"
