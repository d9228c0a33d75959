"""Writing bags: :class:`BagWriter` (one new bag, message by message) and :func:`write_arrays`.

Contract topics, also in a namespace (``/axis1/pneumrac/state``), are written
from their values (the CDR bytes built by :mod:`.cdr`), other message types
through the Jazzy typestore, already serialised bytes as they are. Each call writes one bag folder with one storage
file; :class:`pneumrac_ros.bags.split.SplitBag` builds a bag of several files
from these. No rclpy import at module level.
"""

import struct
import threading
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer, WriterError
from rosbags.serde import SerdeError

from .. import contract
from . import mcap_bulk
from ..cdr import float64_multi_array_prefix
from .errors import BagError, one_line
from .format import (DEFAULT_QOS, DEFINITIONS, FLOAT64_MULTI_ARRAY, PARAMETER_EVENTS_QOS, STORAGES,
                     VERSIONS, typestore)


def _package_version():
    from .. import __version__
    return __version__


def _check_stamp(stamp_ns, where):
    try:
        stamp = int(stamp_ns)
    except (TypeError, ValueError, OverflowError):
        raise BagError(f'{where}: time stamp {stamp_ns!r} is not an integer '
                       'number of nanoseconds') from None
    if stamp != stamp_ns or not 0 <= stamp < 2**63:
        raise BagError(f'{where}: time stamp {stamp_ns!r} must be an integer number of '
                       'nanoseconds in [0, 2^63)')
    return stamp


def _contract_topic(topic):
    """The contract topic that ``topic`` is, in whatever namespace, or None."""
    found = contract.split_namespace(topic) if isinstance(topic, str) else None
    return found and found[1]


def _msgtype_of(msg):
    """The ROS type name ('pkg/msg/Name') of a rosbags or rclpy message object, or None."""
    name = getattr(msg, '__msgtype__', None)
    if isinstance(name, str):
        return name
    cls = type(msg)
    if hasattr(cls, 'get_fields_and_field_types'):   # rclpy-generated message class
        package = cls.__module__.split('.')[0]
        return f'{package}/msg/{cls.__name__}'
    return None


