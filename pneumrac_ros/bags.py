"""rosbag2 bags of the project's topics, written and read with ``rosbags``.

A bag written here is an ordinary rosbag2 bag (design.md section 4): a folder
with ``metadata.yaml`` and one storage file (mcap or sqlite3), CDR-serialised
messages, the message definitions and RIHS01 type hashes of ROS 2 Jazzy (from
the rosbags Jazzy typestore, which match the ones Jazzy's rosidl generates), and
an offered QoS profile for every topic, so ``ros2 bag info`` and ``ros2 bag
play`` take it like one made by ``ros2 bag record``. The reader takes any such
bag, including ones made by ``ros2 bag record``.

Every topic of the contract is a ``std_msgs/msg/Float64MultiArray`` whose
``layout.dim[0].label`` is the comma-separated field list of
:data:`pneumrac_ros.contract.FIELDS`. Their CDR bytes are built here directly
(a constant prefix per topic followed by the little-endian float64 values):
that is about twice as fast as building a message object and calling
``Typestore.serialize_cdr``, and ``test/test_bags.py`` proves the bytes equal
the ones rosbags produces. Other message types (``/parameter_events``, ...)
go through the typestore.

No rclpy import at module level: bags can be written and read offline.
"""

import contextlib
import struct
import threading
from dataclasses import dataclass, field as dataclass_field
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from . import contract
from .core.errors import PneumracError

FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
VERSIONS = (8, 9)

# Infinite duration as rmw reports it on Jazzy (RMW_DURATION_INFINITE), what a
# recording of a default publisher stores for deadline, lifespan and lease.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def qos_profile(depth=10, reliable=True, transient_local=False):
    """An offered QoS profile for the bag's metadata (keep-last ``depth``).

    The default (reliable, volatile, depth 10) is what a default rclpy publisher
    offers; ``ros2 bag play`` re-offers the recorded profile.
    """
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=int(depth),
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


DEFAULT_QOS = qos_profile()
# rclpy's qos_profile_parameter_events: reliable, volatile, keep-last 1000.
PARAMETER_EVENTS_QOS = qos_profile(depth=1000)

_TYPESTORE = None


