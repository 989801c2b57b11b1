/*
 * The per-append step of the ``gp`` method (pose_interp/core/methods/gp.py documents the model
 * and ``GPSegment._append_numpy`` is this step's numpy reference): one extended Kalman filter
 * prediction along the newest filtered velocity, the backward conditional of the previous state,
 * and the measurement update, for the position group (exact, linear) and the rotation group
 * (left perturbations about the prediction). Only the C API of Python is used (the buffer
 * protocol for arrays), so one build serves every numpy version.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <string.h>

/* Below these the closed forms lose digits; the series are used (the same as so3.py). */
#define SMALL_ANGLE_RAD 1e-6
#define JACOBIAN_SERIES_BELOW_RAD 1e-4

#include "quaternion.h"

static void hat(const double *v, double *m)
{
    m[0] = 0.0;   m[1] = -v[2]; m[2] = v[1];
    m[3] = v[2];  m[4] = 0.0;   m[5] = -v[0];
    m[6] = -v[1]; m[7] = v[0];  m[8] = 0.0;
}

/* c = a b for row-major (r x k) times (k x cols). */
static void matmul(const double *a, const double *b, double *c, int r, int k, int cols)
{
    for (int i = 0; i < r; i++)
        for (int j = 0; j < cols; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++)
                s += a[i * k + l] * b[l * cols + j];
            c[i * cols + j] = s;
        }
}

/* c = a b^T for (r x k) and (cols x k). */
static void matmul_bt(const double *a, const double *b, double *c, int r, int k, int cols)
{
    for (int i = 0; i < r; i++)
        for (int j = 0; j < cols; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++)
                s += a[i * k + l] * b[j * k + l];
            c[i * cols + j] = s;
        }
}

/* Inverse of an n x n matrix (n <= 6) by Gauss-Jordan with partial pivoting; 0 if singular. */
static int invert(const double *a, double *out, int n)
{
    double m[6][12];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            m[i][j] = a[i * n + j];
            m[i][n + j] = (i == j) ? 1.0 : 0.0;
        }
    for (int c = 0; c < n; c++) {
        int p = c;
        for (int r = c + 1; r < n; r++)
            if (fabs(m[r][c]) > fabs(m[p][c]))
                p = r;
        if (m[p][c] == 0.0)
            return 0;
        if (p != c)
            for (int j = 0; j < 2 * n; j++) {
                double t = m[c][j];
                m[c][j] = m[p][j];
                m[p][j] = t;
            }
        double d = 1.0 / m[c][c];
        for (int j = 0; j < 2 * n; j++)
            m[c][j] *= d;
        for (int r = 0; r < n; r++) {
            if (r == c || m[r][c] == 0.0)
                continue;
            double f = m[r][c];
            for (int j = 0; j < 2 * n; j++)
                m[r][j] -= f * m[c][j];
        }
    }
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            out[i * n + j] = m[i][n + j];
    return 1;
}

static void sym(double *m, int n)
{
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++) {
            double v = 0.5 * (m[i * n + j] + m[j * n + i]);
            m[i * n + j] = v;
            m[j * n + i] = v;
        }
}

/* Put a 3x3 block into a 6x6 matrix at block (bi, bj). */
static void put3(double *m6, int bi, int bj, const double *b)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            m6[(3 * bi + i) * 6 + 3 * bj + j] = b[3 * i + j];
}

/*
 * One group's predict, conditional and update (state [x(3), v(3)], measurement y = H x + n).
 * m (6), p (36) in: the previous filtered state; out: the new filtered state.
 */
static int group_step(const double *f, const double *u, const double *qq, const double *hm,
                      const double *y, const double *r, double *m, double *p, double *g,
                      double *c, double *sc)
{
    double m_pred[6], pft[36], p_pred[36], ip[36];
    for (int i = 0; i < 6; i++) {
        double s = u ? u[i] : 0.0;
        for (int j = 0; j < 6; j++)
            s += f[i * 6 + j] * m[j];
        m_pred[i] = s;
    }
    matmul_bt(p, f, pft, 6, 6, 6);          /* P F^T */
    matmul(f, pft, p_pred, 6, 6, 6);
    for (int i = 0; i < 36; i++)
        p_pred[i] += qq[i];
    sym(p_pred, 6);
    if (!invert(p_pred, ip, 6))
        return 0;
    matmul(pft, ip, g, 6, 6, 6);            /* G = P F^T Pp^-1 */
    for (int i = 0; i < 6; i++) {
        double s = 0.0;
        for (int j = 0; j < 6; j++)
            s += g[i * 6 + j] * m_pred[j];
        c[i] = m[i] - s;
    }
    double gpt[36];
    matmul_bt(g, pft, gpt, 6, 6, 6);        /* G (P F^T)^T */
    for (int i = 0; i < 36; i++)
        sc[i] = p[i] - gpt[i];
    sym(sc, 6);
    /* Update: PH = Pp[:, :3] H^T (6x3), S = H PH[:3] + R, K = PH S^-1. */
    double ph[18], s3[9], is3[9], k[18], nu[3];
    for (int i = 0; i < 6; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0.0;
            for (int l = 0; l < 3; l++)
                s += p_pred[i * 6 + l] * hm[j * 3 + l];
            ph[i * 3 + j] = s;
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0.0;
            for (int l = 0; l < 3; l++)
                s += hm[i * 3 + l] * ph[l * 3 + j];
            s3[i * 3 + j] = s + r[i * 3 + j];
        }
    if (!invert(s3, is3, 3))
        return 0;
    matmul(ph, is3, k, 6, 3, 3);
    for (int i = 0; i < 3; i++) {
        double s = 0.0;
        for (int l = 0; l < 3; l++)
            s += hm[i * 3 + l] * m_pred[l];
        nu[i] = y[i] - s;
    }
    for (int i = 0; i < 6; i++) {
        double s = 0.0;
        for (int j = 0; j < 3; j++)
            s += k[i * 3 + j] * nu[j];
        m[i] = m_pred[i] + s;
    }
    double kph[36];
    matmul_bt(k, ph, kph, 6, 3, 6);
    for (int i = 0; i < 36; i++)
        p[i] = p_pred[i] - kph[i];
    sym(p, 6);
    return 1;
}

