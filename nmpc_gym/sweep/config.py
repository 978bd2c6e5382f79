"""Sweep configuration files (TOML or JSON) and their expansion into cells.

A config names a sweep and lists experiments; each experiment has configurations (an
explicit list, a grid, or both) and seeds; the cells are experiment x configuration x
seed. Example (``examples/sweeps/swingup_table.toml``)::

    name = "swingup-table"
    seeds = { start = 0, count = 100 }     # or a list: seeds = [0, 1, 2]

    [[experiments]]
    experiment = "swingup"                 # a name of nmpc_gym.sweep.EXPERIMENTS
    common = { codegen = true }            # options of every configuration

    [[experiments.configs]]                # explicit configurations (name optional)
    name = "policy"
    variant = "policy"

    [experiments.grid]                     # and/or a grid: the product of the lists
    variant = ["thesis-l2", "thesis-l1"]

An experiment may override ``seeds``. A configuration's name defaults to its
``key=value`` pairs; names must be unique within an experiment. Every option is checked
against the experiment's known options before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nmpc_gym.sweep.experiments import get_experiment

__all__ = ["Cell", "SweepConfig", "load_config", "parse_config"]

#: Most cells a sweep may have (a typo in a seed count should not queue 1e9 cells).
MAX_CELLS = 1_000_000


@dataclass(frozen=True)
class Cell:
    """One unit of work: an experiment's configuration at one seed.

    Attributes:
        experiment: the experiment's name.
        config_name: the configuration's name.
        config: its options (defaults filled in).
        seed: the seed.
    """

    experiment: str
    config_name: str
    config: dict[str, Any]
    seed: int

    @property
    def key(self) -> str:
        """A stable id of the cell (hash of experiment, options and seed): the resume key."""
        text = json.dumps([self.experiment, self.config, self.seed], sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep: its name, the raw document and the expanded cells."""

    name: str
    document: dict[str, Any]
    cells: tuple[Cell, ...]


def _seeds(spec: Any, where: str) -> list[int]:
    if isinstance(spec, Mapping):
        unknown = sorted(set(spec) - {"start", "count"})
        if unknown or "count" not in spec:
            raise ValueError(f"{where}: seeds as a table needs 'count' (and optionally "
                             f"'start'), got {dict(spec)!r}")  # fmt: skip
        start, count = spec.get("start", 0), spec["count"]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (start, count)):
            raise TypeError(f"{where}: seeds start/count must be integers, got {dict(spec)!r}")
        if not 0 <= start < 2**63 or not 1 <= count <= MAX_CELLS:
            raise ValueError(f"{where}: seeds need 0 <= start and 1 <= count <= {MAX_CELLS}")
        return list(range(start, start + count))
    if isinstance(spec, list) and spec:
        if not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in spec):
            raise TypeError(f"{where}: seeds must be non-negative integers, got {spec!r}")
        if len(set(spec)) != len(spec):
            raise ValueError(f"{where}: seeds must be distinct, got {spec!r}")
        return list(spec)
    raise ValueError(f"{where}: seeds must be a non-empty list or {{start, count}}, got {spec!r}")


def _label(options: Mapping[str, Any]) -> str:
    return ",".join(f"{k}={json.dumps(v) if not isinstance(v, str) else v}"
                    for k, v in options.items()) or "default"  # fmt: skip


def parse_config(doc: Mapping[str, Any], source: str = "sweep config") -> SweepConfig:
    """Validate a config document (the parsed TOML / JSON) and expand its cells."""
    if not isinstance(doc, Mapping):
        raise TypeError(f"{source}: must be a table/object, got {type(doc).__name__}")
    unknown = sorted(set(doc) - {"name", "seeds", "experiments", "description"})
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {unknown}; known: "
                         "['description', 'experiments', 'name', 'seeds']")  # fmt: skip
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{source}: name must be a non-empty string, got {name!r}")
    exps = doc.get("experiments")
    if not isinstance(exps, list) or not exps:
        raise ValueError(f"{source}: needs a non-empty [[experiments]] list")
    cells: list[Cell] = []
    for j, spec in enumerate(exps):
        where = f"{source}: experiments[{j}]"
        if not isinstance(spec, Mapping):
            raise TypeError(f"{where}: must be a table, got {spec!r}")
        bad = sorted(set(spec) - {"experiment", "configs", "grid", "common", "seeds"})
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; known: "
                             "['common', 'configs', 'experiment', 'grid', 'seeds']")  # fmt: skip
        exp = get_experiment(spec.get("experiment"))
        seeds = _seeds(spec.get("seeds", doc.get("seeds")), f"{where}: seeds")
        common = dict(spec.get("common", {}))
        configs: list[tuple[str, dict[str, Any]]] = []
        for k, c in enumerate(spec.get("configs", [])):
            if not isinstance(c, Mapping):
                raise TypeError(f"{where}: configs[{k}] must be a table, got {c!r}")
            c = dict(c)
            label = c.pop("name", None) or _label(c)
            configs.append((str(label), c))
        grid = spec.get("grid", {})
        if not isinstance(grid, Mapping):
            raise TypeError(f"{where}: grid must be a table of lists, got {grid!r}")
        if grid:
            keys = list(grid)
            for key in keys:
                if not isinstance(grid[key], list) or not grid[key]:
                    raise ValueError(f"{where}: grid.{key} must be a non-empty list")
            for values in itertools.product(*(grid[k] for k in keys)):
                c = dict(zip(keys, values, strict=True))
                configs.append((_label(c), c))
        if not configs:
            configs.append(("default", {}))
        names = [n for n, _ in configs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{where}: configuration names must be unique, repeated: {dup}")
        for label, c in configs:
            full = exp.check({**common, **c}, f"{where}: config {label!r}")
            cells.extend(Cell(exp.name, label, full, s) for s in seeds)
        if len(cells) > MAX_CELLS:
            raise ValueError(f"{source}: more than {MAX_CELLS} cells")
    return SweepConfig(name, dict(doc), tuple(cells))


def load_config(path: str | Path) -> SweepConfig:
    """Read a ``.toml`` or ``.json`` sweep config and expand it (see the module doc)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep config {str(path)!r} not found")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        doc = json.loads(text)
    elif path.suffix.lower() == ".toml":
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover - Python 3.10
            try:
                import tomli as tomllib
            except ImportError as exc:
                raise ImportError(
                    "reading TOML on Python 3.10 needs tomli (pip install tomli), "
                    "or write the config as JSON"
                ) from exc
        doc = tomllib.loads(text)
    else:
        raise ValueError(f"sweep config must be .toml or .json, got {path.name!r}")
    return parse_config(doc, str(path))
