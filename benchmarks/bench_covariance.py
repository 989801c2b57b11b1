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
   path), a diagonal and a full covariance; one pose with and without ``with_covariance``.

Usage::

    .venv/bin/python benchmarks/bench_covariance.py [--draws 10000] [--method-draws 400]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from pose_interp.core import so3
from pose_interp.core.spline import PoseSpline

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
    print('   positions: exact sum w^2 / bracket (1-s)^2+s^2, at s = 0.25 and 0.5;'
          f' rotations: Monte Carlo ({method_draws} draws, 0.02 rad per axis) trace ratio')
    n = 21
    t = np.arange(n, dtype=np.int64) * STEP_NS
    rng = np.random.default_rng(11)
    rv = np.array([1.0, -0.7, 0.4]) + np.cumsum(rng.normal(scale=0.15, size=(n, 3)), axis=0)
    q = so3.make_continuous(so3.exp(rv))
    p0 = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    sigma_r = 0.02
    c = np.tile(np.diag([1e-6] * 3 + [sigma_r ** 2] * 3), (n, 1, 1))
    print('   method           pos s=0.25  pos s=0.5   rot s=0.25  rot s=0.5')
    for method in METHODS:
        pos = []
        for s in (0.25, 0.5):
            tq = np.array([t[10] + int(s * STEP_NS)])
            w = np.empty(n)
            for k in range(n):
                p = np.zeros((n, 3))
                p[k, 0] = 1.0
                w[k] = PoseSpline(t, p, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                                  method=method)(tq)[0][0, 0]
            pos.append(float(np.sum(w ** 2)) / ((1.0 - s) ** 2 + s ** 2))
        rot = []
        tq = np.array([t[10] + STEP_NS // 4, t[10] + STEP_NS // 2])
        nominal = PoseSpline(t, p0, q, method=method, covariance=c)
        _, q_nom, want = nominal(tq, with_covariance=True)
        err = np.empty((method_draws, 2, 3))
        for d in range(method_draws):
            e = rng.normal(scale=sigma_r, size=(n, 3))
            qd = so3.make_continuous(so3.compose(so3.exp(e), q))
            _, qk = PoseSpline(t, p0, qd, method=method)(tq)
            err[d] = so3.log(so3.compose(qk, so3.inverse(q_nom)))
        for j in range(2):
            got = np.cov(err[:, j].T)
            rot.append(float(np.trace(got) / np.trace(want[j, 3:, 3:])))
        print(f'   {method:15s}  {pos[0]:9.3f}  {pos[1]:9.3f}   {rot[0]:9.3f}  {rot[1]:9.3f}')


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--draws', type=int, default=10_000)
    parser.add_argument('--method-draws', type=int, default=400)
    args = parser.parse_args()
    print(f'pose_interp covariance benchmark (load average {" ".join(map(str, os.getloadavg()))})')
    linear_monte_carlo(args.draws)
    method_limits(args.method_draws)
    cost()
    print(f'load average {" ".join(map(str, os.getloadavg()))} at the end')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
