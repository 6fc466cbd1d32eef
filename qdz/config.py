"""YAML configuration files: safe loading and strict validation.

Files are read with ``yaml.safe_load``.  Every check runs before any compute, and each failure is
one :class:`qdz.errors.InputError` naming the file, the key and the value.  Unknown keys are
refused (a typo must never be silently ignored).

Robot config (``configs/robots/*.yaml``)::

    name: vision60                  # optional, defaults to the file's stem
    asset: ../../assets/vision60/vision60.xml   # MJCF of the robot alone; relative to this file
    scene: ../../assets/vision60/scene.xml      # optional: robot plus floor, for simulation
    trunk: body                     # optional: the trunk body; default: the world's only child
    legs:                           # exactly four legs, in any order, under any labels
      FL: {joints: [fl_hip_roll, fl_hip_pitch, fl_knee], toe: toe0, end: front, side: left}
      ...
    velocity_limits: {hip_roll: 8.6, hip_pitch: 30.0, knee: 30.0}   # optional, rad/s
    replay:                         # optional: gains of the replay's PD law (22) per joint type
      kp: {hip_roll: 230, hip_pitch: 230, knee: 300}   # N m/rad; default the paper's
      kd: {hip_roll: 5, hip_pitch: 5, knee: 5}         # N m s/rad; default the paper's
      placement: [-0.45, 0.3]       # s; the hzd controller's foot-placement gains (x, y)
    paper: true                     # optional: the robot of the paper's Tables I and II

Leg indices follow the paper, whatever the order in the file: 0 = front-left, 1 = rear-left,
2 = front-right, 3 = rear-right.  ``joints`` lists hip roll, hip pitch and knee, in that order.

``velocity_limits``: the joints' speed limits |theta'| (rad/s) per joint type, the same for all four
legs; any of the three may be left out (no limit).  MJCF has no joint-velocity limit, so they live
here.  The gait NLP bounds every node's joint rates and the post-impact rates by them (the paper's
C5, "joint feasible space (q, q') in X"), and ``qdz validate`` checks them.

``replay``: the gains k_p, k_d of the PD law (22) that ``qdz replay`` applies, per joint type and
the same for all four legs; any of ``kp``, ``kd`` and of the three types may be left out, which
then keeps the paper's gains for the Vision 60 (:data:`PAPER_KP`, :data:`PAPER_KD`; Sec. IV).  A
lighter robot needs lower gains: the law's torque k_p e must stay inside its motors' limits.
``qdz replay --kp A,B,C --kd A,B,C`` overrides them.  k_p must be positive, k_d not negative.
``replay.placement``: the ``hzd`` controller's foot-placement gains [K_x, K_y] (s; the swing toe
lands K (v - v*) further along the trunk's velocity error, :class:`qdz.sim.controllers.
FootPlacement`), two finite numbers of either sign; where absent, the Vision 60's
(:data:`qdz.sim.controllers.K_PLACE`).

``paper``: true for the robot of Ma & Ames's Tables I and II (the Vision 60): ``qdz reproduce``
sets only that robot's gaits beside the paper's numbers (default false).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from qdz.errors import InputError

#: (end, side) -> paper leg index: the paper's legs 0 = front-left, 1 = rear-left, 2 = front-right,
#: 3 = rear-right.
LEG_INDEX = {("front", "left"): 0, ("rear", "left"): 1, ("front", "right"): 2, ("rear", "right"): 3}

#: The paper's PD gains (Sec. IV) per joint type (hip roll, hip pitch, knee), all legs: k_p in
#: N m/rad and k_d in N m s/rad, for the Vision 60.
PAPER_KP = (230.0, 230.0, 300.0)
PAPER_KD = (5.0, 5.0, 5.0)


def load_yaml(path: str | os.PathLike) -> dict:
    """Read a YAML mapping with ``yaml.safe_load``; a missing, unparsable or non-mapping file is an
    :class:`InputError`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, None, "file not found" if not path.exists() else "not a file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(path, None, None, f"YAML does not parse{where}: {problem}") from None
    except UnicodeDecodeError:
        raise InputError(path, None, None, "not a text file") from None
    if not isinstance(data, dict):
        raise InputError(path, None, type(data).__name__, "the top level must be a mapping of keys")
    return data


