/*
 * First-order covariances through a window of samples (pose_interp.core.covariance), compiled.
 *
 * A node answers one pose at a time, and for a window of a dozen samples with full 6x6
 * covariances the plain-Python version (core.covariance.*_one, the reference the tests hold this
 * to) costs 120-145 us a stamp, the numpy one 0.6 ms; an array of stamps paid 8-100 us a stamp
 * in numpy. Here the same arithmetic in C, the loops over many stamps without the GIL. Plain C
 * on the C API of Python (buffers, no numpy headers), no -ffast-math.
 *
 *   not_a_knot(tw, j, out): the not-a-knot weights of one window (not_a_knot_weights_one);
 *       not_a_knot_many(t, k, lo, j, out) of many windows.
 *   transported(w, dx, q, q_curve, ref, cov, skip_weight, out): the transported rotation
 *       Jacobians and the split sum (transported_rotation_jacobians_one,
 *       split_window_covariance_one), the weights w given (dx None) or from the (4, K) weight
 *       polynomials w at dx; a sample without a covariance (all NaN) whose weight is below
 *       skip_weight in size is left out. transported_many(...) for the stamps of a run
 *       (spline's array path), transported_rows(...) for windows of any rows (shoemake).
 *   cumulative_many(q, winc, cov, rows, valid, cum, out): the cumulative form's exact
 *       Jacobians (cumulative_rotation_jacobians) and the split sum, many stamps.
 *   se3_many(q, p, cov, rows, valid, w0, step, out): se3's central-difference Jacobians
 *       (se3._se3_jacobians) and the full sum, many stamps.
 *   bisect(col, x, lo, hi, origin_ns): bisect_right of x over rows lo .. hi of a float64
 *       seconds or int64 nanoseconds column (read as (t - origin_ns) / 1e9).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "buffers.h"
#include <math.h>
#include <string.h>

/* so3.SMALL_ANGLE_RAD and so3.JACOBIAN_SERIES_BELOW_RAD (the tests compare with the Python) */
#define SMALL_ANGLE_RAD 1e-6
#define JACOBIAN_SERIES_BELOW_RAD 1e-4
#define MAX_WINDOW 64

#include "quaternion.h"

/* so3._jacobian_coefficients of one angle */
static void coefficients(double theta, double *a, double *b, double *c)
{
    double t2 = theta * theta;
    if (theta < JACOBIAN_SERIES_BELOW_RAD) {
        *a = 0.5 - t2 / 24.0;
        *b = 1.0 / 6.0 - t2 / 120.0;
        *c = 1.0 / 12.0 + t2 / 720.0;
        return;
    }
    double sn = sin(theta), cs = cos(theta);
    *a = (1.0 - cs) / t2;
    *b = (theta - sn) / (t2 * theta);
    *c = sn != 0.0 ? 1.0 / t2 - (1.0 + cs) / (2.0 * theta * sn) : 1.0 / t2;
}

/* so3.log(q q_ref^-1) for xyzw quaternions */
static void rel_log(const double *q, const double *r, double *v)
{
    double r_inv[4] = {-r[0], -r[1], -r[2], r[3]};
    double d[4];
    qmul(q, r_inv, d);
    qlog(d, v);
}

/* int64 buffer of `count` values (any length when < 0), or -1 with the exception set */
static int get_int64s(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *what)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return -1;
    if (view->itemsize != 8 || !view->format
        || (strcmp(view->format, "q") != 0 && strcmp(view->format, "l") != 0)) {
        PyErr_Format(PyExc_TypeError, "%s must be an int64 buffer", what);
        PyBuffer_Release(view);
        return -1;
    }
    if (count >= 0 && view->len != (Py_ssize_t)(count * 8)) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd int64 values, got %zd", what, count,
                     view->len / 8);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/*
 * The next of a function's buffers: v[*have] from o ('d' float64, 'w' writable float64, 'q'
 * int64; count values, any when < 0), *have counting those taken (to release), or -1 with the
 * exception set.
 */
static int take(Py_buffer *v, int *have, PyObject *o, Py_ssize_t count, const char *what,
                char kind)
{
    int r = kind == 'q' ? get_int64s(o, &v[*have], count, what)
                        : get_doubles(o, &v[*have], count, what, kind == 'w');
    if (r == 0)
        (*have)++;
    return r;
}

static void split_sum(const double *w, double (*m)[9], Py_ssize_t k, const double *cov,
                      const long long *rows, double skip, double *o);

/*
 * Jl^-1(xi_j) of the window's samples q (xyzw, 4 k) seen from the anchor ref: g[j] for j != ref
 * (what depends on the window only, not on the stamp).
 */
static void window_inverse_jacobians(const double *q, Py_ssize_t k, Py_ssize_t ref,
                                     double (*g)[9])
{
    const double *qr = q + 4 * ref;
    for (Py_ssize_t j = 0; j < k; j++) {
        if (j == ref)
            continue;
        double v[3], a, b, c;
        rel_log(q + 4 * j, qr, v);
        double x = v[0], y = v[1], z = v[2];
        double xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
        coefficients(sqrt(xx + yy + zz), &a, &b, &c);
        double gj[9] = {1.0 - c * (yy + zz), 0.5 * z + c * xy, -0.5 * y + c * xz,
                        -0.5 * z + c * xy, 1.0 - c * (xx + zz), 0.5 * x + c * yz,
                        0.5 * y + c * xz, -0.5 * x + c * yz, 1.0 - c * (xx + yy)};
        memcpy(g[j], gj, sizeof gj);
    }
}

/*
 * One stamp: the transported rotation Jacobians of the window's k samples q (xyzw, 4 k) with
 * position weights w, anchored at sample ref, the curve's rotation qc, the window's g
 * (window_inverse_jacobians); then the split sum over the samples' covariances cov (36 k) into
 * o (36). No Python calls (runs without the GIL).
 */