static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *what,
                       int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return 0;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0
        || view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "gp step: %s must be %zd contiguous doubles", what,
                     count);
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

/*
 * ekf_step(h, qc_p, qc_r, q0, w0, zp, zq, rm, m, p, g, c, sc, q1, sq, sw)
 * q0, w0: the newest filtered rotation and velocity (its anchor); zp, zq: the sample; rm (2, 3, 3)
 * its measurement covariances; m (2, 6) and p (2, 6, 6): the newest filtered state, replaced by
 * the new one (its rotation part 0, re-anchored); g, c, sc: the conditional of the previous
 * state (written); q1: the prediction (written); sq, sw: the new filtered rotation (written).
 */
static PyObject *ekf_step(PyObject *self, PyObject *args)
{
    double h, qc_p, qc_r;
    PyObject *obj[13];
    if (!PyArg_ParseTuple(args, "dddOOOOOOOOOOOOO", &h, &qc_p, &qc_r, &obj[0], &obj[1],
                          &obj[2], &obj[3], &obj[4], &obj[5], &obj[6], &obj[7], &obj[8],
                          &obj[9], &obj[10], &obj[11], &obj[12]))
        return NULL;
    static const Py_ssize_t sizes[13] = {4, 3, 3, 4, 18, 12, 72, 72, 12, 72, 4, 4, 3};
    static const int writable[13] = {0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1};
    static const char *names[13] = {"q0", "w0", "zp", "zq", "rm", "m", "p", "g", "c", "sc",
                                    "q1", "sq", "sw"};
    Py_buffer v[13];
    int got = 0;
    for (; got < 13; got++)
        if (!get_doubles(obj[got], &v[got], sizes[got], names[got], writable[got]))
            break;
    if (got < 13) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        return NULL;
    }
    const double *q0 = v[0].buf, *w0 = v[1].buf, *zp = v[2].buf, *zq = v[3].buf;
    const double *rm = v[4].buf;
    double *m = v[5].buf, *p = v[6].buf, *g = v[7].buf, *c = v[8].buf, *sc = v[9].buf;
    double *q1 = v[10].buf, *sq = v[11].buf, *sw = v[12].buf;

    /* The prediction: constant velocity from the newest filtered state (xi = h w). */
    double xi[3] = {h * w0[0], h * w0[1], h * w0[2]}, e[4];
    qexp(xi, e);
    qmul(e, q0, q1);
    double h2 = h * h / 2.0, h3 = h * h * h / 3.0;
    double f[2][36], qq[2][36];
    memset(f, 0, sizeof f);
    memset(qq, 0, sizeof qq);
    for (int i = 0; i < 6; i++)
        f[0][i * 6 + i] = 1.0;
    for (int i = 0; i < 3; i++) {
        f[0][i * 6 + 3 + i] = h;
        qq[0][i * 6 + i] = qc_p * h3;
        qq[0][i * 6 + 3 + i] = qq[0][(3 + i) * 6 + i] = qc_p * h2;
        qq[0][(3 + i) * 6 + 3 + i] = qc_p * h;
    }
    /* Rotation: F = [[R(xi), h J_l], [0, J_l (I - h M)]], Q' = B^-1 Q B^-T (gp.py). */
    double th2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2], th = sqrt(th2);
    double ca, cb, cs, cc;
    if (th < JACOBIAN_SERIES_BELOW_RAD) {
        ca = 0.5 - th2 / 24.0;
        cb = 1.0 / 6.0 - th2 / 120.0;
        cs = 1.0 - th2 / 6.0;
        cc = 1.0 / 12.0 + th2 / 720.0;
    } else {
        ca = (1.0 - cos(th)) / th2;
        cb = (th - sin(th)) / (th2 * th);
        cs = sin(th) / th;
        cc = 1.0 / th2 - (1.0 + cos(th)) / (2.0 * th * sin(th));
    }
    double kx[9], k2[9], jl[9], rr[9], hw[9], mm[9], jm[9];
    hat(xi, kx);
    matmul(kx, kx, k2, 3, 3, 3);
    hat(w0, hw);
    double ww = w0[0] * w0[0] + w0[1] * w0[1] + w0[2] * w0[2];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double eye = (i == j) ? 1.0 : 0.0;
            jl[i * 3 + j] = eye + ca * kx[i * 3 + j] + cb * k2[i * 3 + j];
            rr[i * 3 + j] = eye + cs * kx[i * 3 + j] + ca * k2[i * 3 + j];
            mm[i * 3 + j] = 0.5 * hw[i * 3 + j] + cc * h * (ww * eye - w0[i] * w0[j]);
        }
    matmul(jl, mm, jm, 3, 3, 3);
    double blk[9], binv[36], qk[36], tmp[36];
    put3(f[1], 0, 0, rr);
    for (int i = 0; i < 9; i++)
        blk[i] = h * jl[i];
    put3(f[1], 0, 1, blk);
    for (int i = 0; i < 9; i++)
        blk[i] = jl[i] - h * jm[i];
    put3(f[1], 1, 1, blk);
    memset(binv, 0, sizeof binv);
    put3(binv, 0, 0, jl);
    put3(binv, 1, 1, jl);
    for (int i = 0; i < 9; i++)
        blk[i] = -jm[i];
    put3(binv, 1, 0, blk);
    memset(qk, 0, sizeof qk);
    for (int i = 0; i < 3; i++) {
        qk[i * 6 + i] = qc_r * h3;
        qk[i * 6 + 3 + i] = qk[(3 + i) * 6 + i] = qc_r * h2;
        qk[(3 + i) * 6 + 3 + i] = qc_r * h;
    }
    matmul(binv, qk, tmp, 6, 6, 6);
    matmul_bt(tmp, binv, qq[1], 6, 6, 6);

    /* Measurements: the position itself; the rotation's innovation Log(z R^T) with
     * H = J_r^-1(eps). */
    double hm[2][9], y[2][3], qc_[4], eps[3];
    memset(hm[0], 0, sizeof hm[0]);
    hm[0][0] = hm[0][4] = hm[0][8] = 1.0;
    memcpy(y[0], zp, sizeof y[0]);
    double q1c[4] = {-q1[0], -q1[1], -q1[2], q1[3]};
    qmul(zq, q1c, qc_);
    qlog(qc_, eps);
    memcpy(y[1], eps, sizeof y[1]);
    double e2 = eps[0] * eps[0] + eps[1] * eps[1] + eps[2] * eps[2], et = sqrt(e2), ce;
    if (et < JACOBIAN_SERIES_BELOW_RAD)
        ce = 1.0 / 12.0 + e2 / 720.0;
    else
        ce = 1.0 / e2 - (1.0 + cos(et)) / (2.0 * et * sin(et));
    double ke[9], ke2[9];
    hat(eps, ke);
    matmul(ke, ke, ke2, 3, 3, 3);
    for (int i = 0; i < 9; i++)
        hm[1][i] = ((i % 4) == 0 ? 1.0 : 0.0) + 0.5 * ke[i] + ce * ke2[i];

    int ok = 1;
    for (int grp = 0; grp < 2 && ok; grp++)
        ok = group_step(f[grp], NULL, qq[grp], hm[grp], y[grp], rm + 9 * grp,
                        m + 6 * grp, p + 36 * grp, g + 36 * grp, c + 6 * grp, sc + 36 * grp);
    if (ok) {
        /* Re-anchor the rotation on its filtered estimate. */
        double d[4];
        qexp(m + 6, d);
        qmul(d, q1, sq);
        for (int i = 0; i < 3; i++)
            sw[i] = w0[i] + m[9 + i];
        for (int i = 0; i < 6; i++)
            m[6 + i] = 0.0;
    }
    for (int i = 0; i < 13; i++)
        PyBuffer_Release(&v[i]);
    if (!ok) {
        PyErr_SetString(PyExc_ArithmeticError, "gp step: a singular covariance");
        return NULL;
    }
    Py_RETURN_NONE;
}

