"""Bag -> run table (cartpend_ros.analysis.bag): exactness, salvage, bad input, the command.

Most tests write bags the way the recorder does (rosbags Writer, version 9, MCAP; /experiment
first in a chunk of its own with every channel; chunks closed every ``CHUNK`` bytes) from a
:func:`simulate` of the paper experiment, so they need no ROS 2 processes. One ``ros``/``slow``
test runs the real graph and compares its bag with :func:`simulate` bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import struct
from collections.abc import Mapping, Sequence
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cartpend_ros import cli
from cartpend_ros.analysis.bag import BagData, analyze_bag, joint_state_layout, read_bag
from cartpend_ros.analysis.table import read_table
from cartpend_ros.core.columns import DETECTOR_COLUMNS, table_columns
from cartpend_ros.core.errors import BagError
from cartpend_ros.core.loop import simulate
from cartpend_ros.core.params import Experiment
from cartpend_ros.experiment import dump_experiment, load_experiment
from cartpend_ros.thirdparty import ChunkedMcapWriter

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
TS = get_typestore(Stores.ROS2_JAZZY)
JS = TS.types['sensor_msgs/msg/JointState']
HEADER = TS.types['std_msgs/msg/Header']
TIME = TS.types['builtin_interfaces/msg/Time']
STRING = TS.types['std_msgs/msg/String']
CLOCK = TS.types['rosgraph_msgs/msg/Clock']
JOINTS = ['cart_slider', 'pendulum_joint']
STATUS_LABELS = ['step', 'n_steps', 'done', 'late', 'missing', 'safe_action', 'latency',
                 'error']
CHUNK = 8192  # small chunks: many of them in a short bag
DURATION = 0.4  # s: 400 steps


# -- writing bags like the recorder ------------------------------------------------------------
def _stamp(t_ns: int) -> Any:
    return HEADER(stamp=TIME(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id='')


def joint_state(t_ns: int, names: Sequence[str], position: Sequence[float] = (),
                velocity: Sequence[float] = (), effort: Sequence[float] = (),
                frame_id: str = '') -> bytes:
    msg = JS(header=_stamp(t_ns), name=list(names),
             position=np.array(position, dtype=np.float64),
             velocity=np.array(velocity, dtype=np.float64),
             effort=np.array(effort, dtype=np.float64))
    msg.header.frame_id = frame_id
    return bytes(TS.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def step_messages(exp: Experiment, cols: Mapping[str, np.ndarray], k: int,
                  attacker: bool = True) -> list[tuple[str, bytes]]:
    """The messages of step k, in the graph's order, from a simulated run table."""
    t = k * exp.dt_ns
    n = sum(1 for c in cols if c.startswith('w_hat_'))
    applied = float(cols['effort_applied'][k - 1]) if k else 0.0
    c = {name: float(v[k]) for name, v in cols.items()}
    out = [
        ('/joint_states', joint_state(t, JOINTS, (c['x_meas'], c['theta_meas']),
                                      (c['x_dot_meas'], c['theta_dot_meas']), (applied, 0.0))),
        ('/clock', bytes(TS.serialize_cdr(CLOCK(clock=_stamp(t).stamp),
                                          'rosgraph_msgs/msg/Clock'))),
        ('/reference', joint_state(t, JOINTS, (c['x_ref'], c['theta_ref']),
                                   (c['x_dot_ref'], c['theta_dot_ref']),
                                   (c['reference_input'], 0.0))),
    ]
    labels = (['S'] + [f'w_hat_{i + 1}' for i in range(n)]
              + ['delta_r_hat', 'lambda_min_M', 'tau_1', 'tau_2', 'tau_3'])
    values = ([c['sliding_surface']] + [c[f'w_hat_{i + 1}'] for i in range(n)]
              + [c['delta_r_hat'], c['lambda_min_M'], c['tau_1'], c['tau_2'], c['tau_3']])
    if attacker:
        out.append(('/effort_cmd', joint_state(t, ['cart_slider'], effort=(c['effort_cmd'],))))
    out.append(('/ismc/state', joint_state(t, labels, values)))
    out.append(('/effort', joint_state(t, ['cart_slider'], effort=(c['effort'],))))
    out.append(('/plant/state', joint_state(t, JOINTS, (c['x'], c['theta']),
                                            (c['x_dot'], c['theta_dot']),
                                            (c['effort_applied'], c['saturated']))))
    if attacker:
        out.append(('/attack/signal', joint_state(t, ['sigma', 'active'],
                                                  (c['attack'], c['attack_active']))))
    out.append(('/detector/residual', joint_state(
        t, ['r_x', 'r_theta', 'r_x_dot', 'r_theta_dot', 'z', 'chi2', 'cusum', 'sigma_hat'],
        [c[name] for name in DETECTOR_COLUMNS[:8]])))
    out.append(('/detector/alarm', joint_state(t, ['chi2', 'cusum', 'sigma_hat'],
                                               [c[name] for name in DETECTOR_COLUMNS[8:]])))
    return out


