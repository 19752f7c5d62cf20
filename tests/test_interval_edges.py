"""Interval enclosures at the edges of the float range, against mpmath at 200 bits.

Every supported CasADi operation is evaluated on many seeded random point intervals and
boxes whose magnitudes span the whole float64 range (subnormals, overflow). The oracle is
mpmath's real functions at 200 bits of precision: the float64 enclosure must contain that
value (or, for boxes, the values at the endpoints, at interior points and at the known
extrema). A point interval whose value is not a float can only be enclosed by rounding the
lower bound down and the upper bound up, so rounding to nearest fails about half of them.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import casadi as ca
import mpmath
import numpy as np
import pytest
from mpmath import mp

import wmcasadi as wm
from wmcasadi.model._intervals import enclose

INF = np.inf
MAX = np.finfo(np.float64).max
TINY = float(np.nextafter(0.0, 1.0))  # smallest subnormal, 5e-324
x = ca.SX.sym("x")
y = ca.SX.sym("y")
XY = ca.vertcat(x, y)
PREC = 200
N_POINTS = 150
N_BOXES = 40

_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _ops_of(expr: ca.SX, inputs: ca.SX) -> set[str]:
    f = ca.Function("f", [inputs], [expr])
    return {_OP_NAMES[f.instruction_id(k)] for k in range(f.n_instructions())}


def _contains(lo: float, hi: float, value: mpmath.mpf) -> bool:
    # float -> mpf is exact, so this is an exact comparison with the 200-bit value
    return mpmath.mpf(lo) <= value <= mpmath.mpf(hi)


# ----------------------------------------------------------------------------- samplers
def _wide(rng: np.random.Generator, k: int, lo_exp: float = -320, hi_exp: float = 308):
    """Signed magnitudes 10^U(lo_exp, hi_exp): subnormals to near-overflow."""
    mag = 10.0 ** rng.uniform(lo_exp, hi_exp, k)
    return np.where(rng.random(k) < 0.5, -mag, mag)


def _positive(rng, k, lo_exp=-320, hi_exp=308):
    return np.abs(_wide(rng, k, lo_exp, hi_exp))


def _uniform(a: float, b: float):
    return lambda rng, k: rng.uniform(a, b, k)


def _mixed(*samplers):
    def draw(rng, k):
        parts = [s(rng, k) for s in samplers]
        pick = rng.integers(0, len(parts), k)
        return np.choose(pick, parts)

    return draw


def _near_one(rng, k):
    """Points in [-1, 1] crowding at the ends: 1 - 10^U(-16, 0)."""
    v = 1.0 - 10.0 ** rng.uniform(-16, 0, k)
    return np.where(rng.random(k) < 0.5, -v, v)


def _not_tiny(rng, k):
    return _wide(rng, k, -15, 308)


def _small(rng, k):
    return _wide(rng, k, -320, 0.9)


def _moderate(rng, k):
    return _wide(rng, k, -15, 1.5)


# The functions that wmcasadi takes from libmp point values (tanh, sinh, cosh, atan, asin,
# acos, asinh, acosh, atanh, erf) are drawn away from the points where their value is within
# half a 113-bit ulp of a float (|x| < 1e-15 for the odd ones and cosh, saturation of tanh
# and erf): there the enclosure is unsound, see test_libmp_point_functions_next_to_a_float.
# (label, expression of x, mpmath function, sampler of points in the domain, op that must occur)
UNARY: list[tuple[str, ca.SX, Callable, Callable, str]] = [
    ("neg", -x, lambda a: -a, _wide, "OP_NEG"),
    ("twice", x + x, lambda a: 2 * a, _wide, "OP_TWICE"),
    ("sq", x**2, lambda a: a * a, _wide, "OP_SQ"),
    ("inv", 1 / x, lambda a: 1 / a, _wide, "OP_INV"),
    ("fabs", ca.fabs(x), abs, _wide, "OP_FABS"),
    ("sqrt", ca.sqrt(x), mp.sqrt, _positive, "OP_SQRT"),
    ("exp", ca.exp(x), mp.exp, _mixed(_uniform(-760, 760), _wide), "OP_EXP"),
    ("expm1", ca.expm1(x), mp.expm1, _mixed(_uniform(-760, 760), _wide), "OP_EXPM1"),
    ("log", ca.log(x), mp.log, _positive, "OP_LOG"),
    ("log1p", ca.log1p(x), mp.log1p, _mixed(_uniform(-1, 1), _positive), "OP_LOG1P"),
    ("sin", ca.sin(x), mp.sin, _mixed(_uniform(-1e4, 1e4), _wide), "OP_SIN"),
    ("cos", ca.cos(x), mp.cos, _mixed(_uniform(-1e4, 1e4), _wide), "OP_COS"),
    ("tan", ca.tan(x), mp.tan, _mixed(_uniform(-1.5, 1.5), _wide), "OP_TAN"),
    ("tanh", ca.tanh(x), mp.tanh, _mixed(_uniform(-35, 35), _moderate), "OP_TANH"),
    ("sinh", ca.sinh(x), mp.sinh, _mixed(_uniform(-760, 760), _not_tiny), "OP_SINH"),
    ("cosh", ca.cosh(x), mp.cosh, _mixed(_uniform(-760, 760), _not_tiny), "OP_COSH"),
    ("atan", ca.atan(x), mp.atan, _not_tiny, "OP_ATAN"),
    ("asin", ca.asin(x), mp.asin, _mixed(_uniform(-1, 1), _near_one), "OP_ASIN"),
    ("acos", ca.acos(x), mp.acos, _mixed(_uniform(-1, 1), _near_one), "OP_ACOS"),
    ("asinh", ca.asinh(x), mp.asinh, _not_tiny, "OP_ASINH"),
    ("acosh", ca.acosh(x), mp.acosh, lambda r, k: 1.0 + _positive(r, k, -16, 300), "OP_ACOSH"),
    ("atanh", ca.atanh(x), mp.atanh, _mixed(_uniform(-1, 1), _near_one), "OP_ATANH"),
    ("erf", ca.erf(x), mp.erf, _mixed(_uniform(-8, 8), _small), "OP_ERF"),
]


def _pow_point(rng, k):
    return np.stack([_positive(rng, k, -5, 5), rng.uniform(-60, 60, k)])


# (label, expression of x and y, mpmath function, sampler of (2, k) points, op)
BINARY: list[tuple[str, ca.SX, Callable, Callable, str]] = [
    ("add", x + y, lambda a, b: a + b, lambda r, k: np.stack([_wide(r, k), _wide(r, k)]), "OP_ADD"),
    ("sub", x - y, lambda a, b: a - b, lambda r, k: np.stack([_wide(r, k), _wide(r, k)]), "OP_SUB"),
    (
        "mul",
        x * y,
        lambda a, b: a * b,
        lambda r, k: np.stack([_wide(r, k, -200, 200), _wide(r, k, -200, 200)]),
        "OP_MUL",
    ),
    (
        "div",
        x / y,
        lambda a, b: a / b,
        lambda r, k: np.stack([_wide(r, k, -200, 200), _wide(r, k, -200, 200)]),
        "OP_DIV",
    ),
    ("pow", x**y, mp.power, _pow_point, "OP_POW"),
    (
        "atan2",
        ca.atan2(y, x),
        lambda a, b: mp.atan2(b, a),
        lambda r, k: np.stack([_wide(r, k, -30, 30), _wide(r, k, -30, 30)]),
        "OP_ATAN2",
    ),
    (
        "hypot",
        ca.hypot(x, y),
        mp.hypot,
        lambda r, k: np.stack([_wide(r, k, -200, 200), _wide(r, k, -200, 200)]),
        "OP_HYPOT",
    ),
]

CONSTPOW: list[tuple[str, float]] = [("x**2.5", 2.5), ("x**-1.5", -1.5), ("x**0.3", 0.3)]


@pytest.mark.parametrize("label, expr, exact, draw, op", UNARY, ids=[u[0] for u in UNARY])
def test_unary_point_enclosures_contain_the_200_bit_value(label, expr, exact, draw, op):
    assert op in _ops_of(expr, x)  # the case exercises the operation it is named after
    rng = np.random.default_rng(zlib.crc32(label.encode()))
    points = draw(rng, N_POINTS)
    with mp.workprec(PREC):
        for a in points:
            lo, hi = enclose(expr, x, a, a)
            v = exact(mpmath.mpf(float(a)))
            assert _contains(lo, hi, v), f"{label}({a!r}) = {v} not in [{lo!r}, {hi!r}]"


BINARY_POINTS = BINARY


@pytest.mark.parametrize(
    "label, expr, exact, draw, op", BINARY_POINTS, ids=[b[0] for b in BINARY_POINTS]
)
def test_binary_point_enclosures_contain_the_200_bit_value(label, expr, exact, draw, op):
    assert op in _ops_of(expr, XY)
    rng = np.random.default_rng(zlib.crc32(label.encode()))
    pts = draw(rng, N_POINTS)
    with mp.workprec(PREC):
        for a, b in pts.T:
            lo, hi = enclose(expr, XY, [a, b], [a, b])
            v = exact(mpmath.mpf(float(a)), mpmath.mpf(float(b)))
            assert _contains(lo, hi, v), f"{label}({a!r}, {b!r}) = {v} not in [{lo!r}, {hi!r}]"


@pytest.mark.parametrize("label, p", CONSTPOW, ids=[c[0] for c in CONSTPOW])
def test_constpow_point_enclosures_contain_the_200_bit_value(label, p):
    expr = ca.constpow(x, p)
    assert "OP_CONSTPOW" in _ops_of(expr, x)
    rng = np.random.default_rng(7)
    with mp.workprec(PREC):
        for a in _positive(rng, N_POINTS, -300, 300):
            lo, hi = enclose(expr, x, a, a)
            v = mp.power(mpmath.mpf(float(a)), mpmath.mpf(p))
            assert _contains(lo, hi, v), f"{a!r}**{p} = {v} not in [{lo!r}, {hi!r}]"


def _critical_values(label: str, a: float, b: float) -> list[mpmath.mpf]:
    """Exact values at the interior extrema of the non-monotone functions (200 bits)."""
    out: list[mpmath.mpf] = []
    if label in ("sq", "fabs", "cosh") and a < 0 < b:
        out.append(mpmath.mpf(1) if label == "cosh" else mpmath.mpf(0))
    if label in ("sin", "cos"):
        shift = 0 if label == "sin" else 1  # sin peaks at pi/2 + k pi, cos at k pi
        half_pi = mp.pi / 2
        k0 = int(mpmath.ceil(mpmath.mpf(a) / half_pi))
        for k in range(k0, int(mpmath.floor(mpmath.mpf(b) / half_pi)) + 1):
            if (k + shift) % 2 == 1:
                out.append(mpmath.mpf(1 if (k + shift) % 4 == 1 else -1))
    return out


@pytest.mark.parametrize("label, expr, exact, draw, op", UNARY, ids=[u[0] for u in UNARY])
def test_unary_box_enclosures_contain_the_range(label, expr, exact, draw, op):
    rng = np.random.default_rng(zlib.crc32((label + " box").encode()))
    ends = np.sort(draw(rng, 2 * N_BOXES).reshape(N_BOXES, 2), axis=1)
    if label in ("sin", "cos"):  # boxes of a few periods, so the extrema fall inside
        ends = np.sort(rng.uniform(-20, 20, (N_BOXES, 2)), axis=1)
    if label == "tan":  # between the poles
        ends = np.sort(rng.uniform(-1.57, 1.57, (N_BOXES, 2)), axis=1)
    with mp.workprec(PREC):
        for a, b in ends:
            lo, hi = enclose(expr, x, a, b)
            inner = list(np.linspace(a, b, 9)) if np.isfinite(b - a) else [a, b]
            values = [exact(mpmath.mpf(float(t))) for t in inner]
            values += _critical_values(label, float(a), float(b))
            for v in values:
                assert _contains(lo, hi, v), f"{label} on [{a!r}, {b!r}]: {v} not in [{lo}, {hi}]"


@pytest.mark.parametrize("label, expr, exact, draw, op", BINARY, ids=[b[0] for b in BINARY])
def test_binary_box_enclosures_contain_the_range(label, expr, exact, draw, op):
    rng = np.random.default_rng(zlib.crc32((label + " box").encode()))
    pts = draw(rng, 2 * N_BOXES).reshape(2, N_BOXES, 2)
    lower, upper = pts.min(axis=2), pts.max(axis=2)  # (2, N_BOXES) each
    if label == "atan2":  # boxes around the origin and across the branch cut
        lower, upper = -rng.uniform(0, 2, (2, N_BOXES)), rng.uniform(0, 2, (2, N_BOXES))
        third = slice(0, N_BOXES, 3)  # a third of them inside the third quadrant
        upper[:, third] = -rng.uniform(0.1, 1, upper[:, third].shape)
        lower[:, third] = upper[:, third] - rng.uniform(0.1, 1, upper[:, third].shape)
    with mp.workprec(PREC):
        for j in range(N_BOXES):
            lo, hi = enclose(expr, XY, lower[:, j], upper[:, j])
            grid = np.stack(
                np.meshgrid(
                    np.linspace(lower[0, j], upper[0, j], 5),
                    np.linspace(lower[1, j], upper[1, j], 5),
                )
            ).reshape(2, -1)
            for a, b in grid.T:
                v = exact(mpmath.mpf(float(a)), mpmath.mpf(float(b)))
                assert _contains(lo, hi, v), f"{label} at ({a!r}, {b!r}): {v} not in [{lo}, {hi}]"


# ----------------------------------------------------------------- overflow / underflow
@pytest.mark.parametrize(
    "expr, point, exact, expected",
    [
        # overflow upwards: the lower bound is the largest float (<= e^800), the upper +inf
        (ca.exp(x), 800.0, mp.exp, (MAX, INF)),
        # overflow downwards: the upper bound must stay finite; rounding -e^800 to nearest
        # gives -inf, and (-inf, -inf) would exclude the true value
        (-ca.exp(x), 800.0, lambda a: -mp.exp(a), (-INF, -MAX)),
        (ca.sinh(x), -800.0, mp.sinh, (-INF, -MAX)),
        (ca.cosh(x), -800.0, mp.cosh, (MAX, INF)),
        (-(x**2), 1e200, lambda a: -(a**2), (-INF, -MAX)),
        (x**5, -1e100, lambda a: a**5, (-INF, -MAX)),
        (x**4, 1e100, lambda a: a**4, (MAX, INF)),
        (x + x, -1e308, lambda a: 2 * a, (-INF, -MAX)),
        (1 / x, 1e-310, lambda a: 1 / a, (MAX, INF)),  # 1/subnormal overflows
        (1 / x, -1e-310, lambda a: 1 / a, (-INF, -MAX)),
        # underflow: e^-800 ~ 1e-348 is below the smallest subnormal; 0 is below it, so the
        # upper bound must be the smallest subnormal, not 0
        (ca.exp(x), -800.0, mp.exp, (0.0, TINY)),
        (-ca.exp(x), -800.0, lambda a: -mp.exp(a), (-TINY, 0.0)),
        (1 / x, -MAX, lambda a: 1 / a, (-1 / MAX - TINY, -1 / MAX)),
    ],
)
def test_overflow_and_underflow_in_both_directions(expr, point, exact, expected):
    lo, hi = enclose(expr, x, point, point)
    with mp.workprec(PREC):
        assert _contains(lo, hi, exact(mpmath.mpf(point)))
    assert (lo, hi) == expected


def test_underflow_into_subnormals_is_rounded_outward():
    """Results in the subnormal range carry fewer bits than mpmath's 53: both ends move."""
    rng = np.random.default_rng(3)
    with mp.workprec(PREC):
        for a in rng.uniform(-744.0, -709.0, 200):  # e^a in [1e-323, 1e-308]
            for expr, sign in ((ca.exp(x), 1), (-ca.exp(x), -1)):
                lo, hi = enclose(expr, x, a, a)
                v = sign * mp.exp(mpmath.mpf(float(a)))
                assert _contains(lo, hi, v)
                assert hi - lo <= 2 * TINY + 1e-16 * abs(float(v))  # and stay tight
        for a, b in 10.0 ** rng.uniform(-170, -150, (100, 2)):  # products below 1e-300
            lo, hi = enclose(x * y, XY, [a, -b], [a, -b])
            v = mpmath.mpf(float(a)) * -mpmath.mpf(float(b))
            assert _contains(lo, hi, v)
            assert hi - lo <= 2 * TINY + 1e-15 * abs(float(v))


