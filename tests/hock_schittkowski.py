"""Problems of the Hock–Schittkowski collection as data: functions in jnp, starts, bounds, optima.

Source of every problem (formulation, standard start x0, optimal f* and x*): W. Hock and
K. Schittkowski, "Test Examples for Nonlinear Programming Codes", Lecture Notes in Economics and
Mathematical Systems 187, Springer, 1981 (the problem of that number), as transcribed in
Schittkowski's Fortran collection PROB.FOR ("306 test problems", K. Schittkowski, 2011 edition,
subroutine TP<number>: x0 in X, bounds in XL/XU, f* in FEX, x* in XEX) and, checked against it, in
JuliaSmoothOptimizers/OptimizationProblems.jl (src/ADNLPProblems/hs<number>.jl, commit 125a2a1).
Where the 2011 PROB.FOR rescales a problem or moves its start (TP15, TP17, TP20, TP21, TP27, TP41),
the 1981 book's version is used, as in CUTEst's HS<number>.SIF; the entry's note says so.

Conventions here are qdz's, not the book's: ``eq(x) = 0`` and ``ineq(x) <= 0`` (the book writes
g(x) >= 0, so each inequality below is the book's negated).  Each function takes x of shape (n,).

``x_star`` is None where the optimal point is not unique (a continuum, or several global optima
reachable from the start) or where the objective does not determine it to the suite's tolerance
(an optimum of a degenerate, e.g. quartic, objective: f - f* ~ |x - x*|^4 leaves x uncertain to
~(tol)^(1/4)); the entry's note says which.  Each entry's ``kind`` is its constraint classes:
'B' bounds only, 'E' equalities, 'I' inequalities, combined as in 'E+I+B'.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax.numpy as jnp

INF = math.inf
SQ2, SQ3, SQ7 = math.sqrt(2.0), math.sqrt(3.0), math.sqrt(7.0)


@dataclasses.dataclass(frozen=True)
class HS:
    number: int
    kind: str
    x0: tuple
    f_star: float
    x_star: tuple | None
    objective: Callable
    eq: Callable | None = None
    ineq: Callable | None = None
    lower: tuple | None = None
    upper: tuple | None = None
    note: str = ""

    @property
    def n(self) -> int:
        return len(self.x0)

    @property
    def name(self) -> str:
        return f"hs{self.number:03d}"

    @property
    def source(self) -> str:
        """The citation of this problem's formulation, x0, f* and x* (see the module docstring)."""
        return (
            f"Hock & Schittkowski (1981), problem {self.number}; Schittkowski's PROB.FOR, "
            f"TP{self.number}; OptimizationProblems.jl, src/ADNLPProblems/hs{self.number}.jl"
        )


def _rosenbrock(x):
    return 100.0 * (x[1] - x[0] ** 2) ** 2 + (1.0 - x[0]) ** 2


def _a(*v):
    return jnp.array(v)


def _hs011_x():
    a = 7.5 * math.sqrt(6.0)
    aw = (math.sqrt(a**2 + 1.0) + a) ** (1.0 / 3.0)
    return ((aw - 1.0 / aw) / math.sqrt(6.0), (aw**2 - 2.0 + 1.0 / aw**2) / 6.0)


_X11 = _hs011_x()
_X19_2 = 5.0 - math.sqrt(17.280975)
#: HS78, HS80 and HS81 share the constraints and the optimal point.
_HS78_NOTE = (
    "x* is not checked: the published x* = (-1.717143, 1.595709, 1.827247, -0.7636413, "
    "-0.7636450) is accurate to ~2e-6 only (x4 = x5 at the optimum by symmetry; IPOPT and qdz "
    "both reach x4 = x5 = -0.7636431)"
)
_HS56_A, _HS56_B = math.asin(math.sqrt(1.0 / 4.2)), math.asin(math.sqrt(5.0 / 7.2))


def _hs062(x):
    b = x + 0.0
    t1 = (b[0] + b[1] + b[2] + 0.03) / (0.09 * b[0] + b[1] + b[2] + 0.03)
    t2 = (b[1] + b[2] + 0.03) / (0.07 * b[1] + b[2] + 0.03)
    t3 = (b[2] + 0.03) / (0.13 * b[2] + 0.03)
    return -32.174 * (255.0 * jnp.log(t1) + 280.0 * jnp.log(t2) + 290.0 * jnp.log(t3))


def _hs078_eq(x):
    return _a(jnp.sum(x**2) - 10.0, x[1] * x[2] - 5.0 * x[3] * x[4], x[0] ** 3 + x[1] ** 3 + 1.0)


def _hs100(x):
    return (
        (x[0] - 10) ** 2
        + 5 * (x[1] - 12) ** 2
        + x[2] ** 4
        + 3 * (x[3] - 11) ** 2
        + 10 * x[4] ** 6
        + 7 * x[5] ** 2
        + x[6] ** 4
        - 4 * x[5] * x[6]
        - 10 * x[5]
        - 8 * x[6]
    )