/* A whole-field buffer of rows of `row` doubles; its row count in *rows. */
static int get_rows(PyObject *obj, Py_buffer *view, Py_ssize_t row, const char *what,
                    Py_ssize_t *rows)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return 0;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0
        || view->len % (row * 8) != 0) {
        PyErr_Format(PyExc_ValueError, "gp smooth: %s must be rows of %zd doubles", what, row);
        PyBuffer_Release(view);
        return 0;
    }
    *rows = view->len / (row * 8);
    return 1;
}

/*
 * smooth_range(lo, hi, rot_means, sp, sq, sw, ps, cs, g, c, sc, ain_q, ain_w, a_q, a_w)
 * The backward pass from state hi (smoothed) down to lo: x_j = c_j + G_j d_j+1 with d the
 * smoothed state j+1 relative to its prediction anchor (positions absolute), P_j = Sc_j +
 * G_j P_j+1 G_j^T, cross C_j = G_j P_j+1. Whole field arrays (one row per state); rotation means
 * are written only when rot_means is true (gp_relinearize takes them from its window); the
 * covariances only when with_cov is true (the default; the relinearisation needs the means).
 */
static PyObject *smooth_range(PyObject *self, PyObject *args)
{
    Py_ssize_t lo, hi;
    int rot_means, with_cov = 1;
    PyObject *obj[12];
    if (!PyArg_ParseTuple(args, "nnpOOOOOOOOOOOO|p", &lo, &hi, &rot_means, &obj[0], &obj[1],
                          &obj[2], &obj[3], &obj[4], &obj[5], &obj[6], &obj[7], &obj[8],
                          &obj[9], &obj[10], &obj[11], &with_cov))
        return NULL;
    static const Py_ssize_t row[12] = {6, 4, 3, 72, 72, 72, 12, 72, 4, 3, 4, 3};
    static const char *names[12] = {"sp", "sq", "sw", "ps", "cs", "g", "c", "sc", "ain_q",
                                    "ain_w", "a_q", "a_w"};
    Py_buffer v[12];
    Py_ssize_t rows = -1, n;
    int got = 0;
    for (; got < 12; got++) {
        if (!get_rows(obj[got], &v[got], row[got], names[got], &n))
            break;
        if (rows < 0 || n < rows)
            rows = n;
    }
    if (got < 12) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        return NULL;
    }
    if (lo < 0 || hi >= rows || lo > hi) {
        for (int i = 0; i < 12; i++)
            PyBuffer_Release(&v[i]);
        PyErr_Format(PyExc_IndexError, "gp smooth: range [%zd, %zd] outside %zd rows", lo, hi,
                     rows);
        return NULL;
    }
    double *sp = v[0].buf, *sq = v[1].buf, *sw = v[2].buf, *ps = v[3].buf, *cs = v[4].buf;
    const double *g = v[5].buf, *c = v[6].buf, *sc = v[7].buf, *ain_q = v[8].buf;
    const double *ain_w = v[9].buf, *a_q = v[10].buf, *a_w = v[11].buf;
    for (Py_ssize_t j = hi - 1; j >= lo; j--) {
        const Py_ssize_t n1 = j + 1;
        double d[2][6], conj[4], rel[4];
        memcpy(d[0], sp + 6 * n1, sizeof d[0]);
        conj[0] = -ain_q[4 * n1]; conj[1] = -ain_q[4 * n1 + 1]; conj[2] = -ain_q[4 * n1 + 2];
        conj[3] = ain_q[4 * n1 + 3];
        qmul(sq + 4 * n1, conj, rel);
        qlog(rel, d[1]);
        for (int i = 0; i < 3; i++)
            d[1][3 + i] = sw[3 * n1 + i] - ain_w[3 * n1 + i];
        for (int grp = 0; grp < 2; grp++) {
            const double *gg = g + 72 * j + 36 * grp;
            double x[6];
            for (int i = 0; i < 6; i++) {
                double s2 = c[12 * j + 6 * grp + i];
                for (int l = 0; l < 6; l++)
                    s2 += gg[i * 6 + l] * d[grp][l];
                x[i] = s2;
            }
            if (grp == 0) {
                memcpy(sp + 6 * j, x, sizeof x);
            } else if (rot_means) {
                double e[4];
                qexp(x, e);
                qmul(e, a_q + 4 * j, sq + 4 * j);
                for (int i = 0; i < 3; i++)
                    sw[3 * j + i] = a_w[3 * j + i] + x[3 + i];
            }
            if (!with_cov)
                continue;
            double *cc = cs + 72 * j + 36 * grp, *pj = ps + 72 * j + 36 * grp;
            matmul(gg, ps + 72 * n1 + 36 * grp, cc, 6, 6, 6);
            matmul_bt(cc, gg, pj, 6, 6, 6);
            for (int i = 0; i < 36; i++)
                pj[i] += sc[72 * j + 36 * grp + i];
            sym(pj, 6);
        }
    }
    for (int i = 0; i < 12; i++)
        PyBuffer_Release(&v[i]);
    Py_RETURN_NONE;
}

