"""Run directories written atomically (issue 18, items 8 and 9): all or nothing, never replaced.

:func:`~cartpend_ros.analysis.rundir.staged_run_dir` writes into a temporary sibling and renames
it onto the run directory at the end; these tests race two ``sim`` into one empty ``--out``, fill
the disk half-way through, and check that a failure leaves nothing (not even a parent it made).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cartpend_ros.analysis import rundir
from cartpend_ros.core.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
RUN_FILES = {'config.yaml', 'table.csv', 'metrics.json', 'report.md', 'figures'}


def _mini(tmp: Path) -> None:
    (tmp / 'mini.yaml').write_text(PAPER.read_text().replace('duration: 60.0', 'duration: 2.0'))


def _cli(*argv: str) -> list[str]:
    return [sys.executable, '-m', 'cartpend_ros.cli', *argv]


def _leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob('.*tmp-*'))


def test_two_sims_into_one_empty_out_one_wins(tmp_path: Path) -> None:
    _mini(tmp_path)
    (tmp_path / 'out').mkdir()
    procs = [subprocess.Popen(_cli('sim', 'mini.yaml', '--set', f'seed={s}', '--out', 'out'),
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for s in (1, 2)]
    results = [(p.wait(timeout=300), p.communicate()[1]) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    winner = next(i for i, (c, _) in enumerate(results) if c == 0)
    loser_err = next(e for c, e in results if c == 2).strip().splitlines()
    assert len(loser_err) == 1 and loser_err[0].startswith('error: --out out'), loser_err
    assert {p.name for p in (tmp_path / 'out').iterdir()} == RUN_FILES
    assert f'seed: {winner + 1}' in (tmp_path / 'out' / 'config.yaml').read_text()
    assert _leftovers(tmp_path) == []


def test_disk_full_leaves_nothing_and_names_the_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """ENOSPC from a write has no file name: the message names the run directory."""
    from cartpend_ros import cli
    from cartpend_ros.analysis import table

    def full(*_: object, **__: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(table, 'write_table', full)
    _mini(tmp_path)
    out = tmp_path / 'a' / 'b' / 'out'  # parents made by the run, removed with it
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main(['sim', str(tmp_path / 'mini.yaml'), '--duration', '0.05', '--out',
                         str(out)])
    lines = err.getvalue().strip().splitlines()
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith('error: '), lines
    assert str(out) in lines[0] and 'No space left on device' in lines[0]
    assert not (tmp_path / 'a').exists()
    assert _leftovers(tmp_path) == []


def test_a_file_size_limit_mid_write_leaves_nothing(tmp_path: Path) -> None:
    """A real short write (RLIMIT_FSIZE, EFBIG) in a subprocess: exit 2, one line, no dir."""
    _mini(tmp_path)
    code = ('import resource, runpy, signal, sys\n'
            'signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n'
            'resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))\n'
            "sys.argv = ['cartpend', *sys.argv[1:]]\n"
            "runpy.run_module('cartpend_ros.cli', run_name='__main__', alter_sys=True)\n")
    proc = subprocess.run([sys.executable, '-c', code, 'sim', 'mini.yaml', '--out', 'out'],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith('error: cannot write the run directory '
                                                   'out'), lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ['mini.yaml']


def test_staged_directory_is_renamed_only_when_complete(tmp_path: Path) -> None:
    with rundir.staged_run_dir(tmp_path / 'out', 'x') as run:
        (run.tmp / 'config.yaml').write_text('a')
        assert not (tmp_path / 'out').exists()
        assert run.path is None and run.tmp.parent == tmp_path
    assert run.path == tmp_path / 'out'
    assert (tmp_path / 'out' / 'config.yaml').read_text() == 'a'
    assert _leftovers(tmp_path) == []


def test_an_error_in_the_block_removes_everything(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), \
            rundir.staged_run_dir(tmp_path / 'p' / 'q' / 'out', 'x') as run:
        (run.tmp / 'table.csv').write_text('partial')
        raise RuntimeError('boom')
    assert list(tmp_path.iterdir()) == []


def test_an_out_filled_meanwhile_is_never_replaced(tmp_path: Path) -> None:
    out = tmp_path / 'out'
    out.mkdir()
    with pytest.raises(InputError, match='filled by another process'), \
            rundir.staged_run_dir(out, 'x') as run:
        (run.tmp / 'config.yaml').write_text('mine')
        (out / 'precious.txt').write_text('theirs')
    assert [p.name for p in out.iterdir()] == ['precious.txt']
    assert _leftovers(tmp_path) == []


def test_an_out_that_is_not_empty_is_refused_at_once(tmp_path: Path) -> None:
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'keep').write_text('')
    with pytest.raises(InputError, match='not empty'), \
            rundir.staged_run_dir(tmp_path / 'out', 'x'):
        pytest.fail('the block must not run')
    (tmp_path / 'afile').write_text('')
    with pytest.raises(InputError, match='not a directory'), \
            rundir.staged_run_dir(tmp_path / 'afile', 'x'):
        pytest.fail('the block must not run')


def test_default_names_take_the_next_free_suffix(tmp_path: Path) -> None:
    (tmp_path / 'stem').mkdir()  # another run's empty reservation: never taken over
    paths = []
    for _ in range(2):
        with rundir.staged_run_dir(None, 'x', base=tmp_path, stem='stem') as run:
            (run.tmp / 'f').write_text('')
        paths.append(run.path)
    assert paths == [tmp_path / 'stem-2', tmp_path / 'stem-3']
    assert list((tmp_path / 'stem').iterdir()) == []


def test_commit_inside_the_block_keeps_a_failed_run(tmp_path: Path) -> None:
    """What ``cartpend run`` needs for exit 1: the bag and logs of a failed run are kept."""
    with pytest.raises(RuntimeError), rundir.staged_run_dir(tmp_path / 'out', 'x') as run:
        (run.tmp / 'logs').mkdir()
        run.commit()
        raise RuntimeError('a node died')
    assert (tmp_path / 'out' / 'logs').is_dir()
