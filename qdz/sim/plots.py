"""Figures of a gait and its replay, as PNG (matplotlib's Agg back end, no display needed).

* :func:`plot_joints` - planned references against the simulated joints (the paper's Fig. 5, left);
* :func:`plot_grf` - planned ground reaction forces against the simulated contact forces (Fig. 5,
  right);
* :func:`plot_phase` - phase portraits theta' against theta of one leg's three joints, planned
  orbit against simulation (Fig. 7).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from qdz.gait.files import Gait
from qdz.sim.replay import JOINT_TYPES, Replay

LEGS = ("FL (0)", "RL (1)", "FR (2)", "RR (3)")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    os.replace(tmp, path)
    _plt().close(fig)
    return path


def _window(rep: Replay, gait: Gait, steps: int = 4):
    s = rep.series
    return s["t"] <= steps * gait.period + 1e-9


def plot_joints(gait: Gait, rep: Replay, path, steps: int = 4) -> Path:
    """12 panels (legs x joint types): reference B(t) and simulated theta over ``steps`` steps."""
    plt = _plt()
    s = rep.series
    m = _window(rep, gait, steps)
    fig, axes = plt.subplots(3, 4, figsize=(14, 7), sharex=True)
    for leg in range(4):
        for k in range(3):
            j = 3 * leg + k
            ax = axes[k, leg]
            ax.plot(s["t"][m], s["ref"][m, j], "r-", lw=1.5, label="planned B(t)")
            ax.plot(s["t"][m], s["theta"][m, j], "g--", lw=1.2, label="MuJoCo")
            if leg == 0:
                ax.set_ylabel(f"{JOINT_TYPES[k]} (rad)")
            if k == 0:
                ax.set_title(LEGS[leg])
            if k == 2:
                ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    name = gait.metadata.get("spec", {}).get("name", "gait")
    fig.suptitle(f"{name}: joint references and replay (PD law 22)")
    return _save(fig, path)


def plot_grf(gait: Gait, rep: Replay, path, steps: int = 4) -> Path:
    """Vertical ground reaction force per toe: planned (relabeled every step) against MuJoCo."""
    plt = _plt()
    s = rep.series
    m = _window(rep, gait, steps)
    T = gait.period
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    perm = np.array([2, 3, 0, 1])  # relabeling swaps legs 0 <-> 2 and 1 <-> 3
    for leg in range(4):
        ax = axes[leg]
        for k in range(steps):
            src = leg if k % 2 == 0 else perm[leg]
            ax.plot(
                k * T + gait.t,
                gait.grf[:, src, 2],
                "r.-",
                lw=1.5,
                label="planned" if k == 0 else None,
            )
        ax.plot(s["t"][m], s["grf"][m, leg, 2], "g-", lw=0.8, label="MuJoCo")
        ax.set_ylabel(f"{LEGS[leg]}\nf_z (N)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("vertical ground reaction forces")
    return _save(fig, path)


def plot_phase(gait: Gait, rep: Replay, path, leg: int = 0) -> Path:
    """Phase portraits (theta, theta') of one leg's joints: the planned two-step orbit and the
    whole simulated run (the paper's Fig. 7)."""
    plt = _plt()
    s = rep.series
    tt = np.linspace(0.0, 2 * gait.period, 400, endpoint=False)
    ref, dref = gait.reference(tt)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for k in range(3):
        j = 3 * leg + k
        ax = axes[k]
        ax.plot(s["theta"][:, j], s["dtheta"][:, j], "g-", lw=0.5, alpha=0.7, label="MuJoCo")
        ax.plot(ref[:, j], dref[:, j], "r-", lw=2, label="planned")
        ax.set_xlabel(f"{JOINT_TYPES[k]} (rad)")
        ax.set_ylabel("rate (rad/s)")
        ax.set_title(f"{LEGS[leg]} {JOINT_TYPES[k]}")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"phase portraits over {rep.survived:.1f} s")
    return _save(fig, path)


def plot_all(gait: Gait, rep: Replay, directory) -> dict[str, str]:
    """All three figures into ``directory``; returns name -> path."""
    directory = Path(directory)
    return {
        "joints": os.fspath(plot_joints(gait, rep, directory / "joints.png")),
        "grf": os.fspath(plot_grf(gait, rep, directory / "grf.png")),
        "phase": os.fspath(plot_phase(gait, rep, directory / "phase.png")),
    }


def plot_survival(rows: list[dict], directory) -> list[Path]:
    """The robustness study's figures (:mod:`qdz.workflows.robustness`): per perturbation kind,
    survival rate against level, one line per gait x controller (``survival_<kind>.png``); and
    the mean |speed error| of the surviving rollouts against level (``speed_error_<kind>.png``).
    """
    plt = _plt()
    kinds = sorted({r["kind"] for r in rows} - {"nominal"})
    pairs = sorted({(r["gait"], r["controller"]) for r in rows})
    paths = []
    for kind in kinds:
        for key, label, name in (
            ("rate", "survival rate", "survival"),
            ("speed_error", "mean |speed error| (m/s)", "speed_error"),
        ):
            fig, ax = plt.subplots(figsize=(6.0, 4.0))
            for g, c in pairs:
                pts = sorted(
                    (r["level"], r[key])
                    for r in rows
                    if r["gait"] == g
                    and r["controller"] == c
                    and r["kind"] == kind
                    and r[key] is not None
                )
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, "o-", label=f"{Path(g).name} {c}")
            ax.set_xlabel(f"{kind} level")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
            paths.append(_save(fig, Path(directory) / f"{name}_{kind}.png"))
    return paths
