"""``policylab.envs.rllab._trig.sincos``: within 1 ulp of the true sin / cos, same bits in Numba.

The acrobot's NumPy reference and its Numba kernel both take sin and cos from this one
polynomial, so that they agree bit for bit; it must also be accurate over the angles a spinning
link reaches (hundreds of radians, more over long runs without resets).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from policylab.envs.rllab._trig import sincos

mpmath = pytest.importorskip("mpmath")


def _ulps(x: np.ndarray, got: np.ndarray, fn: object) -> np.ndarray:
    """|got − f(x)| in units of the last place of the correctly rounded f(x) (200-bit mpmath)."""
    out = np.empty(len(x))
    with mpmath.workprec(200):
        for j, (xi, gi) in enumerate(zip(x.tolist(), got.tolist(), strict=True)):
            t = fn(mpmath.mpf(xi))
            out[j] = abs(float(mpmath.mpf(gi) - t)) / math.ulp(float(t))
    return out


def _inputs() -> np.ndarray:
    rng = np.random.default_rng(0)
    xs = [rng.uniform(-b, b, 1500) for b in (1.0, 10.0, 600.0, 1e5)]
    # near multiples of π/2, where the reduction cancels most
    k = rng.integers(-60_000, 60_000, 1500)
    xs.append(k * (np.pi / 2) + rng.normal(0.0, 1e-6, 1500))
    xs.append(np.array([0.0, -0.0, 1e-300, -1e-300, 1e-8, np.pi / 4, np.pi, 0.5 * np.pi]))
    return np.concatenate(xs)


def test_within_one_ulp_up_to_1e5() -> None:
    x = _inputs()
    s, c = sincos(x)
    es, ec = _ulps(x, s, mpmath.sin), _ulps(x, c, mpmath.cos)
    assert es.max() < 1.0 and ec.max() < 1.0, (es.max(), ec.max())
    # and libm agrees to the last bit most of the time (it is within 1 ulp too)
    assert np.mean(s == np.array([math.sin(v) for v in x.tolist()])) > 0.9


def test_the_ulp_check_sees_a_one_ulp_error() -> None:
    x = np.array([0.3, 2.0, 400.0])
    s, _ = sincos(x)
    assert _ulps(x, np.nextafter(np.nextafter(s, 2.0), 2.0), mpmath.sin).min() > 1.0


def test_special_values() -> None:
    with np.errstate(invalid="ignore"):
        s, c = sincos(np.array([0.0, np.nan, np.inf, -np.inf]))
    assert s[0] == 0.0 and c[0] == 1.0
    assert np.isnan(s[1:]).all() and np.isnan(c[1:]).all()


def test_numba_gives_the_same_bits() -> None:
    numba = pytest.importorskip("numba")
    scalar = numba.njit(sincos)
    x = np.concatenate([_inputs(), np.random.default_rng(1).normal(0.0, 3e6, 500)])
    s, c = sincos(x)
    for xi, si, ci in zip(x.tolist(), s.tolist(), c.tolist(), strict=True):
        assert scalar(xi) == (si, ci)