static void window_covariance(const double *w, Py_ssize_t k, const double *q, const double *qc,
                              Py_ssize_t ref, double (*g)[9], const double *cov, double skip,
                              double *o)
{
    double m[MAX_WINDOW][9];
    /* Jl(xi) of the curve's rotation from the anchor */
    double v[3], a, b, c;
    rel_log(qc, q + 4 * ref, v);
    double x = v[0], y = v[1], z = v[2];
    double xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
    coefficients(sqrt(xx + yy + zz), &a, &b, &c);
    double l[9] = {1.0 - b * (yy + zz), -a * z + b * xy, a * y + b * xz,
                   a * z + b * xy, 1.0 - b * (xx + zz), -a * x + b * yz,
                   -a * y + b * xz, a * x + b * yz, 1.0 - b * (xx + yy)};
    double sum[9] = {0.0};
    for (Py_ssize_t j = 0; j < k; j++) {
        if (j == ref)
            continue;
        const double *gj = g[j];
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++) {
                double e = w[j] * (l[3 * r] * gj[s] + l[3 * r + 1] * gj[3 + s]
                                   + l[3 * r + 2] * gj[6 + s]);
                m[j][3 * r + s] = e;
                sum[3 * r + s] += e;
            }
    }
    for (int e = 0; e < 9; e++)
        m[ref][e] = (e % 4 == 0 ? 1.0 : 0.0) - sum[e];
    split_sum(w, m, k, cov, NULL, skip, o);
}

/*
 * sum_k J_k C_k J_k^T for J_k = diag(w_k I, W_k) (core.covariance.split_window_covariance_one):
 * covariances at cov + 36 j, or at cov + 36 rows[j] when rows is not NULL. A sample whose weight
 * and Jacobian are all zero does not count; nor one without a covariance (all NaN) whose weight
 * is below skip in size.
 */
static void split_sum(const double *w, double (*m)[9], Py_ssize_t k, const double *cov,
                      const long long *rows, double skip, double *o)
{
    int used[MAX_WINDOW];
    for (Py_ssize_t j = 0; j < k; j++) {
        const double *cj = cov + 36 * (rows ? rows[j] : j);
        int none = 1;
        for (int e = 0; e < 36 && none; e++)
            none = isnan(cj[e]);
        int zero = w[j] == 0.0;
        for (int e = 0; e < 9 && zero; e++)
            zero = m[j][e] == 0.0;
        used[j] = !(none && fabs(w[j]) < skip) && !zero;
    }
    double p[6] = {0.0}, xs[9] = {0.0}, rr[6] = {0.0};
    for (Py_ssize_t j = 0; j < k; j++) {
        if (!used[j])
            continue;
        const double *cj = cov + 36 * (rows ? rows[j] : j), *mj = m[j];
        double wj = w[j], w2 = wj * wj;
        p[0] += w2 * cj[0];
        p[1] += w2 * cj[1];
        p[2] += w2 * cj[2];
        p[3] += w2 * cj[7];
        p[4] += w2 * cj[8];
        p[5] += w2 * cj[14];
        /* cross block w C_pr W^T */
        for (int r = 0; r < 3; r++) {
            const double *row = cj + 6 * r + 3;
            for (int s = 0; s < 3; s++)
                xs[3 * r + s] += wj * (row[0] * mj[3 * s] + row[1] * mj[3 * s + 1]
                                       + row[2] * mj[3 * s + 2]);
        }
        /* rotation block W C_rr W^T through T = W C_rr */
        double t[9];
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++)
                t[3 * r + s] = mj[3 * r] * cj[21 + s] + mj[3 * r + 1] * cj[27 + s]
                               + mj[3 * r + 2] * cj[33 + s];
        static const int ur[6] = {0, 0, 0, 1, 1, 2}, us[6] = {0, 1, 2, 1, 2, 2};
        for (int e = 0; e < 6; e++) {
            const double *tr = t + 3 * ur[e], *ms = mj + 3 * us[e];
            rr[e] += tr[0] * ms[0] + tr[1] * ms[1] + tr[2] * ms[2];
        }
    }
    const double full[36] = {
        p[0], p[1], p[2], xs[0], xs[1], xs[2],
        p[1], p[3], p[4], xs[3], xs[4], xs[5],
        p[2], p[4], p[5], xs[6], xs[7], xs[8],
        xs[0], xs[3], xs[6], rr[0], rr[1], rr[2],
        xs[1], xs[4], xs[7], rr[1], rr[3], rr[4],
        xs[2], xs[5], xs[8], rr[2], rr[4], rr[5]};
    memcpy(o, full, sizeof full);
}

static PyObject *py_transported(PyObject *self, PyObject *args)
{
    PyObject *ow, *odx, *oq, *ocov, *oout;
    double qc[4], skip;
    Py_ssize_t ref;
    if (!PyArg_ParseTuple(args, "OOO(dddd)nOdO", &ow, &odx, &oq, &qc[0], &qc[1], &qc[2], &qc[3],
                          &ref, &ocov, &skip, &oout))
        return NULL;
    Py_buffer vw, vq, vc, vo;
    if (get_doubles(oq, &vq, -1, "q", 0) < 0)
        return NULL;
    Py_ssize_t k = vq.len / 32;
    PyObject *result = NULL;
    int have_w = 0, have_c = 0, have_o = 0;
    if (k < 1 || k > MAX_WINDOW || vq.len != k * 32 || ref < 0 || ref >= k) {
        PyErr_Format(PyExc_ValueError, "a window of 1..%d samples and its anchor, got %zd, %zd",
                     MAX_WINDOW, k, ref);
        goto done;
    }
    double dx = 0.0;
    int poly = odx != Py_None;
    if (poly) {
        dx = PyFloat_AsDouble(odx);
        if (dx == -1.0 && PyErr_Occurred())
            goto done;
    }
    if (get_doubles(ow, &vw, poly ? 4 * k : k, "w", 0) < 0)
        goto done;
    have_w = 1;
    if (get_doubles(ocov, &vc, 36 * k, "cov", 0) < 0)
        goto done;
    have_c = 1;
    if (get_doubles(oout, &vo, 36, "out", 1) < 0)
        goto done;
    have_o = 1;
    const double *wb = vw.buf;
    double w[MAX_WINDOW];
    for (Py_ssize_t j = 0; j < k; j++)
        w[j] = poly ? ((wb[j] * dx + wb[k + j]) * dx + wb[2 * k + j]) * dx + wb[3 * k + j]
                    : wb[j];
    double g[MAX_WINDOW][9];
    window_inverse_jacobians(vq.buf, k, ref, g);
    window_covariance(w, k, vq.buf, qc, ref, g, vc.buf, skip, vo.buf);
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&vq);
    if (have_w)
        PyBuffer_Release(&vw);
    if (have_c)
        PyBuffer_Release(&vc);
    if (have_o)
        PyBuffer_Release(&vo);
    return result;
}

