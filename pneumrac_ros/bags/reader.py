"""Reading bags: :func:`read_bag` (the contract topics as arrays), :func:`read_messages`.

The reader takes any rosbag2 bag rosbags reads (mcap or sqlite3, also one made by
``ros2 bag record``): contract topics are decoded fast (:mod:`.cdr`) where their
bytes are the common case and by the Jazzy typestore otherwise; every topic's
type is listed; :func:`read_messages` decodes any one topic. A bag of several
loops in namespaces (``/axis1/pneumrac/state``, ``/axis2/pneumrac/state``, ...)
is read one loop at a time (``namespace=``), under the contract's names;
:func:`loop_namespaces` lists them. :func:`field` takes a
column by name, :func:`first_row_per_t` drops the steps a lockstep recording holds
twice. Every failure is a :class:`~pneumrac_ros.bags.errors.BagError` of one line
that names the path. No rclpy import at module level.
"""

import contextlib
import struct
from dataclasses import dataclass, field as dataclass_field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.serde import SerdeError

from .. import contract
from ..cdr import decode_float64_multi_array
from .errors import BagError, one_line
from .format import FLOAT64_MULTI_ARRAY, SUFFIXES, typestore


@dataclass
class BagData:
    """What :func:`read_bag` returns.

    ``arrays``: topic -> float ndarray (n, nfields), rows in log-time order.
    ``labels``: topic -> tuple of field names, from the messages' layout.
    ``stamps``: topic -> int64 ndarray of log times (ns).
    ``msgtypes``: topic -> message type, for every topic of the bag.
    ``duration``: the bag's duration in s (first to last log time, all topics).
    ``missing``: requested contract topics without messages in the bag.
    ``namespace``: the namespace of the loop read ('/axis1'; '' for the root), whose
    topics are under the contract's names in ``arrays``, ``msgtypes``, ...
    ``namespaces``: the namespaces of every loop in the bag ('' for the root), sorted.
    """
    path: Path
    arrays: dict
    labels: dict
    stamps: dict
    msgtypes: dict
    duration: float
    missing: list = dataclass_field(default_factory=list)
    namespace: str = ''
    namespaces: list = dataclass_field(default_factory=list)


def _check_bag_path(path):
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            hint = ''
            if any(p.suffix in SUFFIXES.values() for p in path.iterdir()):
                hint = ' (an interrupted recording? `ros2 bag reindex` rebuilds it)'
            raise BagError(f'{path}: not a rosbag2 bag: no metadata.yaml{hint}')
    elif path.suffix not in SUFFIXES.values():
        raise BagError(f'{path}: not a rosbag2 bag: expected a bag folder, or a .mcap '
                       'or .db3 storage file')