@pytest.mark.parametrize(
    "expr, lower, upper, expected",
    [
        (1 / x, 0.0, 1.0, (1.0, INF)),
        (1 / x, -1.0, 0.0, (-INF, -1.0)),
        (1 / x, -1.0, 1.0, (-INF, INF)),
        (1 / x, 0.0, 0.0, (-INF, INF)),
        (1 / x, 1e-300, 1e-300, (1e300, 1e300)),
        (x**-2, -1.0, 1.0, (1.0, INF)),
        (x**-2, 1e-200, 1e-100, (1e200, INF)),
        (ca.exp(x), -INF, INF, (0.0, INF)),
        (ca.exp(x), -INF, -800.0, (0.0, TINY)),
    ],
)
def test_reciprocals_and_powers_near_zero(expr, lower, upper, expected):
    lo, hi = enclose(expr, x, lower, upper)
    assert lo <= expected[0] and hi >= expected[1]
    assert lo == pytest.approx(expected[0], rel=1e-15, abs=0)
    assert hi == pytest.approx(expected[1], rel=1e-15, abs=0)


# ------------------------------------------------------------ 0**y, negative bases, 0
def _casadi_value(expr: ca.SX, inputs: ca.SX, point: list[float]) -> float:
    return float(ca.Function("f", [inputs], [expr])(point))


