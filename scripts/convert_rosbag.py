#!/usr/bin/env python3
"""Convert ROS 1/2 bags (geometry_msgs/PoseStamped in metres) into CalliTraj logs (mm).

The same as ``callibench convert rosbag ...``; run with ``--help`` for the options.
"""

import sys

from callibench.cli import main

if __name__ == "__main__":
    sys.exit(main(["convert", "rosbag", *sys.argv[1:]]))
