"""A gait library on disk: its manifest, the lock of its one writer, and the merge of libraries.

A library ``LIB`` (written by :func:`qdz.workflows.sweep.run_sweep`) holds

* ``LIB/manifest.json``: the sweep config's identity (every number that decides a result, and its
  SHA-256), the axes, and every grid point with its ``params``, ``status`` (the solver's status
  name, ``PENDING`` until solved) and ``path`` (its gait directory, relative to LIB), with the
  solver statistics (iterations, worst constraint block) and, after ``qdz replay-library``, the
  replay's survival and speed.  A shard's library (``qdz sweep --shard I/N``) also names its
  ``shard``: it lists the whole grid but solves only its own points.
* ``LIB/gaits/pNNNN/``: one gait directory per solved point (:func:`qdz.gait.files.save_gait`),
  plus ``z.npy``, the NLP's solution vector (the warm starts read it).
* ``LIB/.lock``: who writes the library now (see :func:`lock_library`).

Every commit rewrites the manifest atomically (temporary file, fsync, rename): a point is
finished exactly when the manifest says so.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import fcntl
import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
GAITS = "gaits"
Z_FILE = "z.npy"
#: A converged point's multipliers, besides its z: ``eq`` (m_e,) and ``ineq`` (m_i + 2 n,), the
#: solver's final :attr:`~qdz.solver.Result.multipliers_eq` and ``multipliers_ineq`` (an ``.npz``
#: read with ``allow_pickle=False``).  A learned model trained on them gives a start its
#: multipliers too (:mod:`qdz.learn`, docs/decisions.md#learned-multipliers).
MULTIPLIERS_FILE = "multipliers.npz"
LOCK = ".lock"
FORMAT = "qdz-gait-library"
FORMAT_VERSION = 1
PENDING = "PENDING"


def _digest(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON to ``path`` atomically: a temporary file in the same directory, fsync, rename,
    then fsync of the directory (so the rename itself survives a crash)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps(data, indent=1, allow_nan=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(path: Path) -> None:
    dfd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def read_manifest(lib: str | os.PathLike) -> dict:
    """LIB/manifest.json, checked for its format and keys (an :class:`InputError` otherwise)."""
    from qdz.errors import InputError

    file = Path(lib) / MANIFEST
    if not file.is_file():
        raise InputError(file, None, None, "not found: not a gait library (qdz sweep writes one)")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(file, None, None, f"not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(
            file,
            "format",
            data.get("format") if isinstance(data, dict) else None,
            f"must be '{FORMAT}'",
        )
    for key in ("identity", "identity_sha256", "axes", "points"):
        if key not in data:
            raise InputError(file, key, None, "required key is missing")
    return data


def changes(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += changes(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else str(k))
        return out
    return [] if old == new else [prefix or "(all)"]


def check_identity(file: Path, man: dict, ident: dict, what: str, remedy: str) -> None:
    """Refuse (an :class:`InputError` naming the first changed key) unless ``man`` was made with
    the identity ``ident``."""
    from qdz.errors import InputError

    if man["identity_sha256"] == _digest(ident) and man["identity"] == ident:
        return
    changed = changes(man["identity"], ident)
    more = ", ..." if len(changed) > 6 else ""
    raise InputError(
        file,
        changed[0] if changed else "identity",
        None,
        f"{what} (changed: {', '.join(changed[:6])}{more}); {remedy}",
    )


def is_empty_dir(lib: Path) -> bool:
    """True for a directory holding nothing but (at most) a library lock."""
    return lib.is_dir() and all(p.name == LOCK for p in lib.iterdir())


def point_dir(index: int, size: int) -> str:
    return f"{GAITS}/p{index:0{max(4, len(str(size - 1)))}d}"


def clean_leftovers(lib: Path) -> None:
    """Remove what a killed writer left: temporary gait directories and manifest temp files."""
    gaits = lib / GAITS
    for d in list(gaits.iterdir()) if gaits.is_dir() else []:
        if d.name.startswith("."):
            shutil.rmtree(d, ignore_errors=True)
    for f in lib.glob(f".{MANIFEST}.*"):
        f.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------
# The writer's lock
# --------------------------------------------------------------------------------------------
def _holder_text(holder: dict) -> str:
    return (
        f"pid {holder.get('pid')} on host {holder.get('host')} since {holder.get('started')}"
        f" ({holder.get('command')})"
    )


def _read_holder(fd: int) -> dict | None:
    raw = os.pread(fd, 1 << 16, 0)
    if not raw.strip():
        return None
    try:
        holder = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {"pid": None, "host": None, "started": None, "command": "unreadable lock"}
    return holder if isinstance(holder, dict) else None


def read_lock(lib: str | os.PathLike) -> tuple[str, dict] | None:
    """Who holds or held the library's lock, without taking it: ('held', holder) while a writer
    runs, ('stale', holder) when the last writer was killed before it let go, None otherwise."""
    file = Path(lib) / LOCK
    try:
        fd = os.open(file, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        holder = _read_holder(fd)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return "held", holder or {}
        fcntl.flock(fd, fcntl.LOCK_UN)
        return ("stale", holder) if holder else None
    finally:
        os.close(fd)


@contextlib.contextmanager
def lock_library(lib: str | os.PathLike, command: str | None = None) -> Iterator[dict | None]:
    """Hold ``LIB/.lock`` for as long as the block runs: the library's one writer.

    The lock is the kernel's ``flock`` on that file, so it ends with its process however that
    ends (a hard kill too), and it works across the hosts of a network file system that supports
    it (NFSv4, Lustre, GPFS and BeeGFS map it onto their own locks).  The file names the holder
    (pid, host, start time, command).  A second writer is refused with an :class:`InputError`
    naming the holder.  A lock file still naming a holder whose ``flock`` is gone is a *stale*
    lock (its writer was killed): it is taken over, and the block receives the old holder (None
    otherwise) so that the caller reports it.  When the block ends (an error too) the file is
    emptied, not removed (removing it would let a third writer lock a new file while a second
    holds the old one).
    """
    from qdz.errors import InputError

    lib = Path(lib)
    if lib.exists() and not lib.is_dir():
        raise InputError(lib, None, None, "exists and is not a directory")
    lib.mkdir(parents=True, exist_ok=True)
    file = lib / LOCK
    fd = os.open(file, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd) or {}
            raise InputError(
                file,
                "pid",
                holder.get("pid"),
                f"the library is being written by {_holder_text(holder)}: one writer at a time"
                " (wait for it, stop it, or sweep into another --out and merge with"
                " qdz library merge)",
            ) from None
        except OSError as exc:
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP):
                raise InputError(
                    file, None, None, f"this file system cannot lock files ({exc.strerror})"
                ) from None
            raise
        stale = _read_holder(fd)
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _now(),
            "command": command or " ".join(["qdz", *sys.argv[1:]]),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
        os.fsync(fd)
        try:
            yield stale
        finally:  # an error ends the writer too: only a killed writer leaves its name behind
            os.ftruncate(fd, 0)
            os.fsync(fd)
    finally:
        os.close(fd)  # closing the last descriptor releases the flock


def stale_lock_text(lib: str | os.PathLike, holder: dict) -> str:
    return (
        f"qdz: {Path(lib) / LOCK}: took over the stale lock of {_holder_text(holder)}: that"
        " writer is gone; its committed points are kept and its unfinished batch is solved again"
    )


# --------------------------------------------------------------------------------------------
# Merge
# --------------------------------------------------------------------------------------------
def _z_bytes(lib: Path, point: dict) -> bytes:
    return (lib / point["path"] / Z_FILE).read_bytes()


def _merge_target(out: Path, first: tuple[Path, dict]) -> dict:
    """The target's manifest: the existing one, or a new one with the first source's identity,
    axes and points (all pending), without a shard."""
    from qdz.errors import InputError

    src, man = first
    if (out / MANIFEST).exists():
        target = read_manifest(out)
        check_identity(
            out / MANIFEST,
            target,
            man["identity"],
            f"this library was made by a different sweep config than {src}",
            "merge into a new directory",
        )
        return target
    if out.exists() and not is_empty_dir(out):
        raise InputError(out, None, None, "exists, is not empty and has no manifest.json")
    keep = ("format", "version", "name", "description", "config", "identity", "identity_sha256")
    target = {k: man[k] for k in keep if k in man}
    target.update(
        axes=man["axes"],
        shape=man.get("shape"),
        created=_now(),
        batches=[],
        merged=[],
        points=[
            {k: p[k] for k in ("index", "grid_index", "params")} | {"status": PENDING, "path": None}
            for p in man["points"]
        ],
    )
    return target


def _merge_plan(target: dict, out: Path, sources: list[tuple[Path, dict]]) -> list[list[dict]]:
    """For each source, the points it gives the target: finished there, pending in the target and
    in every source before it.  A point finished in two places with different solutions is a
    conflict: refused before anything is copied (results are never overwritten)."""
    from qdz.errors import InputError

    have: dict[int, tuple[Path, dict]] = {
        p["index"]: (out, p) for p in target["points"] if p["status"] != PENDING
    }
    plan = []
    for src, man in sources:
        take = []
        for p in man["points"]:
            if p["status"] == PENDING:
                continue
            if p["index"] in have:
                where, q = have[p["index"]]
                if _z_bytes(where, q) != _z_bytes(src, p):
                    raise InputError(
                        src / MANIFEST,
                        f"points[{p['index']}]",
                        p["params"],
                        f"is finished here and in {where} with different solutions: merge"
                        " refuses to choose one",
                    )
                continue
            have[p["index"]] = (src, p)
            take.append(p)
        plan.append(take)
    return plan


def _copy_point(src: Path, out: Path, p: dict) -> None:
    """Copy a point's gait directory into ``out``: into a hidden directory, then renamed (a
    directory already there is an interrupted merge's, unlisted in the manifest: replaced)."""
    dest = out / p["path"]
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    shutil.copytree(src / p["path"], tmp, dirs_exist_ok=True)
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(tmp, dest)


