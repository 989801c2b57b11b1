"""The CLI's refusals and its staging cleanup after a kill (issue 9), run as a user runs it."""

from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from pose_interp.cli.interpolate import MAX_RATE_STAMPS, rate_stamps
from pose_interp.io.errors import InputFileError
from pose_interp.io.trajectory_files import atomic_write_text

from helpers import cli_exe

FR1 = 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt'
EUROC = 'euroc_v102/V102_groundtruth.csv'
RUN_TIMEOUT_S = 120
# A kill test waits at most this long for the writer to start staging (not an assertion on time:
# the test only fails if staging never starts).
STAGING_WAIT_S = 120


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


@pytest.mark.parametrize('rate', ['1e9', '2e9', '1e12'])
def test_interpolate_refuses_an_absurd_rate(shared_data, tmp_path, rate):
    out = tmp_path / 'out.txt'
    proc = _cli('interpolate', shared_data / FR1, '--rate', rate, '-o', out)
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert len(lines) == 1 and '--rate' in lines[0], proc.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name != 'out.txt']


def test_rate_bound_names_the_count():
    with pytest.raises(InputFileError, match=str(MAX_RATE_STAMPS)):
        rate_stamps(0, 10**9, MAX_RATE_STAMPS + 10.0)
    assert rate_stamps(0, 10**9, 10.0).shape == (11,)


def _staging_entries(folder: Path, name: str) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(f'.{name}.') and
            p.name.endswith('.tmp')]


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_atomic_writer_removes_stale_staging_of_dead_writers_only(tmp_path):
    out = tmp_path / 'out.txt'
    stale = tmp_path / f'.out.txt.pid{_dead_pid()}.abc123.tmp'
    stale.write_text('half')
    stale_dir = tmp_path / f'.out.txt.pid{_dead_pid()}.def456.tmp'
    stale_dir.mkdir()
    live = tmp_path / f'.out.txt.pid{os.getpid()}.live.tmp'
    live.write_text('in progress')
    other = tmp_path / '.other.txt.pid1.x.tmp'
    other.write_text('not ours')
    atomic_write_text(out, ['x\n'])
    assert out.read_text() == 'x\n'
    assert not stale.exists() and not stale_dir.exists()
    assert live.exists() and other.exists()


def test_sigkill_during_interpolate_leaves_nothing_after_the_next_run(shared_data, tmp_path):
    out = tmp_path / 'out.txt'
    # EuRoC's 83 s at 100 kHz: millions of rows, long enough to be killed while staging.
    proc = subprocess.Popen([str(cli_exe()), 'interpolate', str(shared_data / EUROC),
                             '--rate', '100000', '-o', str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + STAGING_WAIT_S
        while not _staging_entries(tmp_path, 'out.txt') and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _staging_entries(tmp_path, 'out.txt'), 'the writer never started staging'
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not out.exists()
    assert _staging_entries(tmp_path, 'out.txt')
    again = _cli('interpolate', shared_data / EUROC, '--rate', '10', '-o', out)
    assert again.returncode == 0, again.stderr
    assert out.is_file()
    assert not _staging_entries(tmp_path, 'out.txt')
