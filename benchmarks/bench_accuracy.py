"""
Accuracy benchmark: every registered method beside tf2-style linear and scipy, in one run.

For each shared recording it prints the decimate-and-reinterpolate table (RMS and max
translation and rotation error at the held-out stamps, see ``pose_interp.core.evaluation``), then
the noisy-protocol table (~30 Hz, 2 mm / 0.2 deg per axis, seeded), the fr1_xyz RGBD-SLAM
estimate's trajectory error raw and smoothed, and saves two figures:
``docs/img/rotation_log_space.png`` (R(t) in log space for a window of EuRoC V1_02: samples,
linear, spline) and ``docs/img/error_over_time.png`` (per-stamp error of linear, spline, scipy).

Usage::

    .venv/bin/python benchmarks/bench_accuracy.py [--data ../shared/data] [--no-plots]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time
import warnings

import numpy as np

from pose_interp.core import evaluation as ev
from pose_interp.core import so3
from pose_interp.core.errors import PoseInterpError
from pose_interp.core.methods import known_methods

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data'
IMG_DIR = REPO / 'docs' / 'img'

# name, path under the data folder, times file (KITTI), decimation: ('rate', hz) or ('every', k)
RECORDINGS = [
    ('EuRoC V1_02', 'euroc_v102/V102_groundtruth.csv', None, ('rate', 10.0)),
    ('TUM fr1_xyz', 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt', None,
     ('rate', 10.0)),
    ('TUM fr2_desk', 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt', None, ('rate', 10.0)),
    # KITTI is recorded at ~9.65 Hz: 10 Hz decimation would keep everything, so keep every 2nd
    # sample (~4.8 Hz) and score the other half.
    ('KITTI 00', 'kitti_00/KITTI_00_gt.txt', 'kitti_00/KITTI_00_gt_times.txt', ('every', 2)),
]
NOISY_RECORDINGS = ('EuRoC V1_02', 'TUM fr1_xyz', 'TUM fr2_desk')
SLAM_ESTIMATE = 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt'
NOISE_SEED = 0
# Window of the log-space plot (s from the start of EuRoC V1_02): a fast turn.
LOG_PLOT_RECORDING = 'EuRoC V1_02'
LOG_PLOT_WINDOW_S = (20.0, 24.0)
LOG_PLOT_ZOOM_S = (21.75, 22.65)
ERROR_PLOT_RECORDING = 'EuRoC V1_02'
ERROR_PLOT_WINDOW_S = 1.0


def moving_rms(t_s: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RMS of ``values`` over consecutive windows of ``ERROR_PLOT_WINDOW_S``, at their centres."""
    ok = np.isfinite(values)
    t_s, values = t_s[ok], values[ok]
    bins = np.floor((t_s - t_s[0]) / ERROR_PLOT_WINDOW_S).astype(int)
    count = np.bincount(bins)
    keep = count > 0
    centres = t_s[0] + (np.arange(count.shape[0]) + 0.5) * ERROR_PLOT_WINDOW_S
    rms = np.sqrt(np.bincount(bins, weights=values ** 2)[keep] / count[keep])
    return centres[keep], rms


def load(data: Path, rel: str, times: str | None):
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        return read_trajectory(data / rel, times_path=(data / times) if times else None)


def study(tr, decimation, methods, noisy=False):
    """Run one method at a time, so that a missing or failing method does not hide the rest."""
    kind, value = decimation
    kwargs = {'rate_hz': value} if kind == 'rate' else {'every': value}
    rows, failures = [], {}
    for name in list(methods) + [ev.SCIPY]:
        start = time.perf_counter()
        try:
            if noisy:
                result = ev.noisy_study(tr.t_ns, tr.p_xyz, tr.q_xyzw, seed=NOISE_SEED,
                                        methods=[name] if name != ev.SCIPY else [],
                                        include_scipy=name == ev.SCIPY)
            else:
                result = ev.decimate_study(tr.t_ns, tr.p_xyz, tr.q_xyzw, **kwargs,
                                           methods=[name] if name != ev.SCIPY else [],
                                           include_scipy=name == ev.SCIPY)
        except PoseInterpError as err:
            failures[name] = f'not available: {type(err).__name__}: {err}'
            continue
        except Exception as err:  # noqa: BLE001 - a broken method is reported, not hidden
            failures[name] = f'FAILED: {type(err).__name__}: {err}'
            continue
        rows.append((result[0], time.perf_counter() - start))
    return rows, failures


