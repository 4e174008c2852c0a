"""sin and cos by one fixed sequence of float64 operations, for NumPy arrays and Numba alike.

The acrobot's NumPy reference and its Numba kernel must give the same floats, but NumPy's
``np.sin`` (possibly SIMD) and the libm ``sin`` a kernel calls need not agree in the last bit, and
a kernel that calls libm cannot be vectorized. :func:`sincos` is written once as plain arithmetic
(``+ − ×`` and ``floor``, each correctly rounded in IEEE 754, no branches): NumPy runs it on whole
arrays, Numba compiles the same function (``njit``, no ``fastmath``: no reassociation, no FMA
contraction), so both give the same bits, and LLVM can inline and vectorize it.

Method. Cody–Waite reduction by π/2: ``n = rint(x · 2/π)`` (the 1.5·2⁵² shifter, round half to
even), ``y = x − n·π/2`` with π/2 split as ``P1 + P2 + P3`` (P1, P2 of 33 significant bits, so
``n·P1`` and ``n·P2`` are exact for ``|n| < 2²⁰``, ``x − n·P1`` is exact by Sterbenz), the
rounding error of ``− n·P2`` kept by TwoSum and carried with ``− n·P3`` as a tail ``yt``; then
Taylor polynomials on ``|y| ≤ π/4``, evaluated by Estrin's scheme (short dependency chains):
sin through y¹⁷, cos through y¹⁶ (truncation below 2e-19 relative), each with the tail's
first-order term; the quadrant ``n mod 4`` picks and signs them by exact multiplications by 0, 1
and −1. Against the exact values (200-bit mpmath) it stays within 1 ulp for ``|x| ≤ 1e5``
(0.83 ulp the worst seen; glibc's ``sin`` 0.51; ``tests/unit/test_rllab_sincos.py``); beyond
``|x| ≈ 1.6e6`` the products ``n·P1`` are no longer exact and the error grows (the angle
itself is then only known to ~1e-10 rad). NaN and ±inf give NaN.

Numba's cache of the kernels that inline this function is keyed on ``_kernels.py``'s text, not
this file's: a change here must bump ``_kernels._TRIG_REV``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

TWO_OVER_PI = 0.6366197723675814
SHIFTER = 6755399441055744.0  # 1.5 · 2⁵²: (v + S) − S rounds v to the nearest integer (ties even)
P1 = 1.5707963267341256  # π/2 to 33 significant bits
P2 = 6.077100506303966e-11  # the next 33 bits
P3 = 2.0222662487959506e-21  # the rest, rounded (π/2 − P1 − P2 − P3 ≈ 1e-37)
# Taylor coefficients (−1)^k / (2k+1)! and (−1)^k / (2k)!, rounded to float64
S3, S5, S7, S9 = -0.16666666666666666, 0.008333333333333333, -0.0001984126984126984, \
    2.7557319223985893e-06
S11, S13, S15, S17 = -2.505210838544172e-08, 1.6059043836821613e-10, -7.647163731819816e-13, \
    2.8114572543455206e-15
C4, C6, C8, C10 = 0.041666666666666664, -0.001388888888888889, 2.48015873015873e-05, \
    -2.755731922398589e-07
C12, C14, C16 = 2.08767569878681e-09, -1.1470745597729725e-11, 4.779477332387385e-14


def sincos(x: Any) -> tuple[Any, Any]:
    """``(sin x, cos x)`` of a float or float64 array; the same bits in NumPy and in Numba."""
    n = (x * TWO_OVER_PI + SHIFTER) - SHIFTER
    t = x - n * P1  # exact
    b = -(n * P2)  # exact
    r = t + b  # TwoSum: r + e = t + b exactly
    bb = r - t
    e = (t - (r - bb)) + (b - bb)
    c = e - n * P3
    y = r + c
    yt = (r - y) + c  # y + yt = x − n·π/2 to ~1e-32 relative
    z = y * y
    # the polynomials in z by Estrin's scheme (short dependency chains: the kernel is latency-bound)
    z2 = z * z
    z4 = z2 * z2
    ps = ((S3 + z * S5) + z2 * (S7 + z * S9)) + z4 * ((S11 + z * S13) + z2 * (S15 + z * S17))
    sn = y + (yt + y * z * ps)  # sin(y + yt) ≈ sin y + yt
    pc = ((C4 + z * C6) + z2 * (C8 + z * C10)) + z4 * ((C12 + z * C14) + z2 * C16)
    hz = 0.5 * z
    w = 1.0 - hz
    cs = w + (((1.0 - w) - hz) + (z2 * pc - y * yt))  # cos(y + yt) ≈ cos y − y·yt
    # quadrant n mod 4 = 2·hi + odd: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s)
    h2 = np.floor(n * 0.5)
    odd = n - 2.0 * h2
    hi = h2 - 2.0 * np.floor(n * 0.25)
    s_sign = 1.0 - 2.0 * hi
    c_sign = s_sign - 2.0 * s_sign * odd  # −s_sign when odd
    return sn * (s_sign - s_sign * odd) + cs * (s_sign * odd), cs * (c_sign - c_sign * odd) + sn * (
        c_sign * odd)