def typestore():
    """The (shared, lazily built) rosbags typestore of ROS 2 Jazzy."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _package_version():
    from . import __version__
    return __version__


class BagError(PneumracError):
    """A bag that cannot be written or read; the message names the path and the problem."""


def _one_line(err):
    """``err`` as a single line of text, for error messages."""
    text = ' '.join(str(err).split())
    return text or type(err).__name__


def _align(offset, alignment):
    return offset + (-offset) % alignment


def float64_multi_array_prefix(label, size):
    """CDR bytes (little endian) of a Float64MultiArray with one layout dimension, up to the data.

    The message is ``layout.dim = [{label, size, stride=size}]``, ``data_offset = 0``
    and ``size`` float64 values: append ``values.astype('<f8').tobytes()`` to get
    the whole serialised message. Alignment is counted from the end of the
    4-byte encapsulation header (plain CDR, as ROS 2 uses it).
    """
    encoded = label.encode('utf-8') + b'\x00'
    body = bytearray(struct.pack('<II', 1, len(encoded)))   # dim count, string length
    body += encoded
    body += b'\x00' * (_align(len(body), 4) - len(body))
    body += struct.pack('<IIII', size, size, 0, size)       # size, stride, data_offset, data len
    if size:                                                # float64s align to 8 (if any)
        body += b'\x00' * (_align(len(body), 8) - len(body))
    return b'\x00\x01\x00\x00' + bytes(body)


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
            raise BagError(f'{self.path}: cannot create bag: {_one_line(err)}') from None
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
                raise BagError(f'{self.path}: cannot close bag: {_one_line(err)}') from None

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
        if topic in contract.FIELDS and msgtype != FLOAT64_MULTI_ARRAY:
            raise BagError(f'{self.path}: topic {topic} is a contract topic of type '
                           f'{FLOAT64_MULTI_ARRAY}, not {msgtype}')
        if topic in self._connections:
            raise BagError(f'{self.path}: topic {topic} already has a connection')
        store = typestore()
        if msgtype not in store.types:
            raise BagError(f'{self.path}: message type {msgtype!r} of topic {topic} is not '
                           'a ROS 2 Jazzy type known to the rosbags typestore')
        if qos is None:
            qos = PARAMETER_EVENTS_QOS if topic == '/parameter_events' else DEFAULT_QOS
        with self._lock:
            conn = self._writer.add_connection(topic, msgtype, typestore=store,
                                               offered_qos_profiles=[qos])
            self._connections[topic] = conn
            if topic in contract.FIELDS:
                n = len(contract.FIELDS[topic])
                self._float[topic] = (conn, float64_multi_array_prefix(contract.label(topic), n),
                                      struct.Struct(f'<{n}d'))

    # -- writing ---------------------------------------------------------------------
    def write(self, topic, values, stamp_ns):
        """Write one contract message: ``values`` (the topic's fields in order) at ``stamp_ns``.

        ``values`` is any sequence of len(contract.FIELDS[topic]) numbers; element
        0 is the sample time t in seconds. ``stamp_ns`` is the bag's log time in
        integer nanoseconds (the receive time; in lockstep runs t * 1e9).
        """
        entry = self._float.get(topic)
        if entry is None:
            if topic not in contract.FIELDS:
                raise BagError(f'{self.path}: topic {topic!r} is not a contract topic '
                               f'({", ".join(contract.TOPICS)}); use add_connection and '
                               'write_raw for other topics')
            self.add_connection(topic)
            entry = self._float[topic]
        conn, prefix, packer = entry
        try:
            payload = packer.pack(*values)
        except (struct.error, TypeError) as err:
            n = len(contract.FIELDS[topic])
            raise BagError(f'{self.path}: topic {topic}: expected {n} float values '
                           f'({contract.label(topic)}), got {values!r} ({_one_line(err)})'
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
                               f'{_one_line(err)}') from None
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)
        self._write(conn, stamp_ns, bytes(data))

    def write_serialized(self, topic, data, stamp_ns):
        """Write already CDR-serialised bytes (for example from a ``raw=True`` subscription)."""
        conn = self._connections.get(topic)
        if conn is None:
            if topic not in contract.FIELDS:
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
    """Write ``{topic: ndarray (n, nfields)}`` of contract topics as a new bag at ``path``.

    Log times come from column 0 (t in seconds, rounded to nanoseconds); messages
    go in global log-time order (stable, so equal stamps keep topic order).
    ``qos`` optionally maps topic -> rosbags Qos. Returns the bag's Path.
    """
    path = Path(path)
    prepared = []
    for topic, arr in arrays.items():
        if topic not in contract.FIELDS:
            raise BagError(f'{path}: topic {topic!r} is not a contract topic '
                           f'({", ".join(contract.TOPICS)})')
        a = np.asarray(arr, dtype=float)
        n = len(contract.FIELDS[topic])
        if a.ndim != 2 or a.shape[1] != n:
            raise BagError(f'{path}: topic {topic}: array of shape {a.shape}, expected '
                           f'(rows, {n}) for fields {contract.label(topic)}')
        t = a[:, 0]
        if not np.all(np.isfinite(t)) or (t.size and t.min() < 0):
            raise BagError(f'{path}: topic {topic}: column 0 (t) must be finite and >= 0 s')
        prepared.append((topic, a, np.round(t * 1e9).astype(np.int64)))

    with BagWriter(path, storage=storage, version=version) as writer:
        # One big byte block per topic: constant prefix + values, row by row.
        blocks = []
        for topic, a, stamps in prepared:
            writer.add_connection(topic, qos=(qos or {}).get(topic))
            conn, prefix, _ = writer._float[topic]
            width = len(prefix) + 8 * a.shape[1]
            rows = np.empty((a.shape[0], width), dtype=np.uint8)
            rows[:, :len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
            rows[:, len(prefix):] = np.ascontiguousarray(a, dtype='<f8').view(np.uint8)
            blocks.append((conn, rows.tobytes(), width, stamps))
        if not blocks:
            return path
        which = np.concatenate([np.full(len(b[3]), k) for k, b in enumerate(blocks)])
        index = np.concatenate([np.arange(len(b[3])) for b in blocks])
        stamps = np.concatenate([b[3] for b in blocks])
        order = np.argsort(stamps, kind='stable')
        raw = writer._writer
        for k, i, s in zip(which[order].tolist(), index[order].tolist(), stamps[order].tolist()):
            conn, data, width, _ = blocks[k]
            raw.write(conn, s, data[i * width:(i + 1) * width])
    return path


@dataclass
class BagData:
    """What :func:`read_bag` returns.

    ``arrays``: topic -> float ndarray (n, nfields), rows in log-time order.
    ``labels``: topic -> tuple of field names, from the messages' layout.
    ``stamps``: topic -> int64 ndarray of log times (ns).
    ``msgtypes``: topic -> message type, for every topic of the bag.
    ``duration``: the bag's duration in s (first to last log time, all topics).
    ``missing``: requested contract topics without messages in the bag.
    """
    path: Path
    arrays: dict
    labels: dict
    stamps: dict
    msgtypes: dict
    duration: float
    missing: list = dataclass_field(default_factory=list)


def _check_bag_path(path):
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            hint = ''
            if any(p.suffix in ('.mcap', '.db3') for p in path.iterdir()):
                hint = ' (an interrupted recording? `ros2 bag reindex` rebuilds it)'
            raise BagError(f'{path}: not a rosbag2 bag: no metadata.yaml{hint}')
    elif path.suffix not in ('.mcap', '.db3'):
        raise BagError(f'{path}: not a rosbag2 bag: expected a bag folder, or a .mcap '
                       'or .db3 storage file')


# Everything a corrupt storage file or a malformed message can raise inside rosbags.
_READ_ERRORS = (ReaderError, SerdeError, OSError, ValueError, KeyError, IndexError, TypeError,
                AttributeError, struct.error, EOFError, UnicodeDecodeError)


def _wanted(topics, path):
    if topics is None:
        return list(contract.TOPICS)
    if isinstance(topics, str):
        topics = [topics]
    unknown = [t for t in topics if t not in contract.FIELDS]
    if unknown:
        raise BagError(f'{path}: not contract topics: {", ".join(map(repr, unknown))} '
                       f'(known: {", ".join(contract.TOPICS)})')
    return list(dict.fromkeys(topics))


def first_row_per_t(arrays):
    """``{topic: rows}`` with each repeated sample time (element 0) kept once, its first
    row, in the original order. A lockstep plant re-offers a state while it waits for
    its valve command and the controllers answer the repeat from their cache, so a
    recording can hold a step twice; the loop computed it once."""
    out = {}
    for topic, a in arrays.items():
        a = np.asarray(a, dtype=float)
        if a.ndim == 2 and len(a):
            _, first = np.unique(a[:, 0], return_index=True)
            a = a[np.sort(first)]
        out[topic] = a
    return out


def read_bag(path, topics=None):
    """Read the contract topics of the rosbag2 bag at ``path`` into a :class:`BagData`.

    ``path`` is a bag folder (mcap or sqlite3, any rosbag2 version rosbags reads,
    also one made by ``ros2 bag record``) or a single .mcap/.db3 file. ``topics``
    limits the contract topics read (default: all). Topics outside the contract
    are listed in ``msgtypes`` but not decoded.

    Raises BagError (one line, naming the path) when the path is missing, is not
    a bag, is truncated or corrupt, holds none of the requested contract topics,
    or holds a contract topic of another type, layout label or field count.
    """
    path = Path(path)
    wanted = _wanted(topics, path)
    with _open_reader(path) as reader:
        return _read_open(reader, path, wanted)


@contextlib.contextmanager
def _open_reader(path):
    """An open rosbags Reader of the bag at ``path`` (checked first), closed on exit;
    BagError (one line) if it cannot be opened."""
    _check_bag_path(path)
    try:
        reader = Reader(path)
        reader.open()
    except (FileNotFoundError, PermissionError) as err:
        raise BagError(f'{path}: cannot open bag: {_one_line(err)}') from None
    except _READ_ERRORS as err:
        raise BagError(f'{path}: storage is truncated or corrupt: {_one_line(err)}') from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except _READ_ERRORS:
            pass


_HEAD = struct.Struct('<II')
_DIM_TAIL = struct.Struct('<IIII')


def _decode_fast(raw, label):
    """(size, data_offset, data) of a little-endian CDR Float64MultiArray, or None.

    Only for the common case, one layout dimension labelled ``label`` (bytes);
    anything else returns None and goes to the typestore's general decoder.
    Padding bytes are not looked at (rclpy leaves them uninitialised).
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] != 1:
        return None
    ndims, slen = _HEAD.unpack_from(raw, 4)
    if ndims != 1 or slen != len(label) + 1 or raw[12:11 + slen] != label:
        return None
    pos = 4 + _align(8 + slen, 4)
    if pos + 16 > len(raw):
        return None
    size, _stride, offset, n = _DIM_TAIL.unpack_from(raw, pos)
    pos = 4 + _align(pos + 12, 8) if n else pos + 16
    if pos + 8 * n != len(raw):
        return None
    return size, offset, np.frombuffer(raw, dtype='<f8', count=n, offset=pos)