def check_keys(file, mapping: Mapping, prefix: str, required: set[str], optional: set[str]) -> None:
    """Refuse unknown and missing keys of one mapping; ``prefix`` is its dotted path."""
    for key in mapping:
        if key not in required | optional:
            known = ", ".join(sorted(required | optional))
            raise InputError(
                file, _join(prefix, key), mapping[key], f"unknown key (known keys: {known})"
            )
    for key in sorted(required):
        if key not in mapping:
            raise InputError(file, _join(prefix, key), None, "required key is missing")


def expect(file, key: str, value: Any, types: type | tuple, what: str) -> Any:
    """Check a value's type; ``bool`` passes only where ``bool`` is asked for."""
    allowed = types if isinstance(types, tuple) else (types,)
    if (isinstance(value, bool) and bool not in allowed) or not isinstance(value, allowed):
        raise InputError(file, key, value, f"must be {what}")
    return value


def _join(prefix: str, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


@dataclasses.dataclass(frozen=True)
class LegConfig:
    """One leg of the leg map: its label in the file, its paper index, joint names (hip roll, hip
    pitch, knee), toe (a site or foot-sphere geom name), and end/side."""

    label: str
    index: int
    joints: tuple[str, str, str]
    toe: str
    end: str
    side: str


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """A validated robot config.  ``legs`` is in the paper's order (index 0..3); ``replay_kp`` and
    ``replay_kd`` are the replay's PD gains per joint type (hip roll, hip pitch, knee);
    ``replay_placement`` the hzd controller's foot-placement gains (K_x, K_y), None for the
    default."""

    file: Path
    name: str
    asset: Path
    scene: Path | None
    trunk: str | None
    legs: tuple[LegConfig, LegConfig, LegConfig, LegConfig]
    velocity_limits: tuple[float, float, float] = (math.inf,) * 3
    replay_kp: tuple[float, float, float] = PAPER_KP
    replay_kd: tuple[float, float, float] = PAPER_KD
    replay_placement: tuple[float, float] | None = None
    paper: bool = False


def load_robot_config(path: str | os.PathLike) -> RobotConfig:
    """Parse and validate a robot config file (see the module docstring)."""
    path = Path(path)
    data = load_yaml(path)
    check_keys(
        path,
        data,
        "",
        {"asset", "legs"},
        {"name", "scene", "trunk", "velocity_limits", "replay", "paper"},
    )
    name = expect(path, "name", data.get("name", path.stem), str, "a string")
    asset = _asset_path(path, "asset", data["asset"])
    scene = _asset_path(path, "scene", data["scene"]) if "scene" in data else None
    trunk = expect(path, "trunk", data["trunk"], str, "a body name") if "trunk" in data else None

    legs_raw = data["legs"]
    if not isinstance(legs_raw, dict) or len(legs_raw) != 4:
        raise InputError(path, "legs", legs_raw, "must map exactly four leg labels to leg entries")
    legs: dict[int, LegConfig] = {}
    for label, entry in legs_raw.items():
        key = f"legs.{label}"
        if not isinstance(entry, dict):
            raise InputError(path, key, entry, "must be a mapping with joints, toe, end, side")
        check_keys(path, entry, key, {"joints", "toe", "end", "side"}, set())
        joints = entry["joints"]
        if not (
            isinstance(joints, list)
            and len(joints) == 3
            and all(isinstance(j, str) for j in joints)
        ):
            raise InputError(
                path,
                f"{key}.joints",
                joints,
                "must list three joint names: hip roll, hip pitch, knee",
            )
        toe = expect(path, f"{key}.toe", entry["toe"], str, "a site or foot-geom name")
        end = entry["end"]
        if end not in ("front", "rear"):
            raise InputError(path, f"{key}.end", end, "must be 'front' or 'rear'")
        side = entry["side"]
        if side not in ("left", "right"):
            raise InputError(path, f"{key}.side", side, "must be 'left' or 'right'")
        index = LEG_INDEX[(end, side)]
        if index in legs:
            raise InputError(
                path,
                f"{key}.end",
                end,
                f"two legs are {end}-{side} ({legs[index].label} and {label})",
            )
        legs[index] = LegConfig(str(label), index, tuple(joints), toe, end, side)
    names = [j for leg in legs.values() for j in leg.joints]
    for leg in legs.values():
        for j in leg.joints:
            if names.count(j) > 1:
                raise InputError(
                    path, f"legs.{leg.label}.joints", j, "joint named by more than one leg entry"
                )
    toes = [leg.toe for leg in legs.values()]
    for leg in legs.values():
        if toes.count(leg.toe) > 1:
            raise InputError(
                path, f"legs.{leg.label}.toe", leg.toe, "toe named by more than one leg"
            )
    optional = (
        {"velocity_limits": _velocity_limits(path, data["velocity_limits"])}
        if "velocity_limits" in data
        else {}
    )
    if "replay" in data:
        optional["replay_kp"], optional["replay_kd"] = _replay_gains(path, data["replay"])
        if isinstance(data["replay"], dict) and "placement" in data["replay"]:
            optional["replay_placement"] = _placement(path, data["replay"]["placement"])
    if "paper" in data:
        optional["paper"] = expect(path, "paper", data["paper"], bool, "true or false")
    return RobotConfig(
        path, name, asset, scene, trunk, tuple(legs[i] for i in range(4)), **optional
    )


#: The joint types of a leg, in the order of each leg's ``joints``.
JOINT_TYPES = ("hip_roll", "hip_pitch", "knee")


def _velocity_limits(path: Path, value: Any) -> tuple[float, float, float]:
    """``velocity_limits``: a mapping of joint types to positive speeds (rad/s); inf where
    absent."""
    if not isinstance(value, dict) or not value:
        raise InputError(
            path,
            "velocity_limits",
            value,
            f"must map joint types ({', '.join(JOINT_TYPES)}) to rad/s",
        )
    check_keys(path, value, "velocity_limits", set(), set(JOINT_TYPES))
    for kind, v in value.items():
        key = f"velocity_limits.{kind}"
        expect(path, key, v, (int, float), "a number (rad/s)")
        if not (v > 0 and math.isfinite(v)):
            raise InputError(path, key, v, "must be a positive, finite speed (rad/s)")
    return tuple(float(value.get(kind, math.inf)) for kind in JOINT_TYPES)


def _replay_gains(path: Path, value: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``replay``: {kp: {type: gain}, kd: {type: gain}}, each part optional; the paper's gains
    where a part or a joint type is left out."""
    if not isinstance(value, dict):
        raise InputError(path, "replay", value, "must be a mapping with kp, kd and/or placement")
    check_keys(path, value, "replay", set(), {"kp", "kd", "placement"})
    out = []
    for name, paper, positive in (("kp", PAPER_KP, True), ("kd", PAPER_KD, False)):
        gains = value.get(name, {})
        key = f"replay.{name}"
        if not isinstance(gains, dict):
            raise InputError(
                path, key, gains, f"must map joint types ({', '.join(JOINT_TYPES)}) to gains"
            )
        check_keys(path, gains, key, set(), set(JOINT_TYPES))
        for kind, g in gains.items():
            expect(path, f"{key}.{kind}", g, (int, float), "a number")
            if not (math.isfinite(g) and (g > 0 if positive else g >= 0)):
                what = "positive" if positive else "not negative"
                raise InputError(path, f"{key}.{kind}", g, f"must be finite and {what}")
        out.append(tuple(float(gains.get(k, p)) for k, p in zip(JOINT_TYPES, paper)))
    return out[0], out[1]


def _placement(path: Path, value: Any) -> tuple[float, float]:
    """``replay.placement``: [K_x, K_y], two finite numbers (s)."""
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        and all(math.isfinite(v) for v in value)
    )
    if not ok:
        raise InputError(
            path, "replay.placement", value, "must be two finite numbers [K_x, K_y] (s)"
        )
    return float(value[0]), float(value[1])


def _asset_path(config: Path, key: str, value: Any) -> Path:
    value = expect(config, key, value, str, "a path to an MJCF file")
    asset = (config.parent / value).resolve() if not os.path.isabs(value) else Path(value)
    if not asset.is_file():
        raise InputError(config, key, value, f"asset file not found ({asset})")
    return asset