def _hs113(x):
    return (
        x[0] ** 2
        + x[1] ** 2
        + x[0] * x[1]
        - 14 * x[0]
        - 16 * x[1]
        + (x[2] - 10) ** 2
        + 4 * (x[3] - 5) ** 2
        + (x[4] - 3) ** 2
        + 2 * (x[5] - 1) ** 2
        + 5 * x[6] ** 2
        + 7 * (x[7] - 11) ** 2
        + 2 * (x[8] - 10) ** 2
        + (x[9] - 7) ** 2
        + 45
    )


def _hs113_ineq(x):  # the book's g >= 0, negated
    return -_a(
        105 - 4 * x[0] - 5 * x[1] + 3 * x[6] - 9 * x[7],
        -10 * x[0] + 8 * x[1] + 17 * x[6] - 2 * x[7],
        8 * x[0] - 2 * x[1] - 5 * x[8] + 2 * x[9] + 12,
        -3 * (x[0] - 2) ** 2 - 4 * (x[1] - 3) ** 2 - 2 * x[2] ** 2 + 7 * x[3] + 120,
        -5 * x[0] ** 2 - 8 * x[1] - (x[2] - 6) ** 2 + 2 * x[3] + 40,
        -0.5 * (x[0] - 8) ** 2 - 2 * (x[1] - 4) ** 2 - 3 * x[4] ** 2 + x[5] + 30,
        -(x[0] ** 2) - 2 * (x[1] - 2) ** 2 + 2 * x[0] * x[1] - 14 * x[4] + 6 * x[5],
        3 * x[0] - 6 * x[1] - 12 * (x[8] - 8) ** 2 + 7 * x[9],
    )


