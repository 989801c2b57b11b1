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


# ------------------------------------------------------ outputs: exit 2, nothing written

def _refused(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert 'Traceback' not in proc.stderr
    for word in words:
        assert word in proc.stderr, proc.stderr


def test_status_out_in_a_missing_folder_writes_nothing(shared_data, tmp_path):
    out = tmp_path / 'poses.txt'
    # it exited 2 but had written the poses
    _refused(_cli('interpolate', shared_data / FR1, '--rate', '10', '-o', out, '--status-out',
                  tmp_path / 'missing' / 'status.txt'), 'does not exist')
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('force', [False, True])
def test_status_out_equal_to_output_is_refused(shared_data, tmp_path, force):
    out = tmp_path / 'poses.txt'
    flags = ['--force'] if force else []
    # it left the poses behind (exit 2); with --force it replaced them by the statuses (exit 0)
    _refused(_cli('interpolate', shared_data / FR1, '--rate', '10', '-o', out, '--status-out',
                  out, *flags), 'same file')
    assert not out.exists()
    out.write_text('# kept\n')
    link = tmp_path / 'link.txt'
    link.symlink_to(out)
    _refused(_cli('interpolate', shared_data / FR1, '--rate', '10', '-o', out, '--status-out',
                  link, '--force'), 'same file')
    assert out.read_text() == '# kept\n'


def test_an_input_is_never_overwritten(shared_data, tmp_path):
    source = tmp_path / 'gt.txt'
    source.write_bytes((shared_data / FR1).read_bytes())
    before = source.read_bytes()
    stamps = tmp_path / 'stamps.txt'
    stamps.write_text('1305031102.160407\n')
    for output, status in ((source, None), (tmp_path / '.' / 'gt.txt', None),
                           (tmp_path / 'out.txt', stamps), (stamps, None)):
        args = ['interpolate', source, '--at', stamps, '-o', output, '--force']
        if status is not None:
            args += ['--status-out', status]
        _refused(_cli(*args), 'is the input', 'never overwritten')
    assert source.read_bytes() == before
    assert stamps.read_text() == '1305031102.160407\n'
    assert not (tmp_path / 'out.txt').exists()
    # a batch whose outputs would land on its inputs (same folder, same names)
    folder = tmp_path / 'fleet'
    folder.mkdir()
    for name in ('a.txt', 'b.txt'):
        (folder / name).write_bytes(before)
    _refused(_cli('interpolate', folder / 'a.txt', folder / 'b.txt', '--rate', '10', '-o',
                  folder, '--force'), 'is the input')
    assert (folder / 'a.txt').read_bytes() == before == (folder / 'b.txt').read_bytes()


def test_a_failed_batch_leaves_no_output_folder(tmp_path):
    for name in ('a.txt', 'b.txt'):
        (tmp_path / name).write_text('not a trajectory\n')
    out = tmp_path / 'out' / 'poses'
    proc = _cli('interpolate', tmp_path / 'a.txt', tmp_path / 'b.txt', '--rate', '10', '-o', out,
                '--status-out', tmp_path / 'status')
    assert proc.returncode == 2, proc.stderr
    assert '2 failed' in proc.stderr
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'status').exists()


# A bare Python takes about 10 MB; one importing numpy and distributed soon passes this.
IMPORTING_RSS_BYTES = 40 * 2**20


def _spawned_workers(pid: int) -> list:
    import psutil

    try:
        children = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    found = []
    for child in children:
        try:
            # a worker importing (numpy, distributed): past a bare interpreter's memory
            if (any('spawn_main' in part for part in child.cmdline())
                    and child.memory_info().rss > IMPORTING_RSS_BYTES):
                found.append(child)
        except psutil.Error:
            continue
    return found


def test_ctrl_c_with_jobs_prints_no_worker_traceback(shared_data, tmp_path):
    pytest.importorskip('distributed', reason='--jobs needs dask and distributed')
    pytest.importorskip('psutil', reason='the test finds the workers with psutil')
    inputs = []
    for name in ('a.csv', 'b.csv'):
        (tmp_path / name).write_bytes((shared_data / EUROC).read_bytes())
        inputs.append(str(tmp_path / name))
    out = tmp_path / 'out'
    # A terminal's Ctrl-C: SIGINT to the whole process group, the workers included, while the
    # workers start (they import for seconds): each printed a KeyboardInterrupt traceback.
    proc = subprocess.Popen([str(cli_exe()), 'interpolate', *inputs, '--rate', '100000', '-o',
                             str(out), '--jobs', '2'], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + STAGING_WAIT_S
        while proc.poll() is None and time.monotonic() < deadline and not _spawned_workers(
                proc.pid):
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert err.splitlines() == ['pose-interp: interrupted'], err


def test_evaluate_plot_never_overwrites_its_input(shared_data, tmp_path):
    source = tmp_path / 'gt.txt'
    source.write_bytes((shared_data / FR1).read_bytes())
    before = source.read_bytes()
    _refused(_cli('evaluate', source, '--plot', source, '--force'), 'is the input')
    assert source.read_bytes() == before
    _refused(_cli('evaluate', source, '--plot', tmp_path / 'missing' / 'plot.png'),
             'does not exist')
