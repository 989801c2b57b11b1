"""
Accuracy: the protocols of pose_interp.core.evaluation, and the issue's gates on real recordings.

Gates (issue 3), with the decimate-and-reinterpolate protocol at 10 Hz on EuRoC V1_02 and TUM
fr1_xyz: ``spline`` at most 0.6x ``linear`` RMS translation error and no more RMS rotation error,
and at most 1.1x scipy (``CubicSpline`` + ``RotationSpline``) in both. Noisy protocol (~30 Hz,
2 mm / 0.2 deg per axis): ``smoothing`` with its self-chosen knot spacings at most 0.75x ``linear``
in translation and no more in rotation (also on TUM fr2_desk). ``spline`` passes through its
samples within 1e-9 (on fr2_desk too, across its dropouts).
"""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import pytest

from pose_interp.core import evaluation as ev
from pose_interp.core import so3
from pose_interp.core.errors import (
    ConfigError,
    InvalidPositionError,
    NonMonotonicTimeError,
    NotEnoughDataError,
    ShapeError,
)

RECORDINGS = {
    'euroc_v102': 'euroc_v102/V102_groundtruth.csv',
    'tum_fr1_xyz': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
    'tum_fr2_desk': 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt',
}
# The 10 Hz gates are stated for these two; the noisy gate holds "on every recording", and
# fr2_desk adds 185 real dropouts to it.
CLEAN_GATE_RECORDINGS = ('euroc_v102', 'tum_fr1_xyz')
NOISY_GATE_RECORDINGS = ('euroc_v102', 'tum_fr1_xyz', 'tum_fr2_desk')
# Baseline figures of the issue (linear / scipy), measured on a prototype: (mm, deg).
REFERENCE = {
    'euroc_v102': {'linear': (1.400, 0.154), 'scipy': (0.158, 0.078)},
    'tum_fr1_xyz': {'linear': (0.858, 0.282), 'scipy': (0.338, 0.256)},
}
# The reference figures are given to 3 or 4 digits.
REFERENCE_RTOL = 0.005
SPLINE_VS_LINEAR_TRANSLATION = 0.6
SPLINE_VS_SCIPY = 1.1
SMOOTHING_VS_LINEAR_TRANSLATION = 0.75
SAMPLE_HIT_TOLERANCE = 1e-9
NOISE_SEED = 0


@functools.lru_cache(maxsize=None)
def _load(path: str):
    from pose_interp.io.trajectory_files import read_trajectory

    with warnings.catch_warnings():
        # fr2_desk and some estimates have repeated stamps; the reader drops and warns.
        warnings.simplefilter('ignore')
        return read_trajectory(path)


def _recording(shared_data, name):
    return _load(str(shared_data / RECORDINGS[name]))


@functools.lru_cache(maxsize=None)
def _study(path: str, methods: tuple[str, ...]):
    tr = _load(path)
    return ev.by_method(ev.decimate_study(tr.t_ns, tr.p_xyz, tr.q_xyzw,
                                          rate_hz=ev.STUDY_RATE_HZ, methods=methods))


def _describe(r: ev.MethodAccuracy) -> str:
    return (f'{r.method}: {r.rms_translation_m * 1e3:.4f} mm '
            f'{math.degrees(r.rms_rotation_rad):.4f} deg')


# --- the protocol on synthetic data -----------------------------------------------------------

def _synthetic(n=400, dt_ns=10_000_000, jitter_ns=0, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=np.int64) * dt_ns + 1_700_000_000_000_000_000
    if jitter_ns:
        t = t + rng.integers(-jitter_ns, jitter_ns + 1, n)
    ts = (t - t[0]) / 1e9
    p = np.stack([np.sin(ts), np.cos(0.7 * ts), 0.1 * ts], axis=1)
    q = so3.exp(np.stack([0.3 * np.sin(0.5 * ts), 0.2 * ts, 0.1 * np.cos(ts)], axis=1))
    return t, p, q