def status(exp: Experiment, k: int, n: int, *, done: bool = False, late: int = 0,
           missing: int = 0, latency: float = math.nan) -> tuple[str, bytes]:
    values = (float(k), float(n), float(done), float(late), float(missing), 0.0, latency, 0.0)
    return '/plant/status', joint_state(k * exp.dt_ns, STATUS_LABELS, values)


def write_bag(path: Path, exp: Experiment, messages: Sequence[tuple[str, bytes]], *,
              attacker: bool = True, chunk_size: int = CHUNK, compress: bool = False,
              experiment_name: str | None = None, plant_state: bool = True) -> Path:
    """A bag as the recorder writes it; ``messages`` (topic, CDR) in recording order
    (``plant_state=False``: as it wrote them before ``/plant/state`` existed)."""
    topics = ['/joint_states', '/clock', '/reference', '/effort_cmd', '/effort', '/plant/state',
              '/attack/signal', '/ismc/state', '/detector/residual', '/detector/alarm',
              '/plant/status']
    if not attacker:
        topics = [t for t in topics if t not in ('/effort_cmd', '/attack/signal')]
    if not plant_state:
        topics.remove('/plant/state')
        messages = [(t, m) for t, m in messages if t != '/plant/state']
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode

        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.set_custom_data('cartpend_ros.experiment', experiment_name or exp.name)
    writer.open()
    bag = ChunkedMcapWriter(writer, chunk_size)
    conn = writer.add_connection('/experiment', 'std_msgs/msg/String', typestore=TS)
    writer.write(conn, 0, bytes(TS.serialize_cdr(STRING(data=dump_experiment(exp)),
                                                 'std_msgs/msg/String')))
    conns = {t: writer.add_connection(t, 'rosgraph_msgs/msg/Clock' if t == '/clock'
                                      else 'sensor_msgs/msg/JointState', typestore=TS)
             for t in topics}
    bag.close_chunk()
    for topic, data in messages:
        sec, nsec = struct.unpack_from('<iI', data, 4)
        bag.write(conns[topic], sec * 10**9 + nsec, data)
    writer.close()
    return path


def run_messages(exp: Experiment, cols: Mapping[str, np.ndarray], attacker: bool = True
                 ) -> list[tuple[str, bytes]]:
    n = len(cols['t'])
    msgs: list[tuple[str, bytes]] = []
    for k in range(n):
        if k % 100 == 0:
            msgs.append(status(exp, k, n))
        msgs += step_messages(exp, cols, k, attacker)
    msgs.append(status(exp, n, n, done=True))
    return msgs


@pytest.fixture(scope='module')
def paper() -> tuple[Experiment, dict[str, np.ndarray]]:
    exp = load_experiment(PAPER, {'duration': DURATION}, name='paper')
    return exp, simulate(exp).columns


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory,
        paper: tuple[Experiment, dict[str, np.ndarray]]) -> Path:
    exp, cols = paper
    return write_bag(tmp_path_factory.mktemp('bags') / 'bag', exp, run_messages(exp, cols))


