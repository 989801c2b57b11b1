"""Bag reading and writing on the shared recordings, round trips, and broken bags."""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import sqlite3
import struct
import warnings

import numpy as np
import pytest

pytest.importorskip('rosbags', reason='rosbags is not installed (it comes with .venv)')

from pose_interp.io import bags  # noqa: E402
from pose_interp.io.errors import InputFileError, OutputExistsError, TopicError  # noqa: E402
from pose_interp.io.trajectory_files import read_trajectory, read_tum, write_tum  # noqa: E402

NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'
EVO_BAG = 'evo_ros_example_bag/ROS_example.bag'
EVO_MCAP = 'evo_ros_example_bag/derived/ROS_example_mcap'
TF_DB3 = 'evo_tf_bag/tf_example'
TF_BAG = 'evo_tf_bag/tf_example.bag'
# Counts from each folder's PROVENANCE.
EVO_COUNTS = {'groundtruth': 12765, 'ORB-SLAM': 8362, 'S-PTAM': 5439}
CDR_HEADER = struct.Struct('<4xiI')
# In a TFMessage the first transform's stamp follows the encapsulation and the sequence length.
CDR_TF_FIRST_STAMP = struct.Struct('<8xiI')


def _mcap_stamps(path: Path, topic: str, layout: struct.Struct = CDR_HEADER) -> list[int]:
    """Independent oracle: header stamps straight from the MCAP bytes with the mcap library."""
    from mcap.reader import make_reader

    out = []
    files = [path] if path.is_file() else sorted(path.glob('*.mcap'))
    for name in files:
        with open(name, 'rb') as handle:
            for _, _, message in make_reader(handle).iter_messages(topics=[topic]):
                sec, nanosec = layout.unpack_from(message.data, 0)
                out.append(sec * 10**9 + nanosec)
    return out


def _db3_stamps(path: Path, topic: str) -> list[int]:
    """Independent oracle: TF stamps from the sqlite3 tables of a rosbag2 .db3."""
    con = sqlite3.connect(next(path.glob('*.db3')))
    try:
        rows = con.execute(
            'SELECT m.data FROM messages m JOIN topics t ON m.topic_id = t.id '
            'WHERE t.name = ? ORDER BY m.timestamp', (topic,)).fetchall()
    finally:
        con.close()
    out = []
    for (data,) in rows:
        sec, nanosec = CDR_TF_FIRST_STAMP.unpack_from(data, 0)
        out.append(sec * 10**9 + nanosec)
    return out


def test_list_topics(shared_data):
    topics = {t.topic: (t.msgtype, t.count) for t in bags.list_topics(shared_data / NAV2)}
    assert topics == {
        '/odom': ('nav_msgs/msg/Odometry', 2639),
        '/amcl_pose': ('geometry_msgs/msg/PoseWithCovarianceStamped', 135),
        '/tf': ('tf2_msgs/msg/TFMessage', 5422),
        '/tf_static': ('tf2_msgs/msg/TFMessage', 1),
    }


@pytest.mark.parametrize('topic,count', [('/odom', 2639), ('/amcl_pose', 135)])
def test_nav2_pose_topics(shared_data, topic, count):
    path = shared_data / NAV2
    traj = bags.read_bag_poses(path, topic)
    truth = _mcap_stamps(path, topic)
    assert len(traj) == len(truth) == count
    assert traj.t_ns[0] == min(truth) and traj.t_ns[-1] == max(truth)
    assert traj.t_ns.dtype == np.int64 and np.all(np.diff(traj.t_ns) > 0)
    if topic == '/odom':
        assert (traj.frame_id, traj.child_frame_id) == ('odom', 'base_link')
        assert traj.fmt == bags.ODOMETRY
    else:
        assert traj.frame_id == 'map'


@pytest.mark.parametrize('parent,child,count', [
    ('odom', 'base_link', 2639), ('map', 'odom', 921), ('base_link', 'left_wheel', 1862)])
def test_nav2_tf_edges(shared_data, parent, child, count):
    traj = bags.read_bag_poses(shared_data / NAV2, parent=parent, child=child)
    assert len(traj) == count
    assert (traj.frame_id, traj.child_frame_id) == (parent, child)
    assert not traj.static


def test_nav2_static_transform(shared_data):
    traj = bags.read_bag_poses(shared_data / NAV2, parent='base_link', child='imu_link')
    assert traj.static and len(traj) == 1
    summary = {t.topic: t for t in bags.bag_summary(shared_data / NAV2)[2]}
    assert len(summary['/tf_static'].edges) == 29