/*
 * Many stamps of one run at once (the array path of spline's covariance): stamp s has the
 * window of k samples from row lo[s] of q (N, 4) and cov (N, 36), its weights the (4, k)
 * polynomials coef[which[s]] at dx[s], the anchor ref[s], the curve's rotation q_curve[s].
 * A stamp with dx == 0 (the bracket's first sample's own stamp) gets that sample's covariance
 * as given. The loop runs without the GIL (the node's other threads go on meanwhile).
 */
static PyObject *py_transported_many(PyObject *self, PyObject *args)
{
    PyObject *ocoef, *owhich, *odx, *oq, *olo, *oref, *oqc, *ocov, *oout;
    Py_ssize_t k;
    double skip;
    if (!PyArg_ParseTuple(args, "OnOOOOOOOdO", &ocoef, &k, &owhich, &odx, &oq, &olo, &oref,
                          &oqc, &ocov, &skip, &oout))
        return NULL;
    if (k < 1 || k > MAX_WINDOW) {
        PyErr_Format(PyExc_ValueError, "a window of 1..%d samples, got %zd", MAX_WINDOW, k);
        return NULL;
    }
    Py_buffer v[9];
    int have = 0;
    PyObject *result = NULL;
    if (take(v, &have, odx, -1, "dx", 'd') < 0)
        goto done;
    Py_ssize_t m = v[0].len / 8;
    if (take(v, &have, ocoef, -1, "coef", 'd') < 0)
        goto done;
    if (take(v, &have, owhich, m, "which", 'q') < 0)
        goto done;
    if (take(v, &have, oq, -1, "q", 'd') < 0)
        goto done;
    if (take(v, &have, olo, m, "lo", 'q') < 0)
        goto done;
    if (take(v, &have, oref, m, "ref", 'q') < 0)
        goto done;
    if (take(v, &have, oqc, 4 * m, "q_curve", 'd') < 0)
        goto done;
    if (take(v, &have, ocov, -1, "cov", 'd') < 0)
        goto done;
    if (take(v, &have, oout, 36 * m, "out", 'w') < 0)
        goto done;
    Py_ssize_t n = v[3].len / 32, n_coef = v[1].len / (32 * k);
    if (v[3].len != n * 32 || v[7].len != n * 288 || v[1].len != n_coef * 32 * k) {
        PyErr_Format(PyExc_ValueError, "q (N, 4), cov (N, 6, 6) and coef (B, 4, %zd) must "
                     "match, got %zd, %zd and %zd values", k, v[3].len / 8, v[7].len / 8,
                     v[1].len / 8);
        goto done;
    }
    const long long *which = v[2].buf, *lo = v[4].buf, *ref = v[5].buf;
    for (Py_ssize_t s = 0; s < m; s++) {
        if (which[s] < 0 || which[s] >= n_coef || lo[s] < 0 || lo[s] + k > n || ref[s] < 0
            || ref[s] > k - 2) {
            PyErr_Format(PyExc_ValueError, "stamp %zd: window %lld, rows %lld.. and anchor "
                         "%lld out of range (%zd windows, %zd rows, width %zd)", s, which[s],
                         lo[s], ref[s], n_coef, n, k);
            goto done;
        }
    }
    const double *coef = v[1].buf, *dx = v[0].buf, *q = v[3].buf,
                 *qc = v[6].buf, *cov = v[7].buf;
    double *out = v[8].buf;
    Py_BEGIN_ALLOW_THREADS
    /* the stamps come grouped by window: its Jl^-1 once per group */
    double g[MAX_WINDOW][9];
    long long last = -1;
    for (Py_ssize_t s = 0; s < m; s++) {
        double d = dx[s], *o = out + 36 * s;
        const long long r = lo[s] + ref[s];
        if (d == 0.0) {
            memcpy(o, cov + 36 * r, 36 * sizeof(double));
            continue;
        }
        const double *c = coef + 4 * k * which[s];
        double w[MAX_WINDOW];
        for (Py_ssize_t j = 0; j < k; j++)
            w[j] = ((c[j] * d + c[k + j]) * d + c[2 * k + j]) * d + c[3 * k + j];
        if (which[s] != last) {
            window_inverse_jacobians(q + 4 * lo[s], k, ref[s], g);
            last = which[s];
        }
        window_covariance(w, k, q + 4 * lo[s], qc + 4 * s, ref[s], g, cov + 36 * lo[s], skip,
                          o);
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (int i = 0; i < have; i++)
        PyBuffer_Release(&v[i]);
    return result;
}

/* The (4, k) not-a-knot weight polynomials of the window tw (k stamps) on its interval j. */
static void not_a_knot_window(const double *tw, Py_ssize_t k, Py_ssize_t j, double *o)
{
    double h[MAX_WINDOW], ih[MAX_WINDOW], s0[MAX_WINDOW] = {0.0}, s1[MAX_WINDOW] = {0.0};
    for (Py_ssize_t m = 0; m < k - 1; m++) {
        h[m] = tw[m + 1] - tw[m];
        ih[m] = 1.0 / h[m];
    }
    if (k == 2) {
        s0[0] = s1[0] = -ih[0];
        s0[1] = s1[1] = ih[0];
    } else if (k == 3) {
        double h0 = h[0], h1 = h[1];
        double c[3] = {(0.0 - -ih[0]) / (h0 + h1), (-ih[1] - ih[0]) / (h0 + h1),
                       (ih[1] - 0.0) / (h0 + h1)};
        double rows[3][3] = {{-ih[0] - h0 * c[0], ih[0] - h0 * c[1], 0.0 - h0 * c[2]},
                             {-ih[0] + h0 * c[0], ih[0] + h0 * c[1], 0.0 + h0 * c[2]},
                             {0.0 + h1 * c[0], -ih[1] + h1 * c[1], ih[1] + h1 * c[2]}};
        memcpy(s0, rows[j], sizeof rows[j]);
        memcpy(s1, rows[j + 1], sizeof rows[j + 1]);
    } else {
        double h0 = h[0], h1 = h[1], hm = h[k - 3], hn = h[k - 2];
        double a0 = (h0 + 2.0 * (h0 + h1)) * h1, b0 = h0 * h0, g0 = h0 + h1;
        double an = hn * hn, bn = (2.0 * (hn + hm) + hn) * hm, gn = hn + hm;
        /* R's rows: first column and three values (core.methods.interpolating's reference) */
        Py_ssize_t rc[MAX_WINDOW];
        double rv[MAX_WINDOW][3];
        rc[0] = 0;
        rv[0][0] = (a0 * -ih[0]) / g0;
        rv[0][1] = (a0 * ih[0] + b0 * -ih[1]) / g0;
        rv[0][2] = (b0 * ih[1]) / g0;
        for (Py_ssize_t m = 1; m < k - 1; m++) {
            rc[m] = m - 1;
            rv[m][0] = 3.0 * (h[m] * -ih[m - 1]);
            rv[m][1] = 3.0 * (h[m] * ih[m - 1] + h[m - 1] * -ih[m]);
            rv[m][2] = 3.0 * (h[m - 1] * ih[m]);
        }
        rc[k - 1] = k - 3;
        rv[k - 1][0] = (an * -ih[k - 3]) / gn;
        rv[k - 1][1] = (an * ih[k - 3] + bn * -ih[k - 2]) / gn;
        rv[k - 1][2] = (bn * ih[k - 2]) / gn;
        /* A^T tridiagonal: sub[m] = A[m-1, m], diag[m] = A[m, m], sup[m] = A[m+1, m] */
        double diag[MAX_WINDOW], sub[MAX_WINDOW], sup[MAX_WINDOW], piv[MAX_WINDOW],
            mul[MAX_WINDOW];
        diag[0] = h1;
        for (Py_ssize_t m = 1; m < k - 1; m++)
            diag[m] = 2.0 * (h[m - 1] + h[m]);
        diag[k - 1] = hm;
        sub[0] = 0.0;
        sub[1] = h0 + h1;
        for (Py_ssize_t m = 2; m < k; m++)
            sub[m] = h[m - 2];
        for (Py_ssize_t m = 0; m < k - 2; m++)
            sup[m] = h[m + 1];
        sup[k - 2] = hn + hm;
        sup[k - 1] = 0.0;
        piv[0] = diag[0];
        mul[0] = 0.0;
        for (Py_ssize_t m = 1; m < k; m++) {
            mul[m] = sub[m] / piv[m - 1];
            piv[m] = diag[m] - mul[m] * sup[m - 1];
        }
        for (int pass = 0; pass < 2; pass++) {
            Py_ssize_t r = j + pass;
            double z[MAX_WINDOW] = {0.0}, y[MAX_WINDOW];
            double *srow = pass ? s1 : s0;
            z[r] = 1.0;
            for (Py_ssize_t m = r + 1; m < k; m++)
                z[m] = -mul[m] * z[m - 1];
            y[k - 1] = z[k - 1] / piv[k - 1];
            for (Py_ssize_t m = k - 2; m >= 0; m--)
                y[m] = (z[m] - sup[m] * y[m + 1]) / piv[m];
            for (Py_ssize_t m = 0; m < k; m++) {
                srow[rc[m]] += y[m] * rv[m][0];
                srow[rc[m] + 1] += y[m] * rv[m][1];
                srow[rc[m] + 2] += y[m] * rv[m][2];
            }
        }
    }
    double hj = h[j], ij = ih[j];
    for (Py_ssize_t m = 0; m < k; m++) {
        double d = m == j ? -ij : (m == j + 1 ? ij : 0.0);
        o[m] = (s0[m] + s1[m] - 2.0 * d) / (hj * hj);
        o[k + m] = (3.0 * d - 2.0 * s0[m] - s1[m]) / hj;
        o[2 * k + m] = s0[m];
        o[3 * k + m] = m == j ? 1.0 : 0.0;
    }
}

static PyObject *py_not_a_knot(PyObject *self, PyObject *args)
{
    PyObject *otw, *oout;
    Py_ssize_t j;
    if (!PyArg_ParseTuple(args, "OnO", &otw, &j, &oout))
        return NULL;
    Py_buffer vt, vo;
    if (get_doubles(otw, &vt, -1, "tw", 0) < 0)
        return NULL;
    Py_ssize_t k = vt.len / 8;
    if (k < 2 || k > MAX_WINDOW || j < 0 || j > k - 2) {
        PyErr_Format(PyExc_ValueError, "a window of 2..%d stamps and an interval in it, "
                     "got %zd, %zd", MAX_WINDOW, k, j);
        PyBuffer_Release(&vt);
        return NULL;
    }
    if (get_doubles(oout, &vo, 4 * k, "out", 1) < 0) {
        PyBuffer_Release(&vt);
        return NULL;
    }
    not_a_knot_window(vt.buf, k, j, vo.buf);
    PyBuffer_Release(&vt);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

/* not_a_knot of B windows of k stamps of t from rows lo[b], intervals j[b]; without the GIL */
static PyObject *py_not_a_knot_many(PyObject *self, PyObject *args)
{
    PyObject *ot, *olo, *oj, *oout;
    Py_ssize_t k;
    if (!PyArg_ParseTuple(args, "OnOOO", &ot, &k, &olo, &oj, &oout))
        return NULL;
    Py_buffer v[4];
    int have = 0;
    PyObject *result = NULL;
    if (take(v, &have, olo, -1, "lo", 'q') < 0)
        goto done;
    Py_ssize_t nb = v[0].len / 8;
    if (take(v, &have, oj, nb, "j", 'q') < 0)
        goto done;
    if (take(v, &have, ot, -1, "t", 'd') < 0)
        goto done;
    if (take(v, &have, oout, 4 * k * nb, "out", 'w') < 0)
        goto done;
    Py_ssize_t n = v[2].len / 8;
    const long long *lo = v[0].buf, *jj = v[1].buf;
    if (k < 2 || k > MAX_WINDOW) {
        PyErr_Format(PyExc_ValueError, "a window of 2..%d stamps, got %zd", MAX_WINDOW, k);
        goto done;
    }
    for (Py_ssize_t b = 0; b < nb; b++) {
        if (lo[b] < 0 || lo[b] + k > n || jj[b] < 0 || jj[b] > k - 2) {
            PyErr_Format(PyExc_ValueError, "window %zd: rows %lld.. and interval %lld out of "
                         "range (%zd stamps, width %zd)", b, lo[b], jj[b], n, k);
            goto done;
        }
    }
    const double *t = v[2].buf;
    double *out = v[3].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = 0; b < nb; b++)
        not_a_knot_window(t + lo[b], k, jj[b], out + 4 * k * b);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (int i = 0; i < have; i++)
        PyBuffer_Release(&v[i]);
    return result;
}

static PyObject *py_bisect(PyObject *self, PyObject *args)
{
    PyObject *ocol;
    double x;
    Py_ssize_t lo, hi;
    long long origin;
    if (!PyArg_ParseTuple(args, "OdnnL", &ocol, &x, &lo, &hi, &origin))
        return NULL;
    Py_buffer v;
    if (PyObject_GetBuffer(ocol, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    int is_int = v.itemsize == 8 && v.format && (!strcmp(v.format, "q") || !strcmp(v.format, "l"));
    int is_float = v.itemsize == 8 && v.format && !strcmp(v.format, "d");
    if ((!is_int && !is_float) || lo < 0 || hi < lo || hi > v.len / 8) {
        PyErr_Format(PyExc_ValueError, "bisect needs a float64 or int64 column and rows in it, "
                     "got rows %zd..%zd", lo, hi);
        PyBuffer_Release(&v);
        return NULL;
    }
    const double *tf = v.buf;
    const long long *tn = v.buf;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) >> 1;
        double t = is_float ? tf[mid] : (double)(tn[mid] - origin) / 1e9;
        if (x < t)
            hi = mid;
        else
            lo = mid + 1;
    }
    PyBuffer_Release(&v);
    return PyLong_FromSsize_t(lo);
}


/* ---------------------------------------------------------------- the cumulative form */

/* 3x3 row-major helpers */
static void mat_of(const double *q, double *r)
{
    double x = q[0], y = q[1], z = q[2], w = q[3];
    double xx = x * x, yy = y * y, zz = z * z, xy = x * y, xz = x * z, yz = y * z;
    double wx = w * x, wy = w * y, wz = w * z;
    r[0] = 1.0 - 2.0 * (yy + zz); r[1] = 2.0 * (xy - wz); r[2] = 2.0 * (xz + wy);
    r[3] = 2.0 * (xy + wz); r[4] = 1.0 - 2.0 * (xx + zz); r[5] = 2.0 * (yz - wx);
    r[6] = 2.0 * (xz - wy); r[7] = 2.0 * (yz + wx); r[8] = 1.0 - 2.0 * (xx + yy);
}

/* o = a b (ta, tb: transpose a, b first); o must not alias a or b */
static void mat_mul(const double *a, int ta, const double *b, int tb, double *o)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double v = 0.0;
            for (int l = 0; l < 3; l++)
                v += (ta ? a[3 * l + i] : a[3 * i + l]) * (tb ? b[3 * j + l] : b[3 * l + j]);
            o[3 * i + j] = v;
        }
}

