/*
 * The per-append window refit of the ``smoothing`` method (pose_interp/core/methods/smoothing.py
 * documents the model; ``_RotationFit.solve`` and ``_solve_positions`` are this file's numpy
 * reference, ``SmoothingSegment._refit_window_numpy`` the reference of the whole step). The
 * window holds a dozen controls, so its normal equations are solved dense (Cholesky) where the
 * numpy reference uses a banded solver: the same system, equal to rounding. Only the C API of
 * Python is used (the buffer protocol for arrays), so one build serves every numpy version.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The thresholds of so3.py: below them the closed forms lose digits and the series are used. */
#define SMALL_ANGLE_RAD 1e-6
#define JACOBIAN_SERIES_BELOW_RAD 1e-4

#include "quaternion.h"
/* Levenberg-Marquardt damping relative to the mean diagonal (smoothing.LM_DAMPING). */
#define LM_DAMPING 1e-9
/* Gauss-Newton: stop when the cost no longer decreases by this fraction (GN_COST_TOLERANCE). */
#define GN_COST_TOLERANCE 1e-10

/* o = a^-1 b for unit quaternions. */
static void qbetween(const double *a, const double *b, double *o)
{
    double ai[4] = {-a[0], -a[1], -a[2], a[3]};
    qmul(ai, b, o);
}

static void qmatrix(const double *q, double *m)
{
    double x = q[0], y = q[1], z = q[2], w = q[3];
    double xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
    double wx = w * x, wy = w * y, wz = w * z;
    m[0] = 1.0 - 2.0 * (yy + zz); m[1] = 2.0 * (xy - wz);       m[2] = 2.0 * (xz + wy);
    m[3] = 2.0 * (xy + wz);       m[4] = 1.0 - 2.0 * (xx + zz); m[5] = 2.0 * (yz - wx);
    m[6] = 2.0 * (xz - wy);       m[7] = 2.0 * (yz + wx);       m[8] = 1.0 - 2.0 * (xx + yy);
}

/* J_r(phi) = I - a K + b K^2 and J_r^-1(phi) = I + K / 2 + c K^2 (so3.py's coefficients). */
static void jacobians(const double *v, double *jr, double *jr_inv)
{
    double t = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), t2 = t * t, a, b, c;
    if (t < JACOBIAN_SERIES_BELOW_RAD) {
        a = 0.5 - t2 / 24.0;
        b = 1.0 / 6.0 - t2 / 120.0;
        c = 1.0 / 12.0 + t2 / 720.0;
    } else {
        a = (1.0 - cos(t)) / t2;
        b = (t - sin(t)) / (t2 * t);
        c = 1.0 / t2 - (1.0 + cos(t)) / (2.0 * t * sin(t));
    }
    double k[9] = {0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0}, kk[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            kk[3 * i + j] = k[3 * i] * k[j] + k[3 * i + 1] * k[3 + j] + k[3 * i + 2] * k[6 + j];
    for (int i = 0; i < 9; i++) {
        double eye = (i % 4 == 0) ? 1.0 : 0.0;
        if (jr)
            jr[i] = eye - a * k[i] + b * kk[i];
        if (jr_inv)
            jr_inv[i] = eye + 0.5 * k[i] + c * kk[i];
    }
}

/*
 * exp(v) and J_r(v) together: one sine and cosine of the half angle serve both (the full
 * angle's by the double-angle formulas), as the per-sample terms need both of every increment.
 */
