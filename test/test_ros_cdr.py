"""
The node reads its pose sources from their serialized bytes (pose_interp/ros/cdr.py).

Every reader is held to rclpy's own serializer and to the object readers of
``ros/conversions.py`` on random messages of its type; buffers it cannot read go the slow way.
"""

from __future__ import annotations

import random

import pytest

pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from pose_interp.ros import cdr  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402

FRAME_CHARS = 'ab_/0é'  # a two-byte UTF-8 character moves the alignment of what follows


def random_message(type_name: str, rng: random.Random):
    msg_type, _ = conv.MESSAGE_TYPES[type_name]
    msg = msg_type()
    msg.header.stamp.sec = rng.randint(-2 ** 31, 2 ** 31 - 1)
    msg.header.stamp.nanosec = rng.randint(0, 999_999_999)
    msg.header.frame_id = ''.join(rng.choice(FRAME_CHARS) for _ in range(rng.randint(0, 17)))
    if hasattr(msg, 'child_frame_id'):
        msg.child_frame_id = ''.join(rng.choice(FRAME_CHARS) for _ in range(rng.randint(0, 9)))
    values = [rng.uniform(-1e6, 1e6) for _ in range(7)]
    if type_name == 'TransformStamped':
        pos, ori = msg.transform.translation, msg.transform.rotation
    else:
        pose = msg.pose if type_name == 'PoseStamped' else msg.pose.pose
        pos, ori = pose.position, pose.orientation
    pos.x, pos.y, pos.z = values[:3]
    ori.x, ori.y, ori.z, ori.w = values[3:]
    if type_name == 'Odometry':  # fields after the pose must not leak into it
        msg.twist.twist.linear.x = 99.0
        msg.pose.covariance[0] = -7.0
    return msg


@pytest.mark.parametrize('type_name', sorted(conv.MESSAGE_TYPES))
def test_bytes_read_as_the_message_objects_are(type_name):
    rng = random.Random(type_name)
    _, object_reader = conv.MESSAGE_TYPES[type_name]
    _, raw_reader = cdr.RAW_MESSAGE_TYPES[type_name]
    for _ in range(300):
        msg = random_message(type_name, rng)
        data = serialize_message(msg)
        assert isinstance(data, bytes)
        assert raw_reader(data) == object_reader(msg)
        assert raw_reader(msg) == object_reader(msg)  # objects too (callbacks called directly)


def _outcome(fn, data):
    try:
        return fn(data)
    except Exception as err:  # noqa: BLE001 (the kind of failure is what is compared)
        return type(err)


def test_a_buffer_it_cannot_read_goes_through_rclpy():
    msg = random_message('PoseStamped', random.Random(0))
    data = serialize_message(msg)
    _, read = cdr.RAW_MESSAGE_TYPES['PoseStamped']

    def slow(buf):
        try:
            msg = deserialize_message(buf, PoseStamped)
        except RuntimeError as err:  # what rclpy refuses, the node counts as malformed
            raise cdr.MalformedMessageError(str(err)) from err
        return conv.read_pose_stamped(msg)
    end = 4 + 12 + len(msg.header.frame_id.encode())  # the frame_id's NUL
    no_nul = bytearray(data)
    no_nul[end] = ord('x')
    cases = {
        # another encapsulation id (XCDR2): this module does not know its alignment rules
        'xcdr2': b'\x00\x07' + data[2:],
        'truncated': data[:40],
        'no NUL': bytes(no_nul),
        'length past the end': data[:12] + (10 ** 6).to_bytes(4, 'little') + data[16:],
    }
    for name, buf in cases.items():
        assert _outcome(read, buf) == _outcome(slow, buf), name
    assert _outcome(read, data[:40]) is not None
    assert not isinstance(_outcome(read, data[:40]), tuple)  # an error, not a made-up pose
    assert _outcome(read, data[:40]) is cdr.MalformedMessageError  # counted as malformed


@pytest.mark.parametrize('count', [0, 1, 2, 7])
def test_a_tf_message_reads_as_its_transforms(count):
    rng = random.Random(count)
    tf_type = conv.tf_message_type()
    msg = tf_type()
    msg.transforms = [random_message('TransformStamped', rng) for _ in range(count)]
    data = serialize_message(msg)
    expected = [conv.read_transform_stamped(tf) for tf in msg.transforms]
    assert cdr.read_tf_message(data) == expected
    assert cdr.read_tf_message(msg) == expected
    if count:  # a cut message is read by rclpy, which refuses it
        with pytest.raises(Exception, match='deserialize'):
            cdr.read_tf_message(data[:-9])


