""":func:`read_bag`: a recorder bag into its experiment and its run table."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.analysis.bag.assemble import run_table
from cartpend_ros.analysis.bag.locate import BagFiles, custom_data, locate_bag
from cartpend_ros.analysis.bag.scan import Scan, scan_file
from cartpend_ros.analysis.bag.sources import EXPERIMENT_TOPIC, EXPERIMENT_TYPE, STATE_TOPIC
from cartpend_ros.core.errors import BagError, ConfigError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

F64 = NDArray[np.float64]


@dataclass
class BagData:
    """What :func:`read_bag` found in a bag.

    Attributes
    ----------
    experiment : the resolved experiment of the run, from the bag's ``/experiment`` message.
    columns : run-table column -> float64 array (rows,), in the order of
        ``core.columns.table_columns(n)``, then ``latency``, ``late``, ``missing`` for realtime.
    warnings : one line each: missing steps, salvage, inconsistencies.
    n_messages : messages read, on every topic.
    salvaged : the bag was not closed (truncated MCAP); read up to its last complete chunk.
    missing_steps : topic -> rows of the table without a message of that topic (NaN cells).
    path : the bag: its directory (also when one of its ``.mcap`` files was given), or a
        ``.mcap`` file that is not part of a rosbag2 directory.
    """

    experiment: Experiment
    columns: dict[str, F64] = field(repr=False)
    warnings: list[str] = field(default_factory=list)
    n_messages: int = 0
    salvaged: bool = False
    path: Path = field(default_factory=Path)
    missing_steps: dict[str, int] = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        """Number of table rows (control steps)."""
        return len(self.columns['t']) if 't' in self.columns else 0


def read_bag(path: str | Path) -> BagData:
    """Read a bag the recorder wrote into the run table.

    Parameters
    ----------
    path : the bag directory (rosbag2, MCAP storage), or one of its ``.mcap`` files. A bag
        without ``metadata.yaml`` or MCAP summary (the recorder was killed) is salvaged up to
        its last complete chunk.

    Returns
    -------
    BagData
        The experiment, the table (rows k = 0 ... rows-1 with t_k = k dt_ns / 1e9), warnings.

    Raises
    ------
    BagError
        The path is missing or empty, the file is not MCAP or its header is corrupt, the bag has
        no ``/experiment`` message (or one that is not a valid experiment), or no
        ``/joint_states`` message. One line, naming the path.
    """
    from rosbags.typesys import Stores, get_typestore

    loc = locate_bag(path)
    warnings = list(loc.warnings)
    scan = Scan(get_typestore(Stores.ROS2_JAZZY))
    for f in loc.files:
        scan_file(scan, f)
    where = loc.path
    salvaged = bool(scan.truncated)
    if scan.experiment_raw is None:
        why = (f'the bag was not closed and {scan.truncated}' if salvaged else
               'not a bag written by the cartpend recorder')
        msg = f'bag {where}: no {EXPERIMENT_TOPIC} message; {why}'
        raise BagError(msg)
    exp = _experiment(scan, loc)
    custom = {**scan.custom_data, **custom_data({'custom_data': loc.metadata.get('custom_data')})}
    if outside := custom.get('cartpend_ros.external', ''):
        warnings.append(f'the seat(s) {outside} were held by outside node(s): the experiment '
                        'gives their sections as the recorder read them from the parameters '
                        'files, not what those nodes ran')
    if missing := custom.get('cartpend_ros.missing_steps', ''):
        warnings.append(f'the recorder found steps missing in the middle of the bag: {missing}')
    for topic, why in scan.bad_topics.items():
        warnings.append(f'{topic}: ignored, {why}')
    if STATE_TOPIC not in scan.decoders or not scan.counts.get(STATE_TOPIC):
        bad = scan.bad_topics.get(STATE_TOPIC)
        msg = (f'bag {where}: {STATE_TOPIC} unreadable: {bad}' if bad else
               f'bag {where}: no {STATE_TOPIC} message; nothing to tabulate')
        raise BagError(msg)
    if salvaged:
        warnings.insert(0, f'salvaged {scan.n_messages} messages up to t = '
                           f'{scan.last_time_ns / 1e9:.9g} s; the bag was not closed '
                           f'({scan.truncated})')
    listed = loc.metadata.get('message_count')
    if isinstance(listed, int) and not salvaged and listed != scan.n_messages:
        warnings.append(f'metadata.yaml counts {listed} messages, the MCAP holds '
                        f'{scan.n_messages}')
    holes: dict[str, int] = {}
    columns = run_table(exp, scan, salvaged, warnings, holes)
    if not len(columns['t']):
        msg = (f'bag {where}: no {STATE_TOPIC} message stamped on a step of the run (t = k dt '
               f'for k = 0 ... {exp.n_steps() - 1}, dt = {exp.dt_ns} ns); nothing to tabulate')
        raise BagError(msg)
    return BagData(exp, columns, warnings, scan.n_messages, salvaged, loc.root, holes)


def _experiment(scan: Scan, loc: BagFiles) -> Experiment:
    """The experiment of the bag's ``/experiment`` message, named after the bag's custom data
    (``cartpend_ros.experiment``: metadata.yaml first, else the MCAP's rosbag2 record), else
    after the bag."""
    from rosbags.serde import SerdeError

    from cartpend_ros.experiment import experiment_from_text

    custom = {**scan.custom_data,
              **custom_data({'custom_data': loc.metadata.get('custom_data')})}
    name = custom.get('cartpend_ros.experiment') or loc.stem
    try:
        text = scan.typestore.deserialize_cdr(scan.experiment_raw, EXPERIMENT_TYPE).data
    except SerdeError as exc:
        msg = f'bag {loc.path}: its {EXPERIMENT_TOPIC} message cannot be decoded ({exc})'
        raise BagError(msg) from None
    try:
        return experiment_from_text(text, name=name)
    except ConfigError as exc:
        msg = f'bag {loc.path}: its {EXPERIMENT_TOPIC} message is not a valid experiment: {exc}'
        raise BagError(' '.join(msg.split())) from None