@pytest.mark.parametrize(
    "ylo, yhi, expected",
    [
        (1.0, 2.0, (0.0, 0.0)),  # 0^y = 0 for y > 0
        (0.5, 0.5, (0.0, 0.0)),
        (0.0, 0.0, (1.0, 1.0)),  # 0^0 = 1 (C's pow, and CasADi's)
        (-2.0, -1.0, (INF, INF)),  # the limit +inf for y < 0
        (-1.0, 1.0, (0.0, INF)),
        (0.0, 2.0, (0.0, INF)),
        (-1.0, 0.0, (1.0, INF)),  # 0^0 = 1 at the top end, +inf below it
        (-0.5, 0.5, (0.0, INF)),
        (0.25, 0.75, (0.0, 0.0)),  # exponents in (0, 1): still exactly 0
    ],
)
def test_zero_to_the_power_y(ylo, yhi, expected):
    lo, hi = enclose(x**y, XY, [0.0, ylo], [0.0, yhi])
    assert lo <= expected[0] and hi >= expected[1]
    if expected[0] == expected[1]:  # a single value (0 or 1) is exact; inf as [MAX, inf]
        assert (lo, hi) == ((MAX, INF) if expected[0] == INF else expected)
    for yv in np.linspace(ylo, yhi, 7):
        v = _casadi_value(x**y, XY, [0.0, yv])
        assert lo <= v <= hi, f"0**{yv} = {v} not in [{lo}, {hi}]"