def _read_open(reader, path, wanted):
    msgtypes = {}
    for conn in reader.connections:
        msgtypes.setdefault(conn.topic, conn.msgtype)
    for topic in wanted:
        if topic in msgtypes and msgtypes[topic] != FLOAT64_MULTI_ARRAY:
            raise BagError(f'{path}: topic {topic} has type {msgtypes[topic]}, expected '
                           f'{FLOAT64_MULTI_ARRAY}')
    conns = [c for c in reader.connections if c.topic in wanted]
    if not conns:
        raise BagError(f'{path}: none of the pneumrac topics ({", ".join(wanted)}) is in '
                       f'the bag; it has: {", ".join(sorted(msgtypes)) or "no topics"}')

    store = typestore()
    label_bytes = {t: contract.label(t).encode('utf-8') for t in wanted}
    rows = {t: [] for t in wanted}
    stamps = {t: [] for t in wanted}
    labels = {}
    expected = {t: contract.label(t) for t in wanted}
    sizes = {t: len(contract.FIELDS[t]) for t in wanted}
    try:
        for conn, stamp, raw in reader.messages(connections=conns):
            topic = conn.topic
            fast = _decode_fast(raw, label_bytes[topic])
            if fast is not None:
                size, offset, data = fast
                got = expected[topic]
            else:   # another label, several dimensions, big endian, ...: the general decoder
                msg = store.deserialize_cdr(raw, FLOAT64_MULTI_ARRAY)
                dims = msg.layout.dim
                if not dims:
                    raise BagError(f'{path}: topic {topic}: message without layout '
                                   f'dimension; expected label {expected[topic]!r}')
                got = dims[0].label
                if got != expected[topic]:
                    raise BagError(f'{path}: topic {topic}: layout label {got!r}, expected '
                                   f'{expected[topic]!r}')
                size, offset, data = dims[0].size, msg.layout.data_offset, msg.data
            n = len(data) - offset
            if n != sizes[topic] or size != sizes[topic]:
                raise BagError(f'{path}: topic {topic}: {n} values (layout size '
                               f'{size}), expected {sizes[topic]} ({expected[topic]})')
            labels[topic] = got
            rows[topic].append(data[offset:] if offset else data)
            stamps[topic].append(stamp)
    except BagError:
        raise
    except _READ_ERRORS as err:
        raise BagError(f'{path}: storage is truncated or corrupt: {_one_line(err)}') from None

    arrays, stamp_arrays, label_tuples, missing = {}, {}, {}, []
    for topic in wanted:
        if not rows[topic]:
            missing.append(topic)
            continue
        st = np.asarray(stamps[topic], dtype=np.int64)
        order = np.argsort(st, kind='stable')
        arrays[topic] = np.asarray(rows[topic], dtype=float)[order]
        stamp_arrays[topic] = st[order]
        label_tuples[topic] = tuple(labels[topic].split(','))
    if not arrays:
        raise BagError(f'{path}: the pneumrac topics of the bag '
                       f'({", ".join(sorted(c.topic for c in conns))}) have no messages')
    count = reader.message_count
    duration = max(reader.end_time - reader.start_time - 1, 0) / 1e9 if count else 0.0
    return BagData(path=path, arrays=arrays, labels=label_tuples, stamps=stamp_arrays,
                   msgtypes=msgtypes, duration=duration, missing=missing)


