"""``pose-interp offset`` and the offset options of ``interpolate``/``evaluate``, run as a user."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from pose_interp.core.offset_study import shifted_copy
from pose_interp.core.spline import PoseSpline
from pose_interp.io.trajectory_files import read_trajectory, read_tum, write_tum

from helpers import cli_exe

EUROC = 'euroc_v102/V102_groundtruth.csv'
OFFSET_S = 0.0437
RUN_TIMEOUT_S = 300


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


@pytest.fixture
def pair(shared_data, tmp_path):
    """REF (40 s of EuRoC) and OTHER (a noisy, re-framed 30 Hz copy OFFSET_S late) as TUM."""
    traj = read_trajectory(shared_data / EUROC)
    keep = slice(4000, 12000)
    ref_path = tmp_path / 'ref.txt'
    write_tum(ref_path, traj.t_ns[keep], traj.p_xyz[keep], traj.q_xyzw[keep])
    ref = PoseSpline(traj.t_ns[keep], traj.p_xyz[keep], traj.q_xyzw[keep])
    copy = shifted_copy(ref, OFFSET_S, np.random.default_rng(11))
    other_path = tmp_path / 'other.txt'
    write_tum(other_path, copy.t_ns, copy.p_xyz, copy.q_xyzw)
    return ref_path, other_path, copy


def test_offset_json_has_the_contract_keys(pair):
    ref, other, copy = pair
    proc = cli('offset', ref, other, '--max-offset', '0.2', '--json')
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ('offset_s', 'offset_std_s', 'body_rotation_xyzw', 'world_rotation_xyzw',
                'residual', 'overlap_s'):
        assert key in out
    assert abs(out['offset_s'] - OFFSET_S) < 0.5e-3
    assert len(out['body_rotation_xyzw']) == 4 and out['overlap_s'] > 30.0


def test_offset_text_and_swapped_sign(pair):
    ref, other, _ = pair
    proc = cli('offset', other, ref, '--max-offset', '0.2')
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stdout.splitlines() if x.startswith('offset_s:'))
    # With the roles swapped the offset changes sign.
    assert abs(float(line.split()[1]) + OFFSET_S) < 0.5e-3


def test_offset_refusals_are_one_line_exit_2(pair, tmp_path):
    ref, other, copy = pair
    short = tmp_path / 'short.txt'
    write_tum(short, copy.t_ns[:200], copy.p_xyz[:200], copy.q_xyzw[:200])
    proc = cli('offset', ref, short)
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    assert proc.stderr.count('\n') == 1 and 'overlap' in proc.stderr, proc.stderr
    still = tmp_path / 'still.txt'
    n = 3000
    t = np.arange(n, dtype=np.int64) * 10_000_000 + 1_600_000_000_000_000_000
    p = np.stack([np.linspace(0, 30, n), np.zeros(n), np.zeros(n)], axis=1)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    write_tum(still, t, p, q)
    proc = cli('offset', still, still)
    assert proc.returncode == 2 and 'angular rate' in proc.stderr, proc.stderr


def test_interpolate_puts_the_input_on_the_reference_clock(pair, tmp_path):
    ref, other, copy = pair
    known = tmp_path / 'known.txt'
    proc = cli('interpolate', other, '--rate', '20', '-o', known, '--time-offset', OFFSET_S)
    assert proc.returncode in (0, 1), proc.stderr
    estimated = tmp_path / 'estimated.txt'
    proc = cli('interpolate', other, '--rate', '20', '-o', estimated, '--estimate-offset',
               '--reference', ref, '--max-offset', '0.2')
    assert proc.returncode in (0, 1), proc.stderr
    assert 'estimated time offset +0.04' in proc.stderr
    t_known = read_tum(known).t_ns
    assert t_known[0] == copy.t_ns[0] + round(OFFSET_S * 1e9)
    t_est = read_tum(estimated).t_ns
    assert abs(int(t_est[0]) - int(t_known[0])) < 0.5e6


def test_evaluate_against_reference_with_and_without_the_offset(pair):
    ref, other, _ = pair
    runs = {}
    for extra in (['--align', 'se3'], ['--align', 'se3', '--time-offset', OFFSET_S],
                  ['--align', 'sim3', '--estimate-offset', '--max-offset', '0.2']):
        proc = cli('evaluate', other, '--reference', ref, '--json', *extra)
        assert proc.returncode == 0, proc.stderr
        runs[extra[1] + ('+known' if '--time-offset' in extra else '')] = json.loads(
            proc.stdout)
    # EuRoC moves at about 1 m/s: 44 ms of offset is centimetres; removed, the 2 mm noise is
    # what is left.
    assert runs['se3']['offset_s'] == 0.0 and runs['se3']['rms_translation_m'] > 0.01
    assert runs['se3']['matched'] > 1000
    assert runs['se3+known']['rms_translation_m'] < 0.005
    assert runs['sim3']['rms_translation_m'] < 0.005
    assert abs(runs['sim3']['scale'] - 1.0) < 0.01
    assert abs(runs['sim3']['offset_s'] - OFFSET_S) < 0.5e-3


def test_evaluate_offset_flags_need_a_reference(pair):
    _, other, _ = pair
    proc = cli('evaluate', other, '--time-offset', '0.01')
    assert proc.returncode == 2 and '--reference' in proc.stderr, proc.stderr


def test_interpolate_reference_without_estimate_is_refused(pair, tmp_path):
    ref, other, _ = pair
    out = tmp_path / 'never.txt'
    proc = cli('interpolate', other, '--rate', '20', '-o', out, '--reference', ref)
    assert proc.returncode == 2 and '--estimate-offset' in proc.stderr, proc.stderr
    assert not out.exists()
