#!/usr/bin/env python3
"""
Covariances through the interpolation: how good the first-order propagation is, and its cost.

Prints, in one run:

1. ``linear`` (lerp + slerp): the first-order covariance (``core.covariance.bracket_covariance``)
   against a Monte Carlo of ``--draws`` draws of both samples, at several bracket fractions, for
   a small and a moderate covariance, rotations far from the identity: the largest relative
   error of an entry (normalised by the two standard deviations) and the Frobenius one; beside
   the naive ``(1 - s)^2 C0 + s^2 C1`` (the bracket weights on the covariances, no rotation
   Jacobians) against the same draws;
2. every interpolating method: what the bracket propagation (their default) ignores. Positions
   are linear in the sample positions for these methods, so ``sum_k w_k(t)^2`` is the exact
   variance factor of independent samples of equal variance; beside the bracket's
   ``(1 - s)^2 + s^2``. Rotations: a Monte Carlo through the method itself (``--method-draws``
   splines built from perturbed samples), its rotation covariance against the bracket's;
3. cost: one sample appended with a covariance against one without (the node's per-sample
   path), a diagonal and a full covariance; one pose with and without ``with_covariance``;
4. every method's own propagation (``Segment.covariance`` overrides) against a Monte Carlo of
   ``--draws`` draws of all the samples through the method itself, before (the bracket formula,
   the base class's) and after;
5. the query cost per method: one pose, 1000 and 100 000 stamps, without a covariance, with the
   bracket formula (before) and with the method's own (after), in the same run.

With ``--before REF`` sections 3 and 5 run first on revision ``REF`` (extracted with
``git archive`` and built, in a child process; ``benchmarks/_before.py``), then on this tree,
in the same run.

Usage::

    .venv/bin/python benchmarks/bench_covariance.py [--draws 10000] [--method-draws 400]
        [--sections 1,2,3,4,5] [--before main]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time

from _before import bench_tree, extracted, run_child
import numpy as np

# the tree measured: this one, or --before's revision (in a child process)
sys.path.insert(0, str(bench_tree()))

from pose_interp.core import so3  # noqa: E402
from pose_interp.core.methods import segment_class  # noqa: E402
from pose_interp.core.methods.base import Segment  # noqa: E402
from pose_interp.core.spline import PoseSpline  # noqa: E402

METHODS = ('linear', 'spline', 'shoemake', 'cumulative', 'kernel-cubic', 'kernel-quartic', 'se3')
STEP_NS = 100_000_000
FRACTIONS = (0.1, 0.25, 0.5, 0.8)


def _cov(rng, sigma_p, sigma_r):
    scale = np.array([sigma_p] * 3 + [sigma_r] * 3)
    a = rng.normal(size=(6, 6))
    corr = a @ a.T / 6.0 + 0.2 * np.eye(6)
    return corr * np.outer(scale, scale)


def _perturb(rng, p, q, cov, draws):
    d = rng.multivariate_normal(np.zeros(6), cov, size=draws)
    return p + d[:, :3], so3.compose(so3.exp(d[:, 3:]), np.broadcast_to(q, (draws, 4)))


def _left_error(p_true, q_true, p, q):
    return np.concatenate([p_true - p, so3.log(so3.compose(q_true, so3.inverse(q)))], axis=-1)


def _rel_entry(got, want):
    d = np.sqrt(np.diagonal(want))
    return float(np.max(np.abs(got - want) / np.outer(d, d)))


def _rel_fro(got, want):
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def linear_monte_carlo(draws: int) -> None:
    print(f'1. linear: first order vs Monte Carlo ({draws} draws); naive (1-s)^2 C0 + s^2 C1')
    print('   sigma_p  sigma_r     s   first order: entry  Frobenius   naive: entry  Frobenius')
    t = np.array([0, 2 * STEP_NS], dtype=np.int64)
    p = np.array([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1]])
    q = so3.make_continuous(so3.exp(np.array([[1.0, -0.6, 0.5], [1.4, -0.2, 0.9]])))
    for sigma_p, sigma_r in ((0.002, 0.003), (0.05, 0.08), (0.05, 0.2)):
        rng = np.random.default_rng(7)
        c = np.stack([_cov(rng, sigma_p, sigma_r), _cov(rng, sigma_p, sigma_r)])
        spline = PoseSpline(t, p, q, method='linear', covariance=c)
        stamps = np.array([int(s * t[1]) for s in FRACTIONS], dtype=np.int64)
        p_nom, q_nom, want = spline(stamps, with_covariance=True)
        p0, q0 = _perturb(rng, p[0], q[0], c[0], draws)
        p1, q1 = _perturb(rng, p[1], q[1], c[1], draws)
        for k, s in enumerate(FRACTIONS):
            pk = (1.0 - s) * p0 + s * p1
            qk = so3.slerp(q0, q1, np.full(draws, s))
            got = np.cov(_left_error(pk, qk, p_nom[k], q_nom[k]).T)
            naive = (1.0 - s) ** 2 * c[0] + s ** 2 * c[1]
            print(f'   {sigma_p:7.3f}  {sigma_r:7.3f}  {s:4.2f}   {_rel_entry(got, want[k]):17.1%}'
                  f'  {_rel_fro(got, want[k]):9.1%}   {_rel_entry(got, naive):12.1%}'
                  f'  {_rel_fro(got, naive):9.1%}')


def method_limits(method_draws: int) -> None:
    print('2. the bracket propagation per method (21 samples, 10 Hz; bracket 10-11)')
    print('   positions: exact sum w^2 over the bracket (1-s)^2+s^2 (before) and over the'
          " method's own formula (after), at s = 0.25 and 0.5;")
    print(f'   rotations: Monte Carlo ({method_draws} draws, 0.02 rad per axis) trace over'
          " the bracket formula's (before) and the method's own (after)")
    n = 21
    t = np.arange(n, dtype=np.int64) * STEP_NS
    rng = np.random.default_rng(11)
    rv = np.array([1.0, -0.7, 0.4]) + np.cumsum(rng.normal(scale=0.15, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(rv))
    p0 = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    sigma_r = 0.02
    c = np.tile(np.diag([1e-6] * 3 + [sigma_r ** 2] * 3), (n, 1, 1))
    print('   method           pos s=0.25 before/after  pos s=0.5 before/after'
          '   rot s=0.25 before/after  rot s=0.5 before/after')
    for method in METHODS:
        tq = np.array([t[10] + STEP_NS // 4, t[10] + STEP_NS // 2])
        nominal = PoseSpline(t, p0, q, method=method, covariance=c)
        with _bracket_formula(method):
            _, _, before = nominal(tq, with_covariance=True)
        _, q_nom, after = nominal(tq, with_covariance=True)
        pos = []
        for j in range(2):
            w = np.empty(n)
            for k in range(n):
                p = np.zeros((n, 3))
                p[k, 0] = 1.0
                w[k] = PoseSpline(t, p, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                                  method=method)(tq[j:j + 1])[0][0, 0]
            exact = float(np.sum(w ** 2)) * 1e-6
            pos += [exact / before[j, 0, 0], exact / after[j, 0, 0]]
        err = np.empty((method_draws, 2, 3))
        for d in range(method_draws):
            e = rng.normal(scale=sigma_r, size=(n, 3))
            qd = so3.make_continuous(so3.compose(so3.exp(e), q))
            _, qk = PoseSpline(t, p0, qd, method=method)(tq)
            err[d] = so3.log(so3.compose(qk, so3.inverse(q_nom)))
        rot = []
        for j in range(2):
            got = np.trace(np.cov(err[:, j].T))
            rot += [got / np.trace(before[j, 3:, 3:]), got / np.trace(after[j, 3:, 3:])]
        print(f'   {method:15s}  {pos[0]:10.3f} / {pos[1]:5.3f}    {pos[2]:10.3f} / {pos[3]:5.3f}'
              f'    {rot[0]:10.3f} / {rot[1]:5.3f}    {rot[2]:10.3f} / {rot[3]:5.3f}')


@contextlib.contextmanager
def _bracket_formula(method):
    """The code before: the method's covariance is the base class's bracket propagation."""
    cls = segment_class(method)
    # the one-stamp path too (the methods that have their own would bypass the array one)
    names = ('covariance', 'covariance_one')
    own = {name: cls.__dict__.get(name) for name in names}
    for name in names:
        setattr(cls, name, getattr(Segment, name))
    try:
        yield
    finally:
        for name in names:
            if own[name] is None:
                delattr(cls, name)
            else:
                setattr(cls, name, own[name])


def _periodic(n, seed=3):
    """A smooth periodic motion far from the identity, ``n`` jittered stamps over a period."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.08, 0.12, size=n)
    t = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    period = float(np.sum(dt))
    ph = 2.0 * np.pi * t / period
    rv = np.array([1.0, -0.7, 0.4]) + np.stack(
        [0.3 * np.sin(ph), 0.15 * (np.cos(2 * ph) - 1.0), 0.1 * np.sin(3 * ph + 0.3)], axis=1)
    p = np.array([3.0, -2.0, 1.0]) + 0.4 * np.stack(
        [np.cos(ph), np.sin(2 * ph), np.sin(ph + 1.0)], axis=1)
    c = np.stack([_cov(rng, rng.uniform(0.005, 0.02), rng.uniform(0.005, 0.02))
                  for _ in range(n)])
    return rng, t, period, p, _q_of(rv), c