def merge_libraries(out: str | os.PathLike, sources: Sequence[str | os.PathLike]) -> dict:
    """Merge the finished points of ``sources`` (shards of one sweep, or any libraries of the same
    sweep config: the same identity) into the library ``out`` (new, or made by that config).

    Points finished in ``out`` stay as they are; a point finished in two places must have the
    same solution (byte for byte), else the merge is refused before it copies anything.  Each
    source is committed on its own (resumable: a rerun finds the copied points finished).
    Returns {source: points taken}."""
    from qdz.errors import InputError

    out = Path(out)
    if not sources:
        raise InputError(None, "sources", None, "give one or more libraries to merge")
    srcs = [(Path(s), read_manifest(s)) for s in sources]
    for src, man in srcs:
        if src.resolve() == out.resolve():
            raise InputError(src, None, None, "is the merge's --out library itself")
        check_identity(
            src / MANIFEST,
            man,
            srcs[0][1]["identity"],
            f"this library was made by a different sweep config than {srcs[0][0]}",
            "only libraries of one sweep config merge",
        )
    taken: dict[str, int] = {}
    with lock_library(out, command=f"qdz library merge --out {out}") as stale:
        if stale:
            print(stale_lock_text(out, stale), file=sys.stderr)
        target = _merge_target(out, srcs[0])
        clean_leftovers(out)
        plan = _merge_plan(target, out, srcs)
        for (src, man), take in zip(srcs, plan):
            _merge_source(target, out, src, man, take)
            taken[os.fspath(src)] = len(take)
    return taken


def _merge_source(target: dict, out: Path, src: Path, man: dict, take: list[dict]) -> None:
    """Copy one source's points into ``out`` and commit them, with the source's batches that
    solved them (renumbered; ``source`` and ``shard`` say where they ran)."""
    batch_map: dict[int, int] = {}
    for b in man.get("batches", []):
        if any(p.get("batch") == b["index"] for p in take):
            batch_map[b["index"]] = len(target["batches"])
            target["batches"].append(
                {
                    **b,
                    "index": batch_map[b["index"]],
                    "source": os.fspath(src),
                    "shard": man.get("shard"),
                }
            )
    for p in take:
        _copy_point(src, out, p)
        q = dict(p)
        if "batch" in q:
            q["batch"] = batch_map.get(q["batch"])
        target["points"][p["index"]] = q
    target.setdefault("merged", []).append(
        {
            "source": os.fspath(src),
            "shard": man.get("shard"),
            "points": len(take),
            "finished": _now(),
        }
    )
    if take:
        _fsync_dir(out / GAITS)
    write_json_atomic(out / MANIFEST, target)