static void qexp_jr(const double *v, double *q, double *jr)
{
    double t = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), t2 = t * t, a, b;
    double sh = sin(0.5 * t), ch = cos(0.5 * t);
    double k = t < SMALL_ANGLE_RAD ? 0.5 - t2 / 48.0 : sh / t;
    q[0] = v[0] * k;
    q[1] = v[1] * k;
    q[2] = v[2] * k;
    q[3] = ch;
    if (t < JACOBIAN_SERIES_BELOW_RAD) {
        a = 0.5 - t2 / 24.0;
        b = 1.0 / 6.0 - t2 / 120.0;
    } else {
        a = 2.0 * sh * sh / t2;            /* (1 - cos t) / t^2 */
        b = (t - 2.0 * sh * ch) / (t2 * t);  /* (t - sin t) / t^3 */
    }
    double kk00 = -(v[1] * v[1] + v[2] * v[2]), kk11 = -(v[0] * v[0] + v[2] * v[2]);
    double kk22 = -(v[0] * v[0] + v[1] * v[1]);
    double xy = v[0] * v[1], xz = v[0] * v[2], yz = v[1] * v[2];
    jr[0] = 1.0 + b * kk00;       jr[1] = a * v[2] + b * xy;  jr[2] = -a * v[1] + b * xz;
    jr[3] = -a * v[2] + b * xy;   jr[4] = 1.0 + b * kk11;     jr[5] = a * v[0] + b * yz;
    jr[6] = a * v[1] + b * xz;    jr[7] = -a * v[0] + b * yz; jr[8] = 1.0 + b * kk22;
}

/* J_l^-1(phi) = J_r^-1(-phi): J_r^-1(phi) with the sign of the hat(phi) term flipped. */
static void jl_inv_from(const double *v, const double *jr_inv, double *jl_inv)
{
    double k[9] = {0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0};
    for (int i = 0; i < 9; i++)
        jl_inv[i] = jr_inv[i] - k[i];
}

static void mat3(const double *a, const double *b, double *o)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            o[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* o = a b^T */
static void mat3_bt(const double *a, const double *b, double *o)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            o[3 * i + j] = a[3 * i] * b[3 * j] + a[3 * i + 1] * b[3 * j + 1]
                           + a[3 * i + 2] * b[3 * j + 2];
}

/* The span of x among n_ctrl controls (smoothing._spans), minus the degree: the first control. */
static Py_ssize_t span_base(const double *tau, Py_ssize_t n_tau, Py_ssize_t n_ctrl, double x)
{
    Py_ssize_t lo = 0, hi = n_tau;   /* first index with tau > x (side='right') */
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        if (tau[mid] <= x)
            lo = mid + 1;
        else
            hi = mid;
    }
    Py_ssize_t s = lo - 1;
    if (s < 3)
        s = 3;
    if (s > n_ctrl - 1)
        s = n_ctrl - 1;
    return s - 3;
}

/* The four cubic B-spline values at x on the span whose first control is base (Cox-de Boor). */
static void cubic_basis(const double *tau, Py_ssize_t base, double x, double *n)
{
    const double *kn = tau + base + 1;   /* kn[2 + k] is tau_(s + k), s = base + 3 */
    double left[4], right[4];
    for (int j = 1; j <= 3; j++) {
        left[j] = x - kn[3 - j];
        right[j] = kn[2 + j] - x;
    }
    n[0] = 1.0;
    for (int j = 1; j <= 3; j++) {
        double saved = 0.0;
        for (int r = 0; r < j; r++) {
            double temp = n[r] / (right[r + 1] + left[j - r]);
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
}

/* Greville abscissae of the n_ctrl controls (smoothing._greville). */
static void greville(const double *tau, Py_ssize_t n_ctrl, double *g)
{
    for (Py_ssize_t i = 0; i < n_ctrl; i++)
        g[i] = (tau[i + 1] + tau[i + 2] + tau[i + 3]) / 3.0;
}

/*
 * Solve a x = b in place for SPD a (n x n, row-major with row stride lda, overwritten) and
 * nrhs columns of b; 0 when a is not positive definite. a is banded: a[i][j] = 0 for
 * |i - j| > bw, and so is its Cholesky factor, so the loops stay in the band (the sums are
 * those of the dense loops without their zero terms). Only the lower triangle is read.
 */
static int cholesky_solve(double *a, Py_ssize_t lda, double *b, Py_ssize_t n, int nrhs,
                          Py_ssize_t bw)
{
    for (Py_ssize_t j = 0; j < n; j++) {
        Py_ssize_t k0 = j > bw ? j - bw : 0;
        double d = a[j * lda + j];
        for (Py_ssize_t k = k0; k < j; k++)
            d -= a[j * lda + k] * a[j * lda + k];
        if (!(d > 0.0))
            return 0;
        d = sqrt(d);
        a[j * lda + j] = d;
        Py_ssize_t i1 = j + bw + 1 < n ? j + bw + 1 : n;
        for (Py_ssize_t i = j + 1; i < i1; i++) {
            double s = a[i * lda + j];
            for (Py_ssize_t k = i > bw ? i - bw : 0; k < j; k++)
                s -= a[i * lda + k] * a[j * lda + k];
            a[i * lda + j] = s / d;
        }
    }
    for (int r = 0; r < nrhs; r++) {
        for (Py_ssize_t i = 0; i < n; i++) {
            double s = b[i * nrhs + r];
            for (Py_ssize_t k = i > bw ? i - bw : 0; k < i; k++)
                s -= a[i * lda + k] * b[k * nrhs + r];
            b[i * nrhs + r] = s / a[i * lda + i];
        }
        for (Py_ssize_t i = n - 1; i >= 0; i--) {
            double s = b[i * nrhs + r];
            Py_ssize_t k1 = i + bw + 1 < n ? i + bw + 1 : n;
            for (Py_ssize_t k = i + 1; k < k1; k++)
                s -= a[k * lda + i] * b[k * nrhs + r];
            b[i * nrhs + r] = s / a[i * lda + i];
        }
    }
    return 1;
}

static int get_rows(PyObject *obj, Py_buffer *view, Py_ssize_t row, const char *what,
                    Py_ssize_t *rows)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return 0;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0
        || view->len % (row * 8) != 0) {
        PyErr_Format(PyExc_ValueError, "smoothing window: %s must be rows of %zd doubles", what,
                     row);
        PyBuffer_Release(view);
        return 0;
    }
    *rows = view->len / (row * 8);
    return 1;
}