/* J_r^-1(x) = I + x^/2 + c x^x^ (sign -1: J_l^-1(x) = J_r^-1(-x)). */
static void jr_inv(const double *x, double sign, double *out)
{
    double t2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2], t = sqrt(t2), c;
    if (t < JACOBIAN_SERIES_BELOW_RAD)
        c = 1.0 / 12.0 + t2 / 720.0;
    else
        c = 1.0 / t2 - (1.0 + cos(t)) / (2.0 * t * sin(t));
    double k[9], k2[9];
    hat(x, k);
    matmul(k, k, k2, 3, 3, 3);
    for (int i = 0; i < 9; i++)
        out[i] = ((i % 4) == 0 ? 1.0 : 0.0) + sign * 0.5 * k[i] + c * k2[i];
}

/*
 * The rotation prior between nominal states 0 and 1 in transition form (gp.py's
 * _rot_factors / _rot_transition, the same Jacobians as the batch): x1 = F x0 + u + n(Qp).
 */
static int rot_transition(const double *q0, const double *w0, const double *q1,
                          const double *w1, double h, double qc, double *f, double *u,
                          double *qp)
{
    double q0c[4] = {-q0[0], -q0[1], -q0[2], q0[3]}, rel[4], xi[3];
    qmul(q1, q0c, rel);
    qlog(rel, xi);
    double jli[9], jri[9], hw[9], mm[9];
    jr_inv(xi, -1.0, jli);
    jr_inv(xi, 1.0, jri);
    double t2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2], t = sqrt(t2), c;
    if (t < JACOBIAN_SERIES_BELOW_RAD)
        c = 1.0 / 12.0 + t2 / 720.0;
    else
        c = 1.0 / t2 - (1.0 + cos(t)) / (2.0 * t * sin(t));
    double xw = xi[0] * w1[0] + xi[1] * w1[1] + xi[2] * w1[2];
    hat(w1, hw);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            mm[i * 3 + j] = 0.5 * hw[i * 3 + j]
                + c * ((i == j ? xw : 0.0) + xi[i] * w1[j] - 2.0 * w1[i] * xi[j]);
    /* B = [[J, 0], [M J, J]] (J = J_l^-1(xi)), so B^-1 = [[L, 0], [N, L]] with L = J_l(xi) and
     * N = -L M; A = [[-J_r^-1, -h I], [-M J_r^-1, -I]] gives F = -B^-1 A = [[L J_r^-1, h L],
     * [0, L (I - h M)]], u = -B^-1 e0 and Qp = B^-1 Q B^-T by 3x3 blocks. */
    double ca, cb;
    if (t < JACOBIAN_SERIES_BELOW_RAD) {
        ca = 0.5 - t2 / 24.0;
        cb = 1.0 / 6.0 - t2 / 120.0;
    } else {
        ca = (1.0 - cos(t)) / t2;
        cb = (t - sin(t)) / (t2 * t);
    }
    double kx[9], k2[9], l[9], nn[9], blk[9], e0[6];
    hat(xi, kx);
    matmul(kx, kx, k2, 3, 3, 3);
    for (int i = 0; i < 9; i++)
        l[i] = ((i % 4) == 0 ? 1.0 : 0.0) + ca * kx[i] + cb * k2[i];
    matmul(l, mm, nn, 3, 3, 3);
    for (int i = 0; i < 9; i++)
        nn[i] = -nn[i];
    for (int i = 0; i < 3; i++) {
        double s = 0.0;
        for (int j = 0; j < 3; j++)
            s += jli[i * 3 + j] * w1[j];
        e0[i] = xi[i] - h * w0[i];
        e0[3 + i] = s - w0[i];
    }
    memset(f, 0, 36 * sizeof(double));
    matmul(l, jri, blk, 3, 3, 3);
    put3(f, 0, 0, blk);
    for (int i = 0; i < 9; i++)
        blk[i] = h * l[i];
    put3(f, 0, 1, blk);
    for (int i = 0; i < 9; i++)
        blk[i] = l[i] + h * nn[i];
    put3(f, 1, 1, blk);
    for (int i = 0; i < 3; i++) {
        double s0 = 0.0, s1 = 0.0;
        for (int j = 0; j < 3; j++) {
            s0 += l[i * 3 + j] * e0[j];
            s1 += nn[i * 3 + j] * e0[j] + l[i * 3 + j] * e0[3 + j];
        }
        u[i] = -s0;
        u[3 + i] = -s1;
    }
    double h2 = h * h / 2.0, h3 = h * h * h / 3.0, ll[9], ln[9], nl[9], n2[9];
    matmul_bt(l, l, ll, 3, 3, 3);
    matmul_bt(l, nn, ln, 3, 3, 3);
    matmul_bt(nn, l, nl, 3, 3, 3);
    matmul_bt(nn, nn, n2, 3, 3, 3);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            int r = 3 * i + j;
            double q00 = h3 * ll[r], q01 = h3 * ln[r] + h2 * ll[r];
            double q10 = h3 * nl[r] + h2 * ll[r];
            double q11 = h3 * n2[r] + h2 * (nl[r] + ln[r]) + h * ll[r];
            qp[i * 6 + j] = qc * q00;
            qp[i * 6 + 3 + j] = qc * q01;
            qp[(3 + i) * 6 + j] = qc * q10;
            qp[(3 + i) * 6 + 3 + j] = qc * q11;
        }
    return 1;
}