# Everything a corrupt storage file or a malformed message can raise inside rosbags.
READ_ERRORS = (ReaderError, SerdeError, OSError, ValueError, KeyError, IndexError, TypeError,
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


def _namespace(namespace, path):
    if namespace is None:
        return ''
    ns = contract.namespace(namespace)
    if ns is None:
        raise BagError(f'{path}: {namespace!r} is not a ROS namespace (names of letters, '
                       "digits and '_', separated by '/')")
    return ns


def loop_namespaces(topics):
    """The namespaces of the loops among ``topics`` (bag topic names), sorted: '' for the
    contract's own names, '/axis1' for ``/axis1/pneumrac/...``."""
    found = {contract.split_namespace(t) for t in topics}
    return sorted({f[0] for f in found if f})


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


def read_bag(path, topics=None, namespace=None):
    """Read the contract topics of the rosbag2 bag at ``path`` into a :class:`BagData`.

    ``path`` is a bag folder (mcap or sqlite3, any rosbag2 version rosbags reads,
    also one made by ``ros2 bag record``) or a single .mcap/.db3 file. ``topics``
    limits the contract topics read (default: all). Topics outside the contract
    are listed in ``msgtypes`` but not decoded. ``namespace`` ('axis1') reads the
    loop whose topics are under it (``/axis1/pneumrac/state``), by the contract's
    names; default: the contract's names as they are.

    Raises BagError (one line, naming the path) when the path is missing, is not
    a bag, is truncated or corrupt, holds none of the requested contract topics
    (or only loops in namespaces: it names them), or holds a contract topic of
    another type, layout label or field count.
    """
    path = Path(path)
    wanted = _wanted(topics, path)
    ns = _namespace(namespace, path)
    with _open_reader(path) as reader:
        return _read_open(reader, path, wanted, ns)


@contextlib.contextmanager
def _open_reader(path):
    """An open rosbags Reader of the bag at ``path`` (checked first), closed on exit;
    BagError (one line) if it cannot be opened."""
    _check_bag_path(path)
    try:
        reader = Reader(path)
        reader.open()
    except (FileNotFoundError, PermissionError) as err:
        raise BagError(f'{path}: cannot open bag: {one_line(err)}') from None
    except READ_ERRORS as err:
        raise BagError(f'{path}: storage is truncated or corrupt: {one_line(err)}') from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except READ_ERRORS:
            pass


def _no_loop(path, wanted, ns, bag_types):
    """The BagError of a bag without the requested topics (in namespace ``ns``)."""
    loops = loop_namespaces(bag_types)
    names = ', '.join(n.lstrip('/') or '(root)' for n in loops)
    if ns and loops:
        return BagError(f'{path}: no pneumrac topics in namespace {ns.lstrip("/")}; the bag '
                        f'holds the loops of: {names}')
    if not ns and loops:
        return BagError(f'{path}: the bag holds the loops of namespaces {names}, none at the '
                        'root: choose one with --namespace')
    where = f' in namespace {ns.lstrip("/")}' if ns else ''
    return BagError(f'{path}: none of the pneumrac topics ({", ".join(wanted)}){where} is in '
                    f'the bag; it has: {", ".join(sorted(bag_types)) or "no topics"}')


def _read_open(reader, path, wanted, ns=''):
    bag_types = {}
    for conn in reader.connections:
        bag_types.setdefault(conn.topic, conn.msgtype)
    # the bag's topics as the loop of ``ns`` sees them: its own under the contract's names
    contract_of = {ns + t: t for t in wanted}
    msgtypes = dict(bag_types)
    for name, msgtype in bag_types.items():
        found = contract.split_namespace(name) if ns else None
        if found and found[0] == ns:
            msgtypes[found[1]] = msgtype
    for name, topic in contract_of.items():
        if name in bag_types and bag_types[name] != FLOAT64_MULTI_ARRAY:
            raise BagError(f'{path}: topic {name} has type {bag_types[name]}, expected '
                           f'{FLOAT64_MULTI_ARRAY}')
    conns = [c for c in reader.connections if c.topic in contract_of]
    if not conns:
        raise _no_loop(path, wanted, ns, bag_types)

    store = typestore()
    label_bytes = {t: contract.label(t).encode('utf-8') for t in wanted}
    rows = {t: [] for t in wanted}
    stamps = {t: [] for t in wanted}
    labels = {}
    expected = {t: contract.label(t) for t in wanted}
    sizes = {t: len(contract.FIELDS[t]) for t in wanted}
    try:
        for conn, stamp, raw in reader.messages(connections=conns):
            topic = contract_of[conn.topic]
            name = conn.topic
            fast = decode_float64_multi_array(raw, label_bytes[topic])
            if fast is not None:
                size, offset, data = fast
                got = expected[topic]
            else:   # another label, several dimensions, big endian, ...: the general decoder
                msg = store.deserialize_cdr(raw, FLOAT64_MULTI_ARRAY)
                dims = msg.layout.dim
                if not dims:
                    raise BagError(f'{path}: topic {name}: message without layout '
                                   f'dimension; expected label {expected[topic]!r}')
                got = dims[0].label
                if got != expected[topic]:
                    raise BagError(f'{path}: topic {name}: layout label {got!r}, expected '
                                   f'{expected[topic]!r}')
                size, offset, data = dims[0].size, msg.layout.data_offset, msg.data
            n = len(data) - offset
            if n != sizes[topic] or size != sizes[topic]:
                raise BagError(f'{path}: topic {name}: {n} values (layout size '
                               f'{size}), expected {sizes[topic]} ({expected[topic]})')
            labels[topic] = got
            rows[topic].append(data[offset:] if offset else data)
            stamps[topic].append(stamp)
    except BagError:
        raise
    except READ_ERRORS as err:
        raise BagError(f'{path}: storage is truncated or corrupt: {one_line(err)}') from None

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
                   msgtypes=msgtypes, duration=duration, missing=missing, namespace=ns,
                   namespaces=loop_namespaces(bag_types))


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
        except READ_ERRORS as err:
            raise BagError(f'{path}: storage is truncated or corrupt: '
                           f'{one_line(err)}') from None
    out.sort(key=lambda m: m[0])
    return out


def parameter_events(path, namespace=''):
    """The ``/parameter_events`` of the bag at ``path`` (as :func:`read_messages`) that
    nodes in ``namespace`` sent ('/axis1': ``/axis1/mrac_controller``, ...; '': all).

    ``/parameter_events`` is one topic for the whole graph, so a bag of several loops
    holds every loop's events; the node's full name in each tells whose it is.
    """
    ns = _namespace(namespace, Path(path))
    events = read_messages(path, '/parameter_events')
    return [(stamp, msg) for stamp, msg in events
            if not ns or str(msg.node).startswith(ns + '/')]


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
