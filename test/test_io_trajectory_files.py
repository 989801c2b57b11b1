"""Trajectory file readers and the TUM writer, on the shared recordings and on bad inputs."""

from __future__ import annotations

from fractions import Fraction
import os
from pathlib import Path
import warnings

import numpy as np
import pytest

from pose_interp.core import so3
from pose_interp.io.errors import InputFileError, OutputExistsError, StampOrderWarning
from pose_interp.io.stamps import (
    ns_from_seconds_text,
    ns_from_stamp_token,
    read_stamps_file,
    seconds_text_from_ns,
)
from pose_interp.io.trajectory_files import (
    detect_format,
    read_euroc,
    read_kitti,
    read_trajectory,
    read_tum,
    write_tum,
)

TUM_DIR = 'tum_rgbd_fr1xyz_fr2desk'


def _data_lines(path: Path, sep=None) -> list[list[str]]:
    """Independent oracle: the rows of a text file by a plain split."""
    rows = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith('#'):
            rows.append(line.split(sep))
    return rows


def _ns(token: str) -> int:
    """Independent oracle: exact seconds to ns through Fraction (round half even)."""
    return round(Fraction(token) * 10**9)


# (file, poses in file order as PROVENANCE states them, repeated stamps)
TUM_FILES = [
    (f'{TUM_DIR}/freiburg1_xyz-groundtruth.txt', 3000, 0),
    (f'{TUM_DIR}/freiburg1_xyz-rgbdslam.txt', 788, 0),
    (f'{TUM_DIR}/fr2_desk_groundtruth.txt', 20957, 1),
    ('euroc_v102/V102.txt', 807, 4),
]


