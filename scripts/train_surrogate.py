"""Stage I: train the neural contact surrogate; a thin wrapper of ``callibench train surrogate``.

    .venv/bin/python scripts/train_surrogate.py --data ROOT --config small --out DIR --epochs N
"""

from __future__ import annotations

import sys

from callibench.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", "surrogate", *sys.argv[1:]]))