/* Jr(v) = I - a K + b K^2 (inverse: I + K / 2 + c K^2), K = hat(v) (so3.right_jacobian*) */
static void right_jacobian(const double *v, int inverse, double *o)
{
    double x = v[0], y = v[1], z = v[2], a, b, c;
    double xx = x * x, yy = y * y, zz = z * z;
    coefficients(sqrt(xx + yy + zz), &a, &b, &c);
    double k1 = inverse ? 0.5 : -a, k2 = inverse ? c : b;
    double kk[9] = {-(yy + zz), x * y, x * z, x * y, -(xx + zz), y * z, x * z, y * z,
                    -(xx + yy)};
    double kh[9] = {0.0, -z, y, z, 0.0, -x, -y, x, 0.0};
    for (int e = 0; e < 9; e++)
        o[e] = (e % 4 == 0 ? 1.0 : 0.0) + k1 * kh[e] + k2 * kk[e];
}

/*
 * One stamp of the cumulative form (core.covariance.cumulative_rotation_jacobians, then the split
 * sum): controls rows[0..k] of q (N, 4), increments winc (N, 3) and cov (N, 36), valid[j]
 * whether control j exists, cum the k cumulative weights.
 */
static void cumulative_one(const double *q, const double *winc, const double *cov,
                           const long long *rows, const long long *valid, const double *cum,
                           Py_ssize_t k, double *o)
{
    double a[MAX_WINDOW][9], d[MAX_WINDOW][9], jr[MAX_WINDOW][9], g[MAX_WINDOW][9];
    double m[MAX_WINDOW][9], w[MAX_WINDOW];
    for (Py_ssize_t j = 0; j < k; j++) {
        double inc[3] = {0.0, 0.0, 0.0}, cw[3], qa[4], t1[9], t2[9];
        if (valid[j + 1]) {
            const double *src = winc + 3 * rows[j + 1];
            inc[0] = src[0]; inc[1] = src[1]; inc[2] = src[2];
        }
        cw[0] = cum[j] * inc[0]; cw[1] = cum[j] * inc[1]; cw[2] = cum[j] * inc[2];
        qexp(cw, qa);
        mat_of(qa, a[j]);
        qexp(inc, qa);
        mat_of(qa, d[j]);
        right_jacobian(cw, 0, t1);
        right_jacobian(inc, 1, t2);
        mat_mul(t1, 0, t2, 0, jr[j]);
    }
    double qm[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0}, t[9];
    for (Py_ssize_t j = k - 1; j >= 0; j--) {
        double f = valid[j + 1] ? cum[j] : 0.0;
        mat_mul(qm, 1, jr[j], 0, t);
        for (int e = 0; e < 9; e++)
            g[j][e] = f * t[e];
        mat_mul(a[j], 0, qm, 0, t);
        memcpy(qm, t, sizeof t);
    }
    /* e_0 = Q^T - G_1 D_1^T, e_j = G_j - G_j+1 D_j+1^T, e_k = G_k; W_j = R(t) e_j R_j^T */
    double r0[9], rt[9], rj[9], e[9];
    mat_of(q + 4 * rows[0], r0);
    mat_mul(r0, 0, qm, 0, rt);
    for (Py_ssize_t j = 0; j <= k; j++) {
        if (!valid[j]) {
            memset(m[j], 0, sizeof m[j]);
            w[j] = 0.0;
            continue;
        }
        if (j < k)
            mat_mul(g[j], 0, d[j], 1, t);
        for (int l = 0; l < 9; l++) {
            double first = j == 0 ? qm[3 * (l % 3) + l / 3] : g[j - 1][l];
            e[l] = first - (j < k ? t[l] : 0.0);
        }
        w[j] = j == 0 ? 1.0 - cum[0] : (j < k ? cum[j - 1] - cum[j] : cum[k - 1]);
        mat_of(q + 4 * rows[j], rj);
        mat_mul(rt, 0, e, 0, t);
        mat_mul(t, 0, rj, 1, m[j]);
    }
    split_sum(w, m, k + 1, cov, rows, 0.0, o);
}

