"""Run directories (interfaces.md, "Command line"): created fresh, never overwritten.

A run directory holds ``config.yaml`` (the resolved experiment), ``table.csv``, ``metrics.json``,
``figures/*.png`` and ``report.md`` (and ``bag/`` for ``cartpend run``, written by the caller).

:func:`staged_run_dir` writes one atomically: everything goes into a temporary sibling
``.<name>.tmp-<pid>`` (same parent, so the same filesystem), renamed onto the target only when
the whole directory is written. On any error the sibling is removed, so a run that fails with
exit 2 leaves nothing behind; a directory is either absent or complete.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cartpend_ros.core.errors import InputError

if TYPE_CHECKING:
    from cartpend_ros.core.detection import DetectionResult
    from cartpend_ros.core.params import Experiment

_MAX_SUFFIX = 1000
_TAKEN = (errno.ENOTEMPTY, errno.EEXIST)


def utc_stamp(now: datetime | None = None) -> str:
    """UTC time as ``YYYYmmddTHHMMSSZ`` (default: now)."""
    now = datetime.now(UTC) if now is None else now.astimezone(UTC)
    return now.strftime('%Y%m%dT%H%M%SZ')


def safe_name(name: str) -> str:
    """``name`` reduced to a file-name-safe word (letters, digits, ``.``, ``_``, ``-``)."""
    cleaned = re.sub(r'[^A-Za-z0-9._-]+', '_', name).strip('._')
    return cleaned or 'run'


def new_run_dir(out: str | Path | None, name: str, base: str | Path = 'runs') -> Path:
    """Create a new, empty run directory and return it (not atomic: the caller fills it in
    place; :func:`staged_run_dir` is the atomic form, used by sim, analyze and compare).

    Parameters
    ----------
    out : the user's ``--out``: used as given; it may exist only as an empty directory.
        None: ``<base>/<UTC time>-<name>/``, with ``-2``, ``-3`` ... appended if taken.
    name : the experiment or command name for the default directory.
    base : parent of the default directories.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        ``out`` exists and is a file or a non-empty directory (never overwritten), or it
        cannot be created.
    """
    if out is not None:
        path = Path(out)
        try:
            path.mkdir(parents=True)
        except FileExistsError:
            if not path.is_dir():
                msg = f'--out {path} exists and is not a directory'
                raise InputError(msg) from None
            if any(path.iterdir()):
                msg = f'--out {path} exists and is not empty; it is never overwritten'
                raise InputError(msg) from None
        except OSError as exc:
            msg = f'cannot create --out {path}: {exc.strerror or exc}'
            raise InputError(msg) from None
        return path
    parent = Path(base)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f'cannot create {parent}: {exc.strerror or exc}'
        raise InputError(msg) from None
    return new_numbered_dir(parent, f'{utc_stamp()}-{safe_name(name)}')


def new_numbered_dir(parent: Path, stem: str) -> Path:
    """Create ``parent/stem``, or ``stem-2``, ``stem-3`` ... if taken, and return it.

    Each ``mkdir`` is atomic: of several callers at once, exactly one creates a given name.
    ``parent`` must exist.

    Raises
    ------
    InputError
        A directory cannot be created, or ``stem`` and every suffix up to 1000 are taken.
    """
    for i in range(1, _MAX_SUFFIX + 1):
        path = parent / (stem if i == 1 else f'{stem}-{i}')
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            msg = f'cannot create {path}: {exc.strerror or exc}'
            raise InputError(msg) from None
        return path
    msg = f'{parent}: {stem} and {stem}-2 ... {stem}-{_MAX_SUFFIX} are all taken'
    raise InputError(msg)


def attack_free_reference(exp: Experiment, columns: Mapping[str, np.ndarray]
                          ) -> dict[str, np.ndarray] | None:
    """The run table of ``exp`` without the attack, from the offline core (the figures draw it
    as the reference); None when the run has no attack, when its controller is not ours (its
    columns are NaN: an outside node in the controller's seat), or when the twin fails."""
    from cartpend_ros.core.errors import CartpendError
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import attack_free

    if exp.fdi_attacker.attack.type == 'none' or 'sliding_surface' not in columns:
        return None
    if not np.isfinite(np.asarray(columns['sliding_surface'], dtype=np.float64)).any():
        return None
    try:
        res = simulate(attack_free(exp))
    except CartpendError:
        return None
    out = {k: np.asarray(v) for k, v in res.columns.items()}
    return out if len(out.get('t', ())) == len(columns.get('t', ())) else None


def write_run_dir(rundir: str | Path, exp: Experiment, columns: Mapping[str, np.ndarray], *,
                  extra_notes: Iterable[str] = ()) -> dict[str, float]:
    """Fill a run directory: config.yaml, table.csv, metrics.json, figures/*.png, report.md.

    Parameters
    ----------
    rundir : the directory, normally from :func:`new_run_dir`.
    exp : the fully resolved experiment of the run.
    columns : the run table, column name -> (n,) array.
    extra_notes : lines for the report's Notes section.

    Returns
    -------
    dict of str to float
        The metrics, as written to ``metrics.json``.
    """
    from cartpend_ros.analysis.metrics import compute_metrics, metrics_json
    from cartpend_ros.analysis.plots import paper_figures
    from cartpend_ros.analysis.report import write_report
    from cartpend_ros.analysis.table import write_table
    from cartpend_ros.experiment import dump_experiment

    rundir = Path(rundir)
    rundir.mkdir(parents=True, exist_ok=True)
    (rundir / 'config.yaml').write_text(dump_experiment(exp), encoding='utf-8')
    write_table(rundir / 'table.csv', columns)
    metrics = compute_metrics(columns, exp)
    notes = list(extra_notes)
    detection = _detection(columns, exp, notes)
    if detection is not None:
        metrics.update(detection[1])
    (rundir / 'metrics.json').write_text(metrics_json(metrics), encoding='utf-8')
    figures = paper_figures(columns, exp, rundir / 'figures',
                            reference=attack_free_reference(exp, columns))
    sections: list[str] = []
    if detection is not None:
        from cartpend_ros.analysis.detection import attack_window, detection_section
        from cartpend_ros.analysis.roc_plots import DETECTION_FIGURE, detection_figure

        result, det_metrics = detection
        t = np.asarray(columns['t'], dtype=np.float64)
        figures.append(detection_figure(result, t, attack_window(columns, exp, t.size), exp,
                                        rundir / 'figures' / DETECTION_FIGURE))
        sections = detection_section(result, det_metrics, exp)
    write_report(rundir, exp, metrics, figures, notes=notes, sections=sections)
    return metrics


def _detection(columns: Mapping[str, np.ndarray], exp: Experiment, notes: list[str]
               ) -> tuple[DetectionResult, dict[str, float]] | None:
    """The detector over the run's table (None when disabled, or with a note when the table
    cannot feed it)."""
    from cartpend_ros.analysis.detection import detection_of_run
    from cartpend_ros.core.errors import InputError

    try:
        return detection_of_run(columns, exp)
    except InputError as exc:
        notes.append(f'no detection: {exc}')
        return None


class StagedRunDir:
    """A run directory being written (see :func:`staged_run_dir`).

    Attributes
    ----------
    tmp : the temporary sibling to write into while the block runs.
    path : the run directory once committed, None before.
    """

    def __init__(self, tmp: Path, target: Path | None, parent: Path, stem: str) -> None:
        self.tmp = tmp
        self.path: Path | None = None
        self._target = target  # the user's --out, or None for a numbered default
        self._parent = parent
        self._stem = stem

    @property
    def label(self) -> Path:
        """The directory as the user knows it: the --out given, or the default's first name."""
        return self._target if self._target is not None else self._parent / self._stem

    def commit(self) -> Path:
        """Rename the temporary sibling onto the run directory, atomically; returns it.

        An explicit ``--out`` is replaced only if it is absent or an empty directory at the
        instant of the rename (``rename(2)`` fails with ENOTEMPTY/EEXIST otherwise), so of two
        runs into one empty ``--out`` exactly one wins. A default name is first reserved with
        ``mkdir`` (the next free ``-2``, ``-3`` ... if taken), then replaced by the rename.
        Idempotent.

        Raises
        ------
        InputError
            The target was filled (or became a file) meanwhile, or cannot be created; the
            temporary sibling is then still there (the context manager removes it).
        """
        if self.path is not None:
            return self.path
        if self._target is not None:
            try:
                os.rename(self.tmp, self._target)
            except OSError as exc:
                if exc.errno in _TAKEN:
                    msg = (f'--out {self._target} was filled by another process meanwhile; it '
                           'is never overwritten (nothing written)')
                elif exc.errno == errno.ENOTDIR:
                    msg = f'--out {self._target} exists and is not a directory'
                else:
                    msg = f'cannot create --out {self._target}: {exc.strerror or exc}'
                raise InputError(msg) from None
            self.path = self._target
            return self.path
        for i in range(1, _MAX_SUFFIX + 1):
            path = self._parent / (self._stem if i == 1 else f'{self._stem}-{i}')
            try:
                path.mkdir()
                os.rename(self.tmp, path)
            except FileExistsError:
                continue
            except OSError as exc:
                if exc.errno in _TAKEN:  # someone wrote into the name just reserved
                    continue
                msg = f'cannot create {path}: {exc.strerror or exc}'
                raise InputError(msg) from None
            self.path = path
            return path
        msg = (f'{self._parent}: {self._stem} and {self._stem}-2 ... {self._stem}-{_MAX_SUFFIX} '
               'are all taken')
        raise InputError(msg)


@contextmanager
def staged_run_dir(out: str | Path | None, name: str, *, base: str | Path = 'runs',
                   stem: str | None = None) -> Iterator[StagedRunDir]:
    """A new run directory, written atomically through a temporary sibling.

    ``with staged_run_dir(args.out, exp.name) as run:`` write into ``run.tmp``; when the block
    ends normally the sibling is renamed onto the run directory (:meth:`StagedRunDir.commit`,
    which may also be called inside the block, e.g. to keep a failed run's files) and
    ``run.path`` is set. When the block raises before the commit the sibling is removed with
    everything in it (and any parent this call created), and an ``OSError`` (disk full, ...)
    becomes an :class:`InputError` naming the run directory.

    Parameters
    ----------
    out : the user's ``--out``: absent, or an empty directory (checked now and again, atomically,
        at the commit). None: ``<base>/<stem>``, with ``-2``, ``-3`` ... if taken.
    name : the experiment or command name of the default stem ``<UTC time>-<name>``.
    base : parent of the default directories (created if missing).
    stem : the default directory's name instead of ``<UTC time>-<name>`` (``analyze``:
        ``<bag>-analysis``).

    Raises
    ------
    InputError
        ``out`` exists and is a file or a non-empty directory, a directory cannot be created,
        the commit finds the target taken, or writing failed with an OSError.
    """
    target: Path | None = None
    if out is not None:
        target = Path(out)
        if target.exists() or target.is_symlink():
            if not target.is_dir():
                msg = f'--out {target} exists and is not a directory'
                raise InputError(msg)
            if any(target.iterdir()):
                msg = f'--out {target} exists and is not empty; it is never overwritten'
                raise InputError(msg)
        parent = target.parent
        leaf = target.name or 'run'
    else:
        parent = Path(base)
        leaf = stem or f'{utc_stamp()}-{safe_name(name)}'
    created = _make_parents(parent, target)
    tmp = _new_tmp(parent, leaf, created)
    run = StagedRunDir(tmp, target, parent, leaf)
    try:
        yield run
        run.commit()
    except OSError as exc:
        if run.path is not None:  # committed inside the block: the directory stays
            raise
        _discard(run, created)
        msg = (f'cannot write the run directory {run.label}{_inside(run.tmp, exc.filename)}: '
               f'{exc.strerror or exc} (nothing written)')
        raise InputError(msg) from None
    except BaseException:
        _discard(run, created)
        raise


def _inside(tmp: Path, filename: object) -> str:
    """`` (table.csv)``: the file of the run directory an OSError names, if any."""
    if not isinstance(filename, (str, os.PathLike)):
        return ''
    try:
        return f' ({Path(filename).relative_to(tmp)})'
    except ValueError:
        return f' ({os.fspath(filename)})'


def _make_parents(parent: Path, target: Path | None) -> list[Path]:
    """Create ``parent`` and its missing ancestors; the ones created, deepest first."""
    missing: list[Path] = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    try:
        for d in reversed(missing):
            d.mkdir(exist_ok=True)
    except OSError as exc:
        for d in missing:
            _rmdir(d)
        what = f'--out {target}' if target is not None else str(parent)
        msg = f'cannot create {what}: {exc.strerror or exc}'
        raise InputError(msg) from None
    return missing


def _new_tmp(parent: Path, leaf: str, created: list[Path]) -> Path:
    for i in range(_MAX_SUFFIX):
        tmp = parent / (f'.{leaf}.tmp-{os.getpid()}' + (f'-{i}' if i else ''))
        try:
            tmp.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            for d in created:
                _rmdir(d)
            msg = f'cannot create a directory in {parent}: {exc.strerror or exc}'
            raise InputError(msg) from None
        return tmp
    msg = f'{parent}: cannot create a temporary directory for {leaf}'
    raise InputError(msg)


def _discard(run: StagedRunDir, created: list[Path]) -> None:
    if run.path is None:
        shutil.rmtree(run.tmp, ignore_errors=True)
    for d in created:
        _rmdir(d)


def _rmdir(d: Path) -> None:
    with suppress(OSError):  # not empty (someone else's now) or gone
        d.rmdir()