/* Buffers 0..count-1 of obj as rows of row[i] doubles; on failure releases what it took. */
static int get_all(PyObject **obj, Py_buffer *v, const Py_ssize_t *row, const char **names,
                   Py_ssize_t *rows, int count)
{
    for (int i = 0; i < count; i++)
        if (!get_rows(obj[i], &v[i], row[i], names[i], &rows[i])) {
            for (int j = 0; j < i; j++)
                PyBuffer_Release(&v[j]);
            return 0;
        }
    return 1;
}

static void release_all(Py_buffer *v, int count)
{
    for (int i = 0; i < count; i++)
        PyBuffer_Release(&v[i]);
}

/* Increments w_j = log(c_j^-1 c_j+1), with J_r^-1 and J_l^-1 of each (9 doubles each). */
static void increment_terms(const double *c, Py_ssize_t n_ctrl, double *w, double *jri,
                            double *jli)
{
    for (Py_ssize_t j = 0; j + 1 < n_ctrl; j++) {
        double rel[4];
        qbetween(c + 4 * j, c + 4 * (j + 1), rel);
        qlog(rel, w + 3 * j);
        if (jri) {
            jacobians(w + 3 * j, NULL, jri + 9 * j);
            jl_inv_from(w + 3 * j, jri + 9 * j, jli + 9 * j);
        }
    }
}

/*
 * rotation_window(tau, c, t, q, lam, spacing, n_fixed, max_steps, step_tol) -> steps taken
 * Gauss-Newton on the controls c[n_fixed:] (updated in place) against the samples (t, q), with
 * the penalty on the rate differences of the increments, row j (controls j, j+1, j+2) weighted
 * by lam[j] (n_ctrl - 2 doubles); at most max_steps steps, ending early as _RotationFit.solve
 * does (cost no longer decreasing, or a step below step_tol).
 */
