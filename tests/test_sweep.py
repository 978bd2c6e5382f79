"""nmpc-gym sweep: config expansion, backends, resume after interruption, failures."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nmpc_gym.sweep import EXPERIMENTS, SweepExperiment, parse_config, read_journal, run_sweep
from nmpc_gym.sweep.command import main as sweep_main

ROOT = Path(__file__).resolve().parents[1]


def _smoke(count: int = 4, steps: int = 60, dts=(0.01, 0.02)) -> dict:
    return {
        "name": "t",
        "seeds": {"start": 0, "count": count},
        "experiments": [
            {"experiment": "pendubot-random", "grid": {"dt": list(dts)}, "common": {"steps": steps}}
        ],
    }


def _metrics(rows: list[dict]) -> list[tuple]:
    """The rows without their timings (what must not depend on how the sweep ran)."""
    return [tuple((k, v) for k, v in sorted(r.items()) if k != "seconds") for r in rows]


def test_grid_and_configs_expand_into_cells() -> None:
    cfg = parse_config(
        {
            "seeds": [3, 5],
            "experiments": [
                {
                    "experiment": "pendubot-random",
                    "common": {"steps": 10},
                    "configs": [{"name": "slow", "dt": 0.05}, {"dt": 0.03}],
                    "grid": {"dt": [0.01, 0.02]},
                }
            ],
        }
    )
    assert [(c.config_name, c.seed) for c in cfg.cells] == [
        ("slow", 3), ("slow", 5), ("dt=0.03", 3), ("dt=0.03", 5),
        ("dt=0.01", 3), ("dt=0.01", 5), ("dt=0.02", 3), ("dt=0.02", 5),
    ]  # fmt: skip
    assert cfg.cells[0].config == {"steps": 10, "dt": 0.05}
    assert len({c.key for c in cfg.cells}) == len(cfg.cells)


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"colour": 1}, ValueError, "unknown key"),
        ({"experiments": [{"experiment": "nope"}]}, ValueError, "unknown experiment 'nope'"),
        ({"experiments": [{"experiment": "swingup"}]}, ValueError, r"needs option.*'variant'"),
        ({"experiments": [{"experiment": "pendubot-random", "common": {"dtt": 1}}]},
         ValueError, r"unknown option\(s\) \['dtt'\]"),
        ({"seeds": {"count": 0}}, ValueError, "count"),
        ({"seeds": [1, 1]}, ValueError, "distinct"),
        ({"seeds": [-1]}, TypeError, "non-negative"),
        ({"experiments": [{"experiment": "pendubot-random",
                           "configs": [{"name": "a"}, {"name": "a"}]}]}, ValueError, "unique"),
    ],
)  # fmt: skip
def test_bad_configs_are_rejected_with_the_offending_key(change, error, match) -> None:
    with pytest.raises(error, match=match):
        parse_config({**_smoke(), **change})


SEED_SPECS = st.one_of(
    st.integers(-5, 5),
    st.dictionaries(st.sampled_from(["start", "count", "x"]), st.integers(-3, 30), max_size=3),
    st.lists(st.integers(-2, 50), max_size=6),
    st.text(max_size=3),
    st.none(),
)


@settings(max_examples=60, deadline=None)
@given(SEED_SPECS)
def test_seed_specs_give_cells_or_a_named_error(seeds) -> None:
    doc = {**_smoke(), "seeds": seeds}
    try:
        cfg = parse_config(doc)
    except (ValueError, TypeError) as exc:
        assert "seeds" in str(exc)
        return
    expected = seeds["count"] if isinstance(seeds, dict) else len(seeds)
    assert len(cfg.cells) == 2 * expected


def test_serial_sweep_writes_one_table_and_matches_direct_calls(tmp_path: Path) -> None:
    cfg = parse_config(_smoke())
    res = run_sweep(cfg, tmp_path, jobs=1, show_progress=False)
    assert (res.ran, res.skipped, res.failed) == (8, 0, 0)
    with (tmp_path / "results.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 8 and {r["status"] for r in table} == {"ok"}
    direct = EXPERIMENTS["pendubot-random"].run({"steps": 60, "dt": 0.02}, 2)
    row = next(r for r in res.rows if r["config"] == "dt=0.02" and r["seed"] == 2)
    assert row["episode_return"] == direct["episode_return"]
    assert float(next(r for r in table if r["config"] == "dt=0.02" and r["seed"] == "2")[
        "episode_return"]) == direct["episode_return"]  # fmt: skip
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [s["ok"] for s in summary["summaries"]] == [4, 4]
    assert (tmp_path / "summary_pendubot-random.png").stat().st_size > 1000
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert not (tmp_path / "results.parquet").exists()
    else:  # the same table as Parquet
        parquet = pq.read_table(tmp_path / "results.parquet").to_pylist()
        assert [r["episode_return"] for r in parquet] == [r["episode_return"] for r in res.rows]
    # a rerun does nothing and keeps the table
    again = run_sweep(cfg, tmp_path, jobs=1, show_progress=False)
    assert (again.ran, again.skipped) == (0, 8)
    assert _metrics(again.rows) == _metrics(res.rows)


def test_interrupted_sweep_resumes_where_it_stopped(tmp_path: Path, monkeypatch) -> None:
    calls: list[int] = []
    real = EXPERIMENTS["pendubot-random"]

    def run(config, seed):  # type: ignore[no-untyped-def]
        calls.append(seed)
        if seed == 2 and len(calls) < 10:  # the first pass stops here, like Ctrl-C
            raise KeyboardInterrupt
        return real.run(config, seed)

    flaky = SweepExperiment("pendubot-random", real.description, run, real.options)
    monkeypatch.setitem(EXPERIMENTS, "pendubot-random", flaky)
    cfg = parse_config(_smoke(count=4, dts=(0.02,)))
    first = run_sweep(cfg, tmp_path, jobs=1, show_progress=False)
    assert first.interrupted and first.ran == 2
    assert [r["status"] for r in first.rows] == ["ok", "ok", "missing", "missing"]
    calls.extend([0] * 10)  # no more interruptions
    second = run_sweep(cfg, tmp_path, jobs=1, show_progress=False)
    assert (second.ran, second.skipped, second.interrupted) == (2, 2, False)
    assert calls[-2:] == [2, 3]  # only the missing cells ran
    reference = run_sweep(cfg, tmp_path / "ref", jobs=1, show_progress=False)
    assert _metrics(second.rows) == _metrics(reference.rows)


def test_killed_sweep_process_resumes(tmp_path: Path) -> None:
    config = tmp_path / "kill.json"
    config.write_text(json.dumps(_smoke(count=40, steps=400, dts=(0.02,))))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "nmpc_gym.sweep.command", str(config), "--jobs", "1",
           "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip
    journal = out / "cells.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if journal.is_file() and journal.read_text().count("\n") >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(read_journal(out))
    assert 3 <= done < 40
    with journal.open("a") as fh:  # as if the kill had torn a record
        fh.write('{"key": "abc", "stat')
    res = run_sweep(parse_config(json.loads(config.read_text())), out, jobs=1, show_progress=False)
    assert res.skipped == done and res.ran == 40 - done and res.failed == 0
    assert [r["seed"] for r in res.rows] == list(range(40))


def test_failures_are_recorded_and_the_sweep_goes_on(tmp_path: Path, capsys) -> None:
    doc = _smoke(count=2, dts=(0.02, -1.0))
    config = tmp_path / "fail.json"
    config.write_text(json.dumps(doc))
    code = sweep_main([str(config), "--jobs", "1", "--out", str(tmp_path / "o")])
    assert code == 1
    rows = run_sweep(parse_config(doc), tmp_path / "o", jobs=1, show_progress=False,
                     skip_failed=True).rows  # fmt: skip
    bad = [r for r in rows if r["config"] == "dt=-1.0"]
    assert [r["status"] for r in bad] == ["failed", "failed"]
    assert "dt" in bad[0]["error"] and bad[0]["error"].startswith("ValueError")
    assert {r["status"] for r in rows if r["config"] == "dt=0.02"} == {"ok"}
    assert "failed" in capsys.readouterr().out


def test_process_pool_equals_serial(tmp_path: Path) -> None:
    cfg = parse_config(_smoke(count=3))
    serial = run_sweep(cfg, tmp_path / "s", jobs=1, show_progress=False)
    pool = run_sweep(cfg, tmp_path / "p", jobs=2, show_progress=False)
    assert pool.ran == 6 and pool.failed == 0
    assert _metrics(pool.rows) == _metrics(serial.rows)


@pytest.mark.slow  # a local Ray instance takes ~20 s to start here
def test_ray_backend_equals_serial(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    cfg = parse_config(_smoke(count=3))
    serial = run_sweep(cfg, tmp_path / "s", jobs=1, show_progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_sweep(cfg, tmp_path / "r", backend="ray", jobs=2, show_progress=False)
    finally:
        ray.shutdown()
    assert res.ran == 6 and res.failed == 0
    assert _metrics(res.rows) == _metrics(serial.rows)


@pytest.mark.slow
def test_swingup_cells_reproduce_the_serial_experiment(tmp_path: Path) -> None:
    from nmpc_gym.experiments.swingup import run_variant

    doc = {"seeds": [0, 1], "experiments": [{"experiment": "swingup",
                                              "grid": {"variant": ["policy"]}}]}  # fmt: skip
    res = run_sweep(parse_config(doc), tmp_path, jobs=1, show_progress=False)
    serial = run_variant("policy", [0, 1])
    want = serial.evaluation.summary()
    got = res.summaries[0]
    for key in ("success_rate", "median_swingup_time", "max_violation_dq1", "max_violation_dq2"):
        assert got[key] == want[key], key
    for row, ep in zip(res.rows, serial.rows(), strict=True):
        assert row["episode_return"] == ep["episode_return"]
        assert row["swingup_time"] == ep["swingup_time"]


def test_command_lists_cells_and_rejects_bad_input(tmp_path: Path, capsys) -> None:
    assert sweep_main([str(ROOT / "examples/sweeps/swingup_table.toml"), "--dry-run"]) == 0
    assert capsys.readouterr().out.strip().endswith("400 cells")
    for path in ("crazyflie_delay.toml", "smoke.json"):
        assert sweep_main([str(ROOT / "examples/sweeps" / path), "--dry-run"]) == 0
    with pytest.raises(SystemExit):
        sweep_main([str(tmp_path / "missing.toml")])
    with pytest.raises(ValueError, match="backend"):
        run_sweep(parse_config(_smoke()), tmp_path, backend="slurm")
    with pytest.raises(ValueError, match="jobs"):
        run_sweep(parse_config(_smoke()), tmp_path, jobs=0)


def test_crazyflie_tracking_cells(tmp_path: Path) -> None:
    doc = {
        "seeds": [0],
        "experiments": [
            {
                "experiment": "crazyflie-tracking",
                "common": {"duration": 1.5, "hold": 0.3, "N": 10},
                "grid": {"compensate": [True, False]},
            }
        ],
    }
    res = run_sweep(parse_config(doc), tmp_path, jobs=1, show_progress=False)
    by = {r["config"]: r for r in res.rows}
    assert res.failed == 0
    # sec. 5.5.5 at RTT = 60 ms: the predictor keeps it flying, without it the NMPC flips it
    assert by["compensate=true"]["crashed"] is False
    assert by["compensate=true"]["rmse_after_1s"] < 0.1
    assert by["compensate=false"]["crashed"] is True