def print_table(title, rows, failures):
    by = {r.method: r for r, _ in rows}
    lin, sci = by.get('linear'), by.get(ev.SCIPY)
    print(f'\n### {title}\n')
    print('| method | RMS trans (mm) | max trans (mm) | RMS rot (deg) | max rot (deg) '
          '| trans vs linear | rot vs linear | trans vs scipy | rot vs scipy | missing '
          '| time (s) |')
    print('|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|')
    for r, seconds in rows:
        def ratio(a, b):
            return f'{a / b:.2f}x' if b and math.isfinite(a) and b > 0 else '-'

        print(f'| {r.method} | {r.rms_translation_m * 1e3:.3f} | {r.max_translation_m * 1e3:.2f}'
              f' | {math.degrees(r.rms_rotation_rad):.3f} | {math.degrees(r.max_rotation_rad):.2f}'
              f' | {ratio(r.rms_translation_m, lin.rms_translation_m) if lin else "-"}'
              f' | {ratio(r.rms_rotation_rad, lin.rms_rotation_rad) if lin else "-"}'
              f' | {ratio(r.rms_translation_m, sci.rms_translation_m) if sci else "-"}'
              f' | {ratio(r.rms_rotation_rad, sci.rms_rotation_rad) if sci else "-"}'
              f' | {r.missing} | {seconds:.2f} |')
    for name, why in failures.items():
        print(f'| {name} | {why[:100]} | | | | | | | | | |')


