#!/usr/bin/env python3
"""Start the whole cartpend_ros graph for one experiment, record it, stop it, analyse the bag.

    python scripts/run_graph.py config/paper.yaml [--duration S] [--mode lockstep|realtime]
                                [--set NAME=VALUE ...] [--out DIR]

The same code as ``cartpend run`` (the package cartpend_ros/graph/): four node processes
(plant, ismc_controller, fdi_attacker, recorder), each in its own process group, on a
ROS_DOMAIN_ID no other run on this machine holds, reachable on loopback only; then the run
directory (bag, table.csv, metrics.json, figures, report.md), written atomically.
"""

import sys

from cartpend_ros.cli import main

if __name__ == '__main__':
    raise SystemExit(main(['run', *sys.argv[1:]]))
