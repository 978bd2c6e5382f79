"""``python -m nmpc_gym.train``: see :mod:`nmpc_gym.train.cli`."""

from __future__ import annotations

import sys

from nmpc_gym.train.cli import main

if __name__ == "__main__":
    sys.exit(main())
