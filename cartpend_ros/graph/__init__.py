"""Start, supervise and stop the ROS 2 graph; then analyse its bag into the run directory.

The one place that knows about domain IDs, discovery, process groups, process death and
shutdown order. A run (:func:`~cartpend_ros.graph.run.run_experiment_graph`):

1. resolves the experiment (file + ``--set``), creates the run directory and writes
   ``config.yaml``, and in ``logs/`` the runtime parameters (bag path, name, run id, supervisor
   PID; :mod:`~cartpend_ros.graph.processes`) and the Fast DDS profile
   (:mod:`~cartpend_ros.graph.dds`): every node gets both as ``--params-file`` / environment;
2. leases a ``ROS_DOMAIN_ID`` no other run on this machine holds, held until the last process
   of the run is gone (:mod:`~cartpend_ros.graph.domains`), prints it and writes it with the
   run's DDS environment into ``run.json`` and ``ros_env.sh`` (:mod:`~cartpend_ros.graph.seats`);
3. starts ``recorder``, ``fdi_attacker``, ``ismc_controller`` and ``plant`` as separate
   processes, each in its own process group, logging to ``logs/<node>.log``; each dies with the
   supervisor (``PR_SET_PDEATHSIG`` and a check of its parent, in the node). A seat left to an
   outside node (``--external``) is not started: the run waits until the DDS graph shows it
   taken (:mod:`~cartpend_ros.graph.seats`);
4. follows ``/plant/status`` of its own run (progress, ``done``) and the processes: a node that
   exits early, stays stopped, or a plant that makes no progress stops the run (exit 1, naming
   the node, with the tail of its log);
5. after ``done`` lets the recorder close the bag and exit, stops plant, controller and attacker
   (SIGINT, then SIGTERM, then SIGKILL, to their own process groups only), and analyses the bag
   into ``table.csv``, ``metrics.json``, ``figures/`` and ``report.md``; a table shorter than
   the run is a failure.

Ctrl-C (SIGINT) or SIGTERM stop the graph the same way, recorder last, and exit 130 (143);
more signals while it stops are noted, not obeyed.
"""

from __future__ import annotations

from cartpend_ros.core.errors import GraphError, InputError
from cartpend_ros.graph.dds import graph_environment
from cartpend_ros.graph.domains import LOCK_DIR, DomainLease, allocate_domain
from cartpend_ros.graph.processes import NodeProcess, node_command, start_node
from cartpend_ros.graph.run import (
    NODES,
    STOP_ORDER,
    GraphRun,
    Interrupted,
    analyze_into,
    run_experiment_graph,
    run_graph,
)
from cartpend_ros.graph.shm import ShmTracker, remove_shm_files, shm_files_held_by

__all__ = ['LOCK_DIR', 'NODES', 'STOP_ORDER', 'DomainLease', 'GraphError', 'GraphRun',
           'InputError', 'Interrupted', 'NodeProcess', 'ShmTracker', 'allocate_domain',
           'analyze_into', 'graph_environment', 'node_command', 'remove_shm_files',
           'run_experiment_graph', 'run_graph', 'shm_files_held_by', 'start_node']
