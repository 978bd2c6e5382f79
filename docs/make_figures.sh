#!/usr/bin/env bash
# Regenerate the figures of the documentation's experiment pages (docs/figures/<command>/).
# Each folder's COMMAND file records the command that made its figures; the PNGs are
# palette-compressed copies of the experiment's own PNGs. Takes tens of minutes.
#   bash docs/make_figures.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
work="${1:-$(mktemp -d)}"
export OMP_NUM_THREADS=1

run() {  # run NAME COMMAND...: run an experiment into $work/NAME, copy its PNGs
  local name="$1"; shift
  "$@" --out "$work/$name"
  mkdir -p "docs/figures/$name"
  echo "$*" > "docs/figures/$name/COMMAND"
  python - "$work/$name" "docs/figures/$name" <<'PY'
import sys
from pathlib import Path
from PIL import Image
src, dst = map(Path, sys.argv[1:])
for png in sorted(src.glob("*.png")):
    Image.open(png).convert("RGB").quantize(256).save(dst / png.name, optimize=True)
    print(dst / png.name)
PY
}

run swingup nmpc-gym swingup --episodes 10
run crazyflie nmpc-gym crazyflie all --no-progress
run obstacles nmpc-gym obstacles all --scenes 10 --no-progress
