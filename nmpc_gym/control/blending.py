"""Blending mechanism of thesis ch. 7: the predicted-healthiness (PH) index (7.5)-(7.8).

Robot-agnostic: it sees predicted task variables ``eta_{i|k-1}`` and their reference
``eta^r_{i|k-1}`` (e.g. positions) and the radius ``r`` of the safe ball
``B = {eta : ||eta - eta^r|| <= r}`` (7.4), nothing of the robot.

* :func:`largest_residual` - ``d_res = max_{i=0..N_b} ||eta_i - eta^r_i||`` (7.5);
* :func:`saturated_distance` - ``d_sat`` of the Richards curve (7.7) at
  ``d_max = min(d_res, r)`` (7.6);
* :func:`ph_index` - ``lambda = sqrt(r^2 - d_sat^2) / r`` (7.8), in ``(0, 1)``;
* :class:`PHIndex` - the four parameters ``Lambda = (mu_1, mu_2, theta_2, zeta)`` of
  Table 7.1 with ``r`` and ``N_b``, evaluating the whole chain on a predicted trajectory.

Numerics. The thesis uses ``zeta = 1e-13``: the Richards curve is then, to 13 digits,
its Gompertz limit ``mu_1 r exp(-exp(-theta_2 (d - mu_2 r)))``. Written as printed,
``(1 + zeta e^a)^(1/zeta)`` rounds ``1 + 1e-13 e^a`` to a double and raises the
rounding error to the power ``1e13``: relative errors of order ``1e-3`` and worse
(tested). We evaluate its logarithm instead,

.. math::

    \\log \\frac{d_{sat}}{\\mu_1 r} = -\\frac{\\log(1 + \\zeta e^{a})}{\\zeta},
    \\quad a = -\\theta_2 (d_{max} - \\mu_2 r),

with ``log1p`` and, for ``zeta e^a < 1``, the ratio ``log1p(y) / y`` (``y = zeta e^a``)
times ``e^a`` (no division by a tiny ``zeta``); above it ``(log(y) + log1p(1/y)) /
zeta``. Both branches are accurate to a few ulp for every ``zeta`` in ``(0, 1]``
(tested against a 50-digit mpmath evaluation) and never overflow: ``e^a`` is formed in
logs. ``lambda`` is computed as ``sqrt((1 - q)(1 + q))``, ``q = d_sat / r <= mu_1 < 1``,
and clipped to the largest double below 1 (``d_sat`` underflows for ``d_max`` far inside
``B``; the thesis' index is in the open interval, which keeps the blended cost (7.2)
strictly convex).

Note on Fig. 7.4: its caption says ``d_sat = mu_2 r`` at ``d_max = 0``. The curve (7.7)
with Table 7.1's numbers gives ``d_sat(0) = mu_1 r exp(-e^{theta_2 mu_2 r}) = 2.8e-9 m``
(``e^{55 * 0.0525} = 17.9``): the caption describes the inflection offset ``mu_2 r``
(where ``d_sat`` rises), not ``d_sat(0)``. We implement (7.7) as printed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from nmpc_gym._validate import as_finite_float, as_int

__all__ = [
    "PHIndex",
    "largest_residual",
    "ph_index",
    "richards_log_ratio",
    "saturated_distance",
]

#: Largest double below 1: the PH index is clipped to it (the open interval (0, 1) of (7.8)).
LAMBDA_MAX = math.nextafter(1.0, 0.0)


def _params(r: Any, mu1: Any, mu2: Any, theta2: Any, zeta: Any, where: str) -> tuple[float, ...]:
    r = as_finite_float("r", r, 0.0, 1e6, lo_open=True, where=where)
    mu1 = as_finite_float("mu1", mu1, 0.0, 1.0, lo_open=True, hi_open=True, where=where)
    mu2 = as_finite_float("mu2", mu2, 0.0, 1.0, lo_open=True, hi_open=True, where=where)
    theta2 = as_finite_float("theta2", theta2, 0.0, 1e12, lo_open=True, where=where)
    zeta = as_finite_float("zeta", zeta, 0.0, 1.0, lo_open=True, where=where)
    return r, mu1, mu2, theta2, zeta


def richards_log_ratio(a: float, zeta: float) -> float:
    """``-log(1 + zeta e^a) / zeta``: the logarithm of the Richards factor of (7.7).

    Accurate for every ``zeta`` in ``(0, 1]`` and every finite ``a`` (see the module
    docstring); the result is ``<= 0`` and may be ``-inf`` (``d_sat`` underflows to 0).
    """
    log_y = math.log(zeta) + a  # log(zeta e^a), never overflows
    if log_y < 0.0:
        y = math.exp(log_y)
        ratio = 1.0 if y == 0.0 else math.log1p(y) / y  # log1p(y) / y -> 1 as y -> 0
        log_s = a + math.log(ratio)  # log( e^a log1p(y)/y ) = log( log1p(y) / zeta )
        if log_s > 709.0:
            return -math.inf
        return -math.exp(log_s)
    # y >= 1: log1p(y) = log(y) + log1p(1/y), both terms finite
    return -(log_y + math.log1p(math.exp(-log_y))) / zeta


def saturated_distance(
    d_max: Any,
    r: float,
    mu1: float = 0.99,
    mu2: float = 0.3,
    theta2: float = 55.0,
    zeta: float = 1e-13,
) -> float:
    """``d_sat`` of eq. (7.7): the Richards curve ``mu_1 r / (1 + zeta e^{-theta_2 (d_max -
    mu_2 r)})^{1/zeta}`` at ``d_max`` in ``[0, r]`` [m]; in ``[0, mu_1 r)``.

    Raises:
        ValueError: ``d_max`` outside ``[0, r]`` or not finite, or a parameter out of its
            range (``r > 0``, ``0 < mu_1, mu_2 < 1``, ``theta_2 > 0``, ``0 < zeta <= 1``).
    """
    r, mu1, mu2, theta2, zeta = _params(r, mu1, mu2, theta2, zeta, "saturated_distance")
    d = as_finite_float("d_max", d_max, 0.0, r, where="saturated_distance")
    a = -theta2 * (d - mu2 * r)
    return mu1 * r * math.exp(richards_log_ratio(a, zeta))


def ph_index(d_sat: Any, r: float) -> float:
    """The PH index of eq. (7.8), ``sqrt(r^2 - d_sat^2) / r``, clipped into ``(0, 1)``.

    Raises:
        ValueError: ``d_sat`` outside ``[0, r)`` or not finite, ``r <= 0``.
    """
    r = as_finite_float("r", r, 0.0, 1e6, lo_open=True, where="ph_index")
    d = as_finite_float("d_sat", d_sat, 0.0, r, hi_open=True, where="ph_index")
    q = d / r
    lam = math.sqrt((1.0 - q) * (1.0 + q))
    return min(max(lam, 5e-324), LAMBDA_MAX)


def largest_residual(eta: Any, eta_ref: Any, n_b: int) -> float:
    """``d_res`` of eq. (7.5): ``max_{i = 0..N_b} ||eta_i - eta^r_i||``.

    Args:
        eta: predicted task variables ``(M, n_eta)`` of the previous solution, ``M >= N_b + 1``.
        eta_ref: their references, same shape.
        n_b: the virtual horizon ``N_b`` (intervals; ``N_b + 1`` nodes are used).

    Raises:
        ValueError: mismatched or non-2-D shapes, non-finite entries, ``N_b`` not in
            ``[0, M - 1]``.
    """
    e = np.asarray(eta, dtype=float)
    er = np.asarray(eta_ref, dtype=float)
    if e.ndim != 2 or e.shape != er.shape or e.shape[0] < 1:
        raise ValueError(
            f"largest_residual: eta and eta_ref must be 2-D arrays of the same shape (M, n_eta), "
            f"got {e.shape} and {er.shape}"
        )
    n_b = as_int("n_b", n_b, 0, e.shape[0] - 1, where="largest_residual")
    d = e[: n_b + 1] - er[: n_b + 1]
    if not np.all(np.isfinite(d)):
        raise ValueError("largest_residual: eta and eta_ref must be finite")
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d))))


@dataclass(frozen=True)
class PHIndex:
    """The blending mechanism (7.5)-(7.8) with its Table-7.1 parameters.

    Attributes:
        r: radius of the safe ball ``B`` (7.4) [m].
        n_b: virtual horizon ``N_b`` [intervals], ``N_b <= N``.
        mu1: upper asymptote factor (``d_sat -> mu_1 r``), close to but below 1.
        mu2: lag factor: ``d_sat`` rises around ``d_max = mu_2 r``.
        theta2: growth rate [1/m].
        zeta: Richards shape parameter in ``(0, 1]`` (1: logistic; -> 0: Gompertz).
        lambda0: the index before a previous solution exists (sec. 7.5.3: 0.5).

    Example:
        >>> ph = PHIndex()
        >>> round(ph.from_distance(0.0), 6), round(ph.from_distance(ph.r), 3)
        (1.0, 0.149)
    """

    r: float = 0.175
    n_b: int = 10
    mu1: float = 0.99
    mu2: float = 0.3
    theta2: float = 55.0
    zeta: float = 1e-13
    lambda0: float = 0.5

    def __post_init__(self) -> None:
        _params(self.r, self.mu1, self.mu2, self.theta2, self.zeta, "PHIndex")
        as_int("n_b", self.n_b, 0, 100_000, where="PHIndex")
        as_finite_float("lambda0", self.lambda0, 0.0, 1.0, lo_open=True, hi_open=True,
                        where="PHIndex")  # fmt: skip

    def from_distance(self, d_res: Any) -> float:
        """``lambda`` from the largest residual ``d_res >= 0`` [m]: (7.6), (7.7), (7.8)."""
        d = as_finite_float("d_res", d_res, 0.0, math.inf, where="PHIndex.from_distance")
        d_max = min(d, self.r)  # (7.6)
        d_sat = saturated_distance(d_max, self.r, self.mu1, self.mu2, self.theta2, self.zeta)
        return ph_index(d_sat, self.r)

    def __call__(self, eta: Any, eta_ref: Any) -> float:
        """``lambda`` from a predicted trajectory ``eta (M, n_eta)`` and its reference."""
        return self.from_distance(largest_residual(eta, eta_ref, self.n_b))

    @property
    def lambda_min(self) -> float:
        """The smallest index, at ``d_max = r``."""
        return self.from_distance(self.r)

    def as_dict(self) -> dict[str, Any]:
        """The parameters (for result files)."""
        return asdict(self)