def read_messages(path, topic):
    """All messages of any ``topic`` as a list of (log time ns, rosbags message object).

    For topics outside the contract (``/parameter_events``, ...). The type must be
    known to the Jazzy typestore. Raises BagError like :func:`read_bag`.
    """
    path = Path(path)
    store = typestore()
    with _open_reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f'{path}: topic {topic!r} is not in the bag')
        if conns[0].msgtype not in store.types:
            raise BagError(f'{path}: topic {topic}: type {conns[0].msgtype} is not a Jazzy type')
        try:
            out = [(stamp, store.deserialize_cdr(raw, conn.msgtype))
                   for conn, stamp, raw in reader.messages(connections=conns)]
        except _READ_ERRORS as err:
            raise BagError(f'{path}: storage is truncated or corrupt: '
                           f'{_one_line(err)}') from None
    out.sort(key=lambda m: m[0])
    return out


def field(data, topic, name):
    """Column ``name`` of ``topic`` as a 1-D float array.

    ``data`` is a :class:`BagData` (field names from the messages' layout) or a
    plain ``{topic: ndarray}`` (field names from the contract).
    """
    arrays = getattr(data, 'arrays', data)
    labels = getattr(data, 'labels', None) or {}
    if topic not in arrays:
        raise BagError(f'topic {topic} has no data (missing from the bag)')
    names = labels.get(topic) or contract.FIELDS.get(topic)
    if names is None:
        raise BagError(f'topic {topic} is not a contract topic and has no labels')
    if name not in names:
        raise BagError(f'topic {topic} has no field {name!r}; fields: {",".join(names)}')
    return arrays[topic][:, names.index(name)]


__all__ = ['BagData', 'BagError', 'BagWriter', 'DEFAULT_QOS', 'FLOAT64_MULTI_ARRAY',
           'PARAMETER_EVENTS_QOS', 'PARAMETER_EVENT', 'field', 'float64_multi_array_prefix',
           'qos_profile', 'read_bag', 'read_messages', 'typestore', 'write_arrays']
