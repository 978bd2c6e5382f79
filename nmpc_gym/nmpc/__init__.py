"""Robot-agnostic real-time-iteration NMPC engine (thesis ch. 2).

* :class:`OCP` — the multiple-shooting NLP (2.17) with soft constraints (2.58);
* :class:`RTISolver` — Gauss-Newton RTI (Algorithm 1) / SQP with sparse (OSQP) and
  fully condensed (DAQP, OSQP) QP backends and an optional compiled path;
* :func:`solve_ocp_ipopt` — the same NLP solved to convergence with IPOPT.

The engine knows no robot: the thesis' OCPs (4.1) and (5.1) are built by the robot
presets, :mod:`nmpc_gym.presets`.
"""

from __future__ import annotations

from nmpc_gym.nmpc.ocp import OCP
from nmpc_gym.nmpc.solver import QP_SOLVERS, RTIResult, RTISolver, RTIStatus, choose_qp_solver
from nmpc_gym.nmpc.trajopt import IpoptResult, solve_ocp_ipopt

__all__ = [
    "OCP",
    "QP_SOLVERS",
    "IpoptResult",
    "RTIResult",
    "RTISolver",
    "RTIStatus",
    "choose_qp_solver",
    "solve_ocp_ipopt",
]