def _q_of(rv):
    return so3.make_continuous(so3.exp(rv))


def methods_monte_carlo(draws: int) -> None:
    n = 24
    print(f'4. every method against a Monte Carlo of {draws} draws of all {n} samples (full 6x6'
          ' covariances, 0.005-0.02 m and rad, rotations 1.3 rad from the identity, jittered'
          ' 10 Hz stamps; the draws as copies of a periodic motion end to end, one build):')
    print('   the largest relative error of a diagonal entry and the Frobenius one over 8 stamps'
          ' in the middle brackets (s = 0.1, 0.25, 0.5, 0.8); before = the bracket formula')
    print('   method                 before: diag  Frobenius   after: diag  Frobenius')
    for method, options in (('spline', {}), ('shoemake', {}), ('kernel-cubic', {}),
                            ('kernel-quartic', {}), ('cumulative', {}),
                            ('cumulative', {'order': 5}), ('se3', {}),
                            ('se3', {'basis': 'bspline'})):
        rng, t, period, p, q, c = _periodic(n)
        mid = n // 2
        x = np.array([t[b] + f * (t[b + 1] - t[b]) for b in (mid - 1, mid) for f in FRACTIONS])
        t_ns = np.round(t * 1e9).astype(np.int64)
        x_ns = np.round(x * 1e9).astype(np.int64)
        spline = PoseSpline(t_ns, p, q, method=method, covariance=c, **options)
        with _bracket_formula(method):
            _, _, before = spline(x_ns, with_covariance=True)
        p_nom, q_nom, after = spline(x_ns, with_covariance=True)
        chol = np.linalg.cholesky(c)
        d = np.einsum('kij,dkj->dki', chol, rng.normal(size=(draws, n, 6)))
        off = np.arange(draws)[:, None] * period
        seg = segment_class(method)(
            (off + t[None]).reshape(-1), (p[None] + d[:, :, :3]).reshape(-1, 3),
            so3.make_continuous(so3.compose(so3.exp(d[:, :, 3:]), q[None]).reshape(-1, 4)),
            **options)
        pe, qe = seg.evaluate((off + x_ns[None] * 1e-9).reshape(-1))
        err = np.concatenate(
            [pe.reshape(draws, -1, 3) - p_nom[None],
             so3.log(so3.compose(qe.reshape(draws, -1, 4), so3.inverse(q_nom)[None]))], axis=-1)
        row = []
        for want in (before, after):
            dg = fro = 0.0
            for j in range(x.size):
                got = np.cov(err[:, j].T)
                dg = max(dg, float(np.max(np.abs(np.diag(got) / np.diag(want[j]) - 1.0))))
                fro = max(fro, _rel_fro(got, want[j]))
            row += [dg, fro]
        name = method + (f' {options}' if options else '')
        print(f'   {name:24s} {row[0]:10.1%} {row[1]:10.1%}   {row[2]:10.1%} {row[3]:10.1%}')