/*
 * The arguments of cumulative_many and se3_many: the stored samples q (N, 4), a second column
 * x (N, width: the increments or the positions) and cov (N, 36); per stamp s of M its controls'
 * rows[s] (M, K + 1) and valid[s] (M, K + 1, int64), cumulative weights cum (M, K), out
 * (M, 36). Checked (shapes, rows in range), or -1 with the exception set.
 */
typedef struct {
    Py_buffer v[7];
    int have;
    Py_ssize_t n, m, k;
} Controls;

static void release_controls(Controls *c)
{
    for (int i = 0; i < c->have; i++)
        PyBuffer_Release(&c->v[i]);
    c->have = 0;
}

static int get_controls(PyObject *const *o, Py_ssize_t width, const char *x_name, Controls *c)
{
    /* o: q, x, cov, rows, valid, cum, out */
    Py_buffer *v = c->v;
    c->have = 0;
    if (take(v, &c->have, o[0], -1, "q", 'd') < 0)
        return -1;
    Py_ssize_t n = c->n = v[0].len / 32;
    if (take(v, &c->have, o[1], width * n, x_name, 'd') < 0)
        goto fail;
    if (take(v, &c->have, o[2], 36 * n, "cov", 'd') < 0)
        goto fail;
    if (take(v, &c->have, o[6], -1, "out", 'w') < 0)
        goto fail;
    Py_ssize_t m = c->m = v[3].len / 288;
    if (take(v, &c->have, o[5], -1, "cum", 'd') < 0)
        goto fail;
    Py_ssize_t k = c->k = m ? v[4].len / 8 / m : 0;
    if (take(v, &c->have, o[3], m * (k + 1), "rows", 'q') < 0)
        goto fail;
    if (take(v, &c->have, o[4], m * (k + 1), "valid", 'q') < 0)
        goto fail;
    if (m && (k < 1 || k + 1 > MAX_WINDOW || v[4].len != m * k * 8 || v[3].len != m * 288)) {
        PyErr_Format(PyExc_ValueError, "cum (M, K) with 1 <= K < %d and out (M, 6, 6), got "
                     "%zd and %zd values", MAX_WINDOW, v[4].len / 8, v[3].len / 8);
        goto fail;
    }
    const long long *rows = v[5].buf;
    for (Py_ssize_t e = 0; e < m * (k + 1); e++) {
        if (rows[e] < 0 || rows[e] >= n) {
            PyErr_Format(PyExc_ValueError, "control row %lld out of range (%zd rows)", rows[e],
                         n);
            goto fail;
        }
    }
    return 0;
fail:
    release_controls(c);
    return -1;
}