def test_zero_base_range_with_positive_bases():
    lo, hi = enclose(x**y, XY, [0.0, -1.0], [1.0, 1.0])  # [0, 1]^[-1, 1] = [0, inf]
    assert lo <= 0.0 and hi == INF
    lo, hi = enclose(x**y, XY, [0.0, 2.0], [3.0, 2.5])  # [0, 3]^[2, 2.5] = [0, 3^2.5]
    with mp.workprec(PREC):
        assert lo <= 0.0 and _contains(lo, hi, mp.power(3, mpmath.mpf(2.5)))
        assert hi < 3**2.5 * (1 + 1e-12)


@pytest.mark.parametrize(
    "lower, upper, k",
    [
        ([-2.0], [-1.0], 2),
        ([-2.0], [-1.0], 3),
        ([-2.0], [3.0], 4),
        ([-3.0], [2.0], 5),
        ([-2.0], [-0.5], -1),
        ([-2.0], [-0.5], -2),
        ([-1e100], [-1e99], 3),
    ],
)
def test_integer_powers_of_negative_bases(lower, upper, k):
    grid = np.linspace(lower[0], upper[0], 41)
    with mp.workprec(PREC):
        values = [mp.power(mpmath.mpf(float(t)), k) for t in grid]
        if lower[0] < 0 < upper[0] and k > 0:
            values.append(mpmath.mpf(0))
    # x**y with a point integer exponent is OP_POW, handed to mpmath whole (tight up to
    # outward rounding); CasADi rewrites constpow(x, k) into sq/mul chains (sound, looser)
    for expr, inputs, lo_in, hi_in, tight in (
        (x**y, XY, [lower[0], k], [upper[0], k], True),
        (ca.constpow(x, k), x, lower, upper, False),
    ):
        lo, hi = enclose(expr, inputs, lo_in, hi_in)
        assert all(_contains(lo, hi, v) for v in values)
        if tight:
            lo_v, hi_v = float(min(values)), float(max(values))
            assert lo >= lo_v - 1e-12 * abs(lo_v) and hi <= hi_v + 1e-12 * abs(hi_v)