/*
 * relin_range(lo, hi, passes, tol, qc_r, t, zq, rm, a_q, a_w, ain_q, ain_w, g, c, sc, pf, fq,
 *             fw, sq, sw, m, p) -> the first state relinearised (hi if none)
 * Up to `passes` passes of the iterated extended Kalman smoother over the rotations of the newest
 * states. Each: the backward pass of the rotation means from hi - 1 down to lo, then the
 * first state j in [lo, hi) whose smoothed rotation (sq, sw) moved from its
 * linearisation point (a_q, a_w) by more than tol (rad; the velocity times the spacing) and all
 * newer ones are relinearised at their smoothed values: the forward filter is re-run from the
 * filtered distribution of state j - 1 (fq, fw, pf), rewriting the conditionals (g, c, sc, group
 * 1), the anchors and the filtered rotations; m (2, 6), p (2, 6, 6) the newest filtered state
 * (its rotation re-anchored: m[1] = 0). lo >= 1 (state lo - 1 must exist).
 */
static PyObject *relin_range(PyObject *self, PyObject *args)
{
    Py_ssize_t lo, hi;
    int passes;
    double tol, qc;
    PyObject *obj[17];
    if (!PyArg_ParseTuple(args, "nniddOOOOOOOOOOOOOOOOO", &lo, &hi, &passes, &tol, &qc, &obj[0],
                          &obj[1], &obj[2], &obj[3], &obj[4], &obj[5], &obj[6], &obj[7],
                          &obj[8], &obj[9], &obj[10], &obj[11], &obj[12], &obj[13], &obj[14],
                          &obj[15], &obj[16]))
        return NULL;
    static const Py_ssize_t row[15] = {1, 4, 18, 4, 3, 4, 3, 72, 12, 72, 36, 4, 3, 4, 3};
    static const char *names[17] = {"t", "zq", "rm", "a_q", "a_w", "ain_q", "ain_w", "g", "c",
                                    "sc", "pf", "fq", "fw", "sq", "sw", "m", "p"};
    Py_buffer v[17];
    Py_ssize_t rows = -1, nr;
    int got = 0;
    for (; got < 15; got++) {
        if (!get_rows(obj[got], &v[got], row[got], names[got], &nr))
            break;
        if (rows < 0 || nr < rows)
            rows = nr;
    }
    if (got == 15) {
        for (; got < 17; got++)
            if (!get_doubles(obj[got], &v[got], got == 15 ? 12 : 72, names[got], 1))
                break;
    }
    if (got < 17) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        return NULL;
    }
    if (lo < 1 || hi > rows || lo > hi) {
        for (int i = 0; i < 17; i++)
            PyBuffer_Release(&v[i]);
        PyErr_Format(PyExc_IndexError, "gp relin: range [%zd, %zd) outside %zd rows", lo, hi,
                     rows);
        return NULL;
    }
    const double *t = v[0].buf, *zq = v[1].buf, *rm = v[2].buf;
    double *a_q = v[3].buf, *a_w = v[4].buf, *ain_q = v[5].buf, *ain_w = v[6].buf;
    double *g = v[7].buf, *c = v[8].buf, *sc = v[9].buf, *pf = v[10].buf, *fq = v[11].buf;
    double *fw = v[12].buf, *sq = v[13].buf, *sw = v[14].buf, *mnew = v[15].buf;
    double *pnew = v[16].buf;
    Py_ssize_t j0 = hi, first = hi;
    int ok = 1;
    for (int pass = 0; pass < passes && ok; pass++) {
    /* The backward pass of the rotation means from the newest (smoothed = filtered) to lo. */
    for (Py_ssize_t j = hi - 2; j >= lo; j--) {
        const Py_ssize_t n1 = j + 1;
        double d[6], cj[4], rel[4], x[6], e[4];
        cj[0] = -ain_q[4 * n1]; cj[1] = -ain_q[4 * n1 + 1]; cj[2] = -ain_q[4 * n1 + 2];
        cj[3] = ain_q[4 * n1 + 3];
        qmul(sq + 4 * n1, cj, rel);
        qlog(rel, d);
        for (int i = 0; i < 3; i++)
            d[3 + i] = sw[3 * n1 + i] - ain_w[3 * n1 + i];
        const double *gg = g + 72 * j + 36;
        for (int i = 0; i < 6; i++) {
            double s2 = c[12 * j + 6 + i];
            for (int l = 0; l < 6; l++)
                s2 += gg[i * 6 + l] * d[l];
            x[i] = s2;
        }
        qexp(x, e);
        qmul(e, a_q + 4 * j, sq + 4 * j);
        for (int i = 0; i < 3; i++)
            sw[3 * j + i] = a_w[3 * j + i] + x[3 + i];
    }
    j0 = hi;
    for (Py_ssize_t j = lo; j < hi; j++) {
        double ac[4] = {-a_q[4 * j], -a_q[4 * j + 1], -a_q[4 * j + 2], a_q[4 * j + 3]};
        double rel[4], d[3];
        qmul(sq + 4 * j, ac, rel);
        qlog(rel, d);
        double dr = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), dw = 0.0;
        for (int i = 0; i < 3; i++)
            dw += (sw[3 * j + i] - a_w[3 * j + i]) * (sw[3 * j + i] - a_w[3 * j + i]);
        dw = sqrt(dw) * (t[j] - t[j - 1]);
        if (dr > tol || dw > tol) {
            j0 = j;
            break;
        }
    }
    if (j0 < first)
        first = j0;
    if (j0 >= hi)
        break;
    double m[6], p[36];
    for (Py_ssize_t j = j0; j < hi && ok; j++) {
        const Py_ssize_t k = j - 1;
        /* The filtered rotation of k about its own linearisation point. */
        if (j == j0) {
            double ac[4] = {-a_q[4 * k], -a_q[4 * k + 1], -a_q[4 * k + 2], a_q[4 * k + 3]};
            double rel[4];
            qmul(fq + 4 * k, ac, rel);
            qlog(rel, m);
            for (int i = 0; i < 3; i++)
                m[3 + i] = fw[3 * k + i] - a_w[3 * k + i];
            memcpy(p, pf + 36 * k, sizeof p);
        }
        double q1[4], w1[3];
        memcpy(q1, sq + 4 * j, sizeof q1);
        memcpy(w1, sw + 3 * j, sizeof w1);
        double f[36], u[6], qp[36];
        if (!rot_transition(a_q + 4 * k, a_w + 3 * k, q1, w1, t[j] - t[k], qc, f, u, qp)) {
            ok = 0;
            break;
        }
        memcpy(ain_q + 4 * j, q1, sizeof q1);
        memcpy(ain_w + 3 * j, w1, sizeof w1);
        memcpy(a_q + 4 * j, q1, sizeof q1);
        memcpy(a_w + 3 * j, w1, sizeof w1);
        double q1c[4] = {-q1[0], -q1[1], -q1[2], q1[3]}, rel[4], eps[3], hm[9];
        qmul(zq + 4 * j, q1c, rel);
        qlog(rel, eps);
        jr_inv(eps, 1.0, hm);
        ok = group_step(f, u, qp, hm, eps, rm + 18 * j + 9, m, p, g + 72 * k + 36,
                        c + 12 * k + 6, sc + 72 * k + 36);
        if (!ok)
            break;
        double e[4];
        qexp(m, e);
        qmul(e, q1, fq + 4 * j);
        for (int i = 0; i < 3; i++)
            fw[3 * j + i] = w1[i] + m[3 + i];
        memcpy(pf + 36 * j, p, sizeof p);
    }
    if (ok) {
        /* The newest: re-anchored on its filtered estimate (what the next append predicts
         * from), and its smoothed state is the filtered one. */
        const Py_ssize_t k = hi - 1;
        memcpy(sq + 4 * k, fq + 4 * k, 4 * sizeof(double));
        memcpy(sw + 3 * k, fw + 3 * k, 3 * sizeof(double));
        memcpy(a_q + 4 * k, fq + 4 * k, 4 * sizeof(double));
        memcpy(a_w + 3 * k, fw + 3 * k, 3 * sizeof(double));
        for (int i = 0; i < 6; i++)
            mnew[6 + i] = 0.0;
        memcpy(pnew + 36, p, sizeof p);
    }
    }
    for (int i = 0; i < 17; i++)
        PyBuffer_Release(&v[i]);
    if (!ok) {
        PyErr_SetString(PyExc_ArithmeticError, "gp relin: a singular covariance");
        return NULL;
    }
    return PyLong_FromSsize_t(first);
}