def _median_us(fn, repeats: int = 7, calls: int = 2000) -> float:
    # CPU time of this process: the machine is shared, and waits for a core are not our cost
    runs = []
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(calls):
            fn()
        runs.append((time.process_time() - start) / calls * 1e6)
    return statistics.median(runs)


def cost() -> None:
    print('3. cost, us of CPU time (median of 7 x 2000)')
    rng = np.random.default_rng(5)
    diag = tuple(np.diag([1e-4] * 3 + [1e-5] * 3).reshape(36).tolist())
    full = tuple(_cov(rng, 0.01, 0.01).reshape(36).tolist())
    for method in ('linear', 'spline'):
        row = []
        for cov in (None, diag, full):
            spline = PoseSpline(method=method)
            state = {'t': 0}

            def one(spline=spline, cov=cov, state=state):
                state['t'] += STEP_NS
                t = state['t']
                spline.append(t, (t * 1e-9, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), cov)
            row.append(_median_us(one))
        print(f'   append ({method}): no covariance {row[0]:.2f}, diagonal {row[1]:.2f}, '
              f'full {row[2]:.2f}')
        t_mid = int(1000.5 * STEP_NS)
        pose = _median_us(lambda: spline(t_mid))
        pose_cov = _median_us(lambda: spline(t_mid, with_covariance=True), calls=500)
        stamps = np.arange(1, 1001, dtype=np.int64) * STEP_NS + STEP_NS // 3
        many = _median_us(lambda: spline(stamps, with_covariance=True), 5, 10) / stamps.size
        print(f'   one pose ({method}): {pose:.2f}, with_covariance {pose_cov:.2f}; '
              f'1000 stamps with_covariance {many:.2f} a stamp')


