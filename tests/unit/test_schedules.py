"""policylab.optim.schedules: constant, linear, parse."""

from __future__ import annotations

import math
import pickle

import pytest

from policylab.errors import ConfigError
from policylab.optim import constant, linear, parse


def test_constant_and_linear() -> None:
    assert constant(3e-4)(0.0) == constant(3e-4)(1.0) == 3e-4
    lin = linear(1.0, 0.2)
    assert lin(0.0) == 1.0 and lin(1.0) == pytest.approx(0.2) and lin(0.5) == pytest.approx(0.6)
    assert lin(-1.0) == 1.0 and lin(2.0) == pytest.approx(0.2)  # progress clipped to [0, 1]
    assert pickle.loads(pickle.dumps(lin))(0.5) == pytest.approx(0.6)


@pytest.mark.parametrize(
    "value, at0, at1",
    [
        (3e-4, 3e-4, 3e-4),
        (2, 2.0, 2.0),
        ("1e-3", 1e-3, 1e-3),
        ("lin_1e-3", 1e-3, 0.0),
        ("LIN_2.5e-4", 2.5e-4, 0.0),
        ("lin_1e-3_1e-5", 1e-3, 1e-5),
    ],
)
def test_parse(value: object, at0: float, at1: float) -> None:
    s = parse(value)
    assert s(0.0) == pytest.approx(at0) and s(1.0) == pytest.approx(at1)


def test_parse_passes_callables_through() -> None:
    def f(p: float) -> float:
        return 1.0 - p

    assert parse(f) is f


@pytest.mark.parametrize(
    "bad", ["abc", "lin_", "lin_x", "lin_1_2_3", "nan", "inf", "", True, math.nan, None, [1e-3]]
)
def test_parse_rejects_garbage(bad: object) -> None:
    with pytest.raises(ConfigError, match="learning_rate must be a number, 'lin_<start>'"):
        parse(bad, name="learning_rate")