@pytest.mark.parametrize(
    "lower, upper, match",
    [
        ([-2.0, 0.5], [-1.0, 0.5], r"pow with non-integer exponent of \[-2.0, -1.0\] leaves"),
        ([-1.0, 2.5], [1.0, 2.5], "non-integer exponent"),
        ([-8.0, 1 / 3], [-8.0, 1 / 3], "non-integer exponent"),
        ([-2.0, 1.0], [-1.0, 2.0], "non-integer exponent"),  # an exponent interval, not a point
        ([-1e-300, 2.0], [1.0, 3.0], "non-integer exponent"),
    ],
)
def test_non_integer_powers_of_negative_bases_are_refused(lower, upper, match):
    with pytest.raises(wm.InvalidInputError, match=match):
        enclose(x**y, XY, lower, upper)


@pytest.mark.parametrize(
    "expr, lower, upper, expected",
    [
        (ca.sqrt(x), 0.0, 0.0, (0.0, 0.0)),
        (ca.sqrt(x), 0.0, 4.0, (0.0, 2.0)),
        (ca.sqrt(x), 0.0, TINY, (0.0, 2.2227587494850775e-162)),  # sqrt(2^-1074)
        (ca.log(x), 0.0, 1.0, (-INF, 0.0)),
        (ca.log(x), 0.0, 0.0, (-INF, -MAX)),  # contains log(0) = -inf
        (ca.log(x), TINY, TINY, (-744.4400719213813, -744.4400719213812)),
        (ca.log1p(x), -1.0, 0.0, (-INF, 0.0)),
    ],
)
def test_sqrt_and_log_at_zero(expr, lower, upper, expected):
    lo, hi = enclose(expr, x, lower, upper)
    assert lo <= expected[0] and hi >= expected[1]
    assert lo == pytest.approx(expected[0], rel=1e-15, abs=0)
    assert hi == pytest.approx(expected[1], rel=1e-15, abs=0)
    v = _casadi_value(expr, x, [lower])  # CasADi's own value at the lower end is enclosed
    assert lo <= v <= hi