static PyObject *rotation_window(PyObject *self, PyObject *args)
{
    PyObject *obj[5];
    double spacing, step_tol;
    Py_ssize_t n_fixed;
    int max_steps;
    if (!PyArg_ParseTuple(args, "OOOOOdnid", &obj[0], &obj[1], &obj[2], &obj[3], &obj[4],
                          &spacing, &n_fixed, &max_steps, &step_tol))
        return NULL;
    static const Py_ssize_t row[5] = {1, 4, 1, 4, 1};
    static const char *names[5] = {"tau", "c", "t", "q", "lam"};
    Py_buffer v[5];
    Py_ssize_t rows[5];
    if (!get_all(obj, v, row, names, rows, 5))
        return NULL;
    const double *tau = v[0].buf, *t = v[2].buf, *q = v[3].buf;
    double *c = v[1].buf;
    const double *lam = v[4].buf;
    Py_ssize_t n_tau = rows[0], n_ctrl = rows[1], m = rows[2];
    if (n_tau != n_ctrl + 3 || rows[3] != m || n_ctrl < 4 || n_fixed < 0 || n_fixed > n_ctrl
        || rows[4] != n_ctrl - 2) {
        release_all(v, 5);
        PyErr_SetString(PyExc_ValueError, "smoothing window: inconsistent shapes");
        return NULL;
    }
    Py_ssize_t n_par = 3 * n_ctrl, n_reg = n_ctrl - 2;
    size_t doubles = (size_t)n_par * n_par + 2 * n_par + 3 * m + 23 * n_ctrl;
    double *mem = malloc(doubles * sizeof(double));
    Py_ssize_t *base = malloc((size_t)(m > 0 ? m : 1) * sizeof(Py_ssize_t));
    if (!mem || !base) {
        free(mem);
        free(base);
        release_all(v, 5);
        return PyErr_NoMemory();
    }
    double *h = mem, *grad = h + n_par * n_par, *step = grad + n_par, *cum = step + n_par;
    double *g = cum + 3 * m, *rate = g + n_ctrl, *w = rate + n_ctrl, *jri = w + 3 * n_ctrl;
    double *jli = jri + 9 * n_ctrl;
    double *cums = cum;   /* the cumulative weights 1..3 of each sample */
    for (Py_ssize_t k = 0; k < m; k++) {
        double b[4];
        base[k] = span_base(tau, n_tau, n_ctrl, t[k]);
        cubic_basis(tau, base[k], t[k], b);
        cums[3 * k + 2] = b[3];
        cums[3 * k + 1] = b[3] + b[2];
        cums[3 * k] = b[3] + b[2] + b[1];
    }
    greville(tau, n_ctrl, g);
    for (Py_ssize_t j = 0; j + 1 < n_ctrl; j++)
        rate[j] = spacing / (g[j + 1] - g[j]);
    double prev_cost = INFINITY;
    int steps = 0;
    for (int it = 0; it < max_steps; it++) {
        increment_terms(c, n_ctrl, w, jri, jli);
        memset(h, 0, (size_t)n_par * n_par * sizeof(double));
        memset(grad, 0, (size_t)n_par * sizeof(double));
        double cost = 0.0;
        for (Py_ssize_t k = 0; k < m; k++) {
            Py_ssize_t b0 = base[k];
            const double *cu = cums + 3 * k;
            double a_q[3][4], a_m[3][9], jr_s[3][9], r[4], tmp[4];
            memcpy(r, c + 4 * b0, sizeof r);
            for (int j = 0; j < 3; j++) {
                double sc[3];
                for (int i = 0; i < 3; i++)
                    sc[i] = cu[j] * w[3 * (b0 + j) + i];
                qexp_jr(sc, a_q[j], jr_s[j]);
                qmul(r, a_q[j], tmp);
                memcpy(r, tmp, sizeof r);
                qmatrix(a_q[j], a_m[j]);
            }
            double rel[4], res[3], jri_r[9], jli_r[9];
            qbetween(r, q + 4 * k, rel);
            qlog(rel, res);
            jacobians(res, NULL, jri_r);
            jl_inv_from(res, jri_r, jli_r);
            /* tail[j] = (A_j .. A_2)^T, tail[3] = I */
            double tail[4][9], de[4][9];
            memset(tail[3], 0, sizeof tail[3]);
            tail[3][0] = tail[3][4] = tail[3][8] = 1.0;
            for (int j = 2; j >= 0; j--)
                mat3_bt(tail[j + 1], a_m[j], tail[j]);
            memcpy(de[0], tail[0], sizeof de[0]);
            memset(de[1], 0, 3 * sizeof de[1]);
            for (int j = 0; j < 3; j++) {
                double sj[9], gg[9], x1[9], x2[9];
                for (int i = 0; i < 9; i++)
                    sj[i] = cu[j] * jr_s[j][i];
                mat3(tail[j + 1], sj, gg);
                mat3(gg, jri + 9 * (b0 + j), x1);
                mat3(gg, jli + 9 * (b0 + j), x2);
                for (int i = 0; i < 9; i++) {
                    de[j + 1][i] += x1[i];
                    de[j][i] -= x2[i];
                }
            }
            /* Jacobian rows (3 x 12): -J_l^-1(res) de, fixed controls' columns zeroed. */
            double jac[3][12];
            for (int blk = 0; blk < 4; blk++) {
                double o[9];
                mat3(jli_r, de[blk], o);
                int is_free = (b0 + blk) >= n_fixed;
                for (int a = 0; a < 3; a++)
                    for (int i = 0; i < 3; i++)
                        jac[a][3 * blk + i] = is_free ? -o[3 * a + i] : 0.0;
            }
            for (int a = 0; a < 3; a++)
                cost += res[a] * res[a];
            Py_ssize_t f0 = 3 * b0;
            for (int i = 0; i < 12; i++) {
                double s = 0.0;
                for (int a = 0; a < 3; a++)
                    s += jac[a][i] * res[a];
                grad[f0 + i] += s;
                for (int j = i; j < 12; j++) {
                    double s2 = 0.0;
                    for (int a = 0; a < 3; a++)
                        s2 += jac[a][i] * jac[a][j];
                    h[(f0 + i) * n_par + f0 + j] += s2;
                }
            }
        }
        for (Py_ssize_t j = 0; j < n_reg; j++) {
            double r0 = rate[j], r1 = rate[j + 1], reg_w = sqrt(lam[j]), res[3], jac[3][9];
            for (int i = 0; i < 3; i++)
                res[i] = reg_w * (r1 * w[3 * (j + 1) + i] - r0 * w[3 * j + i]);
            const double *jl0 = jli + 9 * j, *jr0 = jri + 9 * j;
            const double *jl1 = jli + 9 * (j + 1), *jr1 = jri + 9 * (j + 1);
            for (int a = 0; a < 3; a++)
                for (int i = 0; i < 3; i++) {
                    jac[a][i] = (j >= n_fixed) ? reg_w * r0 * jl0[3 * a + i] : 0.0;
                    jac[a][3 + i] = (j + 1 >= n_fixed)
                        ? -reg_w * (r0 * jr0[3 * a + i] + r1 * jl1[3 * a + i]) : 0.0;
                    jac[a][6 + i] = (j + 2 >= n_fixed) ? reg_w * r1 * jr1[3 * a + i] : 0.0;
                }
            for (int a = 0; a < 3; a++)
                cost += res[a] * res[a];
            Py_ssize_t f0 = 3 * j;
            for (int i = 0; i < 9; i++) {
                double s = 0.0;
                for (int a = 0; a < 3; a++)
                    s += jac[a][i] * res[a];
                grad[f0 + i] += s;
                for (int k2 = i; k2 < 9; k2++) {
                    double s2 = 0.0;
                    for (int a = 0; a < 3; a++)
                        s2 += jac[a][i] * jac[a][k2];
                    h[(f0 + i) * n_par + f0 + k2] += s2;
                }
            }
        }
        if (it > 0 && prev_cost - cost <= GN_COST_TOLERANCE * cost)
            break;
        prev_cost = cost;
        /*
         * Damping relative to the free parameters' mean diagonal. The fixed controls' rows and
         * columns are zero (their Jacobian columns are), so their step is zero and the free
         * block is solved alone (the reference puts 1 on their diagonal: the same steps).
         */
        Py_ssize_t off = 3 * n_fixed, n_free = n_par - off;
        double dsum = 0.0;
        for (Py_ssize_t i = off; i < n_par; i++)
            dsum += h[i * n_par + i];
        double scale = n_free ? dsum / (double)n_free : 1.0;
        if (scale < 1e-12)
            scale = 1e-12;
        for (Py_ssize_t i = 0; i < n_par; i++) {
            step[i] = i < off ? 0.0 : -grad[i];
            if (i >= off)
                h[i * n_par + i] += LM_DAMPING * scale;
            /* The lower triangle from the upper one (only the free block is read). */
            for (Py_ssize_t j = off; j < i; j++)
                h[i * n_par + j] = h[j * n_par + i];
        }
        /* A sample's rows touch four controls (12 parameters): half-bandwidth 11. */
        if (!cholesky_solve(h + off * n_par + off, n_par, step + off, n_free, 1, 11)) {
            free(mem);
            free(base);
            release_all(v, 5);
            PyErr_SetString(PyExc_ArithmeticError, "smoothing window: singular normal matrix");
            return NULL;
        }
        double biggest = 0.0;
        for (Py_ssize_t j = 0; j < n_ctrl; j++) {
            double e[4], o[4];
            qexp(step + 3 * j, e);
            qmul(c + 4 * j, e, o);
            memcpy(c + 4 * j, o, sizeof o);
            for (int i = 0; i < 3; i++)
                if (fabs(step[3 * j + i]) > biggest)
                    biggest = fabs(step[3 * j + i]);
        }
        steps++;
        if (biggest < step_tol)
            break;
    }
    free(mem);
    free(base);
    release_all(v, 5);
    return PyLong_FromLong(steps);
}