/*
 * eval_one(t_s, lo, n, t, sp, sq, sw) -> (bracket, (x, y, z), (qx, qy, qz, qw))
 * One pose between the two smoothed states of the bracket of t_s (clamped to [lo, n - 2]): the
 * cubic Hermite curve of the positions and velocities, and of xi = Log(R_1 R_0^T) with the end
 * slopes w_0 and J_l^-1(xi) w_1 (GPSegment.evaluate_one's arithmetic, in C). The caller makes
 * the bracket's states current first (it asks for the bracket alone when t_s is new).
 */
static PyObject *eval_one(PyObject *self, PyObject *args)
{
    double ts;
    Py_ssize_t lo, n;
    PyObject *obj[4];
    if (!PyArg_ParseTuple(args, "dnnOOOO", &ts, &lo, &n, &obj[0], &obj[1], &obj[2], &obj[3]))
        return NULL;
    static const Py_ssize_t row[4] = {1, 6, 4, 3};
    static const char *names[4] = {"t", "sp", "sq", "sw"};
    Py_buffer v[4];
    Py_ssize_t rows = -1, nr;
    int got = 0;
    for (; got < 4; got++) {
        if (!get_rows(obj[got], &v[got], row[got], names[got], &nr))
            break;
        if (rows < 0 || nr < rows)
            rows = nr;
    }
    if (got < 4 || lo < 0 || n > rows || n - lo < 2) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        if (got == 4)
            PyErr_Format(PyExc_IndexError, "gp eval: states [%zd, %zd) outside %zd rows", lo,
                         n, rows);
        return NULL;
    }
    const double *t = v[0].buf, *sp = v[1].buf, *sq = v[2].buf, *sw = v[3].buf;
    /* bisect_right(t, ts, lo, n) - 1, clamped */
    Py_ssize_t a = lo, b = n;
    while (a < b) {
        Py_ssize_t mid = (a + b) / 2;
        if (ts < t[mid])
            b = mid;
        else
            a = mid + 1;
    }
    Py_ssize_t i = a - 1;
    if (i < lo)
        i = lo;
    else if (i > n - 2)
        i = n - 2;
    double t0 = t[i], h = t[i + 1] - t0, s = (ts - t0) / h, s2 = s * s, s3 = s2 * s;
    double b0 = 2 * s3 - 3 * s2 + 1, b1 = (s3 - 2 * s2 + s) * h;
    double b2 = -2 * s3 + 3 * s2, b3 = (s3 - s2) * h;
    const double *p0 = sp + 6 * i, *p1 = sp + 6 * i + 6;
    double pos[3];
    for (int k = 0; k < 3; k++)
        pos[k] = b0 * p0[k] + b1 * p0[3 + k] + b2 * p1[k] + b3 * p1[3 + k];
    const double *q0 = sq + 4 * i, *q1 = sq + 4 * i + 4, *w0 = sw + 3 * i, *w1 = sw + 3 * i + 3;
    double q0c[4] = {-q0[0], -q0[1], -q0[2], q0[3]}, rel[4], xi[3], jli[9], d[3], e[3], eq[4];
    double out[4];
    qmul(q1, q0c, rel);
    qlog(rel, xi);
    jr_inv(xi, -1.0, jli);
    for (int k = 0; k < 3; k++)
        d[k] = jli[3 * k] * w1[0] + jli[3 * k + 1] * w1[1] + jli[3 * k + 2] * w1[2];
    for (int k = 0; k < 3; k++)
        e[k] = b1 * w0[k] + b2 * xi[k] + b3 * d[k];
    qexp(e, eq);
    qmul(eq, q0, out);
    for (int k = 0; k < 4; k++)
        PyBuffer_Release(&v[k]);
    return Py_BuildValue("n(ddd)(dddd)", i, pos[0], pos[1], pos[2], out[0], out[1], out[2],
                         out[3]);
}