/* ---------------------------------------------------------------- se3's joint construction */

/* se3.py's series threshold of the V-matrix coefficients */
#define SE3_SERIES_BELOW_RAD 1e-4

static void cross3(const double *a, const double *b, double *o)
{
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

/* R(q) v for a unit xyzw quaternion: v + 2 w (u x v) + 2 u x (u x v) */
static void qrot(const double *q, const double *v, double *o)
{
    double t[3], u[3];
    cross3(q, v, t);
    t[0] *= 2.0; t[1] *= 2.0; t[2] *= 2.0;
    cross3(q, t, u);
    o[0] = v[0] + q[3] * t[0] + u[0];
    o[1] = v[1] + q[3] * t[1] + u[1];
    o[2] = v[2] + q[3] * t[2] + u[2];
}

/*
 * exp(w log(T_a^-1 T_b)) of two control poses (qa, pa), (qb, pb): se3._se3_log, scaled by the
 * cumulative weight w, then se3._se3_exp -> (q, t).
 */
static void se3_step(const double *qa, const double *pa, const double *qb, const double *pb,
                     double w, double *q, double *t_out)
{
    double inv[4] = {-qa[0], -qa[1], -qa[2], qa[3]}, rq[4], d[3], t[3];
    qmul(inv, qb, rq);
    d[0] = pb[0] - pa[0];
    d[1] = pb[1] - pa[1];
    d[2] = pb[2] - pa[2];
    qrot(inv, d, t);
    double phi[3], pxt[3], ppxt[3], rho[3];
    qlog(rq, phi);
    double th = sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]);
    double c = th < SE3_SERIES_BELOW_RAD ? 1.0 / 12.0 + th * th / 720.0
               : (1.0 - th * sin(th) / (2.0 * (1.0 - cos(th)))) / (th * th);
    cross3(phi, t, pxt);
    cross3(phi, pxt, ppxt);
    for (int a = 0; a < 3; a++)
        rho[a] = t[a] - 0.5 * pxt[a] + c * ppxt[a];
    double wr[3], wp[3], pxr[3], ppxr[3];
    for (int a = 0; a < 3; a++) {
        wr[a] = w * rho[a];
        wp[a] = w * phi[a];
    }
    double tw = sqrt(wp[0] * wp[0] + wp[1] * wp[1] + wp[2] * wp[2]);
    double c1, c2;
    if (tw < SE3_SERIES_BELOW_RAD) {
        c1 = 0.5 - tw * tw / 24.0;
        c2 = 1.0 / 6.0 - tw * tw / 120.0;
    } else {
        c1 = (1.0 - cos(tw)) / (tw * tw);
        c2 = (tw - sin(tw)) / (tw * tw * tw);
    }
    cross3(wp, wr, pxr);
    cross3(wp, pxr, ppxr);
    for (int a = 0; a < 3; a++)
        t_out[a] = wr[a] + c1 * pxr[a] + c2 * ppxr[a];
    qexp(wp, q);
}

