"""Sweeps: a grid of experiment x configuration x seed, on a process pool or on Ray.

``nmpc-gym sweep CONFIG`` (:func:`~nmpc_gym.sweep.command.main`) reads a TOML / JSON
config (:mod:`nmpc_gym.sweep.config`), runs each cell through the experiment's Python
API (:mod:`nmpc_gym.sweep.experiments`) on a local process pool (``--jobs``) or on Ray
(``--backend ray``), records every finished cell in a journal so an interrupted sweep
resumes, and writes one results table (CSV, Parquet with pyarrow), the per-configuration
summaries and plots (:mod:`nmpc_gym.sweep.runner`).

>>> from nmpc_gym.sweep import parse_config
>>> cfg = parse_config({"seeds": [0, 1], "experiments": [
...     {"experiment": "pendubot-random", "grid": {"dt": [0.01, 0.02]}}]})
>>> [(c.config_name, c.seed) for c in cfg.cells]
[('dt=0.01', 0), ('dt=0.01', 1), ('dt=0.02', 0), ('dt=0.02', 1)]
"""

from __future__ import annotations

from nmpc_gym.sweep.config import Cell, SweepConfig, load_config, parse_config
from nmpc_gym.sweep.experiments import EXPERIMENTS, SweepExperiment, get_experiment
from nmpc_gym.sweep.runner import BACKENDS, SweepResult, read_journal, run_cell, run_sweep

__all__ = [
    "BACKENDS",
    "EXPERIMENTS",
    "Cell",
    "SweepConfig",
    "SweepExperiment",
    "SweepResult",
    "get_experiment",
    "load_config",
    "parse_config",
    "read_journal",
    "run_cell",
    "run_sweep",
]
