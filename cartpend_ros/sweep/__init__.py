"""``cartpend sweep``: a design of experiments through the batch core, locally or on Dask.

    cartpend sweep CONFIG --vary NAME=SPEC [--vary ...] [--samples N] [--seed S]
                   [--scheduler tcp://HOST:PORT] [--keep-tables] [--graph K] [--duration S]
                   [--set NAME=VALUE ...] [--group-by NAME ...] [--attack-free] [--out DIR]

One module per concept (docs/sweep.md is the user's guide):

===============  ===============================================================================
``spec``         the ``--vary NAME=SPEC`` grammar: :class:`Axis`, :func:`parse_spec`,
                 :func:`parse_vary`
``design``       the grid crossed with the random points, the seed rule, every sample built and
                 validated: :class:`Design`, :func:`build_design`, :func:`validate`
``backends``     chunks through ``simulate_batch`` in this process, a process pool or on Dask:
                 :func:`run_chunk`, :func:`run_samples`, :class:`SampleResult`
``replay``       ``--graph K``: samples through the real ROS 2 graph, the bag against the
                 offline run: :func:`graph_check`, :func:`compare_columns`
``stats``        mean and 95 % confidence interval of every metric per group, and the ratios
                 to the attack-free run of the same sample: :func:`t_interval`,
                 :func:`statistics`, :func:`attack_free`
``output``       samples.csv, statistics.csv, sweep.json, summary.md (:func:`write_outputs`);
                 the figures are :mod:`cartpend_ros.analysis.sweep_plots`
``command``      :func:`run_sweep`, the command
===============  ===============================================================================

Outputs (``--out``; default ``runs/<UTC time>-sweep/``, never overwritten): ``samples.csv``,
``statistics.csv``, ``sweep.json``, ``summary.md``, ``figures/*.png``,
``tables/sample_<i>.csv`` with ``--keep-tables`` and ``graph/sample_<i>/`` with ``--graph K``.

Exit codes: 0 done (samples that diverged are rows with ``failed = 1``, not an error); 1 a
graph replay failed or did not match; 2 bad input.
"""

from cartpend_ros.experiment import attack_free
from cartpend_ros.sweep.backends import (
    CHUNK_BYTES,
    LOCAL_WORKERS,
    MAX_CHUNK,
    SampleResult,
    check_scheduler,
    chunk_size,
    connect,
    metric_columns,
    run_chunk,
    run_samples,
)
from cartpend_ros.sweep.command import run_sweep
from cartpend_ros.sweep.design import MAX_SAMPLES, Design, build_design, validate
from cartpend_ros.sweep.output import metric_names, samples_csv, summary_md, write_outputs
from cartpend_ros.sweep.replay import (
    GRAPH_TOLERANCE,
    GraphCheck,
    compare_columns,
    graph_check,
    graph_indices,
)
from cartpend_ros.sweep.spec import Axis, AxisKind, format_value, parse_spec, parse_vary
from cartpend_ros.sweep.stats import Interval, statistics, t_interval

__all__ = [
    'CHUNK_BYTES',
    'GRAPH_TOLERANCE',
    'LOCAL_WORKERS',
    'MAX_CHUNK',
    'MAX_SAMPLES',
    'Axis',
    'AxisKind',
    'Design',
    'GraphCheck',
    'Interval',
    'SampleResult',
    'attack_free',
    'build_design',
    'check_scheduler',
    'chunk_size',
    'compare_columns',
    'connect',
    'format_value',
    'graph_check',
    'graph_indices',
    'metric_columns',
    'metric_names',
    'parse_spec',
    'parse_vary',
    'run_chunk',
    'run_samples',
    'run_sweep',
    'samples_csv',
    'statistics',
    'summary_md',
    't_interval',
    'validate',
    'write_outputs',
]