/*
 * se3._se3_pose for one stamp: the SE(3) cumulative form over k + 1 control poses (qc, pc),
 * control j + 1 counted where valid[j + 1], cumulative weights w0 (k) -> (p, q). The steps
 * exp(w0_j xi_j) are taken from steps_q / steps_t where fresh[j] is 0 (computed once for the
 * unperturbed controls: a perturbed control changes only the two steps beside it).
 */
static void se3_pose(const double (*qc)[4], const double (*pc)[3], const long long *valid,
                     const double *w0, Py_ssize_t k, const double (*steps_q)[4],
                     const double (*steps_t)[3], const int *fresh, double *p, double *q)
{
    memcpy(q, qc[0], 4 * sizeof(double));
    memcpy(p, pc[0], 3 * sizeof(double));
    for (Py_ssize_t j = 0; j < k; j++) {
        if (!valid[j + 1])
            continue;  /* a zero twist: the identity */
        double qa[4], ta[3], r[3], qn[4];
        if (fresh[j]) {
            se3_step(qc[j], pc[j], qc[j + 1], pc[j + 1], w0[j], qa, ta);
        } else {
            memcpy(qa, steps_q[j], sizeof qa);
            memcpy(ta, steps_t[j], sizeof ta);
        }
        qrot(q, ta, r);
        p[0] += r[0]; p[1] += r[1]; p[2] += r[2];
        qmul(q, qa, qn);
        memcpy(q, qn, sizeof qn);
    }
}

/*
 * One stamp of se3's covariance (se3._se3_jacobians, then sum_k J_k C_k J_k^T): central
 * differences of step in each coordinate of each control's left error, the full 6x6 J_k.
 */
static void se3_one(const double *q, const double *p, const double *cov, const long long *rows,
                    const long long *valid, const double *w0, Py_ssize_t k, double step,
                    double *o)
{
    double qc[MAX_WINDOW][4], pc[MAX_WINDOW][3], jac[6][6], acc[36] = {0.0};
    double steps_q[MAX_WINDOW][4], steps_t[MAX_WINDOW][3];
    int fresh[MAX_WINDOW];
    for (Py_ssize_t j = 0; j <= k; j++) {
        memcpy(qc[j], q + 4 * rows[j], sizeof qc[j]);
        memcpy(pc[j], p + 3 * rows[j], sizeof pc[j]);
    }
    for (Py_ssize_t j = 0; j < k; j++) {
        fresh[j] = 0;
        if (valid[j + 1])
            se3_step(qc[j], pc[j], qc[j + 1], pc[j + 1], w0[j], steps_q[j], steps_t[j]);
    }
    for (Py_ssize_t kk = 0; kk <= k; kk++) {
        if (!valid[kk])
            continue;
        const double *c = cov + 36 * rows[kk];
        double q0[4], p0[3];
        memcpy(q0, qc[kk], sizeof q0);
        memcpy(p0, pc[kk], sizeof p0);
        /* the steps beside control kk see its perturbation */
        if (kk > 0)
            fresh[kk - 1] = 1;
        if (kk < k)
            fresh[kk] = 1;
        int nonzero = 0;
        for (int r = 0; r < 6; r++) {
            double pp[2][3], qq[2][4];
            for (int sgn = 0; sgn < 2; sgn++) {
                double h = sgn ? -step : step;
                if (r < 3) {
                    pc[kk][r] = p0[r] + h;
                } else {
                    double v[3] = {0.0, 0.0, 0.0}, e[4];
                    v[r - 3] = h;
                    qexp(v, e);
                    qmul(e, q0, qc[kk]);
                }
                se3_pose((const double (*)[4])qc, (const double (*)[3])pc, valid, w0, k,
                         (const double (*)[4])steps_q, (const double (*)[3])steps_t, fresh,
                         pp[sgn], qq[sgn]);
                memcpy(qc[kk], q0, sizeof q0);
                memcpy(pc[kk], p0, sizeof p0);
            }
            double inv[4] = {-qq[1][0], -qq[1][1], -qq[1][2], qq[1][3]}, dq[4], dr[3];
            qmul(qq[0], inv, dq);
            qlog(dq, dr);
            for (int a = 0; a < 3; a++) {
                jac[a][r] = (pp[0][a] - pp[1][a]) / (2.0 * step);
                jac[3 + a][r] = dr[a] / (2.0 * step);
            }
        }
        if (kk > 0)
            fresh[kk - 1] = 0;
        if (kk < k)
            fresh[kk] = 0;
        for (int a = 0; a < 6 && !nonzero; a++)
            for (int b = 0; b < 6 && !nonzero; b++)
                nonzero = jac[a][b] != 0.0;
        if (!nonzero)
            continue;
        double t[6][6];
        for (int a = 0; a < 6; a++)
            for (int b = 0; b < 6; b++) {
                double v = 0.0;
                for (int l = 0; l < 6; l++)
                    v += jac[a][l] * c[6 * l + b];
                t[a][b] = v;
            }
        for (int a = 0; a < 6; a++)
            for (int b = 0; b < 6; b++) {
                double v = 0.0;
                for (int l = 0; l < 6; l++)
                    v += t[a][l] * jac[b][l];
                acc[6 * a + b] += v;
            }
    }
    for (int a = 0; a < 6; a++)
        for (int b = 0; b < 6; b++)
            o[6 * a + b] = 0.5 * (acc[6 * a + b] + acc[6 * b + a]);
}

/*
 * cumulative_many(q, winc, cov, rows, valid, cum, out): M stamps of the cumulative form, the
 * controls of stamp s rows[s] (M, K + 1) with valid[s] (M, K + 1, int64), cumulative weights
 * cum (M, K); winc (N, 3) the stored increments; out (M, 36).
 * se3_many(q, p, cov, rows, valid, w0, step, out): the same for se3, p (N, 3) the positions,
 * w0 its cumulative weights, step the central differences'. Both without the GIL.
 */