def test_split_every_and_rate():
    t, _, _ = _synthetic(n=101)
    split = ev.decimation_split(t, every=10)
    np.testing.assert_array_equal(split.kept, np.arange(0, 101, 10))
    assert split.spacing_ns == 100_000_000
    assert split.held_out.shape[0] == 101 - 11
    assert not np.isin(split.held_out, split.kept).any()
    assert split.dropout_brackets == 0 and split.excluded == 0
    by_rate = ev.decimation_split(t, rate_hz=10.0)
    np.testing.assert_array_equal(by_rate.kept, split.kept)
    assert ev.decimation_split(t, rate_hz=30.0).every == 3


def test_split_excludes_dropout_brackets_only():
    t, _, _ = _synthetic(n=200)
    # The source loses 0.5 s (50 samples) between indices 100 and 150.
    t = np.concatenate([t[:100], t[150:]])
    split = ev.decimation_split(t, every=10)
    t_kept = t[split.kept]
    long = np.diff(t_kept) > 1.5 * split.spacing_ns
    assert split.dropout_brackets == int(long.sum()) == 1
    j = int(np.flatnonzero(long)[0])
    in_dropout = (t > t_kept[j]) & (t < t_kept[j + 1])
    assert split.excluded == int(in_dropout.sum()) == 9
    assert not in_dropout[split.held_out].any()
    # Every other non-kept sample inside the span is held out; those after the last kept one
    # are outside the span.
    after = int(np.count_nonzero(t > t_kept[-1]))
    assert after == 9
    assert split.held_out.shape[0] + split.excluded + split.kept.shape[0] + after == t.shape[0]


def test_split_single_lost_sample_is_not_a_dropout():
    t, _, _ = _synthetic(n=100)
    t = np.delete(t, 45)
    split = ev.decimation_split(t, every=10)
    assert split.dropout_brackets == 0
    assert split.excluded == 0


def test_split_validation():
    t, _, _ = _synthetic(n=50)
    with pytest.raises(ConfigError, match='exactly one of every and rate_hz'):
        ev.decimation_split(t)
    with pytest.raises(ConfigError, match='exactly one'):
        ev.decimation_split(t, every=2, rate_hz=10.0)
    with pytest.raises(ConfigError, match='every must be an integer >= 2, got 0'):
        ev.decimation_split(t, every=0)
    with pytest.raises(ConfigError, match='nothing is held out'):
        ev.decimation_split(t, every=1)
    with pytest.raises(ConfigError, match=r'rate_hz=100.*100 Hz recording'):
        ev.decimation_split(t, rate_hz=100)
    with pytest.raises(ConfigError, match='rate_hz must be a positive number, got -1'):
        ev.decimation_split(t, rate_hz=-1)
    with pytest.raises(ConfigError, match='dropout_factor'):
        ev.decimation_split(t, every=2, dropout_factor=0.9)
    with pytest.raises(NotEnoughDataError, match='keeps 3'):
        ev.decimation_split(t[:30], every=10)
    with pytest.raises(NonMonotonicTimeError, match=r't_ns\[5\]'):
        ev.decimation_split(np.concatenate([t[:5], t[4:]]), every=2)


def test_study_input_validation():
    t, p, q = _synthetic(n=50)
    with pytest.raises(ShapeError, match='integer'):
        ev.decimate_study(t / 1e9, p, q, every=5, methods=[])
    with pytest.raises(ShapeError, match=r'p_xyz must have shape \(50, 3\)'):
        ev.decimate_study(t, p[:-1], q, every=5, methods=[])
    bad = p.copy()
    bad[7, 2] = np.nan
    with pytest.raises(InvalidPositionError, match=r'p_xyz\[7\]'):
        ev.decimate_study(t, bad, q, every=5, methods=[])
    with pytest.raises(ConfigError, match='no methods'):
        ev.decimate_study(t, p, q, every=5, methods=[], include_scipy=False)
    with pytest.raises(ConfigError, match='not evaluated'):
        ev.decimate_study(t, p, q, every=5, methods=[], method_options={'spline': {}})
    with pytest.raises(ConfigError, match='sigma_p_m'):
        ev.noisy_study(t, p, q, sigma_p_m=-1.0, methods=[])


