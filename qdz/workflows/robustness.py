"""The robustness study (``qdz robustness GAIT_DIR... --config FILE``): every gait under every
controller (:mod:`qdz.sim.controllers`) and every perturbation (:mod:`qdz.sim.perturb`) at each
level and seed, replayed in MuJoCo C in parallel processes (spawn), with a progress bar.

The config (``configs/experiments/robustness.yaml``)::

    seconds: 3.0                        # each rollout (s)
    seeds: 20                           # seeds 0 .. seeds - 1 at every level
    controllers: [pd, pd-feedforward, hzd]
    perturbations:                      # kind: {levels: [...], and the kind's options}
      push: {levels: [2, 4, 6], direction: random, start: 1.0}
      payload: {levels: [3, 6], com_box: [0.1, 0.05, 0.05]}
      ...

A rollout *survives* when it does not fall (:func:`qdz.sim.replay.replay`'s criteria) within
``seconds``.  Every gait x controller is also replayed once unperturbed (deterministic: one seed).
The output directory holds ``rollouts.json`` (every rollout), ``survival.json`` (the survival rate
and mean speed error per gait x controller x kind x level), ``plots/`` (survival against level per
kind; speed error per kind) and ``report.md``; an existing directory is refused unless ``force``.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import shutil
import time
from pathlib import Path

import numpy as np

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.sim.controllers import CONTROLLERS
from qdz.sim.perturb import KINDS, NOMINAL

#: The survival rate at which a push counts as survived (the issue's 95 %).
SURVIVAL_TARGET = 0.95
#: Options each kind accepts besides ``levels``.
KIND_OPTIONS = {"push": {"direction", "start"}, "payload": {"com_box"}}
#: Rollouts sent to a worker at a time: a rollout of 3 s takes about 1 s of CPU, so batches of 4
#: keep the inter-process traffic (a few kB a rollout) negligible and the progress bar live.
CHUNKSIZE = 4

_CACHE: dict = {}  # per worker process: gait directory -> (gait, robot)


def load_study(path: str | os.PathLike) -> dict:
    """The study config, checked; one InputError naming the file, key and value otherwise."""
    data = load_yaml(path)
    check_keys(path, data, "", {"perturbations"}, {"seconds", "seeds", "controllers", "workers"})
    seconds = float(expect(path, "seconds", data.get("seconds", 3.0), (int, float), "a number"))
    if not seconds > 0:
        raise InputError(path, "seconds", seconds, "must be positive")
    seeds = expect(path, "seeds", data.get("seeds", 20), int, "an integer")
    if seeds < 1:
        raise InputError(path, "seeds", seeds, "must be at least 1")
    controllers = expect(
        path, "controllers", data.get("controllers", list(CONTROLLERS)), list, "a list"
    )
    for i, c in enumerate(controllers):
        if c not in CONTROLLERS:
            raise InputError(
                path, f"controllers[{i}]", c, "must be one of " + ", ".join(CONTROLLERS)
            )
    kinds = expect(path, "perturbations", data["perturbations"], dict, "a mapping")
    out = {}
    for kind, spec in kinds.items():
        if kind not in KINDS:
            raise InputError(
                path, f"perturbations.{kind}", kind, "must be one of " + ", ".join(KINDS)
            )
        key = f"perturbations.{kind}"
        expect(path, key, spec, dict, "a mapping with levels")
        check_keys(path, spec, key, {"levels"}, KIND_OPTIONS.get(kind, set()))
        levels = expect(path, f"{key}.levels", spec["levels"], list, "a list of numbers")
        for i, v in enumerate(levels):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(path, f"{key}.levels[{i}]", v, "must be a finite number")
        out[kind] = {**spec, "levels": [float(v) for v in levels]}
    return {
        "seconds": seconds,
        "seeds": seeds,
        "controllers": controllers,
        "perturbations": out,
        "workers": data.get("workers"),
    }


def jobs(gait_dirs, study: dict) -> list[dict]:
    """Every rollout of the study: the nominal replay per gait x controller, then every kind x
    level x seed."""
    out = []
    for g in gait_dirs:
        for c in study["controllers"]:
            base = {"gait": os.fspath(g), "controller": c, "seconds": study["seconds"]}
            out.append({**base, "kind": "nominal", "level": 0.0, "seed": 0, "params": {}})
            for kind, spec in study["perturbations"].items():
                params = {k: v for k, v in spec.items() if k != "levels"}
                for level in spec["levels"]:
                    for seed in range(study["seeds"]):
                        out.append(
                            {**base, "kind": kind, "level": level, "seed": seed, "params": params}
                        )
    return out


def rollout(job: dict) -> dict:
    """One rollout (in a worker process): its job and its outcome, with its CPU and wall time
    (s).  The worker keeps each gait and robot it loads, and the robot's flat scene
    (:func:`qdz.sim.scene.scene_of`); the replay records no time series (the study reads none).
    """
    from qdz.gait.files import load_gait
    from qdz.sim.perturb import make
    from qdz.sim.replay import replay
    from qdz.workflows.pipeline import robot_of_gait

    start, cpu = time.perf_counter(), time.process_time()
    if job["gait"] not in _CACHE:
        gait = load_gait(job["gait"])
        _CACHE[job["gait"]] = (gait, robot_of_gait(gait, job["gait"]))
    gait, robot = _CACHE[job["gait"]]
    p = None
    if job["kind"] != "nominal":
        p = make(job["kind"], job["level"], job["seed"], gait, robot, job["params"])
    rep = replay(
        gait, robot, job["seconds"], controller=job["controller"], perturbation=p, record=False
    )
    return {
        **{k: v for k, v in job.items() if k != "params"},
        "survived": rep.survived,
        "fell": rep.fell,
        "reason": rep.reason,
        "speed": rep.speed,
        "planned_speed": gait.speed,
        "speed_error": rep.speed - gait.speed,
        "tracking_rms": float(np.sqrt(np.mean(rep.tracking_rms**2))),
        "resets": rep.resets,
        "perturbation": rep.perturbation,
        "cpu_s": time.process_time() - cpu,
        "wall_s": time.perf_counter() - start,
    }


def run_study(gait_dirs, config, out, *, workers=None, force=False, progress=True) -> dict:
    """Run the study of ``config`` on ``gait_dirs`` into the directory ``out`` (module
    docstring); returns the survival table's summary."""
    from tqdm.auto import tqdm

    study = load_study(config)
    out = Path(out)
    if out.exists():
        if not force:
            raise InputError(out, None, None, "already exists; pass --force to replace it")
        shutil.rmtree(out)
    for g in gait_dirs:
        if not (Path(g) / "gait.json").is_file():
            raise InputError(g, "GAIT_DIR", os.fspath(g), "is no gait directory (no gait.json)")
    todo = jobs(gait_dirs, study)
    workers = workers or study["workers"] or os.cpu_count() or 1
    start = time.perf_counter()
    results = []
    bar = tqdm(total=len(todo), desc="rollouts", unit="run", disable=not progress)
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        for r in ex.map(rollout, todo, chunksize=CHUNKSIZE):
            results.append(r)
            bar.update(1)
    bar.close()
    wall = time.perf_counter() - start
    return write_results(out, study, config, results, wall, workers)


