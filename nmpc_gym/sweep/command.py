"""``nmpc-gym sweep CONFIG``: run a sweep config (see :mod:`nmpc_gym.sweep`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from nmpc_gym.sweep.config import load_config
from nmpc_gym.sweep.experiments import EXPERIMENTS
from nmpc_gym.sweep.runner import BACKENDS, format_summary, run_sweep

__all__ = ["main"]


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Command-line entry point; returns 0, 1 (some cells failed) or 130 (interrupted)."""
    known = "\n".join(f"  {n:<20} {e.description}" for n, e in EXPERIMENTS.items())
    p = argparse.ArgumentParser(
        prog=prog or "nmpc-gym sweep",
        description="Run a grid of experiment x configuration x seed from a TOML/JSON config "
        "on a local process pool (default) or Ray; resumable (rerun with the same --out "
        "to skip the finished cells).",
        epilog=f"sweepable experiments:\n{known}\n\nexample: nmpc-gym sweep "
        "examples/sweeps/swingup_table.toml --jobs 2 --out out/sweep/swingup",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", help="sweep config (.toml or .json)")
    p.add_argument("--out", default=None, help="output folder (default: out/sweep/<name>)")
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="parallel workers (default: CPU count; 1: in this process)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="process pool (default) or Ray (pip install 'nmpc_gym[ray]')",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="a running Ray cluster (e.g. auto); default: a local Ray instance",
    )
    p.add_argument(
        "--skip-failed", action="store_true", help="keep recorded failures instead of retrying them"
    )
    p.add_argument("--dry-run", action="store_true", help="list the cells and exit")
    args = p.parse_args(argv)
    if args.jobs is not None and args.jobs < 1:
        p.error("--jobs must be >= 1")
    try:
        cfg = load_config(args.config)
    except (OSError, ValueError, TypeError) as exc:
        p.error(str(exc))
    out = args.out or f"out/sweep/{cfg.name}"
    if args.dry_run:
        for c in cfg.cells:
            print(f"{c.key}  {c.experiment:<20} {c.config_name:<30} seed {c.seed}")
        print(f"{len(cfg.cells)} cells")
        return 0
    res = run_sweep(
        cfg,
        out,
        backend=args.backend,
        jobs=args.jobs,
        ray_address=args.ray_address,
        skip_failed=args.skip_failed,
    )
    print(format_summary(res.summaries))
    print(
        f"{len(cfg.cells)} cells: {res.ran} run now, {res.skipped} done before, "
        f"{res.failed} failed; wall time {res.wall_s:.1f} s ({args.backend}, "
        f"jobs={args.jobs or 'auto'})"
    )
    print("wrote " + ", ".join(str(f) for f in res.files))
    if res.interrupted:
        print(f"interrupted: rerun the same command to resume ({out})", file=sys.stderr)
        return 130
    return 1 if res.failed else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