static PyObject *controls_many(PyObject *args, int se3)
{
    PyObject *o[7];
    double step = 0.0;
    if (se3 ? !PyArg_ParseTuple(args, "OOOOOOdO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5],
                                &step, &o[6])
            : !PyArg_ParseTuple(args, "OOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5],
                                &o[6]))
        return NULL;
    if (se3 && !(step > 0.0)) {
        PyErr_Format(PyExc_ValueError, "step must be positive, got %g", step);
        return NULL;
    }
    Controls c;
    if (get_controls(o, 3, se3 ? "p" : "winc", &c) < 0)
        return NULL;
    const double *q = c.v[0].buf, *x = c.v[1].buf, *cov = c.v[2].buf, *cum = c.v[4].buf;
    const long long *rows = c.v[5].buf, *valid = c.v[6].buf;
    double *out = c.v[3].buf;
    Py_ssize_t m = c.m, k = c.k;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t s = 0; s < m; s++) {
        const long long *r = rows + s * (k + 1), *ok = valid + s * (k + 1);
        if (se3)
            se3_one(q, x, cov, r, ok, cum + s * k, k, step, out + 36 * s);
        else
            cumulative_one(q, x, cov, r, ok, cum + s * k, k, out + 36 * s);
    }
    Py_END_ALLOW_THREADS
    release_controls(&c);
    Py_RETURN_NONE;
}

static PyObject *py_cumulative_many(PyObject *self, PyObject *args)
{
    return controls_many(args, 0);
}

static PyObject *py_se3_many(PyObject *self, PyObject *args)
{
    return controls_many(args, 1);
}

/*
 * transported_rows(w, rows, ref, q, q_curve, cov, skip, out): M stamps, stamp s's window the
 * rows[s] (M, K) of q (N, 4) and cov (N, 36) with position weights w[s] (M, K), anchored at
 * its column ref[s]; out (M, 36). For the methods whose windows are not runs of rows (shoemake,
 * clipped at the ends). Without the GIL.
 */
static PyObject *py_transported_rows(PyObject *self, PyObject *args)
{
    PyObject *ow, *orows, *oref, *oq, *oqc, *ocov, *oout;
    double skip;
    if (!PyArg_ParseTuple(args, "OOOOOOdO", &ow, &orows, &oref, &oq, &oqc, &ocov, &skip, &oout))
        return NULL;
    Py_buffer v[7];
    int have = 0;
    PyObject *result = NULL;
    if (take(v, &have, oref, -1, "ref", 'q') < 0)
        goto done;
    Py_ssize_t m = v[0].len / 8;
    if (take(v, &have, ow, -1, "w", 'd') < 0)
        goto done;
    Py_ssize_t k = m ? v[1].len / 8 / m : 1;
    if (take(v, &have, orows, m * k, "rows", 'q') < 0)
        goto done;
    if (take(v, &have, oq, -1, "q", 'd') < 0)
        goto done;
    Py_ssize_t n = v[3].len / 32;
    if (take(v, &have, oqc, 4 * m, "q_curve", 'd') < 0)
        goto done;
    if (take(v, &have, ocov, 36 * n, "cov", 'd') < 0)
        goto done;
    if (take(v, &have, oout, 36 * m, "out", 'w') < 0)
        goto done;
    const long long *rows = v[2].buf, *ref = v[0].buf;
    if (k < 1 || k > MAX_WINDOW || v[1].len != m * k * 8) {
        PyErr_Format(PyExc_ValueError, "w (M, K) with 1 <= K <= %d, got %zd values for %zd "
                     "stamps", MAX_WINDOW, v[1].len / 8, m);
        goto done;
    }
    for (Py_ssize_t s = 0; s < m; s++) {
        if (ref[s] < 0 || ref[s] >= k) {
            PyErr_Format(PyExc_ValueError, "stamp %zd: anchor %lld not in the window of %zd",
                         s, ref[s], k);
            goto done;
        }
        for (Py_ssize_t j = 0; j < k; j++)
            if (rows[s * k + j] < 0 || rows[s * k + j] >= n) {
                PyErr_Format(PyExc_ValueError, "stamp %zd: row %lld out of range (%zd rows)",
                             s, rows[s * k + j], n);
                goto done;
            }
    }
    const double *w = v[1].buf, *q = v[3].buf, *qc = v[4].buf, *cov = v[5].buf;
    double *out = v[6].buf;
    Py_BEGIN_ALLOW_THREADS
    double qw[MAX_WINDOW * 4], cw[MAX_WINDOW * 36], g[MAX_WINDOW][9];
    for (Py_ssize_t s = 0; s < m; s++) {
        const long long *r = rows + s * k;
        for (Py_ssize_t j = 0; j < k; j++) {
            memcpy(qw + 4 * j, q + 4 * r[j], 4 * sizeof(double));
            memcpy(cw + 36 * j, cov + 36 * r[j], 36 * sizeof(double));
        }
        window_inverse_jacobians(qw, k, ref[s], g);
        window_covariance(w + s * k, k, qw, qc + 4 * s, ref[s], g, cw, skip, out + 36 * s);
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (int i = 0; i < have; i++)
        PyBuffer_Release(&v[i]);
    return result;
}

static PyMethodDef methods[] = {
    {"transported", py_transported, METH_VARARGS,
     "transported(w, dx, q, q_curve, ref, cov, skip_weight, out): one stamp's covariance."},
    {"transported_many", py_transported_many, METH_VARARGS,
     "transported_many(coef, k, which, dx, q, lo, ref, q_curve, cov, skip_weight, out): "
     "many stamps' covariances (no GIL)."},
    {"not_a_knot_many", py_not_a_knot_many, METH_VARARGS,
     "not_a_knot_many(t, k, lo, j, out): the weight polynomials of many windows (no GIL)."},
    {"cumulative_many", py_cumulative_many, METH_VARARGS,
     "cumulative_many(q, winc, cov, rows, valid, cum, out): the cumulative form's covariances "
     "(no GIL)."},
    {"se3_many", py_se3_many, METH_VARARGS,
     "se3_many(q, p, cov, rows, valid, w0, step, out): se3's covariances by central "
     "differences (no GIL)."},
    {"transported_rows", py_transported_rows, METH_VARARGS,
     "transported_rows(w, rows, ref, q, q_curve, cov, skip_weight, out): covariances through "
     "windows of any rows (no GIL)."},
    {"not_a_knot", py_not_a_knot, METH_VARARGS,
     "not_a_knot(tw, j, out): the (4, K) not-a-knot weight polynomials of one window."},
    {"bisect", py_bisect, METH_VARARGS,
     "bisect(col, x, lo, hi, origin_ns): bisect_right over a seconds or nanoseconds column."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_covariance",
    "One stamp's first-order covariance through a window of samples.", -1, methods,
};

PyMODINIT_FUNC PyInit__covariance(void)
{
    return PyModule_Create(&module);
}