@pytest.mark.parametrize(
    "expr, lower, upper",
    [
        (ca.sqrt(x), -TINY, 1.0),
        (ca.log(x), -TINY, 1.0),
        (ca.log1p(x), -1.0 - 2e-16, 0.0),
    ],
)
def test_sqrt_and_log_just_below_zero_are_refused(expr, lower, upper):
    with pytest.raises(wm.InvalidInputError, match="leaves its real domain"):
        enclose(expr, x, lower, upper)


@pytest.mark.parametrize(
    "expr, name, lower, upper, domain",
    [
        (ca.asin(x), "asin", 0.0, 2.0, "[-1.0, 1.0]"),
        (ca.asin(x), "asin", -1.5, 0.0, "[-1.0, 1.0]"),
        (ca.acos(x), "acos", 0.5, 1.0 + 2**-52, "[-1.0, 1.0]"),
        (ca.atanh(x), "atanh", 0.0, 1.5, "[-1.0, 1.0]"),
        (ca.acosh(x), "acosh", 0.5, 2.0, "[1.0, inf]"),
    ],
)
def test_inverse_functions_outside_their_domain_are_refused(expr, name, lower, upper, domain):
    with pytest.raises(wm.InvalidInputError) as err:
        enclose(expr, x, lower, upper)
    assert f": {name} of [" in str(err.value)
    assert str(err.value).endswith(f"leaves its real domain {domain}")