PROBLEMS: list[HS] = [
    # ---- bounds only --------------------------------------------------------------------------
    HS(1, "B", (-2.0, 1.0), 0.0, (1.0, 1.0), _rosenbrock, lower=(-INF, -1.5)),
    HS(
        3,
        "B",
        (10.0, 1.0),
        0.0,
        None,
        lambda x: x[1] + 1e-5 * (x[1] - x[0]) ** 2,
        lower=(-INF, 0.0),
        note="x* = (0, 0), but f's curvature along x1 is 2e-5: a stationarity of tol leaves x1 "
        "uncertain to tol / 2e-5, so the point is not checked",
    ),
    HS(
        4,
        "B",
        (1.125, 0.125),
        8.0 / 3.0,
        (1.0, 0.0),
        lambda x: (x[0] + 1.0) ** 3 / 3.0 + x[1],
        lower=(1.0, 0.0),
    ),
    HS(
        5,
        "B",
        (0.0, 0.0),
        -SQ3 / 2.0 - math.pi / 3.0,
        (0.5 - math.pi / 3.0, -0.5 - math.pi / 3.0),
        lambda x: jnp.sin(x[0] + x[1]) + (x[0] - x[1]) ** 2 - 1.5 * x[0] + 2.5 * x[1] + 1.0,
        lower=(-1.5, -3.0),
        upper=(4.0, 3.0),
    ),
    HS(
        38,
        "B",
        (-3.0, -1.0, -3.0, -1.0),
        0.0,
        (1.0, 1.0, 1.0, 1.0),
        lambda x: (
            100 * (x[1] - x[0] ** 2) ** 2
            + (1 - x[0]) ** 2
            + 90 * (x[3] - x[2] ** 2) ** 2
            + (1 - x[2]) ** 2
            + 10.1 * ((x[1] - 1) ** 2 + (x[3] - 1) ** 2)
            + 19.8 * (x[1] - 1) * (x[3] - 1)
        ),
        lower=(-10.0,) * 4,
        upper=(10.0,) * 4,
    ),
    HS(
        45,
        "B",
        (2.0,) * 5,
        1.0,
        (1.0, 2.0, 3.0, 4.0, 5.0),
        lambda x: 2.0 - jnp.prod(x) / 120.0,
        lower=(0.0,) * 5,
        upper=(1.0, 2.0, 3.0, 4.0, 5.0),
    ),
    # ---- equalities ---------------------------------------------------------------------------
    HS(
        6,
        "E",
        (-1.2, 1.0),
        0.0,
        (1.0, 1.0),
        lambda x: (1.0 - x[0]) ** 2,
        eq=lambda x: _a(10.0 * (x[1] - x[0] ** 2)),
    ),
    HS(
        7,
        "E",
        (2.0, 2.0),
        -SQ3,
        (0.0, SQ3),
        lambda x: jnp.log(1.0 + x[0] ** 2) - x[1],
        eq=lambda x: _a((1.0 + x[0] ** 2) ** 2 + x[1] ** 2 - 4.0),
    ),
    HS(
        8,
        "E",
        (2.0, 1.0),
        -1.0,
        None,
        lambda x: -1.0 + 0.0 * x[0],
        eq=lambda x: _a(x[0] ** 2 + x[1] ** 2 - 25.0, x[0] * x[1] - 9.0),
        note="f is constant: any of the four intersections of the circle and the hyperbola is "
        "optimal (PROB.FOR TP8 lists all four)",
    ),
    HS(
        9,
        "E",
        (0.0, 0.0),
        -0.5,
        None,
        lambda x: jnp.sin(math.pi * x[0] / 12.0) * jnp.cos(math.pi * x[1] / 16.0),
        eq=lambda x: _a(4.0 * x[0] - 3.0 * x[1]),
        note="periodic: x* = (12 k - 3, 16 k - 4) for every integer k",
    ),
    HS(
        26,
        "E",
        (-2.6, 2.0, 2.0),
        0.0,
        None,
        lambda x: (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 4,
        eq=lambda x: _a((1.0 + x[1] ** 2) * x[0] + x[2] ** 4 - 3.0),
        note="x* = (1, 1, 1), quartic in x2 - x3 there: the point is not checked",
    ),
    HS(
        27,
        "E",
        (2.0, 2.0, 2.0),
        0.04,
        (-1.0, 1.0, 0.0),
        lambda x: 0.01 * (x[0] - 1.0) ** 2 + (x[1] - x[0] ** 2) ** 2,
        eq=lambda x: _a(x[0] + x[2] ** 2 + 1.0),
        note="the book's scaling (PROB.FOR 2011 multiplies by 100: f* = 4)",
    ),
    HS(
        28,
        "E",
        (-4.0, 1.0, 1.0),
        0.0,
        (0.5, -0.5, 0.5),
        lambda x: (x[0] + x[1]) ** 2 + (x[1] + x[2]) ** 2,
        eq=lambda x: _a(x[0] + 2.0 * x[1] + 3.0 * x[2] - 1.0),
    ),
    HS(
        39,
        "E",
        (2.0,) * 4,
        -1.0,
        (1.0, 1.0, 0.0, 0.0),
        lambda x: -x[0],
        eq=lambda x: _a(x[1] - x[0] ** 3 - x[2] ** 2, x[0] ** 2 - x[1] - x[3] ** 2),
    ),
    HS(
        40,
        "E",
        (0.8,) * 4,
        -0.25,
        (2.0 ** (-1 / 3), 2.0 ** (-1 / 2), 2.0 ** (-11 / 12), 2.0 ** (-1 / 4)),
        lambda x: -jnp.prod(x),
        eq=lambda x: _a(x[0] ** 3 + x[1] ** 2 - 1.0, x[0] ** 2 * x[3] - x[2], x[3] ** 2 - x[1]),
        note="a second optimum has x3, x4 negated; the start's is the positive one",
    ),
    HS(
        42,
        "E",
        (1.0,) * 4,
        28.0 - 10.0 * SQ2,
        (2.0, 2.0, math.sqrt(0.72), math.sqrt(1.28)),
        lambda x: jnp.sum((x - jnp.arange(1.0, 5.0)) ** 2),
        eq=lambda x: _a(x[0] - 2.0, x[2] ** 2 + x[3] ** 2 - 2.0),
    ),
    HS(
        46,
        "E",
        (SQ2 / 2.0, 1.75, 0.5, 2.0, 2.0),
        0.0,
        None,
        lambda x: (x[0] - x[1]) ** 2 + (x[2] - 1) ** 2 + (x[3] - 1) ** 4 + (x[4] - 1) ** 6,
        eq=lambda x: _a(
            x[0] ** 2 * x[3] + jnp.sin(x[3] - x[4]) - 1.0, x[1] + x[2] ** 4 * x[3] ** 2 - 2.0
        ),
        note="x* = (1, ..., 1), with quartic and sixth-power terms: the point is not checked",
    ),
    HS(
        47,
        "E",
        (2.0, SQ2, -1.0, 2.0 - SQ2, 0.5),
        0.0,
        None,
        lambda x: (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 3 + (x[2] - x[3]) ** 4 + (x[3] - x[4]) ** 4,
        eq=lambda x: _a(
            x[0] + x[1] ** 2 + x[2] ** 3 - 3.0, x[1] - x[2] ** 2 + x[3] - 1.0, x[0] * x[4] - 1.0
        ),
        note="x* = (1, ..., 1), with cubic and quartic terms: the point is not checked",
    ),
    HS(
        48,
        "E",
        (3.0, 5.0, -3.0, 2.0, -2.0),
        0.0,
        (1.0,) * 5,
        lambda x: (x[0] - 1) ** 2 + (x[1] - x[2]) ** 2 + (x[3] - x[4]) ** 2,
        eq=lambda x: _a(jnp.sum(x) - 5.0, x[2] - 2.0 * (x[3] + x[4]) + 3.0),
    ),
    HS(
        49,
        "E",
        (10.0, 7.0, 2.0, -3.0, 0.8),
        0.0,
        None,
        lambda x: (x[0] - x[1]) ** 2 + (x[2] - 1) ** 2 + (x[3] - 1) ** 4 + (x[4] - 1) ** 6,
        eq=lambda x: _a(x[0] + x[1] + x[2] + 4 * x[3] - 7.0, x[2] + 5 * x[4] - 6.0),
        note="x* = (1, ..., 1), with quartic and sixth-power terms: the point is not checked",
    ),
    HS(
        50,
        "E",
        (35.0, -31.0, 11.0, 5.0, -5.0),
        0.0,
        (1.0,) * 5,
        lambda x: (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 4 + (x[3] - x[4]) ** 2,
        eq=lambda x: _a(
            x[0] + 2 * x[1] + 3 * x[2] - 6.0,
            x[1] + 2 * x[2] + 3 * x[3] - 6.0,
            x[2] + 2 * x[3] + 3 * x[4] - 6.0,
        ),
    ),
    HS(
        51,
        "E",
        (2.5, 0.5, 2.0, -1.0, 0.5),
        0.0,
        (1.0,) * 5,
        lambda x: (x[0] - x[1]) ** 2 + (x[1] + x[2] - 2) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 2,
        eq=lambda x: _a(x[0] + 3 * x[1] - 4.0, x[2] + x[3] - 2 * x[4], x[1] - x[4]),
    ),
    HS(
        52,
        "E",
        (2.0,) * 5,
        1859.0 / 349.0,
        tuple(v / 349.0 for v in (-33.0, 11.0, 180.0, -158.0, 11.0)),
        lambda x: (
            (4 * x[0] - x[1]) ** 2 + (x[1] + x[2] - 2) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 2
        ),
        eq=lambda x: _a(x[0] + 3 * x[1], x[2] + x[3] - 2 * x[4], x[1] - x[4]),
    ),
    HS(
        56,
        "E",
        (1.0, 1.0, 1.0, _HS56_A, _HS56_A, _HS56_A, _HS56_B),
        -3.456,
        (
            2.4,
            1.2,
            1.2,
            math.asin(math.sqrt(4.0 / 7.0)),
            math.asin(math.sqrt(2.0 / 7.0)),
            math.asin(math.sqrt(2.0 / 7.0)),
            math.pi / 2.0,
        ),
        lambda x: -x[0] * x[1] * x[2],
        eq=lambda x: _a(
            x[0] - 4.2 * jnp.sin(x[3]) ** 2,
            x[1] - 4.2 * jnp.sin(x[4]) ** 2,
            x[2] - 4.2 * jnp.sin(x[5]) ** 2,
            x[0] + 2 * x[1] + 2 * x[2] - 7.2 * jnp.sin(x[6]) ** 2,
        ),
        note="x4..x7 are angles (periodic); x* is the optimum nearest the start",
    ),
    HS(
        61,
        "E",
        (0.0, 0.0, 0.0),
        -143.6461422,
        (5.326770157, -2.118998639, 3.210464239),
        lambda x: 4 * x[0] ** 2 + 2 * x[1] ** 2 + 2 * x[2] ** 2 - 33 * x[0] + 16 * x[1] - 24 * x[2],
        eq=lambda x: _a(3 * x[0] - 2 * x[1] ** 2 - 7.0, 4 * x[0] - x[2] ** 2 - 11.0),
    ),
    HS(
        77,
        "E",
        (2.0,) * 5,
        0.24150513,
        (1.166172, 1.182111, 1.380257, 1.506036, 0.6109203),
        lambda x: (
            (x[0] - 1) ** 2
            + (x[0] - x[1]) ** 2
            + (x[2] - 1) ** 2
            + (x[3] - 1) ** 4
            + (x[4] - 1) ** 6
        ),
        eq=lambda x: _a(
            x[0] ** 2 * x[3] + jnp.sin(x[3] - x[4]) - 2 * SQ2,
            x[1] + x[2] ** 4 * x[3] ** 2 - 8 - SQ2,
        ),
        note="f* and x* as published, to the digits given (8 and 7)",
    ),
    HS(
        78,
        "E",
        (-2.0, 1.5, 2.0, -1.0, -1.0),
        -2.919700,
        None,
        lambda x: jnp.prod(x),
        eq=_hs078_eq,
        note=_HS78_NOTE,
    ),
    HS(
        79,
        "E",
        (2.0,) * 5,
        0.0787768209,
        (1.191127, 1.362603, 1.472818, 1.635017, 1.679081),
        lambda x: (
            (x[0] - 1) ** 2
            + (x[0] - x[1]) ** 2
            + (x[1] - x[2]) ** 2
            + (x[2] - x[3]) ** 4
            + (x[3] - x[4]) ** 4
        ),
        eq=lambda x: _a(
            x[0] + x[1] ** 2 + x[2] ** 3 - 2 - 3 * SQ2,
            x[1] - x[2] ** 2 + x[3] + 2 - 2 * SQ2,
            x[0] * x[4] - 2.0,
        ),
        note="x* as published, to the digits given (7)",
    ),
    # ---- inequalities -------------------------------------------------------------------------
    HS(
        10,
        "I",
        (-10.0, 10.0),
        -1.0,
        (0.0, 1.0),
        lambda x: x[0] - x[1],
        ineq=lambda x: _a(3 * x[0] ** 2 - 2 * x[0] * x[1] + x[1] ** 2 - 1.0),
    ),
    HS(
        11,
        "I",
        (4.9, 0.1),
        (_X11[0] - 5.0) ** 2 + _X11[1] ** 2 - 25.0,
        _X11,
        lambda x: (x[0] - 5.0) ** 2 + x[1] ** 2 - 25.0,
        ineq=lambda x: _a(x[0] ** 2 - x[1]),
        note="x* in closed form as in PROB.FOR TP11",
    ),
    HS(
        12,
        "I",
        (0.0, 0.0),
        -30.0,
        (2.0, 3.0),
        lambda x: 0.5 * x[0] ** 2 + x[1] ** 2 - x[0] * x[1] - 7 * x[0] - 7 * x[1],
        ineq=lambda x: _a(4 * x[0] ** 2 + x[1] ** 2 - 25.0),
    ),
    HS(
        22,
        "I",
        (2.0, 2.0),
        1.0,
        (1.0, 1.0),
        lambda x: (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2,
        ineq=lambda x: _a(x[0] + x[1] - 2.0, x[0] ** 2 - x[1]),
    ),
    HS(
        29,
        "I",
        (1.0, 1.0, 1.0),
        -16.0 * SQ2,
        (4.0, 2.0 * SQ2, 2.0),
        lambda x: -x[0] * x[1] * x[2],
        ineq=lambda x: _a(x[0] ** 2 + 2 * x[1] ** 2 + 4 * x[2] ** 2 - 48.0),
        note="four optima differ in signs; the start's is the positive one",
    ),
    HS(
        43,
        "I",
        (0.0,) * 4,
        -44.0,
        (0.0, 1.0, 2.0, -1.0),
        lambda x: (
            x[0] ** 2
            + x[1] ** 2
            + 2 * x[2] ** 2
            + x[3] ** 2
            - 5 * x[0]
            - 5 * x[1]
            - 21 * x[2]
            + 7 * x[3]
        ),
        ineq=lambda x: _a(
            x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[0] - x[1] + x[2] - x[3] - 8.0,
            x[0] ** 2 + 2 * x[1] ** 2 + x[2] ** 2 + 2 * x[3] ** 2 - x[0] - x[3] - 10.0,
            2 * x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + 2 * x[0] - x[1] - x[3] - 5.0,
        ),
    ),
    HS(
        100,
        "I",
        (1.0, 2.0, 0.0, 4.0, 0.0, 1.0, 1.0),
        680.6300573,
        (2.330499, 1.951372, -0.4775414, 4.365726, -0.6244870, 1.038131, 1.594227),
        _hs100,
        ineq=lambda x: (
            -_a(
                127 - 2 * x[0] ** 2 - 3 * x[1] ** 4 - x[2] - 4 * x[3] ** 2 - 5 * x[4],
                282 - 7 * x[0] - 3 * x[1] - 10 * x[2] ** 2 - x[3] + x[4],
                196 - 23 * x[0] - x[1] ** 2 - 6 * x[5] ** 2 + 8 * x[6],
                -4 * x[0] ** 2 - x[1] ** 2 + 3 * x[0] * x[1] - 2 * x[2] ** 2 - 5 * x[5] + 11 * x[6],
            )
        ),
        note="x* as published, to the digits given (7)",
    ),
    HS(
        113,
        "I",
        (2.0, 3.0, 5.0, 5.0, 1.0, 2.0, 7.0, 3.0, 6.0, 10.0),
        24.3062091,
        (
            2.171996,
            2.363683,
            8.773926,
            5.095984,
            0.9906548,
            1.430574,
            1.321644,
            9.828726,
            8.280092,
            8.375927,
        ),
        _hs113,
        ineq=_hs113_ineq,
        note="x* as published, to the digits given (7)",
    ),
    # ---- inequalities and bounds --------------------------------------------------------------
    HS(
        15,
        "I+B",
        (-2.0, 1.0),
        306.5,
        (0.5, 2.0),
        _rosenbrock,
        ineq=lambda x: _a(1.0 - x[0] * x[1], -x[0] - x[1] ** 2),
        upper=(0.5, INF),
        note="the book's scaling (PROB.FOR 2011 divides f by 100: f* = 3.065)",
    ),
    HS(
        16,
        "I+B",
        (-2.0, 1.0),
        0.25,
        (0.5, 0.25),
        _rosenbrock,
        ineq=lambda x: _a(-x[0] - x[1] ** 2, -(x[0] ** 2) - x[1]),
        lower=(-0.5, -INF),
        upper=(0.5, 1.0),
    ),
    HS(
        17,
        "I+B",
        (-2.0, 1.0),
        1.0,
        (0.0, 0.0),
        _rosenbrock,
        ineq=lambda x: _a(x[0] - x[1] ** 2, x[1] - x[0] ** 2),
        lower=(-0.5, -INF),
        upper=(0.5, 1.0),
        note="the book's bound x1 >= -0.5 (PROB.FOR 2011: -2)",
    ),
    HS(
        18,
        "I+B",
        (2.0, 2.0),
        5.0,
        (math.sqrt(250.0), math.sqrt(2.5)),
        lambda x: 0.01 * x[0] ** 2 + x[1] ** 2,
        ineq=lambda x: _a(25.0 - x[0] * x[1], 25.0 - x[0] ** 2 - x[1] ** 2),
        lower=(2.0, 0.0),
        upper=(50.0, 50.0),
    ),
    HS(
        19,
        "I+B",
        (20.1, 5.84),
        (4.095**3 - (15.0 + math.sqrt(17.280975)) ** 3),
        (14.095, _X19_2),
        lambda x: (x[0] - 10.0) ** 3 + (x[1] - 20.0) ** 3,
        ineq=lambda x: _a(
            100.0 - (x[0] - 5.0) ** 2 - (x[1] - 5.0) ** 2,
            (x[0] - 6.0) ** 2 + (x[1] - 5.0) ** 2 - 82.81,
        ),
        lower=(13.0, 0.0),
        upper=(100.0, 100.0),
        note="f* and x* in closed form as in PROB.FOR TP19",
    ),
    HS(
        20,
        "I+B",
        (-2.0, 1.0),
        81.5 - 25.0 * SQ3,
        (0.5, SQ3 / 2.0),
        _rosenbrock,
        ineq=lambda x: _a(-x[0] - x[1] ** 2, -(x[0] ** 2) - x[1], 1.0 - x[0] ** 2 - x[1] ** 2),
        lower=(-0.5, -INF),
        upper=(0.5, INF),
        note="the book's start (-2, 1) (PROB.FOR 2011: (0.1, 1))",
    ),
    HS(
        21,
        "I+B",
        (-1.0, -1.0),
        -99.96,
        (2.0, 0.0),
        lambda x: 0.01 * x[0] ** 2 + x[1] ** 2 - 100.0,
        ineq=lambda x: _a(10.0 - 10.0 * x[0] + x[1]),
        lower=(2.0, -50.0),
        upper=(50.0, 50.0),
        note="the book's start (-1, -1), outside the bounds (PROB.FOR 2011: (2, -1))",
    ),
    HS(
        23,
        "I+B",
        (3.0, 1.0),
        2.0,
        (1.0, 1.0),
        lambda x: x[0] ** 2 + x[1] ** 2,
        ineq=lambda x: _a(
            1.0 - x[0] - x[1],
            1.0 - x[0] ** 2 - x[1] ** 2,
            9.0 - 9.0 * x[0] ** 2 - x[1] ** 2,
            x[1] - x[0] ** 2,
            x[0] - x[1] ** 2,
        ),
        lower=(-50.0, -50.0),
        upper=(50.0, 50.0),
    ),
    HS(
        24,
        "I+B",
        (1.0, 0.5),
        -1.0,
        (3.0, SQ3),
        lambda x: ((x[0] - 3.0) ** 2 - 9.0) * x[1] ** 3 / (27.0 * SQ3),
        ineq=lambda x: _a(x[1] - x[0] / SQ3, -x[0] - SQ3 * x[1], x[0] + SQ3 * x[1] - 6.0),
        lower=(0.0, 0.0),
    ),
    HS(
        30,
        "I+B",
        (1.0, 1.0, 1.0),
        1.0,
        None,
        lambda x: jnp.sum(x**2),
        ineq=lambda x: _a(1.0 - x[0] ** 2 - x[1] ** 2),
        lower=(1.0, -10.0, -10.0),
        upper=(10.0, 10.0, 10.0),
        note="x* = (1, 0, 0), degenerate: the bound x1 >= 1 and the inequality are both active "
        "with parallel gradients, and at the inequality's multiplier 1 the Lagrangian is flat in "
        "x2, so a violation tolerance t leaves x2 up to sqrt(t) off (3e-5 measured): the point "
        "is not checked",
    ),
    HS(
        31,
        "I+B",
        (1.0, 1.0, 1.0),
        6.0,
        (1.0 / SQ3, SQ3, 0.0),
        lambda x: 9 * x[0] ** 2 + x[1] ** 2 + 9 * x[2] ** 2,
        ineq=lambda x: _a(1.0 - x[0] * x[1]),
        lower=(-10.0, 1.0, -10.0),
        upper=(10.0, 10.0, 1.0),
    ),
    HS(
        33,
        "I+B",
        (0.0, 0.0, 3.0),
        SQ2 - 6.0,
        (0.0, SQ2, SQ2),
        lambda x: (x[0] - 1) * (x[0] - 2) * (x[0] - 3) + x[2],
        ineq=lambda x: _a(
            x[0] ** 2 + x[1] ** 2 - x[2] ** 2, 4.0 - x[0] ** 2 - x[1] ** 2 - x[2] ** 2
        ),
        lower=(0.0, 0.0, 0.0),
        upper=(INF, INF, 5.0),
    ),
    HS(
        34,
        "I+B",
        (0.0, 1.05, 2.9),
        -math.log(math.log(10.0)),
        (math.log(math.log(10.0)), math.log(10.0), 10.0),
        lambda x: -x[0],
        ineq=lambda x: _a(jnp.exp(x[0]) - x[1], jnp.exp(x[1]) - x[2]),
        lower=(0.0, 0.0, 0.0),
        upper=(100.0, 100.0, 10.0),
    ),
    HS(
        35,
        "I+B",
        (0.5, 0.5, 0.5),
        1.0 / 9.0,
        (4.0 / 3.0, 7.0 / 9.0, 4.0 / 9.0),
        lambda x: (
            9
            - 8 * x[0]
            - 6 * x[1]
            - 4 * x[2]
            + 2 * x[0] ** 2
            + 2 * x[1] ** 2
            + x[2] ** 2
            + 2 * x[0] * x[1]
            + 2 * x[0] * x[2]
        ),
        ineq=lambda x: _a(x[0] + x[1] + 2 * x[2] - 3.0),
        lower=(0.0, 0.0, 0.0),
    ),
    HS(
        36,
        "I+B",
        (10.0, 10.0, 10.0),
        -3300.0,
        (20.0, 11.0, 15.0),
        lambda x: -x[0] * x[1] * x[2],
        ineq=lambda x: _a(x[0] + 2 * x[1] + 2 * x[2] - 72.0),
        lower=(0.0, 0.0, 0.0),
        upper=(20.0, 11.0, 42.0),
    ),
    HS(
        37,
        "I+B",
        (10.0, 10.0, 10.0),
        -3456.0,
        (24.0, 12.0, 12.0),
        lambda x: -x[0] * x[1] * x[2],
        ineq=lambda x: _a(x[0] + 2 * x[1] + 2 * x[2] - 72.0, -x[0] - 2 * x[1] - 2 * x[2]),
        lower=(0.0, 0.0, 0.0),
        upper=(42.0, 42.0, 42.0),
    ),
    HS(
        44,
        "I+B",
        (0.0,) * 4,
        -15.0,
        (0.0, 3.0, 0.0, 4.0),
        lambda x: x[0] - x[1] - x[2] - x[0] * x[2] + x[0] * x[3] + x[1] * x[2] - x[1] * x[3],
        ineq=lambda x: _a(
            x[0] + 2 * x[1] - 8.0,
            4 * x[0] + x[1] - 12.0,
            3 * x[0] + 4 * x[1] - 12.0,
            2 * x[2] + x[3] - 8.0,
            x[2] + 2 * x[3] - 8.0,
            x[2] + x[3] - 5.0,
        ),
        lower=(0.0,) * 4,
    ),
    HS(
        64,
        "I+B",
        (1.0, 1.0, 1.0),
        6299.842428,
        (108.7347175, 85.12613942, 204.3247078),
        lambda x: 5 * x[0] + 50000 / x[0] + 20 * x[1] + 72000 / x[1] + 10 * x[2] + 144000 / x[2],
        ineq=lambda x: _a(4 / x[0] + 32 / x[1] + 120 / x[2] - 1.0),
        lower=(1e-5, 1e-5, 1e-5),
    ),
    HS(
        65,
        "I+B",
        (-5.0, 5.0, 0.0),
        0.9535288567,
        (3.650461821, 3.650461821, 4.6204170507),
        lambda x: (x[0] - x[1]) ** 2 + (x[0] + x[1] - 10) ** 2 / 9.0 + (x[2] - 5) ** 2,
        ineq=lambda x: _a(jnp.sum(x**2) - 48.0),
        lower=(-4.5, -4.5, -5.0),
        upper=(4.5, 4.5, 5.0),
        note="the start lies outside the bounds, as published",
    ),
    HS(
        66,
        "I+B",
        (0.0, 1.05, 2.9),
        0.5181632741,
        (0.1841264879, 1.202167873, 3.327322322),
        lambda x: 0.2 * x[2] - 0.8 * x[0],
        ineq=lambda x: _a(jnp.exp(x[0]) - x[1], jnp.exp(x[1]) - x[2]),
        lower=(0.0, 0.0, 0.0),
        upper=(100.0, 100.0, 10.0),
    ),
    HS(
        76,
        "I+B",
        (0.5,) * 4,
        -4.681818181,
        (0.2727272727, 2.090909091, 0.0, 0.5454545455),
        lambda x: (
            x[0] ** 2
            + 0.5 * x[1] ** 2
            + x[2] ** 2
            + 0.5 * x[3] ** 2
            - x[0] * x[2]
            + x[2] * x[3]
            - x[0]
            - 3 * x[1]
            + x[2]
            - x[3]
        ),
        ineq=lambda x: _a(
            x[0] + 2 * x[1] + x[2] + x[3] - 5.0,
            3 * x[0] + x[1] + 2 * x[2] - x[3] - 4.0,
            1.5 - x[1] - 4 * x[2],
        ),
        lower=(0.0,) * 4,
        note="x* = (3, 23, 0, 6) / 11 exactly, f* = -103 / 22",
    ),
    # ---- equalities and bounds ----------------------------------------------------------------
    HS(
        41,
        "E+B",
        (2.0,) * 4,
        52.0 / 27.0,
        (2.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 2.0),
        lambda x: 2.0 - x[0] * x[1] * x[2],
        eq=lambda x: _a(x[0] + 2 * x[1] + 2 * x[2] - x[3]),
        lower=(0.0,) * 4,
        upper=(1.0, 1.0, 1.0, 2.0),
        note="the book's start (2, 2, 2, 2), outside the bounds (PROB.FOR 2011: (1, 1, 1, 1))",
    ),
    HS(
        53,
        "E+B",
        (2.0,) * 5,
        176.0 / 43.0,
        tuple(v / 43.0 for v in (-33.0, 11.0, 27.0, -5.0, 11.0)),
        lambda x: (x[0] - x[1]) ** 2 + (x[1] + x[2] - 2) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 2,
        eq=lambda x: _a(x[0] + 3 * x[1], x[2] + x[3] - 2 * x[4], x[1] - x[4]),
        lower=(-10.0,) * 5,
        upper=(10.0,) * 5,
    ),
    HS(
        60,
        "E+B",
        (2.0, 2.0, 2.0),
        0.03256820025,
        (1.104859024, 1.196674194, 1.535262257),
        lambda x: (x[0] - 1) ** 2 + (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 4,
        eq=lambda x: _a(x[0] * (1 + x[1] ** 2) + x[2] ** 4 - 4 - 3 * SQ2),
        lower=(-10.0,) * 3,
        upper=(10.0,) * 3,
    ),
    HS(
        62,
        "E+B",
        (0.7, 0.2, 0.1),
        -26272.51448,
        (0.6178126908, 0.328202223, 0.05398508606),
        _hs062,
        eq=lambda x: _a(jnp.sum(x) - 1.0),
        lower=(0.0,) * 3,
        upper=(1.0,) * 3,
    ),
    HS(
        63,
        "E+B",
        (2.0, 2.0, 2.0),
        961.7151721,
        (3.512118414, 0.2169881741, 3.552174034),
        lambda x: 1000 - x[0] ** 2 - 2 * x[1] ** 2 - x[2] ** 2 - x[0] * x[1] - x[0] * x[2],
        eq=lambda x: _a(
            8 * x[0] + 14 * x[1] + 7 * x[2] - 56.0, x[0] ** 2 + x[1] ** 2 + x[2] ** 2 - 25.0
        ),
        lower=(0.0,) * 3,
    ),
    HS(
        80,
        "E+B",
        (-2.0, 2.0, 2.0, -1.0, -1.0),
        0.0539498478,
        None,
        lambda x: jnp.exp(jnp.prod(x)),
        eq=_hs078_eq,
        lower=(-2.3, -2.3, -3.2, -3.2, -3.2),
        upper=(2.3, 2.3, 3.2, 3.2, 3.2),
        note=_HS78_NOTE,
    ),
    HS(
        81,
        "E+B",
        (-2.0, 2.0, 2.0, -1.0, -1.0),
        0.0539498478,
        None,
        lambda x: jnp.exp(jnp.prod(x)) - 0.5 * (x[0] ** 3 + x[1] ** 3 + 1.0) ** 2,
        eq=_hs078_eq,
        lower=(-2.3, -2.3, -3.2, -3.2, -3.2),
        upper=(2.3, 2.3, 3.2, 3.2, 3.2),
        note=_HS78_NOTE,
    ),
    # ---- equalities, inequalities and bounds --------------------------------------------------
    HS(
        14,
        "E+I",
        (2.0, 2.0),
        9.0 - 23.0 * SQ7 / 8.0,
        ((SQ7 - 1.0) / 2.0, (SQ7 + 1.0) / 4.0),
        lambda x: (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2,
        eq=lambda x: _a(x[0] - 2.0 * x[1] + 1.0),
        ineq=lambda x: _a(x[0] ** 2 / 4.0 + x[1] ** 2 - 1.0),
    ),
    HS(
        32,
        "E+I+B",
        (0.1, 0.7, 0.2),
        1.0,
        (0.0, 0.0, 1.0),
        lambda x: (x[0] + 3 * x[1] + x[2]) ** 2 + 4 * (x[0] - x[1]) ** 2,
        eq=lambda x: _a(1.0 - x[0] - x[1] - x[2]),
        ineq=lambda x: _a(x[0] ** 3 - 6 * x[1] - 4 * x[2] + 3.0),
        lower=(0.0, 0.0, 0.0),
    ),
    HS(
        73,
        "E+I+B",
        (1.0,) * 4,
        29.894378,
        (0.6355216, 0.0, 0.3127019, 0.05177655),
        lambda x: 24.55 * x[0] + 26.75 * x[1] + 39 * x[2] + 40.50 * x[3],
        eq=lambda x: _a(jnp.sum(x) - 1.0),
        ineq=lambda x: _a(
            5.0 - (2.3 * x[0] + 5.6 * x[1] + 11.1 * x[2] + 1.3 * x[3]),
            21.0
            + 1.645
            * jnp.sqrt(0.28 * x[0] ** 2 + 0.19 * x[1] ** 2 + 20.5 * x[2] ** 2 + 0.62 * x[3] ** 2)
            - (12 * x[0] + 11.9 * x[1] + 41.8 * x[2] + 52.1 * x[3]),
        ),
        lower=(0.0,) * 4,
        note="x* as published (x2 = -0.12e-11 there), quoted with the same digits in SciPy's "
        "shgo documentation (its HS73 example); the point's 7 digits match IPOPT's",
    ),
]

BY_NUMBER = {p.number: p for p in PROBLEMS}