/*
 * position_window(tau, c, t, p, lam, spacing, n_fixed)
 * Linear least squares for the position controls c[n_fixed:] (c updated in place), as offsets
 * from the samples' least-squares line, with the penalty on second divided differences, row j
 * weighted by lam[j] (n - 2 doubles).
 */
static PyObject *position_window(PyObject *self, PyObject *args)
{
    PyObject *obj[5];
    double spacing;
    Py_ssize_t n_fixed;
    if (!PyArg_ParseTuple(args, "OOOOOdn", &obj[0], &obj[1], &obj[2], &obj[3], &obj[4],
                          &spacing, &n_fixed))
        return NULL;
    static const Py_ssize_t row[5] = {1, 3, 1, 3, 1};
    static const char *names[5] = {"tau", "c", "t", "p", "lam"};
    Py_buffer v[5];
    Py_ssize_t rows[5];
    if (!get_all(obj, v, row, names, rows, 5))
        return NULL;
    const double *lam = v[4].buf;
    const double *tau = v[0].buf, *t = v[2].buf, *p = v[3].buf;
    double *c = v[1].buf;
    Py_ssize_t n_tau = rows[0], n = rows[1], m = rows[2];
    if (n_tau != n + 3 || rows[3] != m || n < 4 || m < 1 || n_fixed < 0 || n_fixed > n
        || rows[4] != n - 2) {
        release_all(v, 5);
        PyErr_SetString(PyExc_ValueError, "smoothing window: inconsistent shapes");
        return NULL;
    }
    double *mem = malloc(((size_t)n * n + 3 * n + 3 * n + n) * sizeof(double));
    if (!mem) {
        release_all(v, 5);
        return PyErr_NoMemory();
    }
    double *a = mem, *rhs = a + n * n, *line = rhs + 3 * n, *g = line + 3 * n;
    memset(a, 0, ((size_t)n * n + 3 * n) * sizeof(double));
    /* The samples' least-squares line a0 + (t - t0) b1 (constant when the stamps coincide). */
    double t0 = 0.0, a0[3] = {0.0, 0.0, 0.0}, b1[3] = {0.0, 0.0, 0.0}, sxx = 0.0;
    for (Py_ssize_t k = 0; k < m; k++)
        t0 += t[k];
    t0 /= (double)m;
    for (Py_ssize_t k = 0; k < m; k++)
        for (int i = 0; i < 3; i++)
            a0[i] += p[3 * k + i];
    for (int i = 0; i < 3; i++)
        a0[i] /= (double)m;
    for (Py_ssize_t k = 0; k < m; k++) {
        double x = t[k] - t0;
        sxx += x * x;
        for (int i = 0; i < 3; i++)
            b1[i] += x * (p[3 * k + i] - a0[i]);
    }
    for (int i = 0; i < 3; i++)
        b1[i] = sxx > 0.0 ? b1[i] / sxx : 0.0;
    greville(tau, n, g);
    for (Py_ssize_t j = 0; j < n; j++)
        for (int i = 0; i < 3; i++) {
            line[3 * j + i] = a0[i] + (g[j] - t0) * b1[i];
            c[3 * j + i] -= line[3 * j + i];
        }
    for (Py_ssize_t k = 0; k < m; k++) {
        double b[4], y[3];
        Py_ssize_t b0 = span_base(tau, n_tau, n, t[k]);
        cubic_basis(tau, b0, t[k], b);
        for (int i = 0; i < 3; i++) {
            y[i] = p[3 * k + i];
            for (int l = 0; l < 4; l++)
                y[i] -= b[l] * line[3 * (b0 + l) + i];
        }
        for (int l = 0; l < 4; l++) {
            for (int l2 = 0; l2 < 4; l2++)
                a[(b0 + l) * n + b0 + l2] += b[l] * b[l2];
            for (int i = 0; i < 3; i++)
                rhs[3 * (b0 + l) + i] += b[l] * y[i];
        }
    }
    for (Py_ssize_t j = 0; j + 2 < n; j++) {
        double h1 = g[j + 1] - g[j], h2 = g[j + 2] - g[j + 1];
        double d[3] = {spacing / h1, -spacing * (1.0 / h1 + 1.0 / h2), spacing / h2};
        for (int l = 0; l < 3; l++)
            for (int l2 = 0; l2 < 3; l2++)
                a[(j + l) * n + j + l2] += lam[j] * d[l] * d[l2];
    }
    /* The fixed controls: their part moves to the right-hand side; their rows decouple. */
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < n_fixed; j++)
            if (i >= n_fixed)
                for (int r = 0; r < 3; r++)
                    rhs[3 * i + r] -= a[i * n + j] * c[3 * j + r];
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < n; j++)
            if ((i < n_fixed || j < n_fixed) && i != j)
                a[i * n + j] = 0.0;
    double dsum = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (i < n_fixed) {
            a[i * n + i] = 1.0;
            for (int r = 0; r < 3; r++)
                rhs[3 * i + r] = c[3 * i + r];
        }
        dsum += a[i * n + i];
    }
    double scale = dsum / (double)n;
    if (scale < 1e-12)
        scale = 1e-12;
    for (Py_ssize_t i = 0; i < n; i++)
        a[i * n + i] += LM_DAMPING * scale;
    /* A sample's basis touches four controls: half-bandwidth 3. */
    int ok = cholesky_solve(a, n, rhs, n, 3, 3);
    if (ok)
        for (Py_ssize_t j = 0; j < 3 * n; j++)
            c[j] = rhs[j] + line[j];
    free(mem);
    release_all(v, 5);
    if (!ok) {
        PyErr_SetString(PyExc_ArithmeticError, "smoothing window: singular normal matrix");
        return NULL;
    }
    Py_RETURN_NONE;
}