@pytest.mark.parametrize('name', [EVO_BAG, EVO_MCAP])
def test_evo_pose_stamped(shared_data, name):
    path = shared_data / name
    mcap = shared_data / EVO_MCAP
    for topic, count in EVO_COUNTS.items():
        traj = bags.read_bag_poses(path, topic)
        truth = _mcap_stamps(mcap, topic)
        assert len(traj) == len(truth) == count
        assert traj.t_ns[0] == truth[0] and traj.t_ns[-1] == truth[-1]
        assert traj.frame_id == topic
    # A leading '/' finds the topics recorded without one.
    assert len(bags.read_bag_poses(path, '/S-PTAM')) == EVO_COUNTS['S-PTAM']


@pytest.mark.parametrize('name', [TF_DB3, TF_BAG])
def test_tf_bag(shared_data, name):
    path = shared_data / name
    truth = _db3_stamps(shared_data / TF_DB3, '/tf')
    traj = bags.read_bag_poses(path, parent='odom', child='base_footprint')
    assert len(traj) == len(truth) == 517
    assert traj.t_ns[0] == truth[0] and traj.t_ns[-1] == truth[-1]
    np.testing.assert_allclose(traj.p_xyz[:, 2], 0.0, atol=1e-9)  # planar
    static = bags.read_bag_poses(path, parent='base_footprint', child='base_link')
    assert static.static and len(static) == 1
    assert static.t_ns[0] == _db3_stamps(shared_data / TF_DB3, '/tf_static')[0]


def test_stamps_topic(shared_data):
    path = shared_data / NAV2
    stamps = bags.read_bag_stamps(path, '/amcl_pose')
    assert stamps.tolist() == _mcap_stamps(path, '/amcl_pose')
    ros1 = bags.read_bag_stamps(shared_data / EVO_BAG, 'S-PTAM')
    assert ros1.tolist() == _mcap_stamps(shared_data / EVO_MCAP, 'S-PTAM')
    with pytest.raises(TopicError, match='no header'):
        bags.read_bag_stamps(path, '/tf')


def test_unknown_topic_lists_topics(shared_data):
    with pytest.raises(TopicError) as info:
        bags.read_bag_poses(shared_data / NAV2, '/camera/pose')
    text = str(info.value)
    assert "'/camera/pose'" in text
    for topic in ('/odom', '/amcl_pose', '/tf', '/tf_static'):
        assert topic in text


def test_ambiguous_topic_and_edge(shared_data):
    with pytest.raises(TopicError, match='choose a topic'):
        bags.read_bag_poses(shared_data / NAV2)
    with pytest.raises(TopicError, match='several transforms'):
        bags.read_bag_poses(shared_data / NAV2, '/tf')
    with pytest.raises(TopicError, match='map -> odom'):
        bags.read_bag_poses(shared_data / NAV2, parent='map', child='base_link')


def test_single_pose_topic_is_default(shared_data, tmp_path):
    out = bags.write_pose_bag(tmp_path / 'one.mcap', np.array([5, 9]), np.zeros((2, 3)),
                              np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)), topic='/x')
    assert bags.read_bag_poses(out).t_ns.tolist() == [5, 9]