def plot_log_space(tr, path: Path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from pose_interp.core.spline import PoseSpline

    split = ev.decimation_split(tr.t_ns, rate_hz=ev.STUDY_RATE_HZ)
    t_kept = tr.t_ns[split.kept]
    t0 = tr.t_ns[0]
    lo, hi = (t0 + int(s * ev.NS_PER_S) for s in LOG_PLOT_WINDOW_S)
    dense = (tr.t_ns >= lo) & (tr.t_ns <= hi)
    t_dense = tr.t_ns[dense]
    q_ref = tr.q_xyzw[dense][0]

    def log_rel(q):
        # Relative to the window's first pose: small angles, no wrap at pi in a 4 s window.
        return so3.log(so3.between(q_ref, so3.normalize_xyzw(q)))

    curves = {}
    for method in ('linear', 'spline'):
        try:
            spline = PoseSpline(t_kept, tr.p_xyz[split.kept], tr.q_xyzw[split.kept],
                                method=method)
        except PoseInterpError as err:
            print(f'log-space plot: {method} not available ({err})', file=sys.stderr)
            continue
        curves[method] = log_rel(spline.evaluate(t_dense)[1])
    in_window = (t_kept >= lo) & (t_kept <= hi)
    samples = log_rel(tr.q_xyzw[split.kept][in_window])
    truth = log_rel(tr.q_xyzw[dense])

    def secs(t):
        return (t - t0) / 1e9

    fig, axes = plt.subplots(3, 2, figsize=(12, 7.5), sharex='col',
                             gridspec_kw={'width_ratios': [1.6, 1.0]})
    styles = {'linear': dict(color='tab:orange', ls='--', lw=1.4, label='linear (lerp+slerp)'),
              'spline': dict(color='tab:blue', lw=1.6, label='spline (interpolating C2)')}
    zoom_lo, zoom_hi = LOG_PLOT_ZOOM_S
    for col, (x0, x1) in enumerate((LOG_PLOT_WINDOW_S, LOG_PLOT_ZOOM_S)):
        dense_in = (secs(t_dense) >= x0) & (secs(t_dense) <= x1)
        kept_in = (secs(t_kept[in_window]) >= x0) & (secs(t_kept[in_window]) <= x1)
        for k in range(3):
            ax = axes[k, col]
            ax.plot(secs(t_dense)[dense_in], np.degrees(truth[dense_in, k]), color='0.55',
                    lw=3.5, alpha=0.45, label='ground truth, 200 Hz')
            for method, values in curves.items():
                ax.plot(secs(t_dense)[dense_in], np.degrees(values[dense_in, k]),
                        **styles[method])
            ax.plot(secs(t_kept[in_window])[kept_in], np.degrees(samples[kept_in, k]), 'ko',
                    ms=4, label='10 Hz samples (kept)')
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(f'log(R)_{"xyz"[k]} (deg)')
                ax.axvspan(zoom_lo, zoom_hi, color='0.9', zorder=0)
    axes[0, 0].legend(loc='best', fontsize=8, ncol=2)
    axes[0, 0].set_title(f'{LOG_PLOT_RECORDING}: log(R(t_0)^-1 R(t)), t_0 = {secs(lo):.0f} s')
    axes[0, 1].set_title('zoom (shaded): linear kinks at each sample')
    axes[-1, 0].set_xlabel('time (s)')
    axes[-1, 1].set_xlabel('time (s)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f'wrote {path}')


def plot_error_over_time(rows, t0_ns, path: Path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    by = {r.method: r for r, _ in rows}
    shown = [m for m in ('linear', 'spline', ev.SCIPY) if m in by]
    styles = {'linear': dict(color='tab:orange', lw=1.0),
              'spline': dict(color='tab:blue', lw=1.8),
              ev.SCIPY: dict(color='tab:green', lw=1.0, ls='--')}
    fig, (ax_t, ax_r) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for m in shown:
        r = by[m]
        t = (r.t_ns - t0_ns) / 1e9
        label = (f'{m}: RMS {r.rms_translation_m * 1e3:.3f} mm, '
                 f'{math.degrees(r.rms_rotation_rad):.3f} deg')
        ax_t.plot(*moving_rms(t, r.translation_error_m * 1e3), **styles[m], label=label)
        ax_r.plot(*moving_rms(t, np.degrees(r.rotation_error_rad)), **styles[m], label=m)
    for ax, unit in ((ax_t, 'translation error (mm)'), (ax_r, 'rotation error (deg)')):
        ax.set_yscale('log')
        ax.set_ylabel(f'{unit}, {ERROR_PLOT_WINDOW_S:.0f} s RMS')
        ax.grid(alpha=0.3, which='both')
    ax_t.legend(loc='upper right', fontsize=8)
    ax_t.set_title(f'{ERROR_PLOT_RECORDING} decimated to 10 Hz: RMS error at the held-out '
                   f'200 Hz stamps over {ERROR_PLOT_WINDOW_S:.0f} s windows')
    ax_r.set_xlabel('time (s)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f'wrote {path}')


def slam_estimate(data: Path, truth) -> None:
    """
    The shared RGBD-SLAM estimate of fr1_xyz against its ground truth, raw and smoothed.

    Its error after rigid alignment is drift, which no interpolation or smoothing removes; this
    is printed to say so, not tuned to.
    """
    from pose_interp.core.spline import PoseSpline

    est = load(data, SLAM_ESTIMATE, None)
    raw = ev.trajectory_error(est.t_ns, est.p_xyz, truth.t_ns, truth.p_xyz, truth.q_xyzw)
    print(f'\n### TUM fr1_xyz RGBD-SLAM estimate ({len(est.t_ns)} poses, ~30 Hz) against the '
          f'ground truth, after rigid alignment\n')
    print('| estimate | ATE RMS (mm) | ATE max (mm) | matched stamps |')
    print('|---|---:|---:|---:|')
    print(f'| as recorded | {raw.rms_translation_m * 1e3:.2f} | '
          f'{raw.max_translation_m * 1e3:.2f} | {raw.matched} |')
    try:
        p_s, _ = PoseSpline(est.t_ns, est.p_xyz, est.q_xyzw, method='smoothing').evaluate(
            est.t_ns)
    except Exception as err:  # noqa: BLE001 - reported, not hidden
        print(f'| smoothing | FAILED: {type(err).__name__}: {err} | | |')
        return
    ok = np.all(np.isfinite(p_s), axis=1)
    smooth = ev.trajectory_error(est.t_ns[ok], p_s[ok], truth.t_ns, truth.p_xyz, truth.q_xyzw)
    print(f'| smoothing (own spacings) | {smooth.rms_translation_m * 1e3:.2f} | '
          f'{smooth.max_translation_m * 1e3:.2f} | {smooth.matched} |')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--no-plots', action='store_true')
    parser.add_argument('--img-dir', type=Path, default=IMG_DIR)
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f'shared recordings not found at {args.data}', file=sys.stderr)
        return 1
    methods = [m for m in known_methods()]
    print(f'methods: {", ".join(methods)} (+ scipy CubicSpline + RotationSpline)')
    loaded, clean = {}, {}
    for name, rel, times, decimation in RECORDINGS:
        tr = load(args.data, rel, times)
        loaded[name] = tr
        split = ev.decimation_split(
            tr.t_ns, **({'rate_hz': decimation[1]} if decimation[0] == 'rate'
                        else {'every': decimation[1]}))
        rows, failures = study(tr, decimation, methods)
        clean[name] = rows
        print_table(f'{name}: {len(tr.t_ns)} samples, kept every {split.every} '
                    f'({len(split.kept)}), {len(split.held_out)} held out, '
                    f'{split.dropout_brackets} dropout brackets ({split.excluded} stamps '
                    f'excluded)', rows, failures)
    for name in NOISY_RECORDINGS:
        rows, failures = study(loaded[name], ('rate', ev.NOISY_RATE_HZ), methods, noisy=True)
        print_table(f'{name}, noisy protocol: ~{ev.NOISY_RATE_HZ:.0f} Hz, '
                    f'{ev.NOISY_SIGMA_P_M * 1e3:.0f} mm and '
                    f'{math.degrees(ev.NOISY_SIGMA_R_RAD):.1f} deg per axis, seed {NOISE_SEED}',
                    rows, failures)
    slam_estimate(args.data, loaded['TUM fr1_xyz'])
    if not args.no_plots:
        plot_log_space(loaded[LOG_PLOT_RECORDING], args.img_dir / 'rotation_log_space.png')
        plot_error_over_time(clean[ERROR_PLOT_RECORDING], loaded[ERROR_PLOT_RECORDING].t_ns[0],
                             args.img_dir / 'error_over_time.png')
    return 0


if __name__ == '__main__':
    sys.exit(main())
