"""Elementary functions whose results are the same bits on every CPU.

numpy's ``sin``, ``cos``, ``exp``, ``tanh``, ``power``, ``arctan2`` and friends dispatch at run
time to SIMD kernels (SVML on AVX-512, other polynomials on AVX2 or baseline) that round
differently in the last bit; BLAS products sum in an order that depends on the kernel chosen
for the CPU; and compiled loops such as ``np.interp`` or ``scipy.ndimage`` may fuse a multiply
and an add into one FMA on processors that have it. Any of these, on a path that reaches a
pixel, made the synthetic world's bytes depend on the machine that built it.

Everything here is built from operations whose results IEEE 754 fixes exactly: ``+``, ``-``,
``*``, ``/``, ``sqrt``, comparisons, ``floor``, ``ldexp`` / ``frexp`` and integer arithmetic,
each a separate numpy ufunc call (so nothing can be fused), in float64. The polynomials are
fdlibm's (Sun Microsystems, freely distributable); the accuracy is about one unit in the last
place, which the world does not need: what it needs is that the bits never change.

Functions accept Python floats or numpy arrays and return float64 (a Python float for a
Python float argument).

Not replaced, and why: numpy's normal generator (ziggurat) compares against the C library's
``exp`` only in its rare wedge branch, where a different last bit flips a draw only for a uniform
within one unit in the last place of the boundary; ``scipy.special.ndtri`` sets one threshold per
area from a scalar, where the same holds. Replacing either would have changed every area.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "PI",
    "atan",
    "atan2",
    "cos",
    "exp",
    "gaussian_filter",
    "hypot",
    "interp",
    "log",
    "pow",
    "sin",
    "sincos",
    "tanh",
]

PI = 3.141592653589793  # the float64 nearest pi (the literal is exact, not computed)
_HALF_PI = 1.5707963267948966
_TWO_OVER_PI = 6.36619772367581382433e-01
# pi/2 in three parts whose first two have trailing zero bits, so k * part is exact for |k| < 2**20.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_SIN = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_COS = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_EXP = (
    1.66666666666666019037e-01,
    -2.77777777770155933842e-03,
    6.61375632143793436117e-05,
    -1.65339022054652515390e-06,
    4.13813679705723846039e-08,
)
_LG = (
    6.666666666666735130e-01,
    3.999999999940941908e-01,
    2.857142874366239149e-01,
    2.222219843214978396e-01,
    1.818357216161805012e-01,
    1.531383769920937332e-01,
    1.479819860511658591e-01,
)
_SQRT3 = 1.7320508075688772
_TAN_PI_12 = 0.2679491924311227
_PI_6 = 0.5235987755982988
#: atan(u) = u * sum_k (-1)^k u^(2k) / (2k + 1); 12 terms reach 1e-16 for |u| <= tan(pi/12).
_ATAN = tuple((-1.0) ** k / (2 * k + 1) for k in range(12))


def _arr(x: Any) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(x) == 0
    return np.asarray(x, dtype=np.float64), scalar


def _out(v: np.ndarray, scalar: bool) -> Any:
    return float(v) if scalar else v


def _horner(z: np.ndarray, coefs: tuple[float, ...]) -> np.ndarray:
    acc = z * coefs[-1]
    acc += coefs[-2]
    for c in coefs[-3::-1]:
        acc *= z
        acc += c
    return acc


def sincos(x: Any) -> tuple[Any, Any]:
    """``(sin x, cos x)`` for ``|x| < 1e5`` (Cody-Waite reduction by pi/2, fdlibm kernels)."""
    a, scalar = _arr(x)
    if np.any(np.abs(a) > 1e5):
        raise ValueError("sincos: |x| must be below 1e5 for an exact reduction")
    k = np.floor(a * _TWO_OVER_PI + 0.5)
    r = a - k * _PIO2_1
    r = r - k * _PIO2_2
    r = r - k * _PIO2_3
    z = r * r
    s = r + (r * z) * _horner(z, _SIN)
    c = (1.0 - 0.5 * z) + (z * z) * _horner(z, _COS)
    q = k.astype(np.int64)
    odd = (q & 1).astype(bool)
    sin_v = np.where(odd, c, s)  # quadrants 1 and 3 swap the two
    cos_v = np.where(odd, s, c)
    np.negative(sin_v, out=sin_v, where=(q & 2).astype(bool))  # quadrants 2, 3: sin < 0
    np.negative(cos_v, out=cos_v, where=((q + 1) & 2).astype(bool))  # quadrants 1, 2: cos < 0
    return _out(sin_v, scalar), _out(cos_v, scalar)


def sin(x: Any) -> Any:
    """Sine (see :func:`sincos`)."""
    return sincos(x)[0]


def cos(x: Any) -> Any:
    """Cosine (see :func:`sincos`)."""
    return sincos(x)[1]


def exp(x: Any) -> Any:
    """``e**x``; below -700 it is 0, above 700 an error (the world never gets there)."""
    a, scalar = _arr(x)
    if np.any(a > 700):
        raise ValueError("exp: argument above 700 would overflow")
    a = np.maximum(a, -745.0)
    k = np.floor(a * _INV_LN2 + 0.5)
    hi = a - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    z = r * r
    c = r - z * _horner(z, _EXP)
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    out = np.ldexp(y, k.astype(np.int32))
    out = np.where(a <= -700.0, 0.0, out)
    return _out(out, scalar)


def log(x: Any) -> Any:
    """Natural logarithm of ``x > 0`` (an error otherwise)."""
    a, scalar = _arr(x)
    if np.any(~(a > 0)) or np.any(~np.isfinite(a)):
        raise ValueError("log: argument must be finite and positive")
    m, e = np.frexp(a)  # a = m * 2**e, m in [0.5, 1)
    small = m < 0.70710678118654752440
    m = np.where(small, m * 2.0, m)
    k = (e - small.astype(e.dtype)).astype(np.float64)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * _horner(w, (_LG[1], _LG[3], _LG[5]))
    t2 = z * _horner(w, (_LG[0], _LG[2], _LG[4], _LG[6]))
    big_r = t2 + t1
    hfsq = 0.5 * f * f
    out = k * _LN2_HI - ((hfsq - (s * (hfsq + big_r) + k * _LN2_LO)) - f)
    return _out(out, scalar)


def pow(x: Any, y: float) -> Any:
    """``x**y`` for ``x >= 0`` and a positive float ``y`` (0 at 0)."""
    a, scalar = _arr(x)
    if np.any(a < 0) or not y > 0:
        raise ValueError("pow: needs x >= 0 and y > 0")
    pos = a > 0
    safe = np.where(pos, a, 1.0)
    out = np.where(pos, exp(np.asarray(log(safe)) * y), 0.0)
    return _out(out, scalar)


def tanh(x: Any) -> Any:
    """Hyperbolic tangent."""
    a, scalar = _arr(x)
    t = exp(-2.0 * np.minimum(np.abs(a), 22.0))
    v = (1.0 - t) / (1.0 + t)
    return _out(np.where(a < 0, -v, v), scalar)


def atan(x: Any) -> Any:
    """Arc tangent (two argument reductions, then an odd series)."""
    a, scalar = _arr(x)
    t = np.abs(a)
    inv = t > 1.0
    t = np.where(inv, 1.0 / np.where(inv, t, 1.0), t)
    shift = t > _TAN_PI_12
    t = np.where(shift, (t * _SQRT3 - 1.0) / (t + _SQRT3), t)
    v = t * _horner(t * t, _ATAN)
    v = np.where(shift, v + _PI_6, v)
    v = np.where(inv, _HALF_PI - v, v)
    return _out(np.where(a < 0, -v, v), scalar)


def atan2(y: Any, x: Any) -> Any:
    """``atan2(y, x)`` in ``(-pi, pi]`` (0 at the origin)."""
    ya, ys = _arr(y)
    xa, xs = _arr(x)
    ya, xa = np.broadcast_arrays(ya, xa)
    ax, ay = np.abs(xa), np.abs(ya)
    swap = ay > ax
    num = np.where(swap, ax, ay)
    den = np.where(swap, ay, ax)
    base = np.asarray(atan(np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)))
    v = np.where(swap, _HALF_PI - base, base)  # angle of (|x|, |y|) in [0, pi/2]
    v = np.where(xa < 0, PI - v, v)
    v = np.where(ya < 0, -v, v)
    return _out(v, ys and xs)


def hypot(a: Any, b: Any) -> Any:
    """``sqrt(a*a + b*b)`` (no overflow guard: the world's values are small)."""
    aa, sa = _arr(a)
    bb, sb = _arr(b)
    return _out(np.sqrt(aa * aa + bb * bb), sa and sb)


def interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """:func:`numpy.interp` for increasing ``xp``, without a fused multiply-add."""
    x = np.asarray(x, np.float64)
    xp = np.asarray(xp, np.float64)
    fp = np.asarray(fp, np.float64)
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    x0, x1, f0, f1 = xp[j], xp[j + 1], fp[j], fp[j + 1]
    dx = x1 - x0
    slope = np.where(dx > 0, (f1 - f0) / np.where(dx > 0, dx, 1.0), 0.0)
    out = slope * (x - x0)
    out = out + f0
    out = np.where(x <= xp[0], fp[0], out)
    return np.where(x >= xp[-1], fp[-1], out)


def gaussian_filter(image: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """:func:`scipy.ndimage.gaussian_filter` of a 2-D array (mode ``reflect``), as one shifted
    multiply and add at a time in float64; returns the input's dtype."""
    radius = int(truncate * sigma + 0.5)
    xs = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.asarray(exp(-0.5 / (sigma * sigma) * (xs * xs)))
    total = 0.0
    for v in w:
        total += float(v)
    w = w / total
    out = np.asarray(image, np.float64)
    for axis in (0, 1):
        n = out.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        padded = np.pad(out, pad, mode="symmetric")  # scipy's "reflect" is numpy's "symmetric"
        acc = np.zeros_like(out)
        for j, wj in enumerate(w):
            part = padded[j : j + n] if axis == 0 else padded[:, j : j + n]
            acc = acc + part * wj
        out = acc
    return out.astype(image.dtype)