def query_cost() -> None:
    print('5. query cost per method, us of CPU time: 2000 samples at 10 Hz with full covariances;'
          ' one pose (scalar stamp; median of 7 x 200), 1000 stamps (one per 2 brackets; median'
          ' of 3) and 100 000 stamps (50 per bracket; one run) a stamp; no covariance, before'
          " (the bracket formula) and after (the method's own)")
    n = 2000
    rng = np.random.default_rng(9)
    t = np.arange(n, dtype=np.int64) * STEP_NS
    ph = np.arange(n) * 0.05
    q = so3.make_continuous(so3.exp(np.array([1.0, -0.7, 0.4]) + np.stack(
        [0.5 * np.sin(ph), 0.3 * np.cos(0.7 * ph), 0.2 * np.sin(1.3 * ph)], axis=1)))
    p = np.stack([np.cos(ph), np.sin(0.5 * ph), 0.1 * ph], axis=1)
    c = np.stack([_cov(rng, 0.01, 0.01) for _ in range(n)])
    one_t = int(1000.4 * STEP_NS)
    many = np.arange(1, 1001, dtype=np.int64) * 2 * STEP_NS - STEP_NS // 3
    lots = np.sort(rng.integers(0, int(t[-1]), size=100_000))
    print('   method           one: none  before  after   1000: none  before  after'
          '   100000: none  before  after')
    for method in METHODS[1:]:
        spline = PoseSpline(t, p, q, method=method, covariance=c)
        row = [_median_us(lambda: spline(one_t), calls=200)]
        with _bracket_formula(method):
            row.append(_median_us(lambda: spline(one_t, with_covariance=True), calls=200))
        row.append(_median_us(lambda: spline(one_t, with_covariance=True), calls=200))
        for stamps, repeats in ((many, 3), (lots, 1)):
            row.append(_median_us(lambda: spline(stamps), repeats, 1) / stamps.size)
            with _bracket_formula(method):
                row.append(_median_us(lambda: spline(stamps, with_covariance=True), repeats, 1)
                           / stamps.size)
            row.append(_median_us(lambda: spline(stamps, with_covariance=True), repeats, 1)
                       / stamps.size)
        print(f'   {method:15s}  {row[0]:8.1f} {row[1]:7.1f} {row[2]:6.1f}   {row[3]:8.2f}'
              f' {row[4]:7.2f} {row[5]:6.2f}   {row[6]:10.2f} {row[7]:7.2f} {row[8]:6.2f}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--draws', type=int, default=10_000)
    parser.add_argument('--method-draws', type=int, default=400)
    parser.add_argument('--sections', default='1,2,3,4,5',
                        help='which sections to run (comma-separated numbers)')
    parser.add_argument('--before', metavar='REF', default=None,
                        help='also run sections 3 and 5 on revision REF (e.g. main) first, in a '
                             'child process of the same run')
    args = parser.parse_args()
    sections = {int(v) for v in args.sections.split(',') if v}
    print(f'pose_interp covariance benchmark (load average {" ".join(map(str, os.getloadavg()))})'
          f' on {os.path.dirname(os.path.dirname(os.path.dirname(so3.__file__)))}')
    if args.before:
        with extracted(args.before) as tree:
            if tree is not None:
                wanted = ','.join(str(v) for v in sorted(sections & {3, 5}))
                out = run_child(__file__, ['--sections', wanted], tree)
                if out is not None:
                    print(f'--- before: {args.before} ---')
                    print(out.rstrip())
                    print('--- after: this tree ---')
    for number, run in ((1, lambda: linear_monte_carlo(args.draws)),
                        (2, lambda: method_limits(args.method_draws)), (3, cost),
                        (4, lambda: methods_monte_carlo(args.draws)), (5, query_cost)):
        if number in sections:
            run()
    print(f'load average {" ".join(map(str, os.getloadavg()))} at the end')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
