"""
Many inputs in one ``pose-interp interpolate`` run: serial against ``--jobs 2`` on Dask.

1. 16 inputs (the eight real recordings of test/test_cli_batch.py, each linked twice) at
   ``--rate HZ``: a loop of 16 one-input processes (what a user's script does today), one serial
   batch (``--jobs 1``, in-process, no Dask), and ``--jobs 2`` (a LocalCluster of 2 worker
   processes started by the command). Target: ``--jobs 2`` >= 1.5x the serial batch on 2 idle
   cores. The outputs of all three are compared byte for byte.
2. The Dask path's own cost on 16 tiny inputs (``--rate 1``): against the serial batch, with a
   cluster started by the command (start-up included) and with one already running
   (``--scheduler``, start-up excluded); per input and in total.

The worker processes are spawned and re-import the main module: everything runs under
``if __name__ == '__main__'``. Run: ``.venv/bin/python benchmarks/bench_fleet.py [--rate HZ]
[--repeat R]``. The machine is shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get('POSE_INTERP_DATA', REPO.parent / 'shared' / 'data'))
EXE = Path(sys.executable).parent / 'pose-interp'
FLEET = {
    'fr1_gt.txt': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
    'fr1_slam.txt': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt',
    'fr2_desk.txt': 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt',
    'euroc_gt.csv': 'euroc_v102/V102_groundtruth.csv',
    'euroc_est.txt': 'euroc_v102/V102.txt',
    'evo.bag': 'evo_ros_example_bag/ROS_example.bag',
    'evo_rosbag2': 'evo_ros_example_bag/derived/ROS_example_mcap',
    'evo_bare.mcap': 'evo_ros_example_bag/derived/ROS_example_mcap/ROS_example_mcap.mcap',
}
COMMON = ('--topic', 'groundtruth', '--allow-partial', '--quiet')
TARGET_SPEEDUP = 1.5
RUN_TIMEOUT_S = 900


def make_fleet(folder: Path) -> Path:
    folder.mkdir()
    for copy in ('a', 'b'):
        for name, rel in FLEET.items():
            stem, dot, suffix = name.partition('.')
            (folder / f'{stem}_{copy}{dot}{suffix}').symlink_to(DATA / rel)
    return folder


def timed(args: list[str]) -> float:
    start = time.perf_counter()
    proc = subprocess.run([str(EXE), *args], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f'bench_fleet: {" ".join(args[:3])} ... exited {proc.returncode}:\n'
                         f'{proc.stderr[-2000:]}')
    return wall


def outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def best(values: list[float]) -> str:
    return f'{min(values):7.2f} s (median {statistics.median(values):6.2f})'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate', type=float, default=200.0, help='stamps per second of input')
    parser.add_argument('--repeat', type=int, default=2)
    args = parser.parse_args()
    if not EXE.exists():
        raise SystemExit(f'bench_fleet: {EXE} not installed (make setup)')
    if not DATA.is_dir():
        raise SystemExit(f'bench_fleet: no shared data at {DATA}')
    import distributed

    print(f'bench_fleet: 16 inputs, --rate {args.rate:g}; {os.cpu_count()} cores, load average '
          f'{" ".join(f"{v:.2f}" for v in os.getloadavg())} at start')
    with tempfile.TemporaryDirectory(prefix='bench_fleet_') as tmp_name:
        tmp = Path(tmp_name)
        fleet = make_fleet(tmp / 'fleet')
        inputs = sorted(fleet.iterdir())
        rate = ('--rate', f'{args.rate:g}')
        loop, serial, jobs2 = [], [], []
        for r in range(args.repeat):
            out_loop = tmp / f'loop{r}'
            out_loop.mkdir()
            start = time.perf_counter()
            for path in inputs:
                stem = path.name if path.is_dir() else path.stem
                # One input: --topic only for the bags (a batch applies it to those alone).
                common = COMMON if path.suffix in ('.bag', '.mcap') or path.is_dir() else (
                    COMMON[2:])
                timed(['interpolate', str(path), *rate, *common, '-o',
                       str(out_loop / f'{stem}.txt')])
            loop.append(time.perf_counter() - start)
            serial.append(timed(['interpolate', str(fleet), *rate, *COMMON, '-o',
                                 str(tmp / f'serial{r}')]))
            jobs2.append(timed(['interpolate', str(fleet), *rate, *COMMON, '-o',
                                str(tmp / f'jobs{r}'), '--jobs', '2']))
            runs = {'loop': outputs(out_loop), 'serial': outputs(tmp / f'serial{r}'),
                    '--jobs 2': outputs(tmp / f'jobs{r}')}
            differ = sorted({name for got in runs.values() for name in got
                             if len({run.get(name) for run in runs.values()}) > 1})
            if differ:
                raise SystemExit(f'bench_fleet: outputs differ between the loop, serial and '
                                 f'--jobs 2: {", ".join(differ)}')
        speedup = min(serial) / min(jobs2)
        print('\n1. 16 inputs, outputs identical in all three')
        print(f'   loop of 16 processes (today)   {best(loop)}')
        print(f'   serial batch (--jobs 1)        {best(serial)}   '
              f'{min(loop) / min(serial):5.2f}x the loop')
        print(f'   --jobs 2 (LocalCluster)        {best(jobs2)}   {speedup:5.2f}x serial '
              f'(target >= {TARGET_SPEEDUP}x on 2 idle cores: '
              f'{"met" if speedup >= TARGET_SPEEDUP else "NOT met"})')

        tiny = ('--rate', '1')
        t_serial, t_jobs, t_sched = [], [], []
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           host='127.0.0.1', dashboard_address=None,
                                           silence_logs=logging.ERROR)
        try:
            for r in range(args.repeat):
                t_serial.append(timed(['interpolate', str(fleet), *tiny, *COMMON, '-o',
                                       str(tmp / f'tiny_serial{r}')]))
                t_jobs.append(timed(['interpolate', str(fleet), *tiny, *COMMON, '-o',
                                     str(tmp / f'tiny_jobs{r}'), '--jobs', '2']))
                t_sched.append(timed(['interpolate', str(fleet), *tiny, *COMMON, '-o',
                                      str(tmp / f'tiny_sched{r}'), '--scheduler',
                                      cluster.scheduler_address]))
        finally:
            cluster.close()
        n = len(inputs)
        with_start = (min(t_jobs) - min(t_serial)) / n
        without = (min(t_sched) - min(t_serial)) / n
        print('\n2. Dask overhead, 16 tiny inputs (--rate 1)')
        print(f'   serial batch                   {best(t_serial)}')
        print(f'   --jobs 2 (cluster started)     {best(t_jobs)}   '
              f'{with_start * 1e3:+7.1f} ms per input over serial (start-up included)')
        print(f'   --scheduler (cluster running)  {best(t_sched)}   '
              f'{without * 1e3:+7.1f} ms per input over serial')
        print(f'   cluster start-up and shut-down about {min(t_jobs) - min(t_sched):.2f} s a run')
    print(f'\nload average at end {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
