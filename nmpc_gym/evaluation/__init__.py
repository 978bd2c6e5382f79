"""Evaluation of closed loops: the swing-up metrics shared by the trainer and the experiments.

>>> import numpy as np
>>> from nmpc_gym.evaluation import swingup_metrics
>>> X = np.zeros((200, 4))  # upright from t = 0, rows 20 ms apart
>>> m = swingup_metrics(X, 0.02)
>>> m["success"], m["swingup_time"]
(True, 0.0)
"""

from __future__ import annotations

from nmpc_gym.evaluation.swingup import (
    HOLD,
    TOL,
    EpisodeResult,
    SwingUpEvaluation,
    UprightHold,
    evaluate_swingup,
    swingup_metrics,
    upright_test,
)

__all__ = [
    "HOLD",
    "TOL",
    "EpisodeResult",
    "SwingUpEvaluation",
    "UprightHold",
    "evaluate_swingup",
    "swingup_metrics",
    "upright_test",
]