class BagWriter:
    """Writes one new rosbag2 bag of the project's topics (use as a context manager).

    ``BagWriter(path, storage='mcap', version=9)``: ``storage`` is 'mcap' or
    'sqlite3', ``version`` the rosbag2 metadata version (9 is what Jazzy writes,
    8 is readable by older distributions). An existing ``path`` is refused, never
    overwritten. Contract topics get their connection on first ``write``; other
    topics need ``add_connection(topic, msgtype)`` first. ``write`` may be called
    from several threads (a lock serialises the storage).

    Leaving the ``with`` block normally closes the bag (index, metadata.yaml);
    leaving it through an exception aborts it, and the folder is left incomplete.
    """

    def __init__(self, path, storage='mcap', version=9):
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f'{self.path}: storage {storage!r} is not one of '
                           f'{", ".join(STORAGES)}')
        if version not in VERSIONS:
            raise BagError(f'{self.path}: rosbag2 version {version!r} is not one of '
                           f'{", ".join(map(str, VERSIONS))}')
        if self.path.exists():
            raise BagError(f'{self.path}: already exists; a bag is never overwritten, '
                           'choose a new path')
        self.storage = storage
        self.version = version
        self._writer = None
        self._connections = {}      # topic -> rosbags Connection
        self._float = {}            # contract topic -> (connection, prefix, field count)
        self._lock = threading.Lock()

    # -- life cycle --------------------------------------------------------------
    def open(self):
        """Create the bag folder and storage file (``__enter__`` calls this)."""
        if self._writer is not None:
            raise BagError(f'{self.path}: bag is already open')
        writer = Writer(self.path, version=self.version, storage_plugin=STORAGES[self.storage])
        # custom_data names the writer (and keeps the field a mapping, never null).
        writer.set_custom_data('pneumrac_ros.version', _package_version())
        writer.set_custom_data('pneumrac_ros.contract', 'design.md section 4')
        try:
            writer.open()
        except (WriterError, OSError) as err:
            raise BagError(f'{self.path}: cannot create bag: {one_line(err)}') from None
        self._writer = writer
        return self

    def close(self):
        """Write the index and metadata.yaml; the bag is complete afterwards."""
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is None:
                return
            try:
                writer.close()
            except (WriterError, OSError) as err:
                raise BagError(f'{self.path}: cannot close bag: {one_line(err)}') from None

    def abort(self):
        """Close the storage without index or metadata (after an error)."""
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is not None:
                writer.abort()

    def __enter__(self):
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    @property
    def message_counts(self):
        """Messages written so far, by topic."""
        if self._writer is None:
            return {}
        return {c.topic: self._writer.counts[c.id] for c in self._connections.values()}

    # -- connections ---------------------------------------------------------------
    def _require_open(self):
        if self._writer is None:
            raise BagError(f'{self.path}: bag is not open (use it in a with block, or open())')

    def add_connection(self, topic, msgtype=FLOAT64_MULTI_ARRAY, qos=None):
        """Register ``topic`` with message type ``msgtype`` ('pkg/msg/Name') and offered ``qos``.

        ``qos`` is a rosbags ``Qos`` (see :func:`qos_profile`); the default is
        :data:`DEFAULT_QOS` (:data:`PARAMETER_EVENTS_QOS` for /parameter_events).
        Contract topics must keep their Float64MultiArray type. Returns nothing;
        registering a topic twice is refused.
        """
        self._require_open()
        if not isinstance(topic, str) or not topic.startswith('/'):
            raise BagError(f'{self.path}: topic {topic!r} must be an absolute name '
                           "starting with '/'")
        base = _contract_topic(topic)
        if base and msgtype != FLOAT64_MULTI_ARRAY:
            raise BagError(f'{self.path}: topic {topic} is a contract topic of type '
                           f'{FLOAT64_MULTI_ARRAY}, not {msgtype}')
        if topic in self._connections:
            raise BagError(f'{self.path}: topic {topic} already has a connection')
        if msgtype in DEFINITIONS:
            msgdef, rihs01 = DEFINITIONS[msgtype]
            definition = {'msgdef': msgdef, 'rihs01': rihs01}
        else:
            store = typestore()
            if msgtype not in store.types:
                raise BagError(f'{self.path}: message type {msgtype!r} of topic {topic} is not '
                               'a ROS 2 Jazzy type known to the rosbags typestore')
            definition = {'typestore': store}
        if qos is None:
            qos = PARAMETER_EVENTS_QOS if topic == '/parameter_events' else DEFAULT_QOS
        with self._lock:
            conn = self._writer.add_connection(topic, msgtype, offered_qos_profiles=[qos],
                                               **definition)
            self._connections[topic] = conn
            if base:
                n = len(contract.FIELDS[base])
                self._float[topic] = (conn, float64_multi_array_prefix(contract.label(base), n),
                                      struct.Struct(f'<{n}d'), base)

    # -- writing ---------------------------------------------------------------------
    def write(self, topic, values, stamp_ns):
        """Write one contract message: ``values`` (the topic's fields in order) at ``stamp_ns``.

        ``values`` is any sequence of len(contract.FIELDS[topic]) numbers; element
        0 is the sample time t in seconds. ``topic`` may be in a namespace
        (``/axis1/pneumrac/state``: the fields of ``/pneumrac/state``). ``stamp_ns`` is the bag's log time in
        integer nanoseconds (the receive time; in lockstep runs t * 1e9).
        """
        entry = self._float.get(topic)
        if entry is None:
            if not _contract_topic(topic):
                raise BagError(f'{self.path}: topic {topic!r} is not a contract topic '
                               f'({", ".join(contract.TOPICS)}); use add_connection and '
                               'write_raw for other topics')
            self.add_connection(topic)
            entry = self._float[topic]
        conn, prefix, packer, base = entry
        try:
            payload = packer.pack(*values)
        except (struct.error, TypeError) as err:
            n = len(contract.FIELDS[base])
            raise BagError(f'{self.path}: topic {topic}: expected {n} float values '
                           f'({contract.label(base)}), got {values!r} ({one_line(err)})'
                           ) from None
        self._write(conn, stamp_ns, prefix + payload)

    def write_raw(self, topic, msg, stamp_ns):
        """Write a message object of the type registered with ``add_connection(topic, msgtype)``.

        ``msg`` is a rosbags message (``typestore().types[msgtype](...)``) or an
        rclpy message (serialised with rclpy, imported only then).
        """
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f'{self.path}: topic {topic!r} has no connection; call '
                           'add_connection(topic, msgtype) first')
        got = _msgtype_of(msg)
        if got != conn.msgtype:
            raise BagError(f'{self.path}: topic {topic} carries {conn.msgtype}, '
                           f'got a message of type {got or type(msg).__name__}')
        if hasattr(msg, '__msgtype__'):
            try:
                data = typestore().serialize_cdr(msg, conn.msgtype)
            except (SerdeError, TypeError, ValueError, AttributeError, KeyError,
                    struct.error) as err:
                raise BagError(f'{self.path}: topic {topic}: cannot serialise message: '
                               f'{one_line(err)}') from None
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)
        self._write(conn, stamp_ns, bytes(data))

    def write_serialized(self, topic, data, stamp_ns):
        """Write already CDR-serialised bytes (for example from a ``raw=True`` subscription)."""
        conn = self._connections.get(topic)
        if conn is None:
            if not _contract_topic(topic):
                raise BagError(f'{self.path}: topic {topic!r} has no connection; call '
                               'add_connection(topic, msgtype) first')
            self.add_connection(topic)
            conn = self._connections[topic]
        self._write(conn, stamp_ns, bytes(data))

    def _write(self, conn, stamp_ns, data):
        stamp = _check_stamp(stamp_ns, f'{self.path}: {conn.topic}')
        with self._lock:
            if self._writer is None:
                raise BagError(f'{self.path}: bag is not open (use it in a with block, or open())')
            self._writer.write(conn, stamp, data)


