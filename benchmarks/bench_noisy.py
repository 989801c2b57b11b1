"""
Noisy sources: every registered method offline and live, beside scipy GCV and linear, in one run.

Protocol (issue 18): a recording's ground truth decimated to about 30 Hz
(``evaluation.decimation_split``), 2 mm / 0.2 deg of Gaussian noise per axis on the kept samples
(``evaluation.add_pose_noise``, seeded), scored against the clean truth.

- Offline: each method built once on all noisy samples, evaluated at the held-out truth stamps.
  Anchors: scipy ``make_smoothing_spline`` (GCV) per axis on the positions over the whole run;
  rotations per axis on ``log(R_c^-1 R_k)`` over windows of 60 samples (tangent space at the
  window's middle sample, each stamp answered by the window whose middle third holds it).
- Live: samples appended one by one (``PoseSpline.append``, as the node does); after each
  append the pose at the newest sample and 10, 30 and 100 ms behind it. Anchor: at each new
  sample, ``make_smoothing_spline`` per axis over the last 60 samples (rotations in the tangent
  space at the window's middle sample), evaluated at the lag. Scored from the 60th sample on.
  Per-append cost: median over the run (load average printed beside it).
- NEES: each method built with the samples' true noise covariance (``covariance=``), asked
  ``with_covariance=True`` at ``NEES_STAMPS`` held-out stamps (evenly picked): the mean of
  ``e^T C^-1 e`` over them divided by 6 (1 is consistent; the error in the contract's order
  ``[p_true - p, log(R_true R^T)]``).
- Real estimates (fr1_xyz RGBD-SLAM ~30 Hz, the EuRoC 10 Hz estimate): relative pose error over
  0.1 s and 0.5 s against the ground truth, each method's curve through the estimate evaluated
  at the truth stamps, beside linear's.

Usage::

    .venv/bin/python benchmarks/bench_noisy.py [--data ../shared/data] [--methods a,b]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time
import warnings

import numpy as np
from scipy.interpolate import make_smoothing_spline

from pose_interp.core import evaluation as ev
from pose_interp.core import so3
from pose_interp.core.methods import known_methods
from pose_interp.core.spline import PoseSpline

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / 'shared' / 'data'
RECORDINGS = [
    ('EuRoC V1_02', 'euroc_v102/V102_groundtruth.csv', 'euroc_v102/V102.txt'),
    ('TUM fr1_xyz', 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
     'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt'),
]
LAGS_S = (0.0, 0.01, 0.03, 0.1)
WINDOW = 60
SEED = 0
RPE_DELTAS_S = (0.1, 0.5)
NEES_STAMPS = 300
GCV = 'scipy GCV'


def load(path: Path):
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        return read_trajectory(path)


def _gcv(x, y, x_eval):
    return np.stack([make_smoothing_spline(x, y[:, a])(x_eval) for a in range(y.shape[1])], 1)


def gcv_window(t_s, p, q, t_eval):
    """The causal anchor's fit of one window: positions and rotations at ``t_eval``."""
    c = q[t_s.shape[0] // 2]
    r = so3.log(so3.between(np.repeat(c[None], t_s.shape[0], 0), q))
    out_r = _gcv(t_s, r, t_eval)
    return _gcv(t_s, p, t_eval), so3.compose(np.repeat(c[None], t_eval.shape[0], 0),
                                             so3.exp(out_r))


def gcv_offline(t_s, p, q, t_eval):
    """Offline anchors: positions over the whole run; rotations by 60-sample windows."""
    pos = _gcv(t_s, p, t_eval)
    rot = np.zeros((t_eval.shape[0], 4))
    n = t_s.shape[0]
    third = WINDOW // 3
    for start in range(0, n, third):
        lo = max(0, min(start - third, n - WINDOW))
        hi = min(n, lo + WINDOW)
        # The stamps in this window's middle third (the first and last windows take the ends).
        a = t_s[start] if start > 0 else -np.inf
        b = t_s[start + third] if start + third < n else np.inf
        sel = (t_eval >= a) & (t_eval < b)
        if sel.any():
            _, rot[sel] = gcv_window(t_s[lo:hi], p[lo:hi], q[lo:hi], t_eval[sel])
    return pos, rot


def noisy_samples(tr):
    split = ev.decimation_split(tr.t_ns, rate_hz=ev.NOISY_RATE_HZ)
    k = split.kept
    p, q = ev.add_pose_noise(tr.p_xyz[k], tr.q_xyzw[k], ev.NOISY_SIGMA_P_M, ev.NOISY_SIGMA_R_RAD,
                             np.random.default_rng(SEED))
    return split, tr.t_ns[k], p, so3.make_continuous(q)


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def offline(tr, split, t_ns, p, q, methods):
    t_eval = tr.t_ns[split.held_out]
    pt, qt = tr.p_xyz[split.held_out], tr.q_xyzw[split.held_out]
    rows = {}
    for name in methods:
        try:
            pe, qe = PoseSpline(t_ns, p, q, method=name)(t_eval)
        except Exception as err:  # noqa: BLE001 - a missing or broken method is reported
            rows[name] = f'skipped: {type(err).__name__}: {err}'
            continue
        ok = np.all(np.isfinite(pe), axis=1)
        rows[name] = (rms(np.linalg.norm(pe[ok] - pt[ok], axis=1)),
                      rms(so3.angle_between(qe[ok], qt[ok])))
    t0 = t_ns[0]
    pe, qe = gcv_offline((t_ns - t0) / 1e9, p, q, (t_eval - t0) / 1e9)
    rows[GCV] = (rms(np.linalg.norm(pe - pt, axis=1)), rms(so3.angle_between(qe, qt)))
    return rows


def nees(tr, split, t_ns, p, q, methods):
    """Mean NEES / 6 per method at NEES_STAMPS held-out stamps, the true noise as covariance."""
    pick = np.linspace(0, split.held_out.shape[0] - 1, NEES_STAMPS).astype(int)
    held = split.held_out[pick]
    t_eval, pt, qt = tr.t_ns[held], tr.p_xyz[held], tr.q_xyzw[held]
    var = [ev.NOISY_SIGMA_P_M ** 2] * 3 + [ev.NOISY_SIGMA_R_RAD ** 2] * 3
    cov = np.repeat(np.diag(var)[None], t_ns.shape[0], 0)
    rows = {}
    for name in methods:
        try:
            spline = PoseSpline(t_ns, p, q, method=name, covariance=cov)
            pe, qe, ce = spline(t_eval, with_covariance=True)
        except Exception as err:  # noqa: BLE001
            rows[name] = f'skipped: {type(err).__name__}: {err}'
            continue
        e = np.concatenate([pt - pe, so3.log(so3.compose(qt, so3.inverse(qe)))], 1)
        ok = np.all(np.isfinite(ce), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
        if not ok.any():
            rows[name] = 'no covariance'
            continue
        value = np.einsum('ka,ka->k', e[ok], np.linalg.solve(ce[ok], e[ok][..., None])[..., 0])
        rows[name] = float(np.mean(value)) / 6.0
    return rows


def live(truth, t_ns, p, q, methods):
    lag_ns = np.array([int(round(x * 1e9)) for x in LAGS_S], dtype=np.int64)
    rows = {}
    for name in list(methods) + [GCV]:
        err_p = np.full((t_ns.shape[0], len(LAGS_S)), np.nan)
        err_r = np.full_like(err_p, np.nan)
        cost = []
        try:
            spline = None if name == GCV else PoseSpline(t_ns[:1], p[:1], q[:1], method=name)
            for k in range(1, t_ns.shape[0]):
                if spline is not None:
                    start = time.perf_counter()
                    spline.append(int(t_ns[k]), p[k], q[k])
                    cost.append(time.perf_counter() - start)
                if k + 1 < WINDOW:
                    continue
                te = t_ns[k] - lag_ns
                if spline is None:
                    lo = k + 1 - WINDOW
                    ts = (t_ns[lo:k + 1] - t_ns[lo]) / 1e9
                    pe, qe = gcv_window(ts, p[lo:k + 1], q[lo:k + 1], (te - t_ns[lo]) / 1e9)
                else:
                    pe, qe = spline(te)
                pt, qt = truth(te)
                err_p[k] = np.linalg.norm(pe - pt, axis=1)
                err_r[k] = so3.angle_between(qe, qt)
        except Exception as err:  # noqa: BLE001
            rows[name] = f'skipped: {type(err).__name__}: {err}'
            continue
        ok = np.isfinite(err_p[:, 0])
        rows[name] = (np.sqrt(np.nanmean(err_p[ok] ** 2, 0)),
                      np.sqrt(np.nanmean(err_r[ok] ** 2, 0)),
                      float(np.nanmax(err_r[ok])),
                      float(np.median(cost)) if cost else float('nan'))
    return rows


def relative_pose_error(tr_true, est, methods):
    """RPE (translation m, rotation rad RMS) over each delta, per method, at the truth stamps."""
    rows = {}
    t_est = est.t_ns
    inside = (tr_true.t_ns > t_est[0]) & (tr_true.t_ns < t_est[-1])
    t = tr_true.t_ns[inside]
    pt, qt = tr_true.p_xyz[inside], tr_true.q_xyzw[inside]
    for name in methods:
        try:
            pe, qe = PoseSpline(t_est, est.p_xyz, est.q_xyzw, method=name)(t)
        except Exception as err:  # noqa: BLE001
            rows[name] = f'skipped: {type(err).__name__}: {err}'
            continue
        out = []
        for delta in RPE_DELTAS_S:
            j = np.searchsorted(t, t + int(delta * 1e9))
            i = np.flatnonzero(j < t.shape[0])
            j = j[i]
            ok = np.all(np.isfinite(pe[i]), 1) & np.all(np.isfinite(pe[j]), 1)
            i, j = i[ok], j[ok]
            # Relative motion in the first pose's frame, estimate against truth.
            d_e = so3.rotate(so3.inverse(qe[i]), pe[j] - pe[i])
            d_t = so3.rotate(so3.inverse(qt[i]), pt[j] - pt[i])
            r_e = so3.between(qe[i], qe[j])
            r_t = so3.between(qt[i], qt[j])
            out.append((rms(np.linalg.norm(d_e - d_t, axis=1)), rms(so3.angle_between(r_e, r_t))))
        rows[name] = out
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--data', type=Path, default=DEFAULT_DATA)
    parser.add_argument('--methods', default=','.join(known_methods()))
    parser.add_argument('--no-live', action='store_true')
    parser.add_argument('--recordings', default=None,
                        help='comma-separated titles (default: all), e.g. "TUM fr1_xyz"')
    args = parser.parse_args(argv)
    methods = [m for m in args.methods.split(',') if m]
    for m in methods:
        if m not in known_methods():
            print(f'method {m} is not registered here: skipped')
    methods = [m for m in methods if m in known_methods()]
    print(f'load average at start: {open("/proc/loadavg").read().split()[:3]}')
    for title, rel, est_rel in RECORDINGS:
        if args.recordings and title not in args.recordings.split(','):
            continue
        tr = load(args.data / rel)
        split, t_ns, p, q = noisy_samples(tr)
        print(f'\n## {title}: {t_ns.shape[0]} noisy samples at ~{ev.NOISY_RATE_HZ:g} Hz\n')
        off = offline(tr, split, t_ns, p, q, methods)
        lin, anc = off.get('linear'), off[GCV]
        print('### offline (held-out truth stamps)\n')
        print('| method | RMS trans (mm) | RMS rot (deg) | trans vs GCV | rot vs GCV '
              '| rot vs linear |')
        print('|---|---:|---:|---:|---:|---:|')
        for name, row in off.items():
            if isinstance(row, str):
                print(f'| {name} | {row} |||||')
                continue
            vs_lin = f'{row[1] / lin[1]:.2f}x' if isinstance(lin, tuple) else ''
            print(f'| {name} | {row[0] * 1e3:.3f} | {np.degrees(row[1]):.4f} | '
                  f'{row[0] / anc[0]:.3f}x | {row[1] / anc[1]:.3f}x | {vs_lin} |')
        rows = nees(tr, split, t_ns, p, q, methods)
        print(f'\n### NEES / 6 at {NEES_STAMPS} held-out stamps (true noise covariance given)\n')
        print('| method | mean NEES / 6 |')
        print('|---|---:|')
        for name, row in rows.items():
            print(f'| {name} | {row if isinstance(row, str) else f"{row:.2f}"} |')
        if not args.no_live:
            truth = PoseSpline(tr.t_ns, tr.p_xyz, tr.q_xyzw, method='linear')
            rows = live(truth, t_ns, p, q, methods)
            anc = rows[GCV]
            load_now = open('/proc/loadavg').read().split()[:3]
            print(f'\n### live (lags {", ".join(f"{x * 1e3:g}" for x in LAGS_S)} ms; '
                  f'load average {" ".join(load_now)})\n')
            print('| method | RMS trans (mm) | RMS rot (deg) | trans vs causal GCV '
                  '| rot vs causal GCV | max rot (deg) | append median (us) |')
            print('|---|---|---|---|---|---:|---:|')
            for name, row in rows.items():
                if isinstance(row, str):
                    print(f'| {name} | {row} ||||||')
                    continue
                fmt = ' / '.join
                print(f'| {name} | {fmt(f"{x * 1e3:.2f}" for x in row[0])} | '
                      f'{fmt(f"{np.degrees(x):.3f}" for x in row[1])} | '
                      f'{fmt(f"{a / b:.2f}" for a, b in zip(row[0], anc[0]))} | '
                      f'{fmt(f"{a / b:.2f}" for a, b in zip(row[1], anc[1]))} | '
                      f'{np.degrees(row[2]):.2f} | {row[3] * 1e6:.0f} |')
        est = load(args.data / est_rel)
        rpe = relative_pose_error(tr, est, methods)
        print(f'\n### real estimate {est_rel}: relative pose error over '
              f'{" and ".join(f"{d:g} s" for d in RPE_DELTAS_S)}\n')
        print('| method | ' + ' | '.join(f'{d:g} s trans (mm) | {d:g} s rot (deg)'
                                         for d in RPE_DELTAS_S) + ' |')
        print('|---|' + '---:|' * (2 * len(RPE_DELTAS_S)))
        for name, row in rpe.items():
            if isinstance(row, str):
                print(f'| {name} | {row} |')
                continue
            print(f'| {name} | ' + ' | '.join(f'{a * 1e3:.2f} | {np.degrees(b):.3f}'
                                             for a, b in row) + ' |')
        sys.stdout.flush()
    print(f'\nload average at end: {open("/proc/loadavg").read().split()[:3]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