@pytest.mark.parametrize('name,count,repeats', TUM_FILES)
def test_tum_files_counts_and_end_stamps(shared_data, name, count, repeats):
    path = shared_data / name
    rows = _data_lines(path)
    assert len(rows) == count
    raw = read_tum(path, order='keep')
    assert len(raw) == count
    assert raw.t_ns.dtype == np.int64
    assert raw.t_ns[0] == _ns(rows[0][0])
    assert raw.t_ns[-1] == _ns(rows[-1][0])
    np.testing.assert_array_equal(raw.p_xyz[-1], [float(x) for x in rows[-1][1:4]])
    np.testing.assert_array_equal(raw.q_xyzw[0], [float(x) for x in rows[0][4:8]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        clean = read_tum(path)
    assert len(clean) == count - repeats
    assert clean.dropped_duplicates == repeats
    assert np.all(np.diff(clean.t_ns) > 0)
    assert (len(caught) == 1) == (repeats > 0)
    if repeats:
        assert issubclass(caught[0].category, StampOrderWarning)
        assert str(path) in str(caught[0].message)


def test_tum_exponent_stamps_are_exact(shared_data):
    # V102.txt writes stamps as 1.403715529112143517e+09: all 19 digits must survive.
    traj = read_tum(shared_data / 'euroc_v102/V102.txt', order='keep')
    assert traj.t_ns[0] == 1403715529112143517
    as_float = int(float('1.403715529112143517e+09') * 1e9)
    assert as_float != traj.t_ns[0], 'the float round trip would have been right by luck'


def test_repeated_stamps_keep_first_row(shared_data):
    path = shared_data / f'{TUM_DIR}/fr2_desk_groundtruth.txt'
    raw = read_tum(path, order='keep')
    i = int(np.flatnonzero(np.diff(raw.t_ns) == 0)[0])
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', StampOrderWarning)
        clean = read_tum(path)
    j = int(np.searchsorted(clean.t_ns, raw.t_ns[i]))
    np.testing.assert_array_equal(clean.p_xyz[j], raw.p_xyz[i])
    assert not np.array_equal(raw.p_xyz[i], raw.p_xyz[i + 1])


def test_euroc_groundtruth(shared_data):
    path = shared_data / 'euroc_v102/V102_groundtruth.csv'
    rows = _data_lines(path, ',')
    traj = read_trajectory(path)
    assert traj.fmt == 'euroc'
    assert len(traj) == len(rows) == 16702
    assert traj.t_ns[0] == int(rows[0][0]) and traj.t_ns[-1] == int(rows[-1][0])
    # w first in the file, xyzw in memory.
    w, x, y, z = (float(v) for v in rows[0][4:8])
    np.testing.assert_array_equal(traj.q_xyzw[0], [x, y, z, w])
    # 200 Hz without gaps (the stamps jitter by a few hundred ns).
    assert np.all(np.abs(np.diff(traj.t_ns) - 5_000_000) < 1_000)
    span_s = (traj.t_ns[-1] - traj.t_ns[0]) / 1e9
    assert span_s == pytest.approx(83.5, abs=0.01)


def test_kitti_poses(shared_data):
    path = shared_data / 'kitti_00/KITTI_00_gt.txt'
    times = shared_data / 'kitti_00/KITTI_00_gt_times.txt'
    rows = _data_lines(path)
    time_rows = _data_lines(times)
    traj = read_trajectory(path, times_path=times)
    assert traj.fmt == 'kitti'
    assert len(traj) == len(rows) == 4541
    assert traj.t_ns[-1] == _ns(time_rows[-1][0])
    m = np.array([float(v) for v in rows[-1]]).reshape(3, 4)
    np.testing.assert_array_equal(traj.p_xyz[-1], m[:, 3])
    np.testing.assert_allclose(so3.matrix_from_xyzw(traj.q_xyzw[-1]), m[:, :3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(traj.q_xyzw, axis=1), 1.0, atol=1e-12)


def test_kitti_needs_times(shared_data):
    with pytest.raises(InputFileError, match='times'):
        read_trajectory(shared_data / 'kitti_00/KITTI_00_gt.txt')


def test_detect_format(shared_data):
    assert detect_format(shared_data / f'{TUM_DIR}/freiburg1_xyz-rgbdslam.txt') == 'tum'
    assert detect_format(shared_data / 'euroc_v102/V102_groundtruth.csv') == 'euroc'
    assert detect_format(shared_data / 'kitti_00/KITTI_00_gt.txt') == 'kitti'


def _write(tmp_path: Path, text: str, name: str = 'in.txt') -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = '1.0 0 0 0 0 0 0 1\n'


@pytest.mark.parametrize('line,what', [
    ('2.0 0 0 0 0 0 0\n', '7 columns'),
    ('2.0 0 0 0 0 0 0 1 5\n', '9 columns'),
    ('2.0 nan 0 0 0 0 0 1\n', 'position'),
    ('2.0 0 inf 0 0 0 0 1\n', 'position'),
    ('2.0 0 0 0 0 0 0 0\n', 'norm 0'),
    ('2.0 0 0 0 nan 0 0 1\n', 'quaternion'),
    ('2.0 0 0 0 0 0 0 x\n', "'x'"),
    ('two 0 0 0 0 0 0 1\n', "'two'"),
    ('nan 0 0 0 0 0 0 1\n', "'nan'"),
])
def test_bad_row_names_file_and_line(tmp_path, line, what):
    path = _write(tmp_path, '# header\n' + GOOD + '\n' + line + '3.0 0 0 0 0 0 0 1\n')
    with pytest.raises(InputFileError) as info:
        read_tum(path)
    assert f'{path}:4:' in str(info.value)
    assert what in str(info.value)
    traj = read_tum(path, skip_invalid=True)
    assert len(traj) == 2 and traj.skipped_invalid == 1
    assert traj.t_ns.tolist() == [1_000_000_000, 3_000_000_000]


def test_empty_and_comment_only(tmp_path):
    for text in ('', '# only a comment\n\n'):
        with pytest.raises(InputFileError, match='empty'):
            read_tum(_write(tmp_path, text))
    with pytest.raises(InputFileError, match='no such file'):
        read_tum(tmp_path / 'absent.txt')


def test_all_rows_invalid(tmp_path):
    path = _write(tmp_path, '1.0 0 0 0 0 0 0 0\n')
    with pytest.raises(InputFileError, match='no valid'):
        read_tum(path, skip_invalid=True)


def test_unsorted_stamps_policies(tmp_path):
    path = _write(tmp_path, '2.0 2 0 0 0 0 0 1\n1.0 1 0 0 0 0 0 1\n3.0 3 0 0 0 0 0 1\n')
    with pytest.warns(StampOrderWarning, match='sorted'):
        traj = read_tum(path)
    assert traj.resorted
    assert traj.t_ns.tolist() == [1_000_000_000, 2_000_000_000, 3_000_000_000]
    assert traj.p_xyz[:, 0].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(InputFileError, match=f'{path}:2: .*goes back'):
        read_tum(path, order='strict')
    assert read_tum(path, order='keep').p_xyz[:, 0].tolist() == [2.0, 1.0, 3.0]


def test_euroc_header_required(tmp_path):
    path = _write(tmp_path, '1,0,0,0,1,0,0,0\n', 'x.csv')
    with pytest.raises(InputFileError, match='header'):
        read_trajectory(path)
    path = _write(tmp_path, '#timestamp,px,py,pz,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n', 'y.csv')
    with pytest.raises(InputFileError, match='column 5 must be the quaternion w'):
        read_euroc(path)


def test_euroc_bad_stamp(tmp_path):
    path = _write(tmp_path, '#timestamp,px,py,pz,qw,qx,qy,qz\n1.5,0,0,0,1,0,0,0\n', 'z.csv')
    with pytest.raises(InputFileError, match=r'z.csv:2: .*integer'):
        read_euroc(path)


def test_kitti_line_count_mismatch_and_bad_rotation(tmp_path):
    eye = '1 0 0 0 0 1 0 0 0 0 1 0\n'
    poses = _write(tmp_path, eye * 3, 'p.txt')
    times = _write(tmp_path, '0.0\n0.1\n', 't.txt')
    with pytest.raises(InputFileError, match='3 pose rows but'):
        read_kitti(poses, times)
    poses = _write(tmp_path, eye + '2 0 0 0 0 1 0 0 0 0 1 0\n', 'q.txt')
    with pytest.raises(InputFileError, match='q.txt:2: .*determinant 2'):
        read_kitti(poses, times)


def test_stamp_tokens():
    assert ns_from_stamp_token('1305031102.160407') == 1305031102160407000
    assert ns_from_stamp_token('1305031102160407000') == 1305031102160407000
    assert ns_from_stamp_token('1.5e-9') == 2  # half to even: 1.5 ns -> 2
    assert ns_from_stamp_token('2.5e-9') == 2
    assert ns_from_stamp_token('-0.000000001') == -1
    assert ns_from_stamp_token('0.1234567894') == 123456789
    assert ns_from_stamp_token('0.1234567896') == 123456790
    assert ns_from_stamp_token('7') == 7
    assert ns_from_stamp_token('7.') == 7_000_000_000
    for bad in ('nan', 'inf', '1_000', '', '1e', '0x10', '1.0.0', '9999999999.0'):
        with pytest.raises(ValueError):
            ns_from_stamp_token(bad)
    with pytest.raises(ValueError):
        ns_from_seconds_text('1e400')


def test_stamps_file(tmp_path):
    path = _write(tmp_path, '# stamps\n1.5\n\n2000000000\n3e0 trailing words\n')
    assert read_stamps_file(path).tolist() == [1_500_000_000, 2_000_000_000, 3_000_000_000]
    with pytest.raises(InputFileError, match=':2: '):
        read_stamps_file(_write(tmp_path, '1.0\nabc\n'))
    with pytest.raises(InputFileError, match='no stamps'):
        read_stamps_file(_write(tmp_path, '\n'))


def test_seconds_text():
    for ns in (0, 1, -1, 999_999_999, 1_000_000_000, 1403715529112143517, -1403715529112143517):
        assert ns_from_seconds_text(seconds_text_from_ns(ns)) == ns


def test_write_read_round_trip_exact(shared_data, tmp_path, rng):
    src = read_trajectory(shared_data / 'euroc_v102/V102_groundtruth.csv')
    out = write_tum(tmp_path / 'gt.txt', src.t_ns, src.p_xyz, src.q_xyzw)
    back = read_tum(out)
    np.testing.assert_array_equal(back.t_ns, src.t_ns)
    np.testing.assert_array_equal(back.p_xyz, src.p_xyz)
    np.testing.assert_array_equal(back.q_xyzw, src.q_xyzw)
    # Random doubles, negative stamps too.
    t = np.sort(rng.integers(-10**18, 10**18, 500))
    p = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-8, 8, (500, 1))
    raw = rng.normal(size=(500, 4))
    q = raw / np.linalg.norm(raw, axis=1, keepdims=True)
    back = read_tum(write_tum(tmp_path / 'r.txt', t, p, q))
    np.testing.assert_array_equal(back.t_ns, t)
    np.testing.assert_array_equal(back.p_xyz, p)
    np.testing.assert_array_equal(back.q_xyzw, q)


def test_write_refuses_overwrite_and_leaves_no_temp(tmp_path):
    path = tmp_path / 'o.txt'
    t = np.array([1, 2], dtype=np.int64)
    p = np.zeros((2, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    write_tum(path, t, p, q)
    before = path.read_text()
    with pytest.raises(OutputExistsError, match='exists'):
        write_tum(path, t + 5, p, q)
    assert path.read_text() == before
    write_tum(path, t + 5, p, q, force=True)
    assert read_tum(path).t_ns.tolist() == [6, 7]
    assert sorted(os.listdir(tmp_path)) == ['o.txt']


def test_write_failure_leaves_nothing(tmp_path):
    path = tmp_path / 'bad.txt'
    t = np.array([1, 2], dtype=np.int64)
    with pytest.raises(Exception):
        write_tum(path, t, np.zeros((2, 3)), np.zeros((3, 4)))
    with pytest.raises(Exception):
        write_tum(path, t.astype(float), np.zeros((2, 3)), np.zeros((2, 4)))
    assert os.listdir(tmp_path) == []
    with pytest.raises(InputFileError, match='does not exist'):
        write_tum(tmp_path / 'no' / 'x.txt', t, np.zeros((2, 3)), np.zeros((2, 4)))


def test_vectorised_stamp_parse_agrees_with_scalar(rng):
    from pose_interp.io.stamps import fast_ns_from_tokens

    digits = '0123456789'
    tokens = []
    for _ in range(3000):
        head = ''.join(rng.choice(list(digits), rng.integers(0, 21)))
        frac = ''.join(rng.choice(list(digits), rng.integers(0, 12)))
        sign = rng.choice(['', '-', '+'])
        dot = rng.choice(['.', '', '.'])
        extra = rng.choice(['', '', '', 'e3', 'x', ' ', '.1'])
        tokens.append(f'{sign}{head}{dot}{frac}{extra}')
    tokens += ['9223372036854775807', '9223372036854775808', '-9223372036854775808', '.', '-',
               '--1.0', '--5', '-.5', '+-1', '-+1']
    for integer_is_ns, scalar in ((True, ns_from_stamp_token), (False, ns_from_seconds_text)):
        ns, slow = fast_ns_from_tokens(tokens, integer_is_ns=integer_is_ns)
        fast = np.setdiff1d(np.arange(len(tokens)), slow)
        assert fast.size > 200  # the vectorised path did real work
        for i in fast.tolist():
            assert ns[i] == scalar(tokens[i]), tokens[i]
        for i in slow.tolist()[:500]:
            try:
                scalar(tokens[i])
            except ValueError:
                pass


@pytest.mark.parametrize('text', ['abc', '1_0', 'nan', '1e30', '-1e30'])
def test_bad_stamp_text_is_a_project_error_naming_it(text):
    from pose_interp.core.errors import PoseInterpError
    from pose_interp.io.errors import StampError

    with pytest.raises(StampError, match=repr(text).replace('+', r'\+')) as info:
        ns_from_stamp_token(text)
    assert isinstance(info.value, PoseInterpError) and isinstance(info.value, ValueError)


def test_an_unknown_order_policy_is_a_config_error():
    from pose_interp.core.errors import ConfigError
    from pose_interp.io.trajectory_files import order_rows

    with pytest.raises(ConfigError, match="'shuffle'"):
        order_rows(np.array([2, 1], dtype=np.int64), [], np.array([1, 2]), 'shuffle', 'x')