@pytest.mark.parametrize('name', ['rt.mcap', 'rt_dir'])
def test_tum_bag_tum_round_trip_exact(shared_data, tmp_path, name):
    src = read_tum(shared_data / 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt')
    bag = bags.write_pose_bag(tmp_path / name, src.t_ns, src.p_xyz, src.q_xyzw,
                              topic='/gt', frame_id='world')
    assert sorted(os.listdir(tmp_path)) == [name]
    mid = bags.read_bag_poses(bag, '/gt')
    assert mid.frame_id == 'world'
    back = read_tum(write_tum(tmp_path / 'back.txt', mid.t_ns, mid.p_xyz, mid.q_xyzw))
    np.testing.assert_array_equal(back.t_ns, src.t_ns)
    np.testing.assert_array_equal(back.p_xyz, src.p_xyz)
    np.testing.assert_array_equal(back.q_xyzw, src.q_xyzw)
    assert (tmp_path / 'back.txt').read_text().splitlines()[1].split()[0] == '1305031098.665900000'


def test_write_bag_refuses_overwrite_and_forces(tmp_path):
    t = np.array([1, 2, 3])
    p = np.zeros((3, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    for name in ('a.mcap', 'd'):
        path = bags.write_pose_bag(tmp_path / name, t, p, q)
        with pytest.raises(OutputExistsError):
            bags.write_pose_bag(path, t[:2], p[:2], q[:2])
        assert len(bags.read_bag_poses(path)) == 3
        bags.write_pose_bag(path, t[:2], p[:2], q[:2], force=True)
        assert len(bags.read_bag_poses(path)) == 2
    assert sorted(os.listdir(tmp_path)) == ['a.mcap', 'd']


def test_failed_bag_write_leaves_nothing(tmp_path):
    t = np.array([1, 2])
    with pytest.raises(Exception):
        # A frame id that is not a string fails while serialising, after the writer opened.
        bags.write_pose_bag(tmp_path / 'x.mcap', t, np.zeros((2, 3)),
                            np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)), frame_id=12)
    assert os.listdir(tmp_path) == []


def test_nan_message_refused_or_skipped(tmp_path):
    p = np.zeros((3, 3))
    p[1, 0] = np.nan
    q = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    path = bags.write_pose_bag(tmp_path / 'nan.mcap', np.array([1, 2, 3]), p, q)
    with pytest.raises(InputFileError, match='message:2: position'):
        bags.read_bag_poses(path)
    traj = bags.read_bag_poses(path, skip_invalid=True)
    assert traj.t_ns.tolist() == [1, 3] and traj.skipped_invalid == 1


def _bag_with_header_stamps(path: Path, header_ns: list[int]) -> Path:
    """A rosbag2 MCAP whose log times increase while the header stamps are as given."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        con = writer.add_connection('/pose', bags.POSE_STAMPED, typestore=store)
        for i, stamp in enumerate(header_ns):
            sec, nanosec = divmod(stamp, 10**9)
            msg = types[bags.POSE_STAMPED](
                header=types['std_msgs/msg/Header'](
                    stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
                    frame_id='map'),
                pose=types['geometry_msgs/msg/Pose'](
                    position=types['geometry_msgs/msg/Point'](x=float(i), y=0.0, z=0.0),
                    orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0,
                                                                       w=1.0)))
            writer.write(con, 1000 + i, store.serialize_cdr(msg, bags.POSE_STAMPED))
    return path


def test_unsorted_header_stamps_sorted_with_warning(tmp_path):
    path = _bag_with_header_stamps(tmp_path / 'u', [30, 10, 20, 20])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        traj = bags.read_bag_poses(path)
    assert traj.t_ns.tolist() == [10, 20, 30] and traj.resorted
    assert traj.p_xyz[:, 0].tolist() == [1.0, 2.0, 0.0]
    assert traj.dropped_duplicates == 1
    assert any('sorted' in str(w.message) for w in caught)
    with pytest.raises(InputFileError, match='message:2: stamp 10 ns goes back'):
        bags.read_bag_poses(path, order='strict')


def test_broken_bags(shared_data, tmp_path):
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(os.urandom(4096))
    data = (shared_data / NAV2).read_bytes()
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(data[:len(data) // 2])
    bad_db3 = tmp_path / 'bad.db3'
    bad_db3.write_bytes(b'not sqlite' * 100)
    ros1 = tmp_path / 'half.bag'
    ros1.write_bytes((shared_data / TF_BAG).read_bytes()[:1000])
    no_meta = tmp_path / 'dir_without_metadata'
    no_meta.mkdir()
    for path in (empty, junk, truncated, bad_db3, ros1, no_meta, tmp_path / 'absent.mcap'):
        with pytest.raises(InputFileError) as info:
            bags.read_bag_poses(path, '/odom')
        assert str(path) in str(info.value)


def test_rosbag2_dir_with_corrupt_storage(shared_data, tmp_path):
    bag = tmp_path / 'tf_copy'
    shutil.copytree(shared_data / TF_DB3, bag)
    db3 = next(bag.glob('*.db3'))
    db3.write_bytes(db3.read_bytes()[:4096])
    with pytest.raises(InputFileError, match=str(bag)):
        bags.read_bag_poses(bag, parent='odom', child='base_footprint')


def test_cdr_iteration_converts_ros1(shared_data):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    ros1 = list(bags.iter_cdr_messages(shared_data / TF_BAG))
    ros2 = list(bags.iter_cdr_messages(shared_data / TF_DB3))
    assert len(ros1) == len(ros2) == 518
    for a, b in ((ros1[0], ros2[0]), (ros1[-1], ros2[-1])):
        assert a.topic == b.topic and a.log_ns == b.log_ns
        ma = store.deserialize_cdr(a.cdr, a.msgtype)
        mb = store.deserialize_cdr(b.cdr, b.msgtype)
        assert ma.transforms[0].header.stamp.sec == mb.transforms[0].header.stamp.sec
        assert ma.transforms[0].child_frame_id == mb.transforms[0].child_frame_id
    assert bags.latched_topics(shared_data / TF_BAG) == {'/tf_static'}


def test_file_reader_and_bag_agree(shared_data, tmp_path):
    src = read_trajectory(shared_data / 'euroc_v102/V102_groundtruth.csv')
    path = bags.write_pose_bag(tmp_path / 'e.mcap', src.t_ns, src.p_xyz, src.q_xyzw)
    assert _mcap_stamps(path, '/pose') == src.t_ns.tolist()
