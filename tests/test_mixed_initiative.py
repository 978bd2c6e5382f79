"""Thesis ch. 7: blending mechanism (7.5)-(7.8), the MI OCP (7.2), controller, env, pilots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmpc_gym.control.blending import (
    LAMBDA_MAX,
    PHIndex,
    largest_residual,
    ph_index,
    richards_log_ratio,
    saturated_distance,
)

mpmath = pytest.importorskip("mpmath")  # via torch -> sympy: the high-precision reference


# ----------------------------------------------------------------------------- blending
def _dsat_mp(d: float, r: float, mu1: float, mu2: float, theta2: float, zeta: float) -> float:
    """(7.7) in 60-digit arithmetic, written exactly as printed."""
    with mpmath.workdps(60):
        d, r, mu1, mu2, theta2, zeta = map(mpmath.mpf, (d, r, mu1, mu2, theta2, zeta))
        base = 1 + zeta * mpmath.exp(-theta2 * (d - mu2 * r))
        return float(mu1 * r / base ** (1 / zeta))


@pytest.mark.parametrize("zeta", [1e-13, 1e-8, 1e-3, 0.1, 1.0])
@pytest.mark.parametrize("d", [0.0, 1e-4, 0.01, 0.0525, 0.08, 0.1, 0.15, 0.175])
def test_richards_matches_high_precision(d: float, zeta: float) -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    ref = _dsat_mp(d, r, mu1, mu2, theta2, zeta)
    got = saturated_distance(d, r, mu1, mu2, theta2, zeta)
    assert got == pytest.approx(ref, rel=1e-12, abs=0.0)


def test_naive_formula_is_wrong_at_thesis_zeta() -> None:
    # the printed formula in doubles: (1 + 1e-13 e^a)^(1e13) loses ~3 digits or more
    r, mu1, mu2, theta2, zeta = 0.175, 0.99, 0.3, 55.0, 1e-13
    d = 0.08
    naive = mu1 * r / (1 + zeta * math.exp(-theta2 * (d - mu2 * r))) ** (1 / zeta)
    ref = _dsat_mp(d, r, mu1, mu2, theta2, zeta)
    assert abs(naive - ref) / ref > 1e-6
    assert saturated_distance(d, r, mu1, mu2, theta2, zeta) == pytest.approx(ref, rel=1e-12)


def test_gompertz_limit() -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    for d in (0.0, 0.05, 0.1, 0.175):
        gompertz = mu1 * r * math.exp(-math.exp(-theta2 * (d - mu2 * r)))
        assert saturated_distance(d, r, zeta=1e-13) == pytest.approx(gompertz, rel=1e-11)


def test_logistic_case() -> None:
    r, mu1, mu2, theta2 = 0.175, 0.99, 0.3, 55.0
    d = 0.07
    logistic = mu1 * r / (1 + math.exp(-theta2 * (d - mu2 * r)))
    assert saturated_distance(d, r, zeta=1.0) == pytest.approx(logistic, rel=1e-14)


def test_ph_index_thesis_values() -> None:
    ph = PHIndex()
    assert ph.r == 0.175 and ph.n_b == 10 and ph.zeta == 1e-13 and ph.lambda0 == 0.5
    # deep inside B: full authority to the pilot (but strictly below 1)
    lam0 = ph.from_distance(0.0)
    assert lam0 < 1.0 and lam0 == pytest.approx(1.0, abs=3e-16)
    assert ph_index(0.0, 0.175) == LAMBDA_MAX  # d_sat = 0 is clipped into the open interval
    # on the boundary and beyond (7.6): sqrt(1 - (mu1 exp(-exp(-theta2 (1 - mu2) r)))^2)
    q = 0.99 * math.exp(-math.exp(-55.0 * 0.7 * 0.175))
    assert ph.from_distance(0.175) == pytest.approx(math.sqrt(1 - q * q), rel=1e-12)
    assert ph.from_distance(5.0) == ph.from_distance(0.175)
    assert 0.14 < ph.lambda_min < 0.15
    lams = [ph.from_distance(d) for d in np.linspace(0.0, 0.2, 41)]
    assert np.all(np.diff(lams) <= 0.0)  # non-increasing


def test_largest_residual_uses_nb_plus_one_nodes() -> None:
    eta = np.zeros((51, 3))
    ref = np.zeros((51, 3))
    eta[11] = (0.3, 0.0, 0.4)  # 0.5 m off at node 11
    eta[10] = (0.0, 0.1, 0.0)
    assert largest_residual(eta, ref, 10) == pytest.approx(0.1)
    assert largest_residual(eta, ref, 11) == pytest.approx(0.5)
    ph = PHIndex(n_b=10)
    assert ph(eta, ref) == ph.from_distance(0.1)


@given(
    d=st.floats(0.0, 10.0),
    zeta=st.floats(1e-300, 1.0, exclude_min=False),
    theta2=st.floats(1e-3, 1e6),
    mu1=st.floats(0.01, 0.999),
    mu2=st.floats(0.01, 0.99),
    r=st.floats(1e-3, 10.0),
)
@settings(max_examples=300, deadline=None)
def test_ph_index_in_open_interval(d, zeta, theta2, mu1, mu2, r) -> None:
    ph = PHIndex(r=r, mu1=mu1, mu2=mu2, theta2=theta2, zeta=zeta)
    lam = ph.from_distance(d)
    assert 0.0 < lam < 1.0 and math.isfinite(lam)
    assert lam >= math.sqrt(1 - mu1 * mu1) * (1 - 1e-12)
    dsat = saturated_distance(min(d, r), r, mu1, mu2, theta2, zeta)
    assert 0.0 <= dsat < mu1 * r * (1 + 1e-15)


@given(a=st.floats(-1e6, 1e6), zeta=st.floats(1e-300, 1.0))
@settings(max_examples=200, deadline=None)
def test_richards_log_ratio_never_raises(a, zeta) -> None:
    v = richards_log_ratio(a, zeta)
    assert v <= 0.0 and not math.isnan(v)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"r": 0.0}, "r must be"),
        ({"r": -1.0}, "r must be"),
        ({"mu1": 1.0}, "mu1 must be"),
        ({"mu2": 0.0}, "mu2 must be"),
        ({"theta2": 0.0}, "theta2 must be"),
        ({"zeta": 0.0}, "zeta must be"),
        ({"zeta": 1.5}, "zeta must be"),
        ({"n_b": -1}, "n_b must be"),
        ({"lambda0": 1.0}, "lambda0 must be"),
    ],
)
def test_ph_parameters_validated(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        PHIndex(**kwargs)


def test_blending_bad_inputs() -> None:
    with pytest.raises(ValueError, match="d_max"):
        saturated_distance(0.2, 0.175)
    with pytest.raises(ValueError, match="d_max"):
        saturated_distance(float("nan"), 0.175)
    with pytest.raises(TypeError, match="d_max"):
        saturated_distance("0.1", 0.175)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="d_sat"):
        ph_index(0.175, 0.175)
    with pytest.raises(ValueError, match="d_res"):
        PHIndex().from_distance(-0.1)
    with pytest.raises(ValueError, match="same shape"):
        largest_residual(np.zeros((5, 3)), np.zeros((4, 3)), 2)
    with pytest.raises(ValueError, match="n_b"):
        largest_residual(np.zeros((5, 3)), np.zeros((5, 3)), 5)
    with pytest.raises(ValueError, match="finite"):
        largest_residual(np.full((5, 3), np.nan), np.zeros((5, 3)), 2)
