"""
The ``gp`` method on the issue 18 noisy protocol: offline against scipy's GCV smoothing spline.

Each recording's ground truth is taken at 30 Hz (``evaluation.decimation_split``), 2 mm / 0.2 deg
of noise per axis is added (``evaluation.add_pose_noise``, seed 0), and every method is scored at
the held-out truth stamps. The anchor is scipy ``make_smoothing_spline`` with ``lam=None``
(GCV): per axis over the whole run in translation; in rotation per axis on ``log(R_c^-1 R_k)``
over windows of 60 samples (``R_c`` the window's middle sample; a stamp is answered by the
window whose middle third holds it). Also: the NEES of gp's posterior at the held-out stamps,
and its per-append cost beside ``linear``'s (plain appends, as the node makes them).

Live: the noisy samples appended one by one (as the node does); after each append (every
``LIVE_STRIDE``-th from the 60th on) the pose is asked ``LIVE_LAGS_S`` behind the newest sample
and scored against the ground truth there (the truth's own ``spline`` at 200 / 100 Hz). The
causal anchor at the same moments: scipy's GCV smoothing spline per axis over the last 60
samples (rotations on ``log(R_c^-1 R_k)``, ``R_c`` the window's middle sample).

    .venv/bin/python benchmarks/bench_gp.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
from pathlib import Path
import time
import warnings

import numpy as np
from scipy.interpolate import make_smoothing_spline

from pose_interp.core import evaluation as ev
from pose_interp.core import so3
from pose_interp.core.spline import PoseSpline

RECORDINGS = (
    ('EuRoC V1_02', 'euroc_v102/V102_groundtruth.csv'),
    ('TUM fr1_xyz', 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt'),
)
WINDOW = 60
SEED = 0
LIVE_LAGS_S = (0.0, 0.01, 0.03, 0.1)
LIVE_STRIDE = 3


def load(path: Path):
    from pose_interp.io.trajectory_files import read_trajectory
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        return read_trajectory(path)


def gcv_positions(t_k, p_k, t_q):
    return np.stack([make_smoothing_spline(t_k, p_k[:, a])(t_q) for a in range(3)], axis=1)


def gcv_rotations(t_k, q_k, t_q):
    """The windowed tangent-space GCV anchor (module notes)."""
    n = t_k.shape[0]
    out = np.full((t_q.shape[0], 4), np.nan)
    third = WINDOW // 3
    starts = list(range(0, max(n - WINDOW, 0) + 1, third))
    if starts[-1] != max(n - WINDOW, 0):
        starts.append(max(n - WINDOW, 0))
    for j, s in enumerate(starts):
        e = min(s + WINDOW, n)
        c = s + (e - s) // 2
        lo = t_k[s + third] if j else -np.inf
        hi = t_k[min(s + 2 * third, e - 1)] if j < len(starts) - 1 else np.inf
        sel = (t_q >= lo) & (t_q < hi)
        if not np.any(sel):
            continue
        rc = q_k[c]
        y = so3.log(so3.compose(so3.inverse(rc)[None], q_k[s:e]))
        fit = np.stack([make_smoothing_spline(t_k[s:e], y[:, a])(t_q[sel]) for a in range(3)],
                       axis=1)
        out[sel] = so3.compose(rc[None], so3.exp(fit))
    return out


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def study(name, tr):
    t, p, q = tr.t_ns, tr.p_xyz, so3.make_continuous(tr.q_xyzw)
    split = ev.decimation_split(t, rate_hz=ev.NOISY_RATE_HZ)
    kept, held = split.kept, split.held_out
    pn, qn = ev.add_pose_noise(p[kept], q[kept], ev.NOISY_SIGMA_P_M, ev.NOISY_SIGMA_R_RAD,
                               np.random.default_rng(SEED))
    qn = so3.make_continuous(qn)
    t0 = t[kept][0]
    tk = (t[kept] - t0) / 1e9
    th = (t[held] - t0) / 1e9
    inside = (th > tk[0]) & (th < tk[-1])
    held, th = held[inside], th[inside]
    rows = {}
    start = time.perf_counter()
    lin = PoseSpline(t[kept], pn, qn, method='linear')
    rows['linear'] = lin.evaluate(t[held])
    start = time.perf_counter()
    gp = PoseSpline(t[kept], pn, qn, method='gp')
    gp_build_s = time.perf_counter() - start
    rows['gp'] = gp.evaluate(t[held])
    rows['scipy GCV'] = (gcv_positions(tk, pn, th), gcv_rotations(tk, qn, th))
    print(f'\n### {name}: {kept.size} noisy samples at 30 Hz, {held.size} held-out stamps '
          f'(gp batch build {gp_build_s:.2f} s)\n')
    print('| method | RMS trans (mm) | trans vs GCV | RMS rot (deg) | rot vs GCV |')
    print('|---|---:|---:|---:|---:|')
    ref = rows['scipy GCV']
    ref_t = rms(np.linalg.norm(ref[0] - p[held], axis=1))
    ref_r = rms(so3.angle_between(ref[1], q[held]))
    for m, (pe, qe) in rows.items():
        et = rms(np.linalg.norm(pe - p[held], axis=1))
        er = rms(so3.angle_between(qe, q[held]))
        print(f'| {m} | {1e3 * et:.3f} | {et / ref_t:.3f} | {np.degrees(er):.4f} '
              f'| {er / ref_r:.3f} |')
    # NEES of the posterior at the held-out stamps (estimated noise, no covariance given).
    seg = gp._runs[0].seg if len(gp._runs) == 1 else None
    if seg is not None:
        x = (t[held] - gp.origin_ns) / 1e9
        pe, qe = seg.evaluate(x)
        c = seg.covariance(x)
        err = np.concatenate([p[held] - pe, so3.log(so3.compose(q[held], so3.inverse(qe)))],
                             axis=1)
        nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(c), err)
        print(f'\ngp NEES at held-out stamps: mean {np.mean(nees):.2f} (dimension 6); '
              f'noise estimated sigma_p {1e3 * np.sqrt(seg.noise_var[0]):.2f} mm, sigma_r '
              f'{np.degrees(np.sqrt(seg.noise_var[1])):.3f} deg, qc {seg.qc[0]:.3g} m^2/s^3, '
              f'{seg.qc[1]:.3g} rad^2/s^3')
    live(name, tr, t[kept], pn, qn)
    return t[kept], pn, qn


def live(name, tr, t_ns, pn, qn):
    truth = PoseSpline(tr.t_ns, tr.p_xyz, tr.q_xyzw, method='spline')
    gp = PoseSpline(t_ns[:2], pn[:2], qn[:2], method='gp')
    lin = PoseSpline(t_ns[:2], pn[:2], qn[:2], method='linear')
    err = {m: {lag: ([], []) for lag in LIVE_LAGS_S} for m in ('linear', 'gp', 'anchor')}
    tk = (t_ns - t_ns[0]) / 1e9
    for k in range(2, t_ns.size):
        gp.append(int(t_ns[k]), pn[k], qn[k])
        lin.append(int(t_ns[k]), pn[k], qn[k])
        if k < WINDOW or k % LIVE_STRIDE:
            continue
        s = k + 1 - WINDOW
        rc = qn[s + WINDOW // 2]
        y = so3.log(so3.compose(so3.inverse(rc)[None], qn[s:k + 1]))
        fits_p = [make_smoothing_spline(tk[s:k + 1], pn[s:k + 1, a]) for a in range(3)]
        fits_r = [make_smoothing_spline(tk[s:k + 1], y[:, a]) for a in range(3)]
        for lag in LIVE_LAGS_S:
            stamp = int(t_ns[k]) - int(round(lag * 1e9))
            x = (stamp - t_ns[0]) / 1e9
            pt, qt = truth(np.array([stamp]))
            if not np.isfinite(pt[0, 0]):    # the truth has a gap there (TUM's dropouts)
                continue
            answers = {'linear': lin(np.array([stamp])), 'gp': gp(np.array([stamp])),
                       'anchor': (np.array([[f(x) for f in fits_p]]),
                                  so3.compose(rc[None], so3.exp(np.array([[f(x)
                                                                          for f in fits_r]]))))}
            for m, (pe, qe) in answers.items():
                err[m][lag][0].append(float(np.linalg.norm(pe[0] - pt[0])))
                err[m][lag][1].append(float(so3.angle_between(qe[0], qt[0])))
    print(f'\n{name} live (every {LIVE_STRIDE}rd sample from the {WINDOW}th):\n')
    print('| lag (ms) | linear trans (mm) | gp trans (mm) | anchor trans (mm) | gp / anchor '
          '| linear rot (deg) | gp rot (deg) | anchor rot (deg) | gp / anchor | gp max rot '
          '(deg) |')
    print('|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|')
    for lag in LIVE_LAGS_S:
        tr_ = {m: rms(err[m][lag][0]) for m in err}
        ro_ = {m: rms(err[m][lag][1]) for m in err}
        print(f'| {1e3 * lag:.0f} | {1e3 * tr_["linear"]:.3f} | {1e3 * tr_["gp"]:.3f} '
              f'| {1e3 * tr_["anchor"]:.3f} | {tr_["gp"] / tr_["anchor"]:.3f} '
              f'| {np.degrees(ro_["linear"]):.4f} | {np.degrees(ro_["gp"]):.4f} '
              f'| {np.degrees(ro_["anchor"]):.4f} | {ro_["gp"] / ro_["anchor"]:.3f} '
              f'| {np.degrees(max(err["gp"][lag][1])):.3f} |')


def append_cost(t_ns, p, q, n=400):
    """Per append and per pose through ``PoseSpline``, plain appends as the node makes them."""
    out = {}
    cases = (('linear', {}), ('gp', {}), ('gp relinearize', {'gp_relinearize': True}))
    for label, opts in cases:
        method = label.split()[0]
        sp = PoseSpline(t_ns[:1100], p[:1100], q[:1100], method=method, **opts)
        ta, t4, t1 = [], [], []
        for k in range(1100, 1100 + n):
            pk, qk = tuple(p[k].tolist()), tuple(q[k].tolist())
            s = time.perf_counter()
            sp.append(int(t_ns[k]), pk, qk)
            ta.append(time.perf_counter() - s)
            s = time.perf_counter()
            for lag in LIVE_LAGS_S:
                sp(int(t_ns[k]) - int(round(lag * 1e9)))
            t4.append(time.perf_counter() - s)
            s = time.perf_counter()
            sp(int(t_ns[k]) - 50_000_000)
            t1.append(time.perf_counter() - s)
        out[label] = (1e6 * np.median(ta), 1e6 * np.percentile(ta, 99), 1e6 * np.median(t4),
                      1e6 * np.median(t1))
    print('\n| method | append median (us) | append p99 (us) | the 4 live poses after it (us) '
          '| one more pose (us) |')
    print('|---|---:|---:|---:|---:|')
    for m, (a, b, c, d) in out.items():
        print(f'| {m} | {a:.1f} | {b:.1f} | {c:.1f} | {d:.1f} |')
    print(f'load average: {open("/proc/loadavg").read().split()[:3]}')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--data', type=Path,
                        default=Path(__file__).resolve().parents[1] / '..' / 'shared' / 'data')
    parser.add_argument('--cost-only', action='store_true',
                        help='only the per-append and per-pose costs (EuRoC samples)')
    args = parser.parse_args(argv)
    print(f'load average: {open("/proc/loadavg").read().split()[:3]}')
    if args.cost_only:
        tr = load(args.data / RECORDINGS[0][1])
        split = ev.decimation_split(tr.t_ns, rate_hz=ev.NOISY_RATE_HZ)
        pn, qn = ev.add_pose_noise(tr.p_xyz[split.kept], tr.q_xyzw[split.kept],
                                   ev.NOISY_SIGMA_P_M, ev.NOISY_SIGMA_R_RAD,
                                   np.random.default_rng(SEED))
        append_cost(tr.t_ns[split.kept], pn, so3.make_continuous(qn))
        return 0
    first = None
    for name, rel in RECORDINGS:
        kept = study(name, load(args.data / rel))
        first = first or kept
    append_cost(*first)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
