#!/usr/bin/env python3
"""Convert motion-capture CSV exports (time, position, quaternion; units stated) into CalliTraj logs (mm).

The same as ``callibench convert csv ...``; run with ``--help`` for the options.
"""

import sys

from callibench.cli import main

if __name__ == "__main__":
    sys.exit(main(["convert", "csv", *sys.argv[1:]]))