def survival_table(results: list[dict]) -> list[dict]:
    """Survival rate and speed error per gait x controller x kind x level."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r["gait"], r["controller"], r["kind"], r["level"]), []).append(r)
    rows = []
    for (g, c, k, lv), rs in groups.items():
        alive = [r for r in rs if not r["fell"]]
        err = [abs(r["speed_error"]) for r in alive]
        rows.append(
            {
                "gait": g,
                "controller": c,
                "kind": k,
                "level": lv,
                "runs": len(rs),
                "survived": len(alive),
                "rate": len(alive) / len(rs),
                "speed_error": float(np.mean(err)) if err else None,
            }
        )
    return rows


def largest_push(rows: list[dict], gait: str, controller: str) -> float | None:
    """The largest push level (N s) survived at least :data:`SURVIVAL_TARGET` of the time, with
    every smaller level also survived so (the curve's first crossing); None if none."""
    levels = sorted(
        (r["level"], r["rate"])
        for r in rows
        if r["gait"] == gait and r["controller"] == controller and r["kind"] == "push"
    )
    best = None
    for level, rate in levels:
        if rate < SURVIVAL_TARGET:
            break
        best = level
    return best


def write_results(out: Path, study, config, results, wall: float, workers: int) -> dict:
    """rollouts.json, survival.json, plots/ and report.md in ``out``."""
    from qdz.sim.plots import plot_survival

    out.mkdir(parents=True)
    rows = survival_table(results)
    meta = {
        "config": os.fspath(config),
        "study": study,
        "wall_s": wall,
        "workers": workers,
        "rollouts": len(results),
    }
    _write_json(out / "rollouts.json", {**meta, "results": results})
    _write_json(out / "survival.json", {**meta, "table": rows})
    figures = plot_survival(rows, out / "plots")
    (out / "report.md").write_text(report(rows, meta, figures))
    return {"table": rows, "wall_s": wall, "figures": [os.fspath(f) for f in figures]}


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False, default=_plain))
    os.replace(tmp, path)


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def report(rows: list[dict], meta: dict, figures) -> str:
    """report.md: the nominal speeds, the largest push survived, the survival table."""
    study = meta["study"]
    pairs = sorted({(r["gait"], r["controller"]) for r in rows})
    lines = [
        "# Robustness study",
        "",
        f"{meta['rollouts']} rollouts of {study['seconds']:g} s, {study['seeds']} seeds a level, "
        f"{meta['workers']} worker processes, {meta['wall_s']:.0f} s wall; config "
        f"`{meta['config']}`.  A rollout survives when it does not fall within its duration.",
        "",
        "## Nominal replay and the largest push survived "
        f"{100 * SURVIVAL_TARGET:.0f} % of the time",
        "",
        "| gait | controller | nominal abs. speed error (m/s) | largest push (N s) |",
        "|---|---|---|---|",
    ]
    for g, c in pairs:
        nom = [
            r for r in rows if r["gait"] == g and r["controller"] == c and r["kind"] == "nominal"
        ]
        err = nom[0]["speed_error"] if nom and nom[0]["speed_error"] is not None else None
        push = largest_push(rows, g, c)
        top = max((r["level"] for r in rows if r["kind"] == "push"), default=None)
        shown = "-" if push is None else (f">= {push:g}" if push == top else f"{push:g}")
        lines.append(
            f"| {Path(g).name} | {c} | {'fell' if err is None else f'{err:.3f}'} | {shown} |"
        )
    lines += ["", "## Survival rate (%) per level", ""]
    for kind in [k for k in KINDS if any(r["kind"] == k for r in rows)]:
        levels = sorted({r["level"] for r in rows if r["kind"] == kind})
        lines += [
            f"### {kind} (nominal level {NOMINAL[kind]:g})",
            "",
            "| gait | controller | " + " | ".join(f"{v:g}" for v in levels) + " |",
            "|---|---|" + "---|" * len(levels),
        ]
        for g, c in pairs:
            rate = {
                r["level"]: r["rate"]
                for r in rows
                if r["gait"] == g and r["controller"] == c and r["kind"] == kind
            }
            cells = [f"{100 * rate[v]:.0f}" if v in rate else "-" for v in levels]
            lines.append(f"| {Path(g).name} | {c} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Figures", ""] + [f"![{Path(f).stem}](plots/{Path(f).name})" for f in figures]
    return "\n".join(lines) + "\n"
