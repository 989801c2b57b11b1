"""
Property-based fuzzing of the file readers (issue 9): trajectory text files and bags.

Whatever the file holds (random tokens in any of the formats' layouts, invalid UTF-8, a real
bag truncated or with bytes overwritten), the readers return a trajectory or raise one of the
project's errors (``PoseInterpError``); nothing else escapes. Warnings (rows dropped, stamps
reordered) are allowed: they are how the readers report what they dropped.
"""

from __future__ import annotations

from pathlib import Path
import shutil
import tempfile
import warnings

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from pose_interp.core.errors import PoseInterpError
from pose_interp.io import bags
from pose_interp.io.trajectory_files import read_trajectory

FUZZ = settings(max_examples=80, deadline=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])
BAG_FUZZ = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

TOKENS = st.one_of(
    st.integers(-10**20, 10**20).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(['nan', 'inf', '-inf', '1e400', '-0', '1,5', '0x10', '', '#', '1.',
                     '.5', '1305031102.160407', '1403715273262142976', 'timestamp',
                     '#timestamp [ns]', 'p_RS_R_x [m]', 'q_RS_w []', '\u00e9', '1_000']))
SEPARATORS = st.sampled_from([' ', ',', '\t', ', ', '  '])


@st.composite
def text_files(draw):
    n_lines = draw(st.integers(0, 12))
    width = draw(st.sampled_from([1, 7, 8, 12, 13, None]))
    lines = []
    for _ in range(n_lines):
        k = draw(st.integers(0, 14)) if width is None else width
        sep = draw(SEPARATORS)
        lines.append(sep.join(draw(st.lists(TOKENS, min_size=k, max_size=k))))
    return '\n'.join(lines).encode('utf-8') + draw(st.sampled_from([b'', b'\n', b'\xff\xfe']))


def _read_only_project_errors(call):
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        try:
            return call()
        except PoseInterpError:
            return None


@FUZZ
@given(content=text_files(), fmt=st.sampled_from([None, 'tum', 'euroc', 'kitti']),
       suffix=st.sampled_from(['.txt', '.csv', '.tum']),
       skip_invalid=st.booleans(), order=st.sampled_from(['sort', 'strict', 'keep']),
       times=st.one_of(st.none(), text_files()))
def test_trajectory_readers_raise_only_project_errors(content, fmt, suffix, skip_invalid,
                                                      order, times):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f'traj{suffix}'
        path.write_bytes(content)
        times_path = None
        if times is not None:
            times_path = Path(folder) / 'times.txt'
            times_path.write_bytes(times)
        traj = _read_only_project_errors(lambda: read_trajectory(
            path, fmt, times_path, skip_invalid=skip_invalid, order=order))
    if traj is not None:
        n = len(traj)
        assert traj.t_ns.shape == (n,) and traj.p_xyz.shape == (n, 3)
        assert np.all(np.isfinite(traj.p_xyz)) and np.all(np.isfinite(traj.q_xyzw))


@pytest.fixture(scope='module')
def small_bag(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp('bag')
    n = 20
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    p = np.c_[np.arange(n) * 0.1, np.zeros(n), np.zeros(n)]
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    return bags.write_pose_bag(folder / 'poses.mcap', t, p, q, topic='/pose')


def _check_bag(path: Path) -> None:
    traj = _read_only_project_errors(lambda: bags.read_bag_poses(path))
    if traj is not None:
        assert np.all(np.isfinite(traj.p_xyz))
    _read_only_project_errors(lambda: bags.list_topics(path))
    _read_only_project_errors(lambda: bags.bag_summary(path))


DAMAGE = {'cut': st.floats(0.0, 1.0), 'edits': st.lists(
    st.tuples(st.floats(0.0, 1.0), st.binary(min_size=1, max_size=8)), max_size=4)}


def _check_damaged(original: bytes, name: str, cut: float, edits) -> None:
    """Overwrite bytes at ``edits`` and truncate at ``cut`` (fractions), then read it."""
    data = bytearray(original)
    for where, patch in edits:
        at = int(where * (len(data) - 1))
        data[at:at + len(patch)] = patch
    data = data[:max(0, int(cut * len(data)))] if cut < 1.0 else data
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / name
        path.write_bytes(bytes(data))
        _check_bag(path)


@BAG_FUZZ
@given(**DAMAGE)
def test_bag_readers_raise_only_project_errors_on_damaged_mcap(small_bag, cut, edits):
    _check_damaged(small_bag.read_bytes(), 'damaged.mcap', cut, edits)


@BAG_FUZZ
@given(**DAMAGE)
def test_bag_readers_raise_only_project_errors_on_damaged_ros1_bag(shared_data, cut, edits):
    _check_damaged((shared_data / 'evo_tf_bag/tf_example.bag').read_bytes(), 'damaged.bag',
                   cut, edits)


@BAG_FUZZ
@given(metadata=text_files())
def test_bag_readers_raise_only_project_errors_on_bad_metadata(small_bag, metadata):
    with tempfile.TemporaryDirectory() as folder:
        bag_dir = Path(folder) / 'bag'
        bag_dir.mkdir()
        shutil.copy(small_bag, bag_dir / 'poses.mcap')
        (bag_dir / 'metadata.yaml').write_bytes(metadata)
        _check_bag(bag_dir)