@pytest.mark.parametrize(
    "expr, lower, upper, expected",
    [
        (ca.cosh(x), 0.0, INF, (1.0, INF)),  # an infinite end stays infinite (no slack)
        (ca.cosh(x), -INF, INF, (1.0, INF)),
        (ca.sinh(x), -INF, INF, (-INF, INF)),
        (ca.sinh(x), 0.0, INF, (0.0, INF)),
        (ca.asinh(x), -INF, 0.0, (-INF, 0.0)),
    ],
)
def test_monotone_functions_on_unbounded_boxes(expr, lower, upper, expected):
    lo, hi = enclose(expr, x, lower, upper)
    assert lo == pytest.approx(expected[0], rel=1e-15) and hi == expected[1]


def test_decreasing_acos_swaps_the_ends():
    lo, hi = enclose(ca.acos(x), x, -0.5, 0.5)  # acos(0.5) = pi/3 < acos(-0.5) = 2 pi/3
    with mp.workprec(PREC):
        assert _contains(lo, hi, mp.acos(mpmath.mpf(0.5)))
        assert _contains(lo, hi, mp.acos(mpmath.mpf(-0.5)))
        assert lo >= mp.pi / 3 * (1 - 1e-15) and hi <= 2 * mp.pi / 3 * (1 + 1e-15)


def test_atan2_on_the_right_half_plane_is_not_the_whole_circle():
    """Only a box that touches the negative x-axis gets [-pi, pi]; x >= 0 keeps atan2's
    own bounds, [-pi/2, pi/2] here (the branch cut is not touched)."""
    lo, hi = enclose(ca.atan2(y, x), XY, [0.0, -1.0], [1.0, 1.0])
    with mp.workprec(PREC):
        assert _contains(lo, hi, -mp.pi / 2) and _contains(lo, hi, mp.pi / 2)
    assert -np.pi / 2 * (1 + 1e-15) <= lo and hi <= np.pi / 2 * (1 + 1e-15)


# ------------------------------------------------------- regressions of two found bugs
# _SLACK was iv.mpf([1 - 2.0**-80, 1 + 2.0**-80]) = [1, 1] (the float 1 - 2**-80 is 1.0), so
# libmp point values were not widened: within half a 113-bit ulp of a float, one endpoint
# excluded the value.
@pytest.mark.parametrize(
    "expr, exact, point",
    [
        (ca.tanh(x), mp.tanh, 1e-20),  # tanh(x) < x: the lower bound x is too high
        (ca.tanh(x), mp.tanh, -1e-20),
        (ca.tanh(x), mp.tanh, 40.0),  # tanh(40) < 1: the lower bound 1 is too high
        (ca.erf(x), mp.erf, 10.0),
        (ca.sinh(x), mp.sinh, 1e-20),
        (ca.cosh(x), mp.cosh, 1e-20),  # cosh(x) > 1: the upper bound 1 is too low
        (ca.atan(x), mp.atan, 1e-20),
        (ca.asin(x), mp.asin, 1e-20),
        (ca.asinh(x), mp.asinh, 1e-20),
        (ca.atanh(x), mp.atanh, 1e-20),
    ],
)
def test_libmp_point_functions_next_to_a_float(expr, exact, point):
    lo, hi = enclose(expr, x, point, point)
    with mp.workprec(PREC):
        assert _contains(lo, hi, exact(mpmath.mpf(point)))


# mpmath.iv.atan2 returns the nearest value as a point interval (not rounded outward):
# at (x, y) = (5.805209929016052e20, -1.5009000117522097e29) it gave [-1.5707963229270774]
# twice, above the exact -1.57079632292707738839...; about 4% of random points missed.
def test_atan2_point_enclosures_contain_the_200_bit_value():
    rng = np.random.default_rng(11)
    missed = []
    with mp.workprec(PREC):
        for a, b in rng.uniform(-10, 10, (2, N_POINTS)).T:
            lo, hi = enclose(ca.atan2(y, x), XY, [a, b], [a, b])
            if not _contains(lo, hi, mp.atan2(mpmath.mpf(float(b)), mpmath.mpf(float(a)))):
                missed.append((a, b))
    assert not missed, f"{len(missed)} of {N_POINTS} points not enclosed, e.g. {missed[0]}"
