"""Running validated samples: chunks through the batch core, in this process, a process pool or
on a Dask cluster.

A chunk goes to :func:`simulate_batch` (each result bit-equal to :func:`simulate`), which records
only the columns :func:`compute_metrics` reads, and returns one metrics dict per sample.
Chunks are sized so their run tables stay under :data:`CHUNK_BYTES`. Locally they run in this
process (``simulate_batch`` already runs a chunk on every core with numba's ``prange``);
a ``scheduler`` sends them to an existing Dask ``distributed`` cluster instead. The numbers are
the same either way: the seeds belong to the samples, not to the workers.

:func:`run_chunk` is the unit of work shipped to a worker process or a Dask worker, so it stays
a module-level function of an importable module (workers unpickle it by name).
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import re
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

import numpy as np

from cartpend_ros.core.errors import InputError
from cartpend_ros.progress import Progress

if TYPE_CHECKING:
    from cartpend_ros.analysis.roc import RunDetection
    from cartpend_ros.core.params import Experiment

CHUNK_BYTES = 256 * 2**20
"""Budget for what the samples of one chunk hold per step: their noise draws
(:func:`draws_per_step`) and their run tables (``keep_tables``, or the detector's columns):
n_samples x n_steps x (draws + columns) x 8 B."""

MAX_CHUNK = 512
"""Most samples in one chunk (the progress bar and the load balance want several chunks)."""

LOCAL_WORKERS = 2
"""Worker processes of the ``processes`` local backend."""

_EXTRA_FOR_METRICS = ('attack_active', 'delta_r_hat', 'lambda_min_M')

_SCHEDULER = re.compile(r'(tcp|tls|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})')

Chunk: TypeAlias = list[tuple[int, 'Experiment']]


@dataclass
class SampleResult:
    """The outcome of one sample: its metrics (and, with ``keep_tables``, its run table)."""

    index: int
    failed: bool
    message: str
    metrics: Mapping[str, float]
    columns: dict[str, np.ndarray] | None = field(default=None, repr=False)
    detection: RunDetection | None = field(default=None, repr=False)
    """With ``detection``: the run reduced on the detector's threshold grids."""


def metric_columns(n: int, *, with_lambda: bool = True) -> list[str]:
    """The run-table columns :func:`compute_metrics` reads, for n weights."""
    from cartpend_ros.core.columns import BASE_COLUMNS, w_hat_name

    extra = [c for c in _EXTRA_FOR_METRICS if with_lambda or c != 'lambda_min_M']
    return [*BASE_COLUMNS, *(w_hat_name(i) for i in range(1, n + 1)), *extra]


def _n_weights(exp: Experiment) -> int:
    from cartpend_ros.core.params import n_features

    ctrl = exp.ismc_controller
    return n_features(ctrl.psi, tuple(ctrl.rbf_centers))


def run_chunk(items: Sequence[tuple[int, Experiment]], *, keep_tables: bool = False,
              with_lambda: bool = True, numba_threads: int | None = None,
              detection: bool = False) -> list[SampleResult]:
    """Simulate a chunk of samples with :func:`simulate_batch` and compute their metrics.

    The unit of work shipped to a worker (a process, a Dask worker): picklable arguments in,
    metrics out. The metrics are accumulated while stepping (:mod:`cartpend_ros.sweep.streamed`)
    and no run table is kept, unless ``keep_tables`` (then every column is recorded as well,
    and the metrics are still the streamed ones, so samples.csv does not depend on it). A run
    with a non-finite value (a diverged sample) gets ``compute_metrics`` of its table instead,
    which is simulated again for it when it was not kept. With ``detection``, the columns the
    detector computes are recorded too, and each sample gets the detection metrics and its
    :class:`~cartpend_ros.analysis.roc.RunDetection` (:mod:`cartpend_ros.sweep.detection`).
    """
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.core.metric_rules import default_settle_time, first_settled_row
    from cartpend_ros.sweep.streamed import MetricRow, streamed_metrics

    if numba_threads is not None:
        import numba

        most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
        numba.set_num_threads(max(1, min(numba_threads, most)))
    exps = [e for _, e in items]
    settle = [default_settle_time(e.n_steps() * float(e.dt)) for e in exps]
    record: list[str] | None = None if keep_tables else []
    if detection and record is not None:
        from cartpend_ros.sweep.detection import DETECTION_RECORD

        record = list(DETECTION_RECORD)
    results = simulate_batch(exps, record=record, with_lambda=with_lambda, settle_times=settle)
    out: list[SampleResult] = []
    redo: list[int] = []
    for j, ((i, exp), res) in enumerate(zip(items, results, strict=True)):
        metrics = None
        if not res.failed and res.sums is not None:
            n = res.n_steps if keep_tables else exp.n_steps()
            metrics = streamed_metrics(res.sums, exp, n, settle[j],
                                       first_settled_row(n, exp.dt_ns, float(exp.dt),
                                                         settle[j]),
                                       with_lambda=with_lambda)
        if metrics is None:
            redo.append(j)
        found = None
        if detection and not res.failed:
            from cartpend_ros.sweep.detection import detect_sample

            det_metrics, found = detect_sample(res.columns, exp)
            if metrics is not None:
                metrics = {**metrics, **det_metrics}
        cols = ({k: np.ascontiguousarray(v) for k, v in res.columns.items()}
                if keep_tables else None)
        out.append(SampleResult(i, res.failed, res.message,
                                MetricRow(metrics) if metrics is not None else MetricRow({}),
                                cols, found))
    del results
    if redo:
        _from_tables([out[j] for j in redo], [exps[j] for j in redo], with_lambda)
    return out


def _from_tables(rows: list[SampleResult], exps: list[Experiment], with_lambda: bool) -> None:
    """``compute_metrics`` of the run tables of ``rows`` (simulated again where not kept)."""
    from cartpend_ros.analysis.metrics import compute_metrics
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.sweep.streamed import MetricRow

    need = [j for j, r in enumerate(rows) if r.columns is None]
    again = simulate_batch([exps[j] for j in need], with_lambda=with_lambda) if need else []
    tables = {j: res.columns for j, res in zip(need, again, strict=True)}
    for j, r in enumerate(rows):
        cols = r.columns if r.columns is not None else tables[j]
        # A diverged run holds huge values before its NaN rows; its metrics are NaN or huge
        # anyway, without a warning per sample.
        quiet = np.errstate(all='ignore') if r.failed else contextlib.nullcontext()
        with quiet:
            r.metrics = MetricRow(compute_metrics(cols, exps[j]))


def draws_per_step(exp: Experiment) -> int:
    """The random draws per step :func:`simulate_batch` holds for ``exp`` through a whole run:
    what the loop's own draw functions give for one step (the attack's noise stream, the noise
    disturbance's, the noisy sensors', the sensor attack's noise); 0 for the paper's
    experiment."""
    from cartpend_ros.core.attacks import attack_noise
    from cartpend_ros.core.hardware import sensor_noise
    from cartpend_ros.core.sensor_attacks import pack_sensor_attack
    from cartpend_ros.core.signals import disturbance_noise

    return int(attack_noise(exp, 1).size + disturbance_noise(exp, 1).size
               + sensor_noise(exp, 1).size + pack_sensor_attack(exp, 1).noise.size)


def chunk_size(exps: Sequence[Experiment], *, workers: int = 1, keep_tables: bool = False,
               budget: int = CHUNK_BYTES, multiple: int = 1, detection: bool = False,
               least: int = 1) -> int:
    """Samples per chunk: run tables under ``budget`` bytes, at least 4 chunks per worker
    when there are enough samples but no fewer than ``least`` samples per chunk (the in-process
    run asks for a full kernel tile per thread), rounded up to a ``multiple`` (of the threads
    that share a chunk) when memory allows."""
    if not exps:
        return 1
    from cartpend_ros.core.columns import table_columns
    from cartpend_ros.sweep.detection import DETECTION_RECORD

    # a sample holds its noise draws per step (none in the paper's experiment), and its
    # table: every column with keep_tables, the detector's and the attack window's with
    # detection, none otherwise
    def width(e: Experiment) -> int:
        draws = draws_per_step(e)
        if keep_tables:
            return draws + len(table_columns(_n_weights(e)))
        return draws + (len(DETECTION_RECORD) if detection else 0)

    per = max(e.n_steps() * width(e) * 8 for e in exps[:64])
    by_memory = max(1, budget // max(per, 1))
    balance = max(1, math.ceil(len(exps) / (4 * max(workers, 1))), least)
    size = max(1, min(by_memory, balance, MAX_CHUNK, len(exps)))
    rounded = -(-size // multiple) * multiple
    return int(rounded if rounded <= min(by_memory, MAX_CHUNK, len(exps)) else size)


def _bar_text(done: int, total: int, elapsed: float, sim_s: float = math.nan) -> str:
    """The sweep's progress line: a bar, the samples done, elapsed time, ETA and the simulated
    seconds per wall second so far (``sim_s``: simulated seconds of the whole sweep)."""
    frac = done / total
    eta = elapsed * (1.0 - frac) / frac if frac > 0.0 else math.nan
    rate = sim_s * frac / elapsed if elapsed > 0.0 else math.nan
    width = 30
    filled = round(width * frac)
    bar = '#' * filled + '.' * (width - filled)
    return (f'  sweep [{bar}] {done}/{total} samples {100.0 * frac:5.1f} %  '
            f'{elapsed:6.1f} s, ETA {eta:6.1f} s, {rate:8.0f} sim s/s')


def _chunks(items: Sequence[tuple[int, Experiment]], size: int) -> Iterator[Chunk]:
    for k in range(0, len(items), size):
        yield list(items[k:k + size])


def run_samples(items: Sequence[tuple[int, Experiment]], *, scheduler: Any = None,
                local: Literal['inprocess', 'processes'] = 'inprocess',
                keep_tables: bool = False, with_lambda: bool = True, progress: bool = True,
                size: int | None = None, on_result: Callable[[SampleResult], None] | None = None,
                detection: bool = False) -> tuple[list[SampleResult], dict[str, Any]]:
    """Run validated samples in chunks; returns the results in input order and run facts.

    Parameters
    ----------
    items : (index, experiment) pairs, validated (see :func:`validate`).
    scheduler : a Dask scheduler address (``tcp://HOST:PORT``) or a ``distributed.Client``;
        None runs locally.
    local : ``inprocess`` (the default: one chunk at a time, ``simulate_batch`` on every core)
        or ``processes`` (:data:`LOCAL_WORKERS` processes, one numba thread each).
    keep_tables : return each sample's full run table in :attr:`SampleResult.columns`.
    with_lambda : compute lambda_min(M) (the ``lambda_min_M_*`` and ``theorem1_fraction``
        metrics; about half of the simulation time).
    progress : draw the progress bar on stderr.
    size : samples per chunk (default :func:`chunk_size`).
    on_result : called with each result as it arrives (e.g. to write its table and drop it).
    detection : run the detector over every sample (:mod:`cartpend_ros.sweep.detection`).

    Returns
    -------
    (results, facts) : facts holds backend, workers, chunk size, chunks, wall time.
    """
    exps = [e for _, e in items]
    workers = LOCAL_WORKERS if (scheduler is None and local == 'processes') else 1
    client = None
    if scheduler is not None:
        client = connect(scheduler)
        workers = max(1, len(client.scheduler_info().get('workers', {})))
    threads, least = 1, 1
    if client is None and local == 'inprocess':
        import numba

        from cartpend_ros.core import loop

        # one chunk at a time on every thread: a chunk as wide as a kernel tile per thread
        # (loop.LANES) runs at the kernel's own speed; narrower ones pay its fixed cost per
        # step on fewer lanes (docs/bench_core.md)
        threads = int(numba.get_num_threads())
        least = threads * loop.LANES
    size = size or chunk_size(exps, workers=workers, keep_tables=keep_tables, multiple=threads,
                              detection=detection, least=least)
    chunks = list(_chunks(items, size))
    sim_s = sum(e.n_steps() * float(e.dt) for e in exps)
    bar = Progress(len(items), functools.partial(_bar_text, sim_s=sim_s), enabled=progress,
                   end_line=True)
    results: dict[int, SampleResult] = {}

    def take(batch: list[SampleResult]) -> None:
        for r in batch:
            if on_result is not None:
                on_result(r)
            results[r.index] = r
        bar.advance(len(batch))

    kwargs = {'keep_tables': keep_tables, 'with_lambda': with_lambda, 'detection': detection}
    t0 = time.perf_counter()
    if client is not None:
        backend = f'dask {getattr(client.scheduler, "address", scheduler)}'
        try:
            _run_dask(client, chunks, kwargs, take, in_flight=2 * workers)
        finally:
            if not _is_client(scheduler):
                client.close()
    elif local == 'processes':
        backend = f'local processes ({LOCAL_WORKERS})'
        _run_pool(chunks, kwargs, take, workers)
    else:
        backend = 'local in-process'
        for chunk in chunks:
            take(run_chunk(chunk, **kwargs))
    wall = time.perf_counter() - t0
    facts = {'backend': backend, 'workers': workers, 'chunk_size': size,
             'chunks': len(chunks), 'wall_s': wall}
    return [results[i] for i, _ in items], facts


def _init_process_worker() -> None:
    import numba

    numba.set_num_threads(1)


def _run_pool(chunks: list[Chunk], kwargs: dict[str, Any],
              take: Callable[[list[SampleResult]], None], workers: int) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    # spawn: forking a process whose numba thread pool is running is not safe.
    ctx = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_process_worker) as pool:
        pending: set[Future[list[SampleResult]]] = set()
        todo = iter(chunks)
        for chunk in itertools.islice(todo, 2 * workers):
            pending.add(pool.submit(run_chunk, chunk, **kwargs))
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                take(fut.result())
                nxt = next(todo, None)
                if nxt is not None:
                    pending.add(pool.submit(run_chunk, nxt, **kwargs))


def _is_client(obj: Any) -> bool:
    # duck-typed: telling a distributed.Client from an address must not import distributed
    return type(obj).__name__ == 'Client' and hasattr(obj, 'submit')


def check_scheduler(address: str) -> str:
    """``address`` if it is ``tcp://HOST:PORT`` (or tls, ws, wss); InputError otherwise."""
    if not _SCHEDULER.fullmatch(address.strip()):
        msg = f'--scheduler {address!r}: expected a Dask scheduler address tcp://HOST:PORT'
        raise InputError(msg)
    return address.strip()


def connect(scheduler: Any) -> Any:
    """A ``distributed.Client`` for ``scheduler`` (an address, or a client returned as is).

    Raises
    ------
    InputError
        A malformed address, or a scheduler that cannot be reached within 15 s.
    """
    if _is_client(scheduler):
        return scheduler
    address = check_scheduler(str(scheduler))
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a dependency of the package
        msg = '--scheduler needs the dask distributed package (pip install distributed)'
        raise InputError(msg) from None
    try:
        return Client(address, timeout='15s')  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        msg = f'--scheduler {address}: cannot connect to the Dask scheduler ({exc})'
        raise InputError(msg) from None


def _run_dask(client: Any, chunks: list[Chunk], kwargs: dict[str, Any],
              take: Callable[[list[SampleResult]], None], in_flight: int) -> None:
    from distributed import as_completed

    todo = iter(enumerate(chunks))

    def submit(j: int, chunk: Chunk) -> Any:
        return client.submit(run_chunk, chunk, key=f'cartpend-sweep-{os.getpid()}-'
                             f'{time.monotonic_ns()}-{j}', pure=False, **kwargs)

    first = [submit(j, c) for j, c in itertools.islice(todo, max(2, in_flight))]
    queue = as_completed(first)  # type: ignore[no-untyped-call]
    for fut in queue:
        take(fut.result())
        fut.release()
        nxt = next(todo, None)
        if nxt is not None:
            queue.add(submit(*nxt))  # type: ignore[no-untyped-call]