def test_pose_errors_sign_blind_and_nan():
    q = so3.exp(np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 1.0]]))
    q_est = q * np.array([[-1.0], [1.0]])
    q_est[1] = so3.compose(q[1], so3.exp(np.array([0.0, 0.02, 0.0])))
    p = np.zeros((2, 3))
    p_est = np.array([[0.0, 0.003, 0.004], [np.nan, np.nan, np.nan]])
    trans, rot = ev.pose_errors(p_est, q_est, p, q)
    assert trans[0] == pytest.approx(0.005)
    assert rot[0] < 1e-12 and rot[1] == pytest.approx(0.02)
    summary = ev.summarize('x', np.array([1, 2]), trans, rot)
    assert summary.evaluated == 1 and summary.missing == 1
    assert summary.rms_translation_m == pytest.approx(0.005)
    assert summary.max_rotation_rad < 1e-12


def test_scipy_baseline_exact_on_cubic_translation():
    # A cubic polynomial is reproduced exactly by a not-a-knot cubic spline.
    t = np.arange(60, dtype=np.int64) * 37_000_000
    ts = t / 1e9
    p = np.stack([ts ** 3 - ts, 2 * ts ** 2, -ts], axis=1)
    q = so3.exp(np.outer(ts, [0.0, 0.0, 0.5]))
    r = ev.by_method(ev.decimate_study(t, p, q, every=4, methods=[]))['scipy']
    assert r.evaluated == 42 and r.missing == 0
    assert r.rms_translation_m < 1e-9
    # A constant-rate rotation is reproduced by RotationSpline.
    assert r.max_rotation_rad < 1e-9


def test_noise_model_and_seed():
    t, p, q = _synthetic(n=20_000, dt_ns=1_000_000)
    rng = np.random.default_rng(3)
    p_n, q_n = ev.add_pose_noise(p, q, 0.002, math.radians(0.2), rng)
    dp = p_n - p
    assert np.std(dp, axis=0) == pytest.approx([0.002] * 3, rel=0.05)
    # Right-multiplied: the body-frame rotation vector has the given per-axis sigma.
    dr = so3.log(so3.between(q, q_n))
    assert np.std(dr, axis=0) == pytest.approx([math.radians(0.2)] * 3, rel=0.05)
    a = ev.noisy_study(t, p, q, methods=[], seed=5)[0]
    b = ev.noisy_study(t, p, q, methods=[], seed=5)[0]
    c = ev.noisy_study(t, p, q, methods=[], seed=6)[0]
    assert a.rms_translation_m == b.rms_translation_m
    assert a.rms_translation_m != c.rms_translation_m


def test_linear_is_exact_on_linear_motion():
    t = np.arange(100, dtype=np.int64) * 10_000_000
    ts = t / 1e9
    p = np.outer(ts, [1.0, -2.0, 0.5])
    q = so3.exp(np.outer(ts, [0.3, 0.1, -0.2]))
    results = ev.by_method(ev.decimate_study(t, p, q, every=5, methods=['linear'],
                                             include_scipy=False))
    lin = results['linear']
    assert lin.missing == 0 and lin.evaluated == 100 - 20 - 4
    assert lin.max_translation_m < 1e-12 and lin.max_rotation_rad < 1e-12


def test_method_options_reach_the_method():
    t, p, q = _synthetic(n=120)
    # A max_gap_s below the decimated spacing leaves no run to evaluate on: every pose missing.
    r = ev.decimate_study(t, p, q, every=10, methods=['linear'], include_scipy=False,
                          method_options={'linear': {'max_gap_s': 0.05}})[0]
    assert r.evaluated == 0 and r.missing == r.t_ns.shape[0] > 0
    assert math.isnan(r.rms_translation_m)


# --- the gates on the shared recordings -------------------------------------------------------

@pytest.mark.parametrize('name', CLEAN_GATE_RECORDINGS)
def test_baselines_reproduce_reference(shared_data, name):
    results = _study(str(shared_data / RECORDINGS[name]), ('linear',))
    for method, (mm, deg) in REFERENCE[name].items():
        r = results[method]
        assert r.missing == 0
        assert r.rms_translation_m * 1e3 == pytest.approx(mm, rel=REFERENCE_RTOL), _describe(r)
        assert math.degrees(r.rms_rotation_rad) == pytest.approx(deg, rel=REFERENCE_RTOL), (
            _describe(r))