/*
 * pos_refilter(lo, hi, t, zp, rm, qp, fpm, fpc, g, c, sc)
 * The position filter re-run from the filtered state lo (fpm, fpc rows lo) to state hi - 1 with
 * each interval's own density qp[k] (the interval ending at state k): the live density of the
 * newest intervals (gp.py, "Noise and prior density"). Writes the filtered rows lo + 1 .. hi - 1
 * and the position group's conditionals (g, c, sc) of states lo .. hi - 2. Whole field arrays.
 */
static PyObject *pos_refilter(PyObject *self, PyObject *args)
{
    Py_ssize_t lo, hi;
    PyObject *obj[9];
    if (!PyArg_ParseTuple(args, "nnOOOOOOOOO", &lo, &hi, &obj[0], &obj[1], &obj[2], &obj[3],
                          &obj[4], &obj[5], &obj[6], &obj[7], &obj[8]))
        return NULL;
    static const Py_ssize_t row[9] = {1, 3, 18, 1, 6, 36, 72, 12, 72};
    static const char *names[9] = {"t", "zp", "rm", "qp", "fpm", "fpc", "g", "c", "sc"};
    Py_buffer v[9];
    Py_ssize_t rows = -1, nr;
    int got = 0;
    for (; got < 9; got++) {
        if (!get_rows(obj[got], &v[got], row[got], names[got], &nr))
            break;
        if (rows < 0 || nr < rows)
            rows = nr;
    }
    if (got < 9 || lo < 0 || hi > rows || hi - lo < 1) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        if (got == 9)
            PyErr_Format(PyExc_IndexError, "gp refilter: states [%zd, %zd) outside %zd rows",
                         lo, hi, rows);
        return NULL;
    }
    const double *t = v[0].buf, *zp = v[1].buf, *rm = v[2].buf, *qp = v[3].buf;
    double *fpm = v[4].buf, *fpc = v[5].buf, *g = v[6].buf, *c = v[7].buf, *sc = v[8].buf;
    static const double hm[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0};
    double m[6], p[36];
    memcpy(m, fpm + 6 * lo, sizeof m);
    memcpy(p, fpc + 36 * lo, sizeof p);
    int ok = 1;
    for (Py_ssize_t k = lo + 1; k < hi && ok; k++) {
        double h = t[k] - t[k - 1], q = qp[k], f[36], qq[36];
        memset(f, 0, sizeof f);
        memset(qq, 0, sizeof qq);
        for (int i = 0; i < 6; i++)
            f[i * 6 + i] = 1.0;
        for (int i = 0; i < 3; i++) {
            f[i * 6 + 3 + i] = h;
            qq[i * 6 + i] = q * h * h * h / 3.0;
            qq[i * 6 + 3 + i] = qq[(3 + i) * 6 + i] = q * h * h / 2.0;
            qq[(3 + i) * 6 + 3 + i] = q * h;
        }
        ok = group_step(f, NULL, qq, hm, zp + 3 * k, rm + 18 * k, m, p, g + 72 * (k - 1),
                        c + 12 * (k - 1), sc + 72 * (k - 1));
        memcpy(fpm + 6 * k, m, sizeof m);
        memcpy(fpc + 36 * k, p, sizeof p);
    }
    for (int i = 0; i < 9; i++)
        PyBuffer_Release(&v[i]);
    if (!ok) {
        PyErr_SetString(PyExc_ArithmeticError, "gp refilter: a singular covariance");
        return NULL;
    }
    Py_RETURN_NONE;
}

/*
 * lag_cv(t, y, log_lam, score, first, deepest, mask, big)
 * gp.py's _lag_cv_pass in C (its numpy reference): for each lambda the constant-velocity filter
 * over y (n, 3; unit noise, density 10^-log_lam, diffuse velocity big), and from every newest
 * sample k >= first the backward steps to k - deepest; the leave-one-out residuals of the lags
 * whose bit is set in mask are summed into score (m).
 */
