"""rosbag2 bags of the project's topics, written and read with ``rosbags``.

A bag written here is an ordinary rosbag2 bag (design.md section 4): a folder
with ``metadata.yaml`` and its storage files (mcap or sqlite3), CDR-serialised
messages, the message definitions and RIHS01 type hashes of ROS 2 Jazzy, and an
offered QoS profile for every topic, so ``ros2 bag info`` and ``ros2 bag play``
take it like one made by ``ros2 bag record``. The reader takes any such bag,
including ones made by ``ros2 bag record``.

Where things are (everything below is importable from ``pneumrac_ros.bags``):

- :mod:`.reader`: :func:`read_bag` (contract topics as arrays; one loop of a bag of
  namespaced loops), :func:`loop_namespaces`, :func:`read_messages` (any topic),
  :func:`parameter_events`, :func:`field`, :func:`first_row_per_t`;
- :mod:`.writer`: :class:`BagWriter` (one bag, message by message), :func:`write_arrays`;
- :mod:`.split`: :class:`SplitBag`, a bag of several storage files written crash-safely
  (what ``bag_recorder`` records to);
- :mod:`.metadata`: ``metadata.yaml``: read, write, and :func:`merge_metadata` of the
  storage files' own;
- :mod:`.format`: storages, versions, message types, the Jazzy typestore, QoS profiles;
- :mod:`.cdr`: the CDR bytes of a contract message, without the typestore;
- :mod:`.errors`: :class:`BagError`, raised by all of them with a one-line message.

``pneumrac bag repair`` (:mod:`pneumrac_ros.analysis.repair`) rebuilds a bag whose
writer was killed. No rclpy import here: bags are written and read offline.
"""

from ..cdr import float64_multi_array_prefix
from .errors import BagError, one_line
from .format import (DEFAULT_QOS, FLOAT64_MULTI_ARRAY, PARAMETER_EVENT, PARAMETER_EVENTS_QOS,
                     STORAGES, SUFFIXES, VERSIONS, qos_profile, typestore)
from .metadata import merge_metadata, read_metadata, write_metadata
from .reader import (READ_ERRORS, BagData, field, first_row_per_t, loop_namespaces,
                     parameter_events, read_bag, read_messages)
from .split import SplitBag
from .writer import BagWriter, write_arrays

__all__ = ['BagData', 'BagError', 'BagWriter', 'DEFAULT_QOS', 'FLOAT64_MULTI_ARRAY',
           'PARAMETER_EVENTS_QOS', 'PARAMETER_EVENT', 'READ_ERRORS', 'STORAGES', 'SUFFIXES',
           'SplitBag', 'VERSIONS', 'field', 'first_row_per_t', 'float64_multi_array_prefix',
           'loop_namespaces', 'merge_metadata', 'one_line', 'parameter_events', 'qos_profile',
           'read_bag', 'read_messages',
           'read_metadata', 'typestore', 'write_arrays', 'write_metadata']
