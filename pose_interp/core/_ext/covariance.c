/*
 * One stamp's first-order covariance through a window of samples (pose_interp.core.covariance).
 *
 * A node answers one pose at a time, and for a window of a dozen samples with full 6x6
 * covariances the plain-Python version (core.covariance.*_one, the reference the tests hold this
 * to) costs 120-145 us a stamp, the numpy one 0.6 ms: here the same arithmetic in C. Plain C on
 * the C API of Python (buffers, no numpy headers), no -ffast-math.
 *
 *   not_a_knot(tw, j, out): the not-a-knot weights of one window (not_a_knot_weights_one).
 *   transported(w, dx, q, q_curve, ref, cov, skip_weight, out): the transported rotation
 *       Jacobians and the split sum (transported_rotation_jacobians_one,
 *       split_window_covariance_one), the weights w given (dx None) or from the (4, K) weight
 *       polynomials w at dx; a sample without a covariance (all NaN) whose weight is below
 *       skip_weight in size is left out.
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
    const double *wb = vw.buf, *q = vq.buf, *cov = vc.buf;
    double w[MAX_WINDOW], m[MAX_WINDOW][9];
    int used[MAX_WINDOW];
    for (Py_ssize_t j = 0; j < k; j++)
        w[j] = poly ? ((wb[j] * dx + wb[k + j]) * dx + wb[2 * k + j]) * dx + wb[3 * k + j]
                    : wb[j];
    /* Jl(xi) of the curve's rotation from the anchor */
    const double *qr = q + 4 * ref;
    double v[3], a, b, c;
    rel_log(qc, qr, v);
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
        rel_log(q + 4 * j, qr, v);
        x = v[0]; y = v[1]; z = v[2];
        xx = x * x; yy = y * y; zz = z * z; xy = x * y; xz = x * z; yz = y * z;
        coefficients(sqrt(xx + yy + zz), &a, &b, &c);
        double g[9] = {1.0 - c * (yy + zz), 0.5 * z + c * xy, -0.5 * y + c * xz,
                       -0.5 * z + c * xy, 1.0 - c * (xx + zz), 0.5 * x + c * yz,
                       0.5 * y + c * xz, -0.5 * x + c * yz, 1.0 - c * (xx + yy)};
        for (int r = 0; r < 3; r++)
            for (int s = 0; s < 3; s++) {
                double e = w[j] * (l[3 * r] * g[s] + l[3 * r + 1] * g[3 + s]
                                   + l[3 * r + 2] * g[6 + s]);
                m[j][3 * r + s] = e;
                sum[3 * r + s] += e;
            }
    }
    for (int e = 0; e < 9; e++)
        m[ref][e] = (e % 4 == 0 ? 1.0 : 0.0) - sum[e];
    for (Py_ssize_t j = 0; j < k; j++) {
        const double *cj = cov + 36 * j;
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
        const double *cj = cov + 36 * j, *mj = m[j];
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
    double *o = vo.buf;
    const double full[36] = {
        p[0], p[1], p[2], xs[0], xs[1], xs[2],
        p[1], p[3], p[4], xs[3], xs[4], xs[5],
        p[2], p[4], p[5], xs[6], xs[7], xs[8],
        xs[0], xs[3], xs[6], rr[0], rr[1], rr[2],
        xs[1], xs[4], xs[7], rr[1], rr[3], rr[4],
        xs[2], xs[5], xs[8], rr[2], rr[4], rr[5]};
    memcpy(o, full, sizeof full);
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
    const double *tw = vt.buf;
    double *o = vo.buf;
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
    PyBuffer_Release(&vt);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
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

static PyMethodDef methods[] = {
    {"transported", py_transported, METH_VARARGS,
     "transported(w, dx, q, q_curve, ref, cov, skip_weight, out): one stamp's covariance."},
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
