"""Obstacle-avoidance constraints for any robot with a position map (thesis ch. 6).

Per obstacle slot ``j`` the stage constraint is the distance of the robot's position
``p = pos(x)`` to the obstacle centre ``o_j`` against a clearance ``d_j``, either

* ``"lcl"`` — the least-conservative linearised form (6.1):
  ``h_j = ||p - o_j||_2 - d_j >= 0``, or
* ``"squared"`` — the smooth counterpart (6.2): ``h_j = ||p - o_j||_2^2 - d_j^2 >= 0``.

Under RTI (one Gauss-Newton linearisation and one QP per sample) the QP sees the
half-spaces ``H_1`` / ``H_2`` of Proposition 1 and ``H_2 ⊆ H_1 ⊂ S``: the squared form
is more conservative (:func:`linearized_halfspace` computes both).

Both are soft with the exact L1 penalty of (6.3a, 6.3e-f): slacks ``eps >= 0`` with
penalties ``zl = mu_l``, ``zu = mu_u`` (6.5), ``Zl = Zu = 0``; the upper bound of the row
is ``d_M`` (Definition 12, ``1e5`` m in sec. 6.4.1, i.e. inactive). The slack's own
upper bound ``eps <= 1e5`` of sec. 6.4.1 is not a variable bound of the engine's OCP;
with an L1 penalty of 1.4e4 per metre it never binds (a slack of 1e5 m would cost
1.4e9), and :meth:`ObstacleConstraints.slack_within_bounds` checks a result against it.

The obstacles are **stage parameters** (4 per slot: centre ``o`` [m], clearance
``d`` [m]), so positions predicted over the horizon (static, ballistic, any predictor:
:mod:`nmpc_gym.obstacles`) enter with :meth:`RTISolver.set_params` every step and
obstacles appear or disappear without rebuilding the solver: the capacity is fixed at
build, unused slots are *parked* at :attr:`ObstacleConstraints.PARK` (far from any
workspace; their rows are inactive).

Robot-agnostic: the robot enters only through ``pos(x) -> SX (3,)`` (or ``(2,)`` for a
planar robot).

Example:
    >>> import casadi as ca
    >>> cons = ObstacleConstraints(lambda x: x[0:3], capacity=2, clearance=0.2)
    >>> x, u, p = ca.SX.sym("x", 3), ca.SX.sym("u", 0), ca.SX.sym("p", cons.n_p)
    >>> cons.h(x, u, p).shape
    (2, 1)
    >>> P = cons.stage_params([[1.0, 0.0, 0.0]], n_stages=3)   # one obstacle, one slot parked
    >>> P.shape, bool(P[0, 4] == cons.PARK)
    ((3, 8), True)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import casadi as ca
import numpy as np

__all__ = [
    "FORMULATIONS",
    "ObstacleConstraints",
    "linearized_halfspace",
    "max_incursion",
    "tightened_clearance",
]

#: The selectable formulations: (6.1) and (6.2).
FORMULATIONS = ("lcl", "squared")
#: Slack penalties of the rows: the thesis' exact L1 (6.3a, 6.3e-f), an L2 band, both.
PENALTIES = ("l1", "l2", "l1+l2")

Formulation = Literal["lcl", "squared"]


class ObstacleConstraints:
    """Soft obstacle constraints (6.3e-f) over a fixed number of parameter slots.

    Args:
        pos: ``pos(x) -> SX`` of ``dim`` entries (3 by default), the robot's position.
        capacity: number of obstacle slots (fixed at build; ``>= 1``).
        clearance: default clearance ``d_C`` [m] of a slot (thesis: 0.2 m); each call of
            :meth:`stage_params` may override it per obstacle and stage.
        formulation: ``"lcl"`` (6.1, default) or ``"squared"`` (6.2).
        mu_l, mu_u: L1 penalties of the lower / upper slacks (6.5): 14.5e3, 14.2e3.
        d_max: upper bound ``d_M`` of the distance (Definition 12; 1e5 m).
        p_offset: index of the first obstacle parameter in the stage parameter vector
            (if the OCP has other parameters before them).
        dim: dimension of the workspace (3, or 2 for a planar robot).

    Raises:
        ValueError: for an unknown formulation, a capacity < 1, a non-positive clearance
            or penalties, ``d_max <= clearance``.

    Attributes:
        n_p: number of stage parameters used (``p_offset + 4 * capacity``).
    """

    #: Coordinate of a parked (inactive) slot [m]: 1 km from the origin on every axis.
    PARK = 1.0e3
    #: Regularisation [m^2] inside the square root of (6.1) (its gradient at ``p = o``);
    #: changes the distance by less than 3e-9 m at the clearance.
    EPS_SQRT = 1.0e-9

    def __init__(
        self,
        pos: Callable[[Any], Any],
        capacity: int,
        clearance: float = 0.2,
        formulation: Formulation = "lcl",
        mu_l: float = 14.5e3,
        mu_u: float = 14.2e3,
        d_max: float = 1.0e5,
        p_offset: int = 0,
        dim: int = 3,
        band: float = 0.0,
        band_weight: float = 1.0e5,
        penalty: str = "l1",
    ) -> None:
        if penalty not in PENALTIES:
            raise ValueError(
                f"ObstacleConstraints: penalty must be one of {PENALTIES}, got {penalty!r}"
            )
        if formulation not in FORMULATIONS:
            raise ValueError(
                f"ObstacleConstraints: formulation must be one of {FORMULATIONS}, "
                f"got {formulation!r}"
            )
        if not isinstance(capacity, (int, np.integer)) or isinstance(capacity, bool):
            raise ValueError(f"ObstacleConstraints: capacity must be an integer, got {capacity!r}")
        if capacity < 1:
            raise ValueError(f"ObstacleConstraints: capacity must be >= 1, got {capacity}")
        if dim not in (2, 3):
            raise ValueError(f"ObstacleConstraints: dim must be 2 or 3, got {dim!r}")
        for name, v in (("clearance", clearance), ("mu_l", mu_l), ("mu_u", mu_u)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ObstacleConstraints: {name} must be finite and > 0, got {v!r}")
        if not (np.isfinite(d_max) and d_max > clearance):
            raise ValueError(
                f"ObstacleConstraints: d_max must be finite and > clearance, got {d_max!r}"
            )
        for name, v in (("band", band), ("band_weight", band_weight)):
            if not (np.isfinite(v) and v >= 0) or (name == "band_weight" and v == 0):
                raise ValueError(
                    f"ObstacleConstraints: {name} must be finite and >= 0 (band_weight > 0 "
                    f"with a band), got {v!r}"
                )
        if not isinstance(p_offset, (int, np.integer)) or p_offset < 0:
            raise ValueError(
                f"ObstacleConstraints: p_offset must be an integer >= 0, got {p_offset!r}"
            )
        self.pos = pos
        self.capacity = int(capacity)
        self.clearance = float(clearance)
        self.formulation: Formulation = formulation
        self.mu_l = float(mu_l)
        self.mu_u = float(mu_u)
        self.d_max = float(d_max)
        self.p_offset = int(p_offset)
        self.dim = int(dim)
        self.per_slot = self.dim + 1
        self.n_p = self.p_offset + self.per_slot * self.capacity
        self.band = float(band)
        self.band_weight = float(band_weight)
        self.penalty = penalty

    # ------------------------------------------------------------------ expressions
    def _position(self, x: Any) -> ca.SX:
        p = self.pos(x)
        p = ca.SX(p) if not isinstance(p, ca.SX) else p
        if p.numel() != self.dim:
            raise ValueError(
                f"ObstacleConstraints: pos(x) must have {self.dim} entries, got {p.numel()}"
            )
        return ca.vec(p)

    def distance_expr(self, x: Any, p: Any) -> ca.SX:
        """``d_O(p; o_j) = ||pos(x) - o_j||_2`` per slot (Definition 12), ``(capacity,)``."""
        return ca.vertcat(
            *(ca.sqrt(self._sq(x, p, j) + self.EPS_SQRT) for j in range(self.capacity))
        )

    def _sq(self, x: Any, p: Any, j: int) -> ca.SX:
        q = self._position(x)
        k = self.p_offset + self.per_slot * j
        e = q - p[k : k + self.dim]
        return ca.dot(e, e)

    def _row(self, x: Any, p: Any, j: int, extra: float = 0.0) -> ca.SX:
        k = self.p_offset + self.per_slot * j
        d = p[k + self.dim] + extra
        if self.formulation == "lcl":  # (6.1): ||p - o|| - d >= 0
            return ca.sqrt(self._sq(x, p, j) + self.EPS_SQRT) - d
        return self._sq(x, p, j) - d * d  # (6.2): ||p - o||^2 - d^2 >= 0

    @property
    def n_rows(self) -> int:
        """Rows per stage: ``capacity``, twice that with ``penalty="l1+l2"``."""
        return self.capacity * (2 if self.penalty == "l1+l2" else 1)

    def h(self, x: Any, u: Any, p: Any) -> ca.SX:
        """The stage rows ``h_j(x, p) >= 0`` (``con_h_expr``), one per slot: (6.3e) with
        the L1 penalty, and/or the L2 rows of the clearance ``d + band``."""
        if p.numel() < self.n_p:
            raise ValueError(
                f"ObstacleConstraints: the OCP has {p.numel()} stage parameters, "
                f"need n_p = {self.n_p}"
            )
        rows = []
        if self.penalty in ("l1", "l1+l2"):
            rows += [self._row(x, p, j) for j in range(self.capacity)]
        if self.penalty in ("l2", "l1+l2"):
            rows += [self._row(x, p, j, self.band) for j in range(self.capacity)]
        return ca.vertcat(*rows)

    def h_e(self, x: Any, p: Any) -> ca.SX:
        """The terminal rows (``con_h_expr_e``), the same as :meth:`h`."""
        return self.h(x, None, p)

    @property
    def upper(self) -> float:
        """Upper bound of a row: ``d_M - d`` is not constant, so the bound is on the
        distance with the default clearance (``d_M - d_C`` or ``d_M^2 - d_C^2``)."""
        if self.formulation == "lcl":
            return self.d_max - self.clearance
        return self.d_max**2 - self.clearance**2

    def ocp_options(self, terminal: bool = True) -> dict[str, Any]:
        """Options of :class:`~nmpc_gym.nmpc.OCP` adding the soft constraints (6.3e-f).

        ``con_h_expr`` (and ``con_h_expr_e`` with ``terminal``), ``lh = 0``,
        ``uh = d_M - d_C`` (squared: ``d_M^2 - d_C^2``), all rows soft (``idxsh``) with
        ``zl = mu_l``, ``zu = mu_u``, ``Zl = Zu = 0`` (exact L1, (6.5)), and ``n_p``.
        Merge with the robot's options; an OCP that has other nonlinear constraints
        must stack them itself (``h`` is public).
        """
        K, R = self.capacity, self.n_rows
        Z = np.zeros(R)
        z_l, z_u = np.zeros(R), np.zeros(R)
        n1 = K if self.penalty != "l2" else 0  # the L1 rows (6.3e-f) come first
        z_l[:n1], z_u[:n1] = self.mu_l, self.mu_u
        Z[n1:] = self.band_row_weight
        opts: dict[str, Any] = {
            "n_p": self.n_p,
            "con_h_expr": self.h,
            "lh": np.zeros(R),
            "uh": np.full(R, self.upper),
            "idxsh": np.arange(R),
            "Zl": Z.copy(),
            "Zu": Z.copy(),
            "zl": z_l,
            "zu": z_u,
        }
        if terminal:
            opts.update(
                con_h_expr_e=self.h_e,
                lh_e=np.zeros(R),
                uh_e=np.full(R, self.upper),
                idxsh_e=np.arange(R),
                Zl_e=Z.copy(),
                Zu_e=Z.copy(),
                zl_e=z_l.copy(),
                zu_e=z_u.copy(),
            )
        return opts

    @property
    def band_row_weight(self) -> float:
        """The L2 weight ``Z`` of a band row, the same per metre of distance for both
        formulations: :attr:`band_weight` for (6.1) (its row is in m); divided by
        ``(2 (d_C + band))^2`` for (6.2) (its row is in m^2 and changes by ``2 r`` per
        metre at the band's boundary ``r = d_C + band``)."""
        if self.formulation == "lcl":
            return self.band_weight
        return self.band_weight / (2.0 * (self.clearance + self.band)) ** 2

    # ------------------------------------------------------------------ parameters
    def stage_params(
        self,
        centres: Any,
        n_stages: int | None = None,
        clearance: Any = None,
        base: Any = None,
    ) -> np.ndarray:
        """The stage parameters ``(n_stages, n_p)`` for obstacle centres over the horizon.

        Args:
            centres: ``(M, dim)`` (the same on every stage) or ``(n_stages, M, dim)``
                (predicted per stage) obstacle centres [m], ``M <= capacity`` (``M = 0``
                parks every slot). Slots ``M..capacity-1`` are parked.
            n_stages: number of stages (``N + 1``); needed for ``(M, dim)`` centres.
            clearance: ``None`` (the default ``d_C``), a scalar, ``(M,)`` per obstacle or
                ``(n_stages, M)`` per stage and obstacle (e.g. a tightened ``d_C``).
            base: ``(n_stages, p_offset)`` values of the parameters before the obstacles.

        Raises:
            ValueError: for more obstacles than the capacity, a wrong shape, non-finite
                centres or clearances, or a clearance ``<= 0``.
        """
        C = np.asarray(centres, dtype=float)
        if C.size == 0:
            C = C.reshape(0, self.dim) if n_stages is None else C.reshape(n_stages, 0, self.dim)
        if C.ndim == 2:
            if n_stages is None:
                raise ValueError(
                    "ObstacleConstraints.stage_params: n_stages is needed for (M, dim) centres"
                )
            C = np.broadcast_to(C, (int(n_stages), *C.shape))
        if C.ndim != 3 or C.shape[2] != self.dim:
            raise ValueError(
                "ObstacleConstraints.stage_params: centres must be (M, "
                f"{self.dim}) or (n_stages, M, {self.dim}), got shape {np.shape(centres)}"
            )
        S, M = C.shape[0], C.shape[1]
        if n_stages is not None and S != n_stages:
            raise ValueError(
                f"ObstacleConstraints.stage_params: {S} stages of centres, expected {n_stages}"
            )
        if M > self.capacity:
            raise ValueError(
                f"ObstacleConstraints.stage_params: {M} obstacles but the solver was built "
                f"for capacity={self.capacity}; build it with a larger capacity"
            )
        if not np.all(np.isfinite(C)):
            bad = sorted({int(j) for j in np.nonzero(~np.isfinite(C))[1]})
            raise ValueError(
                f"ObstacleConstraints.stage_params: obstacle centre(s) {bad} are not finite"
            )
        D = np.full((S, M), self.clearance) if clearance is None else np.asarray(clearance, float)
        try:
            D = np.broadcast_to(D if D.ndim != 1 else D[None, :], (S, M))
        except ValueError as exc:
            raise ValueError(
                "ObstacleConstraints.stage_params: clearance must be a scalar, (M,) or "
                f"(n_stages, M) with M = {M}, got shape {np.shape(clearance)}"
            ) from exc
        if M and not (np.all(np.isfinite(D)) and np.all(D > 0)):
            raise ValueError("ObstacleConstraints.stage_params: clearances must be finite and > 0")
        P = np.empty((S, self.n_p))
        if self.p_offset:
            if base is None:
                raise ValueError(
                    f"ObstacleConstraints.stage_params: base (n_stages, {self.p_offset}) is "
                    "needed with p_offset > 0"
                )
            P[:, : self.p_offset] = np.broadcast_to(np.asarray(base, float), (S, self.p_offset))
        blocks = P[:, self.p_offset :].reshape(S, self.capacity, self.per_slot)
        blocks[:, :M, : self.dim] = C
        blocks[:, :M, self.dim] = D
        blocks[:, M:, : self.dim] = self.PARK
        blocks[:, M:, self.dim] = self.clearance
        return P

    def slack_within_bounds(self, sl: Any, su: Any, eps_max: float = 1.0e5) -> bool:
        """Whether slacks of a result respect ``0 <= eps <= eps_max`` (sec. 6.4.1)."""
        s = np.concatenate([np.ravel(sl), np.ravel(su)])
        return bool(np.all(s >= -1e-9) and np.all(s <= eps_max))

    def __repr__(self) -> str:
        return (
            f"ObstacleConstraints(formulation={self.formulation!r}, capacity={self.capacity}, "
            f"clearance={self.clearance}, mu_l={self.mu_l}, mu_u={self.mu_u})"
        )


# ---------------------------------------------------------------------------- analysis
def linearized_halfspace(
    p_bar: Any, obstacle: Any, clearance: float, formulation: Formulation
) -> tuple[np.ndarray, float]:
    """The half-space ``H_i(p_bar) = {p : a^T p >= b}`` of Proposition 1.

    The linearisation at ``p_bar`` of ``c_1(p) = ||p - o|| - d`` (``"lcl"``) or
    ``c_2(p) = ||p - o||^2 - d^2`` (``"squared"``): ``c(p_bar) + grad c(p_bar)^T
    (p - p_bar) >= 0``. Returns ``(a, b)`` with ``a = grad c(p_bar)``.

    Raises:
        ValueError: if ``p_bar`` is the obstacle centre (no gradient of (6.1)).
    """
    pb = np.asarray(p_bar, dtype=float)
    o = np.asarray(obstacle, dtype=float)
    e = pb - o
    r = float(np.linalg.norm(e))
    if formulation == "lcl":
        if r == 0.0:
            raise ValueError("linearized_halfspace: (6.1) has no gradient at the obstacle centre")
        a = e / r
        c = r - clearance
    elif formulation == "squared":
        a = 2.0 * e
        c = r * r - clearance * clearance
    else:
        raise ValueError(f"linearized_halfspace: formulation must be one of {FORMULATIONS}")
    return a, float(a @ pb - c)


def max_incursion(p0: Any, p1: Any, obstacle: Any) -> float:
    """Smallest distance of the segment ``p0 -> p1`` to ``obstacle`` (sec. 6.3.2).

    With both nodes at distance ``>= d`` the segment can still come closer: this is the
    in-between distance a node-only constraint does not see.
    """
    a = np.asarray(p0, float)
    b = np.asarray(p1, float)
    o = np.asarray(obstacle, float)
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 == 0.0 else float(np.clip((o - a) @ ab / L2, 0.0, 1.0))
    return float(np.linalg.norm(a + t * ab - o))


def tightened_clearance(clearance: Any, relative_speed: Any, dt: float) -> np.ndarray:
    """The node clearance that keeps ``clearance`` *between* the nodes (sec. 6.3.2).

    With the relative motion straight between two nodes ``dt`` apart and at most
    ``relative_speed`` [m/s], the chord between nodes at distance ``d'`` comes closest
    at its midpoint, ``sqrt(d'^2 - L^2 / 4)`` with ``L = relative_speed * dt``: the
    tightened clearance is ``d' = sqrt(d^2 + L^2 / 4)`` (the obstacle expanded by the
    maximum incursion per interval, the remedy of [215] cited in 6.3.2).
    """
    d = np.asarray(clearance, dtype=float)
    L = np.asarray(relative_speed, dtype=float) * float(dt)
    if np.any(d <= 0) or np.any(L < 0) or not (np.all(np.isfinite(d)) and np.all(np.isfinite(L))):
        raise ValueError("tightened_clearance: clearance > 0, relative_speed >= 0, finite")
    return np.sqrt(d * d + 0.25 * L * L)