def assert_table_equal(got: Mapping[str, np.ndarray], want: Mapping[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    bad = {c: float(np.nanmax(np.abs(got[c] - want[c]))) for c in want
           if not np.array_equal(got[c], want[c], equal_nan=True)}
    assert not bad, f'columns differ (max abs difference): {bad}'


# -- the layout ------------------------------------------------------------------------------
@pytest.mark.parametrize('names, pos, vel, eff, frame', [
    (JOINTS, (1.0, 2.0), (3.0, 4.0), (5.0, 0.0), ''),
    (['cart_slider'], (), (), (7.5,), ''),
    (['a', 'bcd', 'efghijk'], (1.0,), (), (2.0, 3.0), 'base_link'),
    ([], (), (), (), 'x'),
    (STATUS_LABELS, tuple(range(8)), (), (), ''),
])
def test_layout_matches_rosbags(names: list[str], pos: tuple[float, ...],
                                vel: tuple[float, ...], eff: tuple[float, ...],
                                frame: str) -> None:
    data = joint_state(123_456_789_012, names, pos, vel, eff, frame)
    lay = joint_state_layout(data)
    assert lay is not None
    assert lay.size == len(data)
    assert list(lay.names) == names
    for f, values in zip(('position', 'velocity', 'effort'), (pos, vel, eff), strict=True):
        off, m = lay.arrays[f]
        assert m == len(values)
        np.testing.assert_array_equal(np.frombuffer(data, '<f8', count=m, offset=off), values)


def test_layout_rejects_other_data() -> None:
    assert joint_state_layout(b'') is None
    assert joint_state_layout(b'\x00\x00\x00\x00' + bytes(40)) is None  # big-endian
    data = joint_state(0, JOINTS, (1.0, 2.0))
    assert joint_state_layout(data + bytes(8)) is None  # trailing bytes
    assert joint_state_layout(data[:-8]) is None


# -- the table -------------------------------------------------------------------------------
def test_table_equals_simulate(bag: Path, paper: tuple[Experiment, dict[str, np.ndarray]]
                               ) -> None:
    exp, cols = paper
    data = read_bag(bag)
    assert isinstance(data, BagData)
    assert not data.salvaged
    assert data.warnings == []
    assert data.experiment == exp
    assert data.n_messages == 1 + 10 * 400 + 5
    assert list(data.columns) == list(table_columns(4))
    assert_table_equal(data.columns, cols)
    assert data.columns['t'][123] == (123 * exp.dt_ns) / 1e9


def test_mcap_file_and_dir_without_metadata(tmp_path: Path, bag: Path) -> None:
    whole = read_bag(bag)
    one = read_bag(bag / 'bag.mcap')
    assert one.experiment.name == 'paper'
    assert one.path == bag  # one file of a rosbag2 bag: the bag is the directory
    assert_table_equal(one.columns, whole.columns)
    copy = tmp_path / 'nometa'
    shutil.copytree(bag, copy)
    (copy / 'metadata.yaml').unlink()
    data = read_bag(copy)  # the name comes from the MCAP's own metadata record
    assert not data.salvaged and data.warnings == []
    assert data.experiment.name == 'paper'
    assert_table_equal(data.columns, whole.columns)


def test_compressed_chunks(tmp_path: Path, paper: tuple[Experiment, dict[str, np.ndarray]]
                           ) -> None:
    exp, cols = paper
    path = write_bag(tmp_path / 'zbag', exp, run_messages(exp, cols), compress=True)
    data = read_bag(path)
    assert data.warnings == []
    assert_table_equal(data.columns, cols)


def test_without_attacker(tmp_path: Path) -> None:
    exp = load_experiment(PAPER, {'duration': 0.2, 'fdi_attacker.attack.type': 'none'},
                          name='clean')
    cols = simulate(exp).columns
    assert np.array_equal(cols['effort'], cols['effort_cmd'])
    path = write_bag(tmp_path / 'bag', exp, run_messages(exp, cols, attacker=False),
                     attacker=False)
    data = read_bag(path)
    assert data.warnings == []
    assert_table_equal(data.columns, cols)


def test_a_bag_from_before_plant_state_reads_the_state_from_joint_states(
        tmp_path: Path, paper: tuple[Experiment, dict[str, np.ndarray]]) -> None:
    exp, cols = paper  # no sensor models: the measured state is the true one
    path = write_bag(tmp_path / 'old', exp, run_messages(exp, cols), plant_state=False)
    data = read_bag(path)
    assert len(data.warnings) == 1
    assert 'the bag has no /plant/state (recorded before it existed)' in data.warnings[0]
    assert_table_equal(data.columns, cols)


def test_missing_steps_and_other_layouts(tmp_path: Path,
                                         paper: tuple[Experiment, dict[str, np.ndarray]]
                                         ) -> None:
    exp, cols = paper
    msgs = run_messages(exp, cols)
    t4 = 4 * exp.dt_ns
    out = []
    for topic, data in msgs:
        sec, nsec = struct.unpack_from('<iI', data, 4)
        t = sec * 10**9 + nsec
        if topic == '/effort' and t in (t4, 9 * exp.dt_ns):
            continue  # lost
        if topic == '/joint_states' and t == 3 * exp.dt_ns:  # another frame_id: other size
            k = 3
            data = joint_state(t, JOINTS, (cols['x'][k], cols['theta'][k]),
                               (cols['x_dot'][k], cols['theta_dot'][k]), (0.0, 0.0), 'odom')
        if topic == '/ismc/state' and t == 7 * exp.dt_ns:  # labels in another order
            lay = joint_state_layout(data)
            assert lay is not None
            off, m = lay.arrays['position']
            values = np.frombuffer(data, '<f8', count=m, offset=off)
            data = joint_state(t, list(reversed(lay.names)), values[::-1])
        out.append((topic, data))
    data = read_bag(write_bag(tmp_path / 'bag', exp, out))
    want = {c: v.copy() for c, v in cols.items()}
    want['effort'][[4, 9]] = np.nan
    assert_table_equal(data.columns, want)
    assert any(w.startswith('/effort: 2 of 400 steps have no message') and 'effort' in w
               for w in data.warnings), data.warnings
    assert any('/ismc/state: 1 message(s) with another layout' in w for w in data.warnings)
    assert any('/joint_states: 1 message(s) with another layout' in w for w in data.warnings)


def test_realtime_columns(tmp_path: Path) -> None:
    exp = load_experiment(PAPER, {'duration': 0.05, 'mode': 'realtime'}, name='rt')
    cols = simulate(exp).columns
    n = len(cols['t'])
    latency = np.full(n, 2.0e-4)
    latency[[5, 6, 9, 20]] = np.nan  # missed the deadline
    # 5, 6 and 9 arrive late (counted before the tick given), 20 never; the effort path is FIFO
    late_arrival_before = {5: 7, 6: 8, 9: 12}
    msgs: list[tuple[str, bytes]] = []
    late = missing = 0
    for k in range(n):
        late += sum(1 for s, tk in late_arrival_before.items() if tk == k)
        missing = int(np.isnan(latency[:k + 1]).sum()) - late
        msgs.append(status(exp, k, n, late=late, missing=missing, latency=float(latency[k])))
        msgs += step_messages(exp, cols, k)
    msgs.append(status(exp, n, n, done=True, late=late, missing=missing))
    data = read_bag(write_bag(tmp_path / 'bag', exp, msgs))
    assert list(data.columns) == [*table_columns(4), 'latency', 'late', 'missing']
    np.testing.assert_array_equal(data.columns['latency'], latency)
    assert np.flatnonzero(data.columns['late']).tolist() == [5, 6, 9]
    assert np.flatnonzero(data.columns['missing']).tolist() == [20]
    assert data.warnings == []


# -- salvage ---------------------------------------------------------------------------------
def top_level_records(path: Path) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every top-level record of an MCAP file."""
    raw = path.read_bytes()
    pos, out = 8, []
    while pos < len(raw) - 8:
        op, length = struct.unpack_from('<BQ', raw, pos)
        out.append((op, pos, pos + 9 + length))
        pos += 9 + length
    return out


def messages_in_chunks(path: Path, upto: int) -> int:
    """Messages in the chunks that end at or before byte ``upto`` (mcap's own parser)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    raw = path.read_bytes()
    n = 0
    for op, start, end in top_level_records(path):
        if op == 0x06 and end <= upto:
            chunk = Chunk.read(ReadDataStream(BytesIO(raw[start + 9:end])))
            n += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    return n


def truncated_copy(bag: Path, dest: Path, size: int) -> Path:
    shutil.copytree(bag, dest)
    (dest / 'metadata.yaml').unlink()
    with (dest / 'bag.mcap').open('r+b') as f:
        f.truncate(size)
    return dest


def _offset(bag: Path, where: str) -> int:
    recs = top_level_records(bag / 'bag.mcap')
    chunks = [(s, e) for op, s, e in recs if op == 0x06]
    data_end = next(s for op, s, _ in recs if op == 0x0F)
    s5, e5 = chunks[5]
    return {
        'mid-chunk': (s5 + e5) // 2,
        'after-chunk': e5,  # before its message indexes
        'after-index': chunks[6][0],
        'in-summary': data_end + 30,
        'closing-magic': (bag / 'bag.mcap').stat().st_size - 3,
    }[where]


@pytest.mark.parametrize('where', ['mid-chunk', 'after-chunk', 'after-index', 'in-summary',
                                   'closing-magic'])
def test_salvage_truncated_bag(tmp_path: Path, bag: Path, where: str) -> None:
    full = read_bag(bag)
    size = _offset(bag, where)
    cut = truncated_copy(bag, tmp_path / 'cut', size)
    data = read_bag(cut)
    assert data.salvaged
    expected = messages_in_chunks(bag / 'bag.mcap', size)
    assert data.n_messages == expected
    assert data.warnings[0].startswith(f'salvaged {expected} messages up to t = ')
    assert data.warnings[0].split('; ')[1].startswith('the bag was not closed')
    # the rosbag2 metadata record (with the name) is written at close, before the summary;
    # without it the name is the bag directory's
    closed_data = where in ('in-summary', 'closing-magic')
    assert data.experiment.name == ('paper' if closed_data else 'cut')
    rows = data.n_rows
    assert 0 < rows <= full.n_rows
    if closed_data:
        assert rows == full.n_rows
    else:  # every step in the complete chunks but the last few (cut with the chunk after)
        steps_in_chunks = (expected - 1) // 10  # 10 messages per step
        assert steps_in_chunks - 3 <= rows <= steps_in_chunks
    assert_table_equal(data.columns, {c: v[:rows] for c, v in full.columns.items()})


def test_salvage_through_the_cli(tmp_path: Path, bag: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    cut = truncated_copy(bag, tmp_path / 'killed', _offset(bag, 'mid-chunk'))
    assert cli.main(['analyze', str(cut)]) == 0
    err = capsys.readouterr().err
    assert 'warning: salvaged ' in err
    out = tmp_path / 'killed-analysis'
    assert (out / 'table.csv').is_file() and (out / 'report.md').is_file()
    assert 'salvaged' in (out / 'report.md').read_text()


# -- bad input -------------------------------------------------------------------------------
def _bag_with(path: Path, exp: Experiment, topics: Sequence[str], experiment_text: str = ''
              ) -> Path:
    """A small bag with one message on each of ``topics``."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    for topic in topics:
        if topic == '/experiment':
            conn = writer.add_connection(topic, 'std_msgs/msg/String', typestore=TS)
            text = experiment_text or dump_experiment(exp)
            writer.write(conn, 0, bytes(TS.serialize_cdr(STRING(data=text),
                                                         'std_msgs/msg/String')))
        else:
            conn = writer.add_connection(topic, 'sensor_msgs/msg/JointState', typestore=TS)
            writer.write(conn, 0, joint_state(0, JOINTS, (0.0, 0.0), (0.0, 0.0)))
    writer.close()
    return path


def _bad_input(tmp_path: Path, bag: Path, exp: Experiment, case: str) -> tuple[Path, str]:
    """The path of one kind of bad bag, and what its error message says."""
    if case == 'missing':
        return tmp_path / 'nope', 'does not exist'
    if case == 'empty dir':
        (tmp_path / 'empty').mkdir()
        return tmp_path / 'empty', 'empty directory'
    if case == 'not mcap':
        (tmp_path / 'notes.mcap').write_text('not a bag at all\n')
        return tmp_path / 'notes.mcap', 'not an MCAP file'
    if case == 'too short':
        (tmp_path / 'tiny.mcap').write_bytes(b'\x89MC')
        return tmp_path / 'tiny.mcap', 'not an MCAP file'
    if case == 'corrupt header':
        path = tmp_path / 'header'
        shutil.copytree(bag, path)
        raw = bytearray((path / 'bag.mcap').read_bytes())
        raw[8:40] = b'\xff' * 32
        (path / 'bag.mcap').write_bytes(bytes(raw))
        return path, 'corrupt MCAP header'
    if case == 'no experiment':
        return _bag_with(tmp_path / 'noexp', exp, ['/joint_states']), 'no /experiment'
    if case == 'no joint_states':
        return _bag_with(tmp_path / 'nojs', exp, ['/experiment']), 'no /joint_states'
    if case == 'cut in the first chunk':
        s, e = next((s, e) for op, s, e in top_level_records(bag / 'bag.mcap') if op == 0x06)
        return truncated_copy(bag, tmp_path / 'first', (s + e) // 2), 'no /experiment'
    if case == 'invalid experiment':
        text = dump_experiment(exp).replace('duration:', 'duratiom:')
        return (_bag_with(tmp_path / 'badexp', exp, ['/experiment', '/joint_states'], text),
                'not a valid experiment')
    raise AssertionError(case)


CASES = ['missing', 'empty dir', 'not mcap', 'too short', 'corrupt header', 'no experiment',
         'no joint_states', 'cut in the first chunk', 'invalid experiment']


@pytest.mark.parametrize('case', CASES)
def test_bad_bag_read_bag(tmp_path: Path, bag: Path,
                          paper: tuple[Experiment, dict[str, np.ndarray]], case: str) -> None:
    path, match = _bad_input(tmp_path, bag, paper[0], case)
    with pytest.raises(BagError, match=match) as info:
        read_bag(path)
    assert str(path) in str(info.value)
    assert '\n' not in str(info.value)


@pytest.mark.parametrize('case', CASES)
def test_bad_bag_cli(tmp_path: Path, bag: Path, paper: tuple[Experiment, dict[str, np.ndarray]],
                     capsys: pytest.CaptureFixture[str], case: str) -> None:
    path, _ = _bad_input(tmp_path, bag, paper[0], case)
    capsys.readouterr()
    assert cli.main(['analyze', str(path)]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: '), err
    assert str(path) in lines[0]
    assert 'Traceback' not in err


# -- the command -----------------------------------------------------------------------------
class _Args:
    def __init__(self, bag: Path, out: Path | None = None) -> None:
        self.bag = str(bag)
        self.out = None if out is None else str(out)


def test_analyze_default_out_and_suffix(tmp_path: Path, bag: Path,
                                        paper: tuple[Experiment, dict[str, np.ndarray]],
                                        capsys: pytest.CaptureFixture[str]) -> None:
    b = tmp_path / 'mybag'
    shutil.copytree(bag, b)
    assert analyze_bag(_Args(b)) == 0
    assert analyze_bag(_Args(b)) == 0
    err = capsys.readouterr().err
    first, second = tmp_path / 'mybag-analysis', tmp_path / 'mybag-analysis-2'
    assert f'wrote {first}' in err and f'wrote {second}' in err
    for d in (first, second):
        assert {p.name for p in d.iterdir()} >= {'config.yaml', 'table.csv', 'metrics.json',
                                                 'report.md', 'figures'}
    assert_table_equal(read_table(first / 'table.csv'), paper[1])
    assert load_experiment(first / 'config.yaml', name='paper') == paper[0]


def test_analyze_out_never_overwritten(tmp_path: Path, bag: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'taken'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert cli.main(['analyze', str(bag), '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('error: ') and 'not empty' in err
    assert [p.name for p in out.iterdir()] == ['keep.txt']


# -- the real graph --------------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.slow
def test_graph_bag_equals_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Lockstep: the run table of the real graph's bag is simulate's, bit for bit, the attack
    detector node's columns included."""
    from cartpend_ros.graph import run_experiment_graph

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    exp = load_experiment(PAPER, {'duration': 3.0}, name='paper')
    rundir = tmp_path / 'run'
    rundir.mkdir()
    res = run_experiment_graph(exp, rundir, quiet=True)
    assert res.exit_code == 0, res.message
    data = read_bag(res.bag)
    assert data.warnings == []
    assert not data.salvaged
    # the experiment that ran: the given one, recorded where the recorder was told to record
    assert data.experiment == dataclasses.replace(
        exp, recorder=dataclasses.replace(exp.recorder, output=str(res.bag)))
    want = simulate(data.experiment).columns
    assert list(data.columns) == list(want)
    # the attack_detector node ran: its columns are in the bag, and equal the core's below
    assert data.experiment.attack_detector.enabled
    assert all(np.isfinite(data.columns[c]).all() for c in DETECTOR_COLUMNS)
    differ = {c: float(np.max(np.abs(data.columns[c] - want[c]))) for c in want
              if not np.array_equal(data.columns[c], want[c])}
    assert not differ, f'graph table != simulate (column: max abs difference): {differ}'
    capsys.readouterr()
    assert cli.main(['analyze', str(res.bag)]) == 0
    assert_table_equal(read_table(tmp_path / 'run' / 'bag-analysis' / 'table.csv'), want)