@pytest.mark.parametrize('type_name', ['PoseWithCovarianceStamped', 'Odometry'])
def test_covariance_read_from_the_bytes(type_name):
    """The 36 doubles after the pose, as rclpy serialized them; the twist's never leak in."""
    rng = random.Random(f'cov-{type_name}')
    _, object_reader = conv.MESSAGE_TYPES[type_name]
    _, raw_reader = cdr.RAW_MESSAGE_TYPES[type_name]
    for _ in range(200):
        msg = random_message(type_name, rng)
        cov = [rng.uniform(-1e3, 1e3) for _ in range(36)]
        msg.pose.covariance = cov
        if type_name == 'Odometry':
            msg.twist.covariance = [99.0] * 36
        data = serialize_message(msg)
        sample = raw_reader(data)
        assert sample[5] == tuple(cov)
        assert sample == object_reader(msg)


@pytest.mark.parametrize('type_name', ['PoseStamped', 'TransformStamped'])
def test_types_without_covariance_read_none(type_name):
    msg = random_message(type_name, random.Random(1))
    _, raw_reader = cdr.RAW_MESSAGE_TYPES[type_name]
    assert raw_reader(serialize_message(msg))[5] is None


def random_tf_message(count: int, rng: random.Random):
    msg = conv.tf_message_type()()
    msg.transforms = [random_message('TransformStamped', rng) for _ in range(count)]
    if count > 2:  # names repeated from one transform to the next, as a storm's parent is
        msg.transforms[2].header.frame_id = msg.transforms[1].header.frame_id
    return msg


def take_all(reader: cdr.TfMessageReader, step: int) -> list:
    out = []
    while reader.left:
        out += reader.take(step)
    return out


@pytest.mark.parametrize('count', [1, 2, 7, 300])
def test_the_compiled_tf_reader_reads_as_the_python_one(count):
    """ros/_ext/tfmessage.c, taken a step at a time, gives what the struct reader gives."""
    rng = random.Random(f'c-{count}')
    for _ in range(20 if count < 300 else 3):
        msg = random_tf_message(count, rng)
        data = serialize_message(msg)
        expected = [conv.read_transform_stamped(tf) for tf in msg.transforms]
        assert cdr.read_tf_message(data) == expected  # the Python reader
        assert cdr._tfmessage.count(data) == count  # the compiled one reads these bytes
        for step in (1, 5, 16, count + 3):
            reader = cdr.TfMessageReader(data)
            assert reader.count == count
            assert take_all(reader, step) == expected
            assert reader.left == 0 and reader.take(4) == []
        assert take_all(cdr.TfMessageReader(msg), 4) == expected  # an object too


def big_endian_tf(transforms) -> bytes:
    """A TFMessage in big-endian CDR, laid out by hand (rclpy writes little-endian only)."""
    import struct
    out = bytearray(b'\x00\x00\x00\x00') + struct.pack('>I', len(transforms))

    def align(n):
        while (len(out) - 4) % n:
            out.append(0)
    for sec, nanosec, parent, child, values in transforms:
        align(4)
        out += struct.pack('>iI', sec, nanosec)
        for name in (parent, child):
            align(4)
            raw = name.encode() + b'\x00'
            out += struct.pack('>I', len(raw)) + raw
        align(8)
        out += struct.pack('>7d', *values)
    return bytes(out)


def test_a_big_endian_tf_message_reads_the_same_in_both_readers():
    rows = [(1_700_000_000, 5, 'odom', 'base_link', (1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8)),
            (-3, 999_999_999, 'base_linké', 'cam', (-1.5, 0.0, 1e300, 1.0, 0.0, 0.0, 0.0))]
    data = big_endian_tf(rows)
    expected = [(sec * 1_000_000_000 + ns, v[:3], v[3:], a, b) for sec, ns, a, b, v in rows]
    assert cdr.read_tf_message(data) == expected
    assert cdr._tfmessage.count(data) == 2
    assert cdr._tfmessage.read(data, 8, 5) == (expected, len(data))


def test_a_tf_message_it_cannot_read_is_malformed_whole_or_read_by_rclpy():
    """Every cut of a message, and a name that is not UTF-8: refused before any is taken."""
    msg = random_tf_message(3, random.Random(3))
    data = serialize_message(msg)
    for cut in range(len(data)):
        with pytest.raises(ValueError):
            cdr._tfmessage.count(data[:cut])
        with pytest.raises(cdr.MalformedMessageError):
            cdr.TfMessageReader(data[:cut])
    msg.transforms[1].child_frame_id = 'abc'
    good = serialize_message(msg)
    bad = good.replace(b'abc\x00', b'a\xffc\x00')
    with pytest.raises(ValueError):
        cdr._tfmessage.count(bad)
    # the compiled reader gives it to rclpy, whose answer (a refusal, or its own reading) holds
    assert _outcome(lambda b: take_all(cdr.TfMessageReader(b), 2), bad) == _outcome(
        cdr.read_tf_message, bad)
    # another encapsulation (XCDR2) goes the slow way too
    assert _outcome(lambda b: take_all(cdr.TfMessageReader(b), 2), b'\x00\x07' + good[2:]) == \
        _outcome(cdr.read_tf_message, b'\x00\x07' + good[2:])
    assert cdr.TfMessageReader(serialize_message(conv.tf_message_type()())).count == 0
