"""A recorder bag (rosbag2, MCAP storage) read back into the run table (interfaces.md).

:func:`read_bag` returns a :class:`BagData`: the experiment from the bag's own ``/experiment``
message and the run table, one row per control step k, aligned by header stamp
(t_k = k dt_ns, integer nanoseconds). :func:`analyze_bag` is ``cartpend analyze BAG``.
docs/bag_reading.md is the user's page (columns, salvage, errors, speed).

==========  ===================================================================================
sources     which topic, field and label each column comes from (the only topic names here)
locate      the bag's MCAP files, ``metadata.yaml``, name and custom data
cdr         the CDR layout of a JointState, and decoding a topic's messages in bulk
scan        one pass over the MCAP files: chunks, records, salvage of a bag not closed
assemble    the run table from the decoded topics; the realtime columns
read        :func:`read_bag`, :class:`BagData`
command     :func:`analyze_bag` and its default output directory
==========  ===================================================================================

Importing this package loads numpy and no other library; mcap, rosbags and yaml are imported on
first use.
"""

from cartpend_ros.analysis.bag.cdr import JointStateLayout, joint_state_layout
from cartpend_ros.analysis.bag.command import analyze_bag, default_out
from cartpend_ros.analysis.bag.locate import BagFiles, locate_bag
from cartpend_ros.analysis.bag.read import BagData, read_bag

__all__ = [
    'BagData',
    'BagFiles',
    'JointStateLayout',
    'analyze_bag',
    'default_out',
    'joint_state_layout',
    'locate_bag',
    'read_bag',
]
