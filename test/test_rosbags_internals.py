"""What the recorder's periodic flush needs of rosbags' private storage writers is there.

:class:`pneumrac_ros.bags.SplitBag` (bag_recorder's bag) reaches past rosbags' public
API: it moves each new storage file into the bag folder and, every ``flush_period_s``,
closes the open MCAP chunk or commits the open sqlite3 transaction, so that a killed
recorder loses at most that much. rosbags may rename any of that in a release; then
``flushable`` says None and the recorder records without the flush (it warns once). This
test fails instead, naming what moved, on a real writer of each storage, and checks
that the installed rosbags is one that setup.py's range admits.
"""

import ast
import os
import sqlite3
import struct
import threading
from importlib.metadata import version

import pytest

from pneumrac_ros import contract as c
from pneumrac_ros.bags import BagWriter, SplitBag
from pneumrac_ros.cdr import float64_multi_array_prefix
from pneumrac_ros.bags.split import flushable

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROSBAGS = version('rosbags')

#: (attribute path from the rosbags storage writer, what it must be, what uses it)
NEEDED = {
    'mcap': [
        ('path', 'a pathlib.Path', 'SplitBag._open_file moves the new .mcap into the bag folder'),
        ('bio', 'an open binary file', 'SplitBag.flush flushes it'),
        ('bio.flush', 'callable', 'SplitBag.flush'),
        ('chunk', 'the open chunk', 'SplitBag.flush closes it when it holds messages'),
        ('chunk.msgs', 'a mapping (channel -> index entries)', 'SplitBag.flush: any messages?'),
        ('close_chunk', 'callable', 'SplitBag.flush writes the open chunk to the file'),
    ],
    'sqlite3': [
        ('path', 'a pathlib.Path', 'SplitBag._open_file moves the new .db3 into the bag folder'),
        ('conn', 'a sqlite3.Connection', 'SplitBag reopens it on the moved file and commits'),
        ('cursor', 'a sqlite3.Cursor', 'SplitBag replaces it with one of the new connection'),
    ],
}
CHECKS = {
    'a pathlib.Path': lambda v: hasattr(v, 'parent') and hasattr(v, 'name'),
    'an open binary file': lambda v: hasattr(v, 'write') and not getattr(v, 'closed', True),
    'callable': callable,
    'the open chunk': lambda v: v is not None,
    'a mapping (channel -> index entries)': lambda v: hasattr(v, 'items') and hasattr(v, '__len__'),
    'a sqlite3.Connection': lambda v: isinstance(v, sqlite3.Connection),
    'a sqlite3.Cursor': lambda v: isinstance(v, sqlite3.Cursor),
}


def _moved(raw, storage):
    """What of NEEDED[storage] the storage writer ``raw`` no longer offers, in words."""
    out = []
    for dotted, kind, user in NEEDED[storage]:
        value, missing = raw, None
        for part in dotted.split('.'):
            if not hasattr(value, part):
                missing = part
                break
            value = getattr(value, part)
        if missing is not None:
            out.append(f'{type(raw).__name__}.{dotted} is not there (used by {user})')
        elif not CHECKS[kind](value):
            out.append(f'{type(raw).__name__}.{dotted} is {type(value).__name__}, not {kind} '
                       f'(used by {user})')
    return out


def _fail(what):
    pytest.fail(f'rosbags {ROSBAGS}: what the recorder\'s flush needs has moved:\n  '
                + '\n  '.join(what)
                + "\nSee pneumrac_ros/bags/split.py; setup.py pins rosbags to the range this "
                  'was written against.', pytrace=False)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_storage_writer_internals_are_there(tmp_path, storage):
    writer = BagWriter(tmp_path / 'bag', storage=storage).open()
    try:
        moved = []
        for name, kind in (('_writer', 'the rosbags Writer'), ('_lock', 'a lock')):
            if not hasattr(writer, name):
                moved.append(f'BagWriter.{name} ({kind}) is not there')
        rosbags_writer = getattr(writer, '_writer', None)
        raw = getattr(rosbags_writer, 'storage', None)
        if raw is None:
            moved.append('rosbags.rosbag2.Writer.storage (the open storage writer) is not there')
        else:
            moved += _moved(raw, storage)
        if not callable(getattr(rosbags_writer, 'abort', None)):
            moved.append('rosbags.rosbag2.Writer.abort is not there (BagWriter.abort, SplitBag on '
                         'every error path)')
        if moved:
            _fail(moved)
        assert isinstance(writer._lock, type(threading.Lock()))
        assert flushable(raw) == storage, f'split.flushable does not recognise {type(raw)}'
    finally:
        writer.close()


def _state_message(k):
    n = len(c.FIELDS[c.STATE])
    return (float64_multi_array_prefix(c.label(c.STATE), n)
            + struct.pack(f'<{n}d', k * 1e-3, k * 1e-4, 0.0, 0.0, 1e5, 1e5))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_flush_puts_the_messages_in_the_file_while_it_is_open(tmp_path, storage):
    """The flush does what the recorder promises: the messages are in the storage file
    before it is closed (read by another connection, or found in the MCAP bytes)."""
    bag = SplitBag(tmp_path / 'bag', storage=storage).open()
    try:
        assert bag.flush_supported, f'rosbags {ROSBAGS}: SplitBag cannot flush {storage}'
        bag.add_topic(c.STATE, 'std_msgs/msg/Float64MultiArray')
        for k in range(100):
            bag.write(c.STATE, _state_message(k), 1_000_000 * k)
        bag.flush()
        path = tmp_path / 'bag' / bag.files[-1]
        if storage == 'sqlite3':
            with sqlite3.connect(f'file:{path}?mode=ro', uri=True) as other:
                count, = other.execute('SELECT COUNT(*) FROM messages').fetchone()
            assert count == 100
        else:
            data = path.read_bytes()
            assert data.count(_state_message(99)) == 1, 'the last message is not in the file'
    finally:
        bag.close()


def _install_requires():
    tree = ast.parse(open(os.path.join(REPO, 'setup.py'), encoding='utf-8').read())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'install_requires':
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no install_requires')


def test_the_installed_rosbags_is_in_the_pinned_range():
    requirements = pytest.importorskip('packaging.requirements', reason='pip brings packaging')
    line, = [r for r in _install_requires() if r.startswith('rosbags')]
    rosbags = requirements.Requirement(line)
    assert rosbags.specifier, 'setup.py leaves rosbags unpinned'
    assert rosbags.specifier.contains(ROSBAGS), f'rosbags {ROSBAGS} is outside {line}'
    package_xml = open(os.path.join(REPO, 'package.xml'), encoding='utf-8').read()
    assert f'"{line}"' in package_xml, "package.xml's pip note names another range"
