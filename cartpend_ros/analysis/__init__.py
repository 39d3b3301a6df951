"""Offline analysis of a run: the run table, metrics, figures, report, run directories, compare.

- :mod:`~cartpend_ros.analysis.table`: ``table.csv`` (write, read bit-exactly, column order);
- :mod:`~cartpend_ros.analysis.metrics`: ``metrics.json`` (docs/metrics.md defines every key);
- :mod:`~cartpend_ros.analysis.plots`: ``figures/*.png`` (matplotlib, imported lazily);
- :mod:`~cartpend_ros.analysis.report`: ``report.md``;
- :mod:`~cartpend_ros.analysis.rundir`: creating and filling run directories (never overwritten);
- :mod:`~cartpend_ros.analysis.compare`: ``cartpend compare``.
"""
