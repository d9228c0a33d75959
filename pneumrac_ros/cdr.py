"""The CDR bytes of a contract message (a one-dimension Float64MultiArray), without the typestore.

Every topic of the contract is a ``std_msgs/msg/Float64MultiArray`` whose
``layout.dim[0].label`` is the comma-separated field list of
:data:`pneumrac_ros.contract.FIELDS`. Their CDR bytes are a constant prefix per
topic followed by the little-endian float64 values: building them here is about
twice as fast as building a message object and calling
``Typestore.serialize_cdr``, and ``test/test_bags.py`` proves the bytes equal the
ones rosbags produces. The bag writer and the nodes' publishers
(``nodes.io.Publisher``, which publishes these bytes raw) prepend
:func:`float64_multi_array_prefix`; the bag reader takes the common case apart
with :func:`decode_float64_multi_array` and leaves anything else to the
typestore's general decoder; the nodes' input checks (``nodes.io.InputCheck``)
read the values behind a prefix they know and deserialise anything else. Light
on purpose (struct and numpy): every node imports it.
"""

import struct

import numpy as np


def align(offset, alignment):
    """``offset`` rounded up to a multiple of ``alignment`` (CDR aligns each field to its size)."""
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
    body += b'\x00' * (align(len(body), 4) - len(body))
    body += struct.pack('<IIII', size, size, 0, size)       # size, stride, data_offset, data len
    if size:                                                # float64s align to 8 (if any)
        body += b'\x00' * (align(len(body), 8) - len(body))
    return b'\x00\x01\x00\x00' + bytes(body)


_HEAD = struct.Struct('<II')
_DIM_TAIL = struct.Struct('<IIII')


def decode_float64_multi_array(raw, label):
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
    pos = 4 + align(8 + slen, 4)
    if pos + 16 > len(raw):
        return None
    size, _stride, offset, n = _DIM_TAIL.unpack_from(raw, pos)
    pos = 4 + align(pos + 12, 8) if n else pos + 16
    if pos + 8 * n != len(raw):
        return None
    return size, offset, np.frombuffer(raw, dtype='<f8', count=n, offset=pos)