static PyObject *lag_cv(PyObject *self, PyObject *args)
{
    PyObject *obj[4];
    Py_ssize_t first;
    int deepest;
    long mask;
    double big;
    if (!PyArg_ParseTuple(args, "OOOOnild", &obj[0], &obj[1], &obj[2], &obj[3], &first,
                          &deepest, &mask, &big))
        return NULL;
    static const Py_ssize_t row[4] = {1, 3, 1, 1};
    static const char *names[4] = {"t", "y", "log_lam", "score"};
    Py_buffer v[4];
    Py_ssize_t cnt[4];
    int got = 0;
    for (; got < 4; got++)
        if (!get_rows(obj[got], &v[got], row[got], names[got], &cnt[got]))
            break;
    if (got < 4 || cnt[1] != cnt[0] || cnt[3] != cnt[2] || cnt[0] < 2 || deepest < 1
        || first < deepest) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&v[i]);
        if (got == 4)
            PyErr_SetString(PyExc_ValueError, "gp lag_cv: inconsistent sizes");
        return NULL;
    }
    const Py_ssize_t n = cnt[0], m = cnt[2];
    const double *t = v[0].buf, *y = v[1].buf, *ll = v[2].buf;
    double *score = v[3].buf;
    /* Per state: filtered p (3), v (3), covariance (a, b, c); predicted covariance (a, b, c). */
    double *st = PyMem_Malloc(sizeof(double) * 12 * (size_t)n);
    if (st == NULL) {
        for (int i = 0; i < 4; i++)
            PyBuffer_Release(&v[i]);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t g = 0; g < m; g++) {
        const double qc = pow(10.0, -ll[g]);
        double *s0 = st;
        for (int i = 0; i < 3; i++) {
            s0[i] = y[i];
            s0[3 + i] = 0.0;
        }
        s0[6] = 1.0; s0[7] = 0.0; s0[8] = big;
        double total = 0.0;
        for (Py_ssize_t k = 1; k < n; k++) {
            double *sp = st + 12 * (k - 1), *sk = st + 12 * k;
            const double h = t[k] - t[k - 1];
            const double a = sp[6] + 2.0 * h * sp[7] + h * h * sp[8] + qc * h * h * h / 3.0;
            const double b = sp[7] + h * sp[8] + qc * h * h / 2.0;
            const double c = sp[8] + qc * h;
            sk[9] = a; sk[10] = b; sk[11] = c;
            const double ka = a / (a + 1.0), kb = b / (a + 1.0);
            for (int i = 0; i < 3; i++) {
                const double xp = sp[i] + h * sp[3 + i], nu = y[3 * k + i] - xp;
                sk[i] = xp + ka * nu;
                sk[3 + i] = sp[3 + i] + kb * nu;
            }
            sk[6] = a - ka * a; sk[7] = b - ka * b; sk[8] = c - kb * b;
            if (k < first)
                continue;
            double smp[3], smv[3], sa = sk[6], sb = sk[7], sc = sk[8];
            for (int i = 0; i < 3; i++) {
                smp[i] = sk[i];
                smv[i] = sk[3 + i];
            }
            for (int lag = 1; lag <= deepest; lag++) {
                const Py_ssize_t j = k - lag;
                const double *fj = st + 12 * j, *pj = st + 12 * (j + 1);
                const double hh = t[j + 1] - t[j];
                const double a0 = fj[6], b0 = fj[7], c0 = fj[8];
                const double a1 = pj[9], b1 = pj[10], c1 = pj[11];
                const double pf00 = a0 + hh * b0, pf01 = b0, pf10 = b0 + hh * c0, pf11 = c0;
                const double det = a1 * c1 - b1 * b1;
                const double i00 = c1 / det, i01 = -b1 / det, i11 = a1 / det;
                const double g00 = pf00 * i00 + pf01 * i01, g01 = pf00 * i01 + pf01 * i11;
                const double g10 = pf10 * i00 + pf11 * i01, g11 = pf10 * i01 + pf11 * i11;
                for (int i = 0; i < 3; i++) {
                    const double dp = smp[i] - (fj[i] + hh * fj[3 + i]);
                    const double dv = smv[i] - fj[3 + i];
                    smp[i] = fj[i] + g00 * dp + g01 * dv;
                    smv[i] = fj[3 + i] + g10 * dp + g11 * dv;
                }
                const double da = sa - a1, db = sb - b1, dc = sc - c1;
                const double na = a0 + g00 * (g00 * da + g01 * db) + g01 * (g00 * db + g01 * dc);
                const double nb = b0 + g00 * (g10 * da + g11 * db) + g01 * (g10 * db + g11 * dc);
                const double nc = c0 + g10 * (g10 * da + g11 * db) + g11 * (g10 * db + g11 * dc);
                sa = na; sb = nb; sc = nc;
                if (mask & (1L << lag)) {
                    double lev = 1.0 - sa;
                    if (lev < 1e-9)
                        lev = 1e-9;
                    for (int i = 0; i < 3; i++) {
                        const double r = (y[3 * j + i] - smp[i]) / lev;
                        total += r * r;
                    }
                }
            }
        }
        score[g] = total;
    }
    PyMem_Free(st);
    for (int i = 0; i < 4; i++)
        PyBuffer_Release(&v[i]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"ekf_step", ekf_step, METH_VARARGS,
     "One filter step of the gp method (see pose_interp/core/methods/gp.py)."},
    {"smooth_range", smooth_range, METH_VARARGS,
     "The gp method's backward pass over a range of states (see gp.py)."},
    {"eval_one", eval_one, METH_VARARGS,
     "One pose of the gp method between its smoothed states (see gp.py)."},
    {"relin_range", relin_range, METH_VARARGS,
     "One relinearisation pass of the gp method's newest rotations (see gp.py)."},
    {"lag_cv", lag_cv, METH_VARARGS,
     "The gp method's live-density criterion for a grid of lambdas (see gp.py)."},
    {"pos_refilter", pos_refilter, METH_VARARGS,
     "The gp method's position filter re-run over its live intervals (see gp.py)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_gp", "Compiled per-append step of the gp method.", -1, methods,
};

PyMODINIT_FUNC PyInit__gp(void)
{
    return PyModule_Create(&module);
}
