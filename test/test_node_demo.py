"""``python -m pose_interp.demo`` (what ``make demo`` runs), as a bounded subprocess."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

DEMO_TIMEOUT_S = 120


def run_demo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'pose_interp.demo', *args],
                          capture_output=True, text=True, timeout=DEMO_TIMEOUT_S,
                          env=dict(os.environ))


def ratios(stdout: str) -> tuple[float, float]:
    match = re.search(r'node / lerp\+slerp\s+([0-9.]+)x\s+([0-9.]+)x', stdout)
    assert match, stdout
    return float(match.group(1)), float(match.group(2))


def test_demo_on_the_embedded_trajectory():
    result = run_demo()
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr
    assert '3800 held-out stamps' in result.stdout and 'OK: 3800' in result.stdout
    translation, rotation = ratios(result.stdout)
    assert translation < 1.0 and rotation < 1.0


def test_demo_on_a_real_recording(shared_data):
    result = run_demo('--data', str(shared_data / 'tum_rgbd_fr1xyz_fr2desk'
                                    / 'freiburg1_xyz-groundtruth.txt'))
    assert result.returncode == 0, result.stderr
    translation, rotation = ratios(result.stdout)
    assert translation < 0.6 and rotation <= 1.0


def test_demo_with_a_missing_file_says_so_in_one_line(tmp_path):
    result = run_demo('--data', str(tmp_path / 'missing.txt'))
    assert result.returncode == 1
    assert result.stderr.strip().count('\n') == 0 and 'missing.txt' in result.stderr
