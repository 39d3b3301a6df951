"""Bags as bombs (issue 18, items 8 and 12): each refused with exit 2, one line, nothing written.

Every bag here is a few kilobytes that used to cost gigabytes, minutes, a traceback, a read
outside the bag or a stray ``<bag>-analysis/``; ``cartpend analyze`` runs in a bounded
subprocess (:mod:`test_bad_input_probe`).
"""

from __future__ import annotations

import shutil
import struct
from collections.abc import Sequence
from pathlib import Path

import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from test_bad_input_probe import refused_cleanly
from test_bag import JOINTS, STRING, TS, joint_state, top_level_records

from cartpend_ros.core.params import Experiment
from cartpend_ros.experiment import dump_experiment, load_experiment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
DEEP = '[' * 1000 + '1.0' + ']' * 1000


@pytest.fixture(scope='module')
def exp() -> Experiment:
    return load_experiment(PAPER, {'duration': 0.01}, name='mini')


def small_bag(path: Path, experiment_text: str, stamps_ns: Sequence[int] = (0, 1_000_000), *,
              compress: bool = False) -> Path:
    """A bag with one ``/experiment`` and a ``/joint_states`` per stamp (log times 0, 1, ...)."""
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    conn = writer.add_connection('/experiment', 'std_msgs/msg/String', typestore=TS)
    writer.write(conn, 0, bytes(TS.serialize_cdr(STRING(data=experiment_text),
                                                 'std_msgs/msg/String')))
    js = writer.add_connection('/joint_states', 'sensor_msgs/msg/JointState', typestore=TS)
    for i, t in enumerate(stamps_ns):
        writer.write(js, i + 1, joint_state(t, JOINTS, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)))
    writer.close()
    return path


def _laughs(levels: int = 9) -> tuple[str, str]:
    """Anchors of a billion-laughs document (9 levels: 9^9 strings) and the top alias."""
    lines = ['  l0: &l0 [' + ', '.join(['lol'] * 9) + ']']
    for i in range(1, levels):
        lines.append(f'  l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']')
    return '\n'.join(lines) + '\n', f'*l{levels - 1}'


def _edit_metadata(bag: Path, old: str, new: str) -> None:
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert old in text
    meta.write_text(text.replace(old, new, 1))


def test_billion_laughs_in_custom_data(tmp_path: Path, exp: Experiment) -> None:
    bag = small_bag(tmp_path / 'bag', dump_experiment(exp))
    anchors, top = _laughs()
    _edit_metadata(bag, '  custom_data: null\n',
                   anchors + f'  custom_data: {{cartpend_ros.experiment: {top}}}\n')
    assert len((bag / 'metadata.yaml').read_bytes()) < 4096
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag/metadata.yaml', 'alias'))


def test_billion_laughs_in_relative_file_paths(tmp_path: Path, exp: Experiment) -> None:
    bag = small_bag(tmp_path / 'bag', dump_experiment(exp))
    anchors, top = _laughs()
    _edit_metadata(bag, '  relative_file_paths:\n  - bag.mcap\n',
                   anchors + f'  relative_file_paths: {top}\n')
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag/metadata.yaml', 'alias'))


def test_metadata_over_the_limit(tmp_path: Path, exp: Experiment) -> None:
    bag = small_bag(tmp_path / 'bag', dump_experiment(exp))
    _edit_metadata(bag, '  custom_data: null\n', '  custom_data: null\n  padding: "'
                   + 'x' * (2 << 20) + '"\n')
    refused_cleanly(['analyze', 'bag'], tmp_path,
                    ('bag/metadata.yaml', 'CARTPEND_MAX_METADATA_BYTES'))


def test_mcap_metadata_record_bomb(tmp_path: Path) -> None:
    from mcap.writer import Writer as McapWriter

    anchors, top = _laughs()
    with (tmp_path / 'lone.mcap').open('wb') as f:
        w = McapWriter(f)
        w.start(profile='ros2', library='test')
        w.add_metadata('rosbag2', {'serialized_metadata': 'rosbag2_bagfile_information:\n'
                                   + anchors + f'  custom_data: {top}\n'})
        w.finish()
    refused_cleanly(['analyze', 'lone.mcap'], tmp_path, ('lone.mcap', 'alias'))


def test_metadata_path_outside_the_bag(tmp_path: Path, exp: Experiment) -> None:
    small_bag(tmp_path / 'other', dump_experiment(exp))
    (tmp_path / 'bags').mkdir()
    bag = small_bag(tmp_path / 'bags' / 'bag', dump_experiment(exp))
    for mcap in bag.glob('*.mcap'):
        mcap.unlink()
    other = next((tmp_path / 'other').glob('*.mcap')).name
    _edit_metadata(bag, '  - bag.mcap\n', f'  - ../../other/{other}\n')
    refused_cleanly(['analyze', 'bags/bag'], tmp_path, ('bags/bag', 'outside the bag'))


def test_metadata_absolute_path(tmp_path: Path, exp: Experiment) -> None:
    other = small_bag(tmp_path / 'other', dump_experiment(exp))
    bag = small_bag(tmp_path / 'bag', dump_experiment(exp))
    target = next(other.glob('*.mcap')).resolve()
    _edit_metadata(bag, '  - bag.mcap\n', f'  - {target}\n')
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'outside the bag'))


def test_experiment_of_a_175_tib_table(tmp_path: Path) -> None:
    small_bag(tmp_path / 'bag', '/**:\n  ros__parameters:\n    dt: 1.0e-9\n'
                                '    duration: 1000.0\n')
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'CARTPEND_MAX_TABLE_BYTES'))


def test_experiment_nested_1000_deep(tmp_path: Path) -> None:
    small_bag(tmp_path / 'bag', f'/**:\n  ros__parameters:\n    e0: {DEEP}\n')
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'CARTPEND_MAX_YAML_DEPTH'))


def test_zstd_chunk_claiming_1_tib(tmp_path: Path, exp: Experiment) -> None:
    bag = small_bag(tmp_path / 'bag', dump_experiment(exp), compress=True)
    mcap = next(bag.glob('*.mcap'))
    chunks = [s for op, s, _ in top_level_records(mcap) if op == 0x06]
    assert chunks
    raw = bytearray(mcap.read_bytes())
    for start in chunks:  # after opcode, length, message start and end times
        struct.pack_into('<Q', raw, start + 9 + 16, 2**40)
    mcap.write_bytes(bytes(raw))
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'CARTPEND_MAX_CHUNK_BYTES', '1 TiB'))


def test_record_over_the_chunk_limit(tmp_path: Path, exp: Experiment) -> None:
    small_bag(tmp_path / 'bag', dump_experiment(exp))
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'CARTPEND_MAX_CHUNK_BYTES'),
                    env={'CARTPEND_MAX_CHUNK_BYTES': '1000'})


def test_negative_stamps_leave_no_analysis_directory(tmp_path: Path, exp: Experiment) -> None:
    small_bag(tmp_path / 'bag', dump_experiment(exp), stamps_ns=(-3_000_000, -2_000_000))
    refused_cleanly(['analyze', 'bag'], tmp_path, ('bag', 'nothing to tabulate'))
    assert not (tmp_path / 'bag-analysis').exists()


def test_a_good_small_bag_is_analysed(tmp_path: Path, exp: Experiment) -> None:
    """The same bags without the bomb are read (the refusals are not of every bag)."""
    from cartpend_ros.analysis.bag import read_bag

    bag = small_bag(tmp_path / 'bag', dump_experiment(exp), compress=True)
    data = read_bag(bag)
    assert data.n_rows == 2
    shutil.rmtree(bag)