@pytest.mark.parametrize('name', CLEAN_GATE_RECORDINGS)
def test_spline_accuracy_gates(shared_data, name):
    results = _study(str(shared_data / RECORDINGS[name]), ('linear', 'spline'))
    spline, linear, scipy = results['spline'], results['linear'], results['scipy']
    report = '; '.join(_describe(r) for r in (spline, linear, scipy))
    assert spline.missing == 0, report
    assert spline.rms_translation_m <= SPLINE_VS_LINEAR_TRANSLATION * linear.rms_translation_m, (
        report)
    assert spline.rms_rotation_rad <= linear.rms_rotation_rad, report
    assert spline.rms_translation_m <= SPLINE_VS_SCIPY * scipy.rms_translation_m, report
    assert spline.rms_rotation_rad <= SPLINE_VS_SCIPY * scipy.rms_rotation_rad, report


@pytest.mark.parametrize('name', NOISY_GATE_RECORDINGS)
def test_smoothing_noisy_gate(shared_data, name):
    tr = _recording(shared_data, name)
    results = ev.by_method(ev.noisy_study(tr.t_ns, tr.p_xyz, tr.q_xyzw, seed=NOISE_SEED,
                                          methods=('linear', 'smoothing'), include_scipy=False))
    smoothing, linear = results['smoothing'], results['linear']
    report = '; '.join(_describe(r) for r in (smoothing, linear))
    assert smoothing.missing == 0, report
    assert smoothing.rms_translation_m <= (
        SMOOTHING_VS_LINEAR_TRANSLATION * linear.rms_translation_m), report
    assert smoothing.rms_rotation_rad <= linear.rms_rotation_rad, report


@pytest.mark.parametrize('name', sorted(RECORDINGS))
def test_spline_hits_its_samples(shared_data, name):
    tr = _recording(shared_data, name)
    kept = ev.decimation_split(tr.t_ns, rate_hz=ev.STUDY_RATE_HZ).kept
    max_m, max_rad = ev.sample_hit_error(tr.t_ns[kept], tr.p_xyz[kept], tr.q_xyzw[kept],
                                         'spline')
    assert max_m <= SAMPLE_HIT_TOLERANCE
    assert max_rad <= SAMPLE_HIT_TOLERANCE


def test_rigid_alignment_recovers_a_transform(rng):
    p = rng.normal(size=(50, 3))
    q = so3.exp(np.array([0.4, -1.2, 2.0]))
    t = np.array([1.0, -2.0, 0.5])
    q_fit, t_fit = ev.rigid_alignment(p, so3.rotate(q, p) + t)
    assert float(so3.angle_between(q_fit, q)) < 1e-12
    np.testing.assert_allclose(t_fit, t, atol=1e-12)
    with pytest.raises(NotEnoughDataError, match='at least 3 points'):
        ev.rigid_alignment(p[:2], p[:2])
    with pytest.raises(ShapeError):
        ev.rigid_alignment(p, p[:, :2])


def test_trajectory_error_of_a_moved_copy_is_zero():
    t, p, q = _synthetic(n=300)
    g = so3.exp(np.array([0.0, 0.3, 0.1]))
    t_est = t[5:-5:3] + 3_000_000
    spline_truth = ev.method_poses('linear', t, p, q, t_est)[0]
    p_est = so3.rotate(g, spline_truth) + np.array([5.0, 0.0, -1.0])
    err = ev.trajectory_error(t_est, p_est, t, p, q, truth_method='linear')
    assert err.matched == t_est.shape[0]
    assert err.rms_translation_m < 1e-9
    # A bent copy is not: the error is what no rigid motion explains.
    bent = p_est + np.outer(np.linspace(0.0, 1.0, t_est.shape[0]) ** 2, [0.0, 0.0, 0.01])
    bent_err = ev.trajectory_error(t_est, bent, t, p, q, truth_method='linear')
    assert bent_err.rms_translation_m > 1e-4