/* increments(c, out): out_j = log(c_j^-1 c_j+1) for the rows of c (smoothing's increments). */
static PyObject *increments(PyObject *self, PyObject *args)
{
    PyObject *obj[2];
    if (!PyArg_ParseTuple(args, "OO", &obj[0], &obj[1]))
        return NULL;
    static const Py_ssize_t row[2] = {4, 3};
    static const char *names[2] = {"c", "out"};
    Py_buffer v[2];
    Py_ssize_t rows[2];
    if (!get_all(obj, v, row, names, rows, 2))
        return NULL;
    if (rows[1] + 1 != rows[0]) {
        release_all(v, 2);
        PyErr_SetString(PyExc_ValueError, "smoothing increments: out needs one row fewer");
        return NULL;
    }
    increment_terms(v[0].buf, rows[0], v[1].buf, NULL, NULL);
    release_all(v, 2);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"rotation_window", rotation_window, METH_VARARGS,
     "Gauss-Newton on a window of the smoothing method's rotation controls (smoothing.py)."},
    {"position_window", position_window, METH_VARARGS,
     "Least squares on a window of the smoothing method's position controls (smoothing.py)."},
    {"increments", increments, METH_VARARGS,
     "Increments log(c_j^-1 c_j+1) of rotation controls."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_smoothing", "Compiled per-append window refit of smoothing.", -1,
    methods,
};

PyMODINIT_FUNC PyInit__smoothing(void)
{
    return PyModule_Create(&module);
}