def write_arrays(path, arrays, storage='mcap', version=9, qos=None):
    """Write ``{topic: ndarray (n, nfields)}`` of contract topics (also in namespaces, as
    ``/axis1/pneumrac/state``) as a new bag at ``path``.

    Log times come from column 0 (t in seconds, rounded to nanoseconds); messages
    go in global log-time order (stable, so equal stamps keep topic order).
    ``qos`` optionally maps topic -> rosbags Qos. Returns the bag's Path.
    """
    path = Path(path)
    prepared = []
    for topic, arr in arrays.items():
        base = _contract_topic(topic)
        if not base:
            raise BagError(f'{path}: topic {topic!r} is not a contract topic '
                           f'({", ".join(contract.TOPICS)})')
        a = np.asarray(arr, dtype=float)
        n = len(contract.FIELDS[base])
        if a.ndim != 2 or a.shape[1] != n:
            raise BagError(f'{path}: topic {topic}: array of shape {a.shape}, expected '
                           f'(rows, {n}) for fields {contract.label(base)}')
        t = a[:, 0]
        if not np.all(np.isfinite(t)) or (t.size and t.min() < 0):
            raise BagError(f'{path}: topic {topic}: column 0 (t) must be finite and >= 0 s')
        prepared.append((topic, a, np.round(t * 1e9).astype(np.int64)))

    with BagWriter(path, storage=storage, version=version) as writer:
        # One (rows, width) block of serialised messages per topic: constant prefix + values.
        blocks = []
        for topic, a, stamps in prepared:
            writer.add_connection(topic, qos=(qos or {}).get(topic))
            conn, prefix, _, _ = writer._float[topic]
            rows = np.empty((a.shape[0], len(prefix) + 8 * a.shape[1]), dtype=np.uint8)
            rows[:, :len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
            rows[:, len(prefix):] = np.ascontiguousarray(a, dtype='<f8').view(np.uint8)
            blocks.append((conn, rows, stamps))
        raw = writer._writer
        # all at once where the storage allows (mcap: the same bytes, ~20x faster) ...
        if not blocks or mcap_bulk.write_topics(raw, blocks):
            return path
        # ... else message by message, in global log-time order (stable: topic order)
        which = np.concatenate([np.full(len(b[2]), k) for k, b in enumerate(blocks)])
        index = np.concatenate([np.arange(len(b[2])) for b in blocks])
        stamps = np.concatenate([b[2] for b in blocks])
        order = np.argsort(stamps, kind='stable')
        for k, i, s in zip(which[order].tolist(), index[order].tolist(), stamps[order].tolist()):
            conn, rows, _ = blocks[k]
            raw.write(conn, s, rows[i].tobytes())
    return path
