/*
 * Compiled state and kernels of the ``spline`` method (pose_interp/core/methods/interpolating.py
 * documents the method; interpolating_reference.py is its plain numpy reference).
 *
 * One ``State`` reads a run's samples (stamps, positions, quaternions) from arrays it does not
 * own (the buffer ``PoseSpline`` keeps them in, bound with ``bind``: the samples are held once)
 * and holds the solved differences (translation d_j, rotation w_j), 6 doubles per sample: the
 * per-interval basis,
 * relative rotations and evaluation tables are recomputed from the knots when needed instead of
 * stored (they cost a few dozen flops; storing them cost 1.2 KB per interval). It builds (band LU
 * of the linear system, then chord steps on the rotation rows, Newton where they are slow or
 * stall), appends (the window solve: forward
 * difference Jacobian blocks, band LU, warm-started chord steps), trims and compacts, and
 * evaluates poses and derivatives. Only the C API of Python is used (the buffer protocol for
 * arrays), so one build serves every numpy version.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "buffers.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The solver's constants; interpolating.py re-exports them (their reasons are documented there). */
#define GN_STEP_TOL_RAD 1e-12
#define GN_CHORD_STOP 1e-14
#define CHORD_REFRESH_RATIO 0.1
/* Below this step (rad) a slow chord step is rounding noise, not a stale Jacobian. */
#define CHORD_REFRESH_MIN_RAD 1e-9
#define WINDOW_DIVERGED_RAD (2.0 * 3.14159265358979323846)
#define GN_MAX_ITERATIONS 30
#define CHORD_MAX_RATIO 0.2
#define CHORD_MAX_STEPS 12
#define CHORD_NEWTON_RATIO 0.08
#define WINDOW_FD_STEP_RAD (1.0 / 67108864.0) /* 2^-26 */
#define WINDOW_FRESH_ROWS 3
/* The batch Newton (where the chord stalls): at most this many steps; a step larger than
 * NEWTON_CHECK_STEP_RAD must lower the largest residual, else it is halved (at most
 * NEWTON_MAX_HALVINGS times), as the reference's Newton does. */
#define NEWTON_MAX_STEPS 60
#define NEWTON_CHECK_STEP_RAD 0.05
#define NEWTON_MAX_HALVINGS 8
/* Scalar band of the batch Jacobian: a row block touches column blocks r - 2 .. r + 2. */
#define NEWTON_KL 8
#define NEWTON_KU 8
#define SMALL_ANGLE_RAD 1e-6
/* qmul and qlog, shared with the other kernels (needs SMALL_ANGLE_RAD above). */
#include "quaternion.h"
#define COMPACT_MIN 256
/* Room kept beyond the samples, as a divisor of them: capacity grows and shrinks by 1/SLACK_DIV
 * and trimmed rows are compacted away once they reach 1/SLACK_DIV of the held ones, so a sliding
 * window holds at most about (1 + 2 / SLACK_DIV) times its rows (issue 9; 4 held up to 1.5x).
 * Each row is then moved about SLACK_DIV times over its life (a memmove of 112 bytes each). */
#define SLACK_DIV 16
/* Samples kept before the first served interval: its basis reads the two knots before it. */
#define KEEP_BEFORE 3
#define WIN_KL 9
#define WIN_KU 5
#define TINY 1e-300

/* Result codes of build and append (interpolating.py names them). */
enum { DONE_WINDOW = 0, DONE_BATCH = 1, NEEDS_GN = 2, SINGULAR = 3, WINDOW_FAILED = 4,
       DONE_NEWTON = 5 };

/* ------------------------------------------------------------------ scalar helpers */

/* exp of the rotation vector s * r: sin(t/2)/t has no cancellation; t = 0 needs only TINY. */
static inline void qexp_scaled(double s, const double *r, double *o)
{
    double x = s * r[0], y = s * r[1], z = s * r[2];
    double th = sqrt(x * x + y * y + z * z);
    double half = 0.5 * th;
    double sc = sin(half) / (th + TINY);
    o[0] = x * sc;
    o[1] = y * sc;
    o[2] = z * sc;
    o[3] = cos(half);
}

/* R(q)^T v for a unit quaternion q. */
static inline void rot_t(const double *q, const double *v, double *o)
{
    double ux = -q[0], uy = -q[1], uz = -q[2], w = q[3];
    double tx = 2.0 * (uy * v[2] - uz * v[1]);
    double ty = 2.0 * (uz * v[0] - ux * v[2]);
    double tz = 2.0 * (ux * v[1] - uy * v[0]);
    o[0] = v[0] + w * tx + (uy * tz - uz * ty);
    o[1] = v[1] + w * ty + (uz * tx - ux * tz);
    o[2] = v[2] + w * tz + (ux * ty - uy * tx);
}

static inline void cross(const double *a, const double *b, double *o)
{
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

/*
 * Cumulative basis of interval i (knots t[0..n), the end knots clamped), closed form: b[4k + j]
 * is the u^j coefficient of Bt_{i+1+k} (see _basis_one's derivation in the reference).
 */
static void basis_knots(const double *k, double *b)
{
    double h = k[3] - k[2];
    double d1 = k[2] - k[1];
    double a = 1.0 / (k[3] - k[1]);
    double r = h / (k[4] - k[2]);
    double c = h * h * a / (k[3] - k[0]);
    double n0 = a * d1;
    double n1 = a * (h - d1) + 1.0;
    double n2 = -a * h - r;
    double dd = 1.0 / (k[4] - k[1]);
    b[0] = 1.0 - c; b[1] = 3.0 * c; b[2] = -3.0 * c; b[3] = c;
    b[4] = dd * d1 * n0;
    b[5] = dd * (d1 * n1 + h * n0);
    b[6] = dd * (d1 * n2 + h * n1) + r;
    b[7] = dd * h * n2;
    b[8] = 0.0; b[9] = 0.0; b[10] = 0.0;
    b[11] = r * h / (k[5] - k[2]);
}

static void basis_one(const double *t, Py_ssize_t n, Py_ssize_t i, double *b)
{
    double k[6];
    for (int j = 0; j < 6; j++) {
        Py_ssize_t m = i - 2 + j;
        if (m < 0) m = 0;
        if (m > n - 1) m = n - 1;
        k[j] = t[m];
    }
    basis_knots(k, b);
}

/* Factor coefficients (-a2, e1 - a1, e2, e3) and linear coefficients (e1 - a1, e2 - a2, e3). */
static void row_coefficients(const double *b, double *c4, double *lin)
{
    double a0 = b[0], a1 = b[4];
    double e0 = b[0] + b[1] + b[2] + b[3];
    double e1 = b[4] + b[5] + b[6] + b[7];
    double e2 = b[8] + b[9] + b[10] + b[11];
    if (c4) {
        c4[0] = -a1; c4[1] = e0 - a0; c4[2] = e1; c4[3] = e2;
    }
    if (lin) {
        lin[0] = e0 - a0; lin[1] = e1 - a1; lin[2] = e2;
    }
}

/* q_{i+1}^-1 q_i */
static inline void dinv_of(const double *q, Py_ssize_t i, double *o)
{
    double c[4] = {-q[4 * (i + 1)], -q[4 * (i + 1) + 1], -q[4 * (i + 1) + 2], q[4 * (i + 1) + 3]};
    qmul(c, q + 4 * i, o);
}

/*
 * Twice the vector part (sign of w made positive) of D^-1 F1 F2 F3 F4, F_k = exp(c_k w_k), with
 * w = (w_{i+2}, w_{i+1}, w_{i+2}, w_{i+3}): the residual of one relative rotation row.
 */
static inline void rel_residual(const double *c4, const double *wa, const double *wb,
                                const double *wc, const double *dinv, double *out)
{
    double f[4], x[4], y[4];
    memcpy(x, dinv, sizeof x);
    qexp_scaled(c4[0], wb, f); qmul(x, f, y);
    qexp_scaled(c4[1], wa, f); qmul(y, f, x);
    qexp_scaled(c4[2], wb, f); qmul(x, f, y);
    qexp_scaled(c4[3], wc, f); qmul(y, f, x);
    double sg = x[3] < 0.0 ? -2.0 : 2.0;
    out[0] = x[0] * sg;
    out[1] = x[1] * sg;
    out[2] = x[2] * sg;
}

/* ------------------------------------------------------------------ band LU (as LAPACK gbtrf) */

/*
 * Row r stores columns r - kl .. r + kl + ku (width 2 kl + ku + 1): the band plus the fill of
 * partial pivoting. Multipliers stay where they were computed; the solve interleaves the swaps.
 */
#define BAND(ab, wd, kl, r, c) ((ab)[(r) * (wd) + ((c) - (r) + (kl))])

static int band_lu(double *ab, Py_ssize_t n, int kl, int ku, Py_ssize_t *piv)
{
    int wd = 2 * kl + ku + 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t last = k + kl < n - 1 ? k + kl : n - 1;
        Py_ssize_t p = k;
        double best = fabs(BAND(ab, wd, kl, k, k));
        for (Py_ssize_t r = k + 1; r <= last; r++) {
            double v = fabs(BAND(ab, wd, kl, r, k));
            if (v > best) {
                best = v;
                p = r;
            }
        }
        piv[k] = p;
        if (best == 0.0)
            return (int)(k + 1);
        Py_ssize_t cend = k + kl + ku < n - 1 ? k + kl + ku : n - 1;
        if (p != k) {
            for (Py_ssize_t c = k; c <= cend; c++) {
                double tmp = BAND(ab, wd, kl, k, c);
                BAND(ab, wd, kl, k, c) = BAND(ab, wd, kl, p, c);
                BAND(ab, wd, kl, p, c) = tmp;
            }
        }
        double inv = 1.0 / BAND(ab, wd, kl, k, k);
        for (Py_ssize_t r = k + 1; r <= last; r++) {
            double l = BAND(ab, wd, kl, r, k) * inv;
            BAND(ab, wd, kl, r, k) = l;
            if (l != 0.0)
                for (Py_ssize_t c = k + 1; c <= cend; c++)
                    BAND(ab, wd, kl, r, c) -= l * BAND(ab, wd, kl, k, c);
        }
    }
    return 0;
}

/*
 * band_lu for a sparse band: ext[r] is the last nonzero column of row r (updated as rows swap
 * and fill), so eliminations stop there instead of at the band's edge; the entries beyond a
 * row's extent must be zero. lext[k] is the last row with a nonzero multiplier of column k.
 * Same factors as band_lu up to the zeros it skips.
 */
static int band_lu_ext(double *ab, Py_ssize_t n, int kl, int ku, Py_ssize_t *piv,
                       Py_ssize_t *ext, Py_ssize_t *lext)
{
    int wd = 2 * kl + ku + 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t last = k + kl < n - 1 ? k + kl : n - 1;
        Py_ssize_t p = k;
        double best = fabs(BAND(ab, wd, kl, k, k));
        for (Py_ssize_t r = k + 1; r <= last; r++) {
            double v = fabs(BAND(ab, wd, kl, r, k));
            if (v > best) {
                best = v;
                p = r;
            }
        }
        piv[k] = p;
        if (best == 0.0)
            return (int)(k + 1);
        if (p != k) {
            Py_ssize_t cend = ext[k] > ext[p] ? ext[k] : ext[p];
            for (Py_ssize_t c = k; c <= cend; c++) {
                double tmp = BAND(ab, wd, kl, k, c);
                BAND(ab, wd, kl, k, c) = BAND(ab, wd, kl, p, c);
                BAND(ab, wd, kl, p, c) = tmp;
            }
            Py_ssize_t e = ext[k];
            ext[k] = ext[p];
            ext[p] = e;
        }
        Py_ssize_t cend = ext[k];
        double inv = 1.0 / BAND(ab, wd, kl, k, k);
        lext[k] = k;
        for (Py_ssize_t r = k + 1; r <= last; r++) {
            double l = BAND(ab, wd, kl, r, k) * inv;
            BAND(ab, wd, kl, r, k) = l;
            if (l != 0.0) {
                lext[k] = r;
                for (Py_ssize_t c = k + 1; c <= cend; c++)
                    BAND(ab, wd, kl, r, c) -= l * BAND(ab, wd, kl, k, c);
                if (ext[r] < cend)
                    ext[r] = cend;
            }
        }
    }
    return 0;
}

/* band_solve of one right-hand side on band_lu_ext's factors (ext as it left them). */
static void band_solve_ext(const double *ab, Py_ssize_t n, int kl, int ku, const Py_ssize_t *piv,
                           const Py_ssize_t *ext, const Py_ssize_t *lext, double *b)
{
    int wd = 2 * kl + ku + 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t p = piv[k];
        if (p != k) {
            double tmp = b[k];
            b[k] = b[p];
            b[p] = tmp;
        }
        double bk = b[k];
        if (bk != 0.0)
            for (Py_ssize_t r = k + 1; r <= lext[k]; r++)
                b[r] -= BAND(ab, wd, kl, r, k) * bk;
    }
    for (Py_ssize_t k = n - 1; k >= 0; k--) {
        double s = b[k];
        for (Py_ssize_t c = k + 1; c <= ext[k]; c++)
            s -= BAND(ab, wd, kl, k, c) * b[c];
        b[k] = s / BAND(ab, wd, kl, k, k);
    }
}

/* Solve in place for nrhs right-hand sides stored row by row (b[r * nrhs + j]). */
static void band_solve(const double *ab, Py_ssize_t n, int kl, int ku, const Py_ssize_t *piv,
                       double *b, int nrhs)
{
    int wd = 2 * kl + ku + 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t p = piv[k];
        if (p != k)
            for (int j = 0; j < nrhs; j++) {
                double tmp = b[k * nrhs + j];
                b[k * nrhs + j] = b[p * nrhs + j];
                b[p * nrhs + j] = tmp;
            }
        Py_ssize_t last = k + kl < n - 1 ? k + kl : n - 1;
        for (Py_ssize_t r = k + 1; r <= last; r++) {
            double l = BAND(ab, wd, kl, r, k);
            if (l != 0.0)
                for (int j = 0; j < nrhs; j++)
                    b[r * nrhs + j] -= l * b[k * nrhs + j];
        }
    }
    for (Py_ssize_t k = n - 1; k >= 0; k--) {
        Py_ssize_t cend = k + kl + ku < n - 1 ? k + kl + ku : n - 1;
        double inv = 1.0 / BAND(ab, wd, kl, k, k);
        for (int j = 0; j < nrhs; j++) {
            double s = b[k * nrhs + j];
            for (Py_ssize_t c = k + 1; c <= cend; c++)
                s -= BAND(ab, wd, kl, k, c) * b[c * nrhs + j];
            b[k * nrhs + j] = s * inv;
        }
    }
}

/* Dense LU with partial pivoting (as LAPACK gesv), n x n row-major, nrhs columns in b. */
static int dense_solve(double *a, Py_ssize_t n, double *b, int nrhs)
{
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t p = k;
        double best = fabs(a[k * n + k]);
        for (Py_ssize_t r = k + 1; r < n; r++)
            if (fabs(a[r * n + k]) > best) {
                best = fabs(a[r * n + k]);
                p = r;
            }
        if (best == 0.0)
            return (int)(k + 1);
        if (p != k) {
            for (Py_ssize_t c = 0; c < n; c++) {
                double tmp = a[k * n + c];
                a[k * n + c] = a[p * n + c];
                a[p * n + c] = tmp;
            }
            for (int j = 0; j < nrhs; j++) {
                double tmp = b[k * nrhs + j];
                b[k * nrhs + j] = b[p * nrhs + j];
                b[p * nrhs + j] = tmp;
            }
        }
        double inv = 1.0 / a[k * n + k];
        for (Py_ssize_t r = k + 1; r < n; r++) {
            double l = a[r * n + k] * inv;
            if (l == 0.0)
                continue;
            for (Py_ssize_t c = k + 1; c < n; c++)
                a[r * n + c] -= l * a[k * n + c];
            for (int j = 0; j < nrhs; j++)
                b[r * nrhs + j] -= l * b[k * nrhs + j];
        }
    }
    for (Py_ssize_t k = n - 1; k >= 0; k--) {
        double inv = 1.0 / a[k * n + k];
        for (int j = 0; j < nrhs; j++) {
            double s = b[k * nrhs + j];
            for (Py_ssize_t c = k + 1; c < n; c++)
                s -= a[k * n + c] * b[c * nrhs + j];
            b[k * nrhs + j] = s * inv;
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ the state */

typedef struct {
    PyObject_HEAD
    Py_ssize_t cap;  /* rows allocated per difference array (plus one) */
    Py_ssize_t n;    /* samples of the run (rows row0 .. row0 + n of the bound arrays) */
    Py_ssize_t lo;   /* first interval served (trim) */
    Py_ssize_t w;    /* append window (differences re-solved per append) */
    /* The samples, borrowed: views of the caller's stamp, position and quaternion columns
     * (``bind``). Stamps are float seconds (tf) or int64 nanoseconds (tn) that are read as
     * (tn - origin) / 1e9, the bits PoseSpline's own conversion gives. The pointers are at the
     * run's sample 0 (row row0 of the columns); rows is the columns' length. */
    Py_buffer vt, vp, vq;
    int bound;
    const double *tf;
    const long long *tn;
    long long origin;
    const double *p, *q;
    Py_ssize_t row0, rows;
    double *dp, *dr; /* 3 (cap + 1) each */
    /* The append window: Jacobian blocks of the latest appends' rows (a ring indexed by
     * (interval + jb_off) % rw, intervals jb_lo .. jb_hi - 1), the previous correction. */
    double *jb;
    Py_ssize_t rw, jb_off, jb_lo, jb_hi;
    double *lastc;
    int has_lastc;
    double *work;    /* window scratch */
    Py_ssize_t *ipiv;
    /* The compaction schedule of SLACK_DIV 4 (the one the results were checked with), kept as
     * counters: its compactions dropped the window's kept Jacobian blocks, which changes the
     * next solves in the last bits, so they still drop them at the same samples while the
     * arrays compact on the tighter schedule. Absolute rows (counted from the build): base
     * compacted away, vbase what the old schedule would have compacted away, vcap its
     * capacity; jb_lo_abs is jb_lo as an absolute row. */
    Py_ssize_t base, vbase, vcap, jb_lo_abs;
    /* Batch solves that needed Newton (the chord stalled), and the Newton steps they took. */
    long newton_solves, newton_steps;
    /* Held by an evaluation that runs with the GIL let go (EVAL_NOGIL_STAMPS or more stamps)
     * and by every call that changes the state, so that none moves or frees the arrays under
     * it; the calls that only read hold the GIL, which those that change it keep throughout. */
    PyThread_type_lock lock;
} State;

/* Stamps from which evaluate() lets the GIL go: a 100k-stamp request's chunks of 2000 then
 * leave the interpreter to the node's other threads (a one-stamp request, the samples). */
#define EVAL_NOGIL_STAMPS 256

/* Take the state's lock; while an evaluation holds it, wait with the GIL let go. */
static void state_lock(State *s)
{
    if (s->lock && !PyThread_acquire_lock(s->lock, NOWAIT_LOCK)) {
        Py_BEGIN_ALLOW_THREADS
        PyThread_acquire_lock(s->lock, WAIT_LOCK);
        Py_END_ALLOW_THREADS
    }
}

static void state_unlock(State *s)
{
    if (s->lock)
        PyThread_release_lock(s->lock);
}

static void release_views(State *s)
{
    if (s->bound) {
        PyBuffer_Release(&s->vt);
        PyBuffer_Release(&s->vp);
        PyBuffer_Release(&s->vq);
    }
    s->bound = 0;
    s->tf = NULL;
    s->tn = NULL;
    s->p = s->q = NULL;
}

static void state_free_arrays(State *s)
{
    release_views(s);
    free(s->dp); free(s->dr);
    free(s->jb); free(s->lastc); free(s->work); free(s->ipiv);
    s->dp = s->dr = s->jb = s->lastc = s->work = NULL;
    s->ipiv = NULL;
}

/* The format of an 8-byte buffer: 'd' (float64), 'i' (int64) or 0 (neither). */
static char kind8(const Py_buffer *v)
{
    const char *f = v->format;
    if (v->itemsize != 8 || !f)
        return 0;
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    if (!strcmp(f, "d"))
        return 'd';
    if (!strcmp(f, "l") || !strcmp(f, "q"))
        return 'i';
    return 0;
}

/* Point at the run's sample 0 of the bound columns (after a bind or a compaction). */
static void repoint(State *s)
{
    if (kind8(&s->vt) == 'd') {
        s->tf = (const double *)s->vt.buf + s->row0;
        s->tn = NULL;
    } else {
        s->tn = (const long long *)s->vt.buf + s->row0;
        s->tf = NULL;
    }
    s->p = (const double *)s->vp.buf + 3 * s->row0;
    s->q = (const double *)s->vq.buf + 4 * s->row0;
}

/* Stamp of sample i (float seconds from the origin). */
static inline double knot(const State *s, Py_ssize_t i)
{
    return s->tf ? s->tf[i] : (double)(s->tn[i] - s->origin) / 1e9;
}

/* Cumulative basis of interval i of the state's run (basis_one on its stamps). */
static void basis_at(const State *s, Py_ssize_t n, Py_ssize_t i, double *b)
{
    if (s->tf) {
        basis_one(s->tf, n, i, b);
        return;
    }
    double k[6];
    for (int j = 0; j < 6; j++) {
        Py_ssize_t m = i - 2 + j;
        if (m < 0) m = 0;
        if (m > n - 1) m = n - 1;
        k[j] = knot(s, m);
    }
    basis_knots(k, b);
}

static int resize(State *s, Py_ssize_t cap)
{
    double *dp = realloc(s->dp, sizeof(double) * 3 * (cap + 1));
    if (dp) s->dp = dp;
    double *dr = realloc(s->dr, sizeof(double) * 3 * (cap + 1));
    if (dr) s->dr = dr;
    if (!dp || !dr) {
        PyErr_NoMemory();
        return -1;
    }
    s->cap = cap;
    return 0;
}

/* Window scratch layout (doubles). */
#define W_BAND(w) (3 * (w) * (2 * WIN_KL + WIN_KU + 1))
static Py_ssize_t work_size(Py_ssize_t w)
{
    /* band, res, start, c4, lin, dinv, dense mat, rhs, probe residuals, the window's knots */
    return W_BAND(w) + 3 * w + 3 * w + 4 * w + 3 * w + 4 * w + w * w + 3 * w + 3 * 10 * w
           + w + 8;
}

/* ------------------------------------------------------------------ batch solve */

/* Residuals of every batch row at dr (rows as solve_batch orders them). */
static void batch_residual(Py_ssize_t n, const Py_ssize_t *col, const Py_ssize_t *interval,
                           const double *coef, const double *c4, const double *dq,
                           const double *dr, double *res)
{
    for (Py_ssize_t rr = 0; rr < n + 1; rr++) {
        double *o = res + 3 * rr;
        Py_ssize_t i = interval[rr];
        if (i >= 0) {
            rel_residual(c4 + 4 * i, dr + 3 * i, dr + 3 * (i + 1), dr + 3 * (i + 2),
                         dq + 4 * i, o);
            continue;
        }
        o[0] = o[1] = o[2] = 0.0;
        for (int k = 0; k < 4; k++) {
            Py_ssize_t c = col[rr] + k;
            double cf = coef[4 * rr + k];
            if (c > n || cf == 0.0)
                continue;
            o[0] += cf * dr[3 * c];
            o[1] += cf * dr[3 * c + 1];
            o[2] += cf * dr[3 * c + 2];
        }
    }
}

static double max_abs(const double *x, Py_ssize_t m)
{
    double size = 0.0;
    for (Py_ssize_t j = 0; j < m; j++) {
        double a = fabs(x[j]);
        if (!(a <= size))  /* NaN too */
            size = isnan(a) ? INFINITY : a;
    }
    return size;
}

/* Below this angle (rad) the right Jacobian's coefficients are taken from their series. */
#define JR_SERIES_RAD 1e-2

/*
 * The three Jacobian blocks of one relative row (rel_residual's), J[9 k + 3 a + b] = d out_a /
 * d w_b of (wa, wb, wc)[k], in closed form: with x = D^-1 F1 F2 F3 F4, F_k = exp(c_k v_k), a
 * change delta of v_k gives F_k exp(c_k Jr(c_k v_k) delta), i.e. x exp(zeta) with
 * zeta = R(S_k)^T c_k Jr(c_k v_k) delta (S_k the factors after F_k), and the residual
 * 2 sign(x_w) vec(x) moves by sign(x_w) (x_w I + [x_v]x) zeta. Jr is SO(3)'s right Jacobian,
 * I - (1 - cos t)/t^2 [v]x + (t - sin t)/t^3 [v]x^2.
 */
static void rel_jacobian(const double *c4, const double *wa, const double *wb, const double *wc,
                         const double *dinv, double *J, double *out)
{
    const double *v[4] = {wb, wa, wb, wc};
    static const int slot[4] = {1, 0, 1, 2};
    double f[4][4], cj[4][9];
    for (int k = 0; k < 4; k++) {
        double c = c4[k];
        double px = c * v[k][0], py = c * v[k][1], pz = c * v[k][2];
        double t2 = px * px + py * py + pz * pz, th = sqrt(t2);
        double sh = sin(0.5 * th), ch = cos(0.5 * th);
        double sc = sh / (th + TINY);
        f[k][0] = px * sc; f[k][1] = py * sc; f[k][2] = pz * sc; f[k][3] = ch;
        double a, b;
        if (th < JR_SERIES_RAD) {
            a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0;
            b = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0;
        } else {
            a = 2.0 * sh * sh / t2;
            b = (th - 2.0 * sh * ch) / (t2 * th);
        }
        /* c Jr = c (I - a H + b (p p^T - t2 I)), H = [p]x */
        double d = 1.0 - b * t2;
        double *m = cj[k];
        m[0] = c * (d + b * px * px); m[1] = c * (a * pz + b * px * py);
        m[2] = c * (-a * py + b * px * pz);
        m[3] = c * (-a * pz + b * py * px); m[4] = c * (d + b * py * py);
        m[5] = c * (a * px + b * py * pz);
        m[6] = c * (a * py + b * pz * px); m[7] = c * (-a * px + b * pz * py);
        m[8] = c * (d + b * pz * pz);
    }
    double x[4], y[4], s[4][4];
    memcpy(x, dinv, sizeof x);
    for (int k = 0; k < 4; k++) {
        qmul(x, f[k], y);
        memcpy(x, y, sizeof x);
    }
    /* suffixes S_3 = 1, S_2 = F4, S_1 = F3 F4, S_0 = F2 F3 F4 */
    s[3][0] = s[3][1] = s[3][2] = 0.0; s[3][3] = 1.0;
    for (int k = 2; k >= 0; k--)
        qmul(f[k + 1], s[k + 1], s[k]);
    double sg = x[3] < 0.0 ? -1.0 : 1.0;
    /* rel_residual's value, by the same operations in the same order (the same bits) */
    out[0] = x[0] * (2.0 * sg);
    out[1] = x[1] * (2.0 * sg);
    out[2] = x[2] * (2.0 * sg);
    double A[9] = {sg * x[3], -sg * x[2], sg * x[1],
                   sg * x[2], sg * x[3], -sg * x[0],
                   -sg * x[1], sg * x[0], sg * x[3]};
    memset(J, 0, sizeof(double) * 27);
    for (int k = 0; k < 4; k++) {
        const double *q = s[k];
        double qx = q[0], qy = q[1], qz = q[2], qw = q[3];
        /* R(S)^T, row-major */
        double rt[9] = {1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qz * qw),
                        2.0 * (qx * qz - qy * qw),
                        2.0 * (qx * qy - qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz),
                        2.0 * (qy * qz + qx * qw),
                        2.0 * (qx * qz + qy * qw), 2.0 * (qy * qz - qx * qw),
                        1.0 - 2.0 * (qx * qx + qy * qy)};
        double ar[9];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                ar[3 * i + j] = A[3 * i] * rt[j] + A[3 * i + 1] * rt[3 + j]
                                + A[3 * i + 2] * rt[6 + j];
        double *o = J + 9 * slot[k];
        const double *m = cj[k];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                o[3 * i + j] += ar[3 * i] * m[j] + ar[3 * i + 1] * m[3 + j]
                                + ar[3 * i + 2] * m[6 + j];
    }
}

/*
 * Jacobian of every batch row at dr into the scalar band ab (3 (n + 1) rows, kl = ku = 8,
 * zero on entry): the relative rows' blocks in closed form (rel_jacobian), the end rows'
 * exactly; with res, also every row's residual (batch_residual's bits).
 */
static void batch_jacobian(Py_ssize_t n, const Py_ssize_t *col, const Py_ssize_t *interval,
                           const double *coef, const double *c4, const double *dq,
                           const double *dr, double *ab, Py_ssize_t *ext, double *res)
{
    const int kl = NEWTON_KL, wd = 2 * NEWTON_KL + NEWTON_KU + 1;
    for (Py_ssize_t rr = 0; rr < n + 1; rr++) {
        Py_ssize_t i = interval[rr];
        Py_ssize_t e = 3 * (i >= 0 ? i + 2 : col[rr] + 3) + 2;
        if (e > 3 * n + 2)
            e = 3 * n + 2;
        ext[3 * rr] = ext[3 * rr + 1] = ext[3 * rr + 2] = e;
        if (i < 0) {
            double o[3] = {0.0, 0.0, 0.0};
            for (int k = 0; k < 4; k++) {
                Py_ssize_t c = col[rr] + k;
                double cf = coef[4 * rr + k];
                if (c > n || cf == 0.0)
                    continue;
                for (int x = 0; x < 3; x++) {
                    BAND(ab, wd, kl, 3 * rr + x, 3 * c + x) += cf;
                    o[x] += cf * dr[3 * c + x];
                }
            }
            if (res)
                memcpy(res + 3 * rr, o, sizeof o);
            continue;
        }
        double J[27], o[3];
        rel_jacobian(c4 + 4 * i, dr + 3 * i, dr + 3 * (i + 1), dr + 3 * (i + 2), dq + 4 * i, J, o);
        if (res)
            memcpy(res + 3 * rr, o, sizeof o);
        for (int kk = 0; kk < 3; kk++)
            for (int a = 0; a < 3; a++)
                for (int bb = 0; bb < 3; bb++)
                    BAND(ab, wd, kl, 3 * rr + a, 3 * (i + kk) + bb) = J[9 * kk + 3 * a + bb];
    }
}

/*
 * Newton on the batch rotation rows from dr, where the chord on the linear factorisation
 * stalled: a fresh forward-difference Jacobian (band LU), then chord steps on it while they
 * contract by CHORD_MAX_RATIO, a fresh Jacobian where they do not; large steps are checked and
 * halved as the reference's. Returns DONE_NEWTON, NEEDS_GN (no convergence or singular: dr
 * unspecified) or -1 on allocation failure.
 */
static int newton_batch(Py_ssize_t n, const Py_ssize_t *col, const Py_ssize_t *interval,
                        const double *coef, const double *c4, const double *dq, double *dr,
                        long *steps_out)
{
    const Py_ssize_t m = 3 * (n + 1);
    const int wd = 2 * NEWTON_KL + NEWTON_KU + 1;
    double *ab = calloc((size_t)m * wd, sizeof(double));
    double *res = malloc(sizeof(double) * m);
    double *step = malloc(sizeof(double) * m);
    double *trial = malloc(sizeof(double) * m);
    double *res_trial = malloc(sizeof(double) * m);
    Py_ssize_t *piv = malloc(sizeof(Py_ssize_t) * 3 * m);
    Py_ssize_t *ext = piv + m, *lext = piv + 2 * m;
    int code = NEEDS_GN;
    long steps = 0;
    if (!ab || !res || !step || !trial || !res_trial || !piv) {
        PyErr_NoMemory();
        code = -1;
        goto done;
    }
    int fresh = 1, first = 1;
    double last = INFINITY;
    for (int it = 0; it < NEWTON_MAX_STEPS; it++) {
        if (fresh) {
            if (!first)
                memset(ab, 0, sizeof(double) * m * wd);
            /* the first Jacobian also gives the residual at the start */
            batch_jacobian(n, col, interval, coef, c4, dq, dr, ab, ext, first ? res : NULL);
            first = 0;
            if (band_lu_ext(ab, m, NEWTON_KL, NEWTON_KU, piv, ext, lext) != 0)
                goto done;
        }
        memcpy(step, res, sizeof(double) * m);
        band_solve_ext(ab, m, NEWTON_KL, NEWTON_KU, piv, ext, lext, step);
        double size = max_abs(step, m);
        if (!isfinite(size))
            goto done;
        if (!fresh && size > CHORD_MAX_RATIO * last && size > CHORD_REFRESH_MIN_RAD) {
            fresh = 1;  /* the kept Jacobian is stale: take a fresh one here */
            continue;
        }
        double before = max_abs(res, m);
        double scale = 1.0;
        for (int h = 0; h <= NEWTON_MAX_HALVINGS; h++) {
            for (Py_ssize_t j = 0; j < m; j++)
                trial[j] = dr[j] - scale * step[j];
            batch_residual(n, col, interval, coef, c4, dq, trial, res_trial);
            if (size * scale < NEWTON_CHECK_STEP_RAD || max_abs(res_trial, m) < before)
                break;
            scale *= 0.5;
        }
        memcpy(dr, trial, sizeof(double) * m);
        memcpy(res, res_trial, sizeof(double) * m);
        steps++;
        if (size < GN_STEP_TOL_RAD || (last < INFINITY && size * size < GN_CHORD_STOP * last)) {
            code = DONE_NEWTON;
            break;
        }
        /* A halved step is no evidence of contraction: refresh after it. */
        fresh = scale < 1.0;
        last = size * scale;
    }
done:
    *steps_out = steps;
    free(ab); free(res); free(step); free(trial); free(res_trial); free(piv);
    return code;
}


/*
 * Solve every difference of samples 0 .. n-1: translation and the rotation's linear start in
 * one band LU, then chord steps on the rotation rows. Returns DONE_BATCH, NEEDS_GN (dr holds the
 * linear start) or SINGULAR; -1 with an exception set on allocation failure.
 */
static int solve_batch(State *s, int chord_steps)
{
    Py_ssize_t n = s->n, nu = n + 1;
    const double *p = s->p, *q = s->q;
    /* int64 stamps: their seconds once (the band rows read each knot several times) */
    double *tsec = s->tf ? NULL : malloc(sizeof(double) * n);
    if (tsec)
        for (Py_ssize_t i = 0; i < n; i++)
            tsec[i] = knot(s, i);
    const double *t = s->tf ? s->tf : tsec;
    double *dp = s->dp, *dr = s->dr;
    const int kl = 2, ku = 2, wd = 2 * kl + ku + 1;
    Py_ssize_t nrel = n - 1;
    /* per row: first column, 4 coefficients, interval (-1 for end rows) */
    Py_ssize_t *col = malloc(sizeof(Py_ssize_t) * nu * 2);
    double *coef = malloc(sizeof(double) * nu * 4);
    double *ab = calloc((size_t)nu * wd, sizeof(double));
    double *rhs = malloc(sizeof(double) * nu * 6);
    double *c4 = malloc(sizeof(double) * (nrel > 0 ? nrel : 1) * 4);
    double *dq = malloc(sizeof(double) * (nrel > 0 ? nrel : 1) * 4);
    double *res = malloc(sizeof(double) * nu * 3);
    double *start = malloc(sizeof(double) * nu * 3);
    Py_ssize_t *piv = malloc(sizeof(Py_ssize_t) * nu);
    int code = DONE_BATCH;
    if (!col || !coef || !ab || !rhs || !c4 || !dq || !res || !start || !piv || !t) {
        PyErr_NoMemory();
        code = -1;
        goto done;
    }
    Py_ssize_t *interval = col + nu;
    double b[12], bl[12];
    /* Row order: by the centre of the free columns (a band of 2 each side), as the reference. */
    Py_ssize_t r = 0;
    for (Py_ssize_t i = 0; i < nrel; i++) {
        basis_one(t, n, i, b);
        double lin[3];
        row_coefficients(b, c4 + 4 * i, lin);
        dinv_of(q, i, dq + 4 * i);
        (void)lin;
    }
#define REL_ROW(i_) do { \
        basis_one(t, n, (i_), b); \
        double lin_[3]; \
        row_coefficients(b, NULL, lin_); \
        col[r] = (i_); interval[r] = (i_); \
        coef[4 * r] = lin_[0]; coef[4 * r + 1] = lin_[1]; coef[4 * r + 2] = lin_[2]; \
        coef[4 * r + 3] = 0.0; r++; } while (0)
#define END_ROW(c_, k0, k1, k2, k3) do { \
        col[r] = (c_); interval[r] = -1; \
        coef[4 * r] = (k0); coef[4 * r + 1] = (k1); coef[4 * r + 2] = (k2); \
        coef[4 * r + 3] = (k3); r++; } while (0)
    if (n == 2) {
        basis_one(t, n, 0, b);
        REL_ROW(0);
        END_ROW(0, b[2], b[6], b[10], 0.0);
        END_ROW(0, b[3], b[7], b[11], 0.0);
    } else if (n == 3) {
        REL_ROW(0);
        basis_one(t, n, 0, b);
        END_ROW(0, b[3], b[7], b[11], 0.0);
        REL_ROW(1);
        basis_one(t, n, 1, b);
        END_ROW(1, b[3], b[7], b[11], 0.0);
    } else {
        for (int e = 0; e < 2; e++) {
            Py_ssize_t k = e == 0 ? 1 : n - 2;
            if (e == 0)
                REL_ROW(0);
            else
                for (Py_ssize_t i = 1; i <= n - 3; i++)
                    REL_ROW(i);
            basis_one(t, n, k - 1, bl);
            basis_one(t, n, k, b);
            double hl = t[k] - t[k - 1], hr = t[k + 1] - t[k];
            double l0 = 6.0 * bl[3] / (hl * hl * hl), l1 = 6.0 * bl[7] / (hl * hl * hl);
            double l2 = 6.0 * bl[11] / (hl * hl * hl);
            double r0 = 6.0 * b[3] / (hr * hr * hr), r1 = 6.0 * b[7] / (hr * hr * hr);
            double r2 = 6.0 * b[11] / (hr * hr * hr);
            double hm = 0.5 * (t[k + 1] - t[k - 1]);
            double sc = hm * hm * hm / 6.0;
            END_ROW(k - 1, -l0 * sc, (r0 - l1) * sc, (r1 - l2) * sc, r2 * sc);
        }
        REL_ROW(n - 2);
    }
#undef REL_ROW
#undef END_ROW
    for (Py_ssize_t rr = 0; rr < nu; rr++) {
        for (int k = 0; k < 4; k++) {
            Py_ssize_t c = col[rr] + k;
            if (c > n || coef[4 * rr + k] == 0.0)
                continue;
            if (c - rr > ku || rr - c > kl) {
                PyErr_SetString(PyExc_AssertionError, "spline row outside the band");
                code = -1;
                goto done;
            }
            BAND(ab, wd, kl, rr, c) += coef[4 * rr + k];
        }
        double *x = rhs + 6 * rr;
        Py_ssize_t i = interval[rr];
        if (i >= 0) {
            for (int c = 0; c < 3; c++)
                x[c] = p[3 * (i + 1) + c] - p[3 * i + c];
            const double *d = dq + 4 * i;
            const double dc[4] = {-d[0], -d[1], -d[2], d[3]};
            qlog(dc, x + 3);
        } else {
            memset(x, 0, sizeof(double) * 6);
        }
    }
    if (band_lu(ab, nu, kl, ku, piv) != 0) {
        code = SINGULAR;
        goto done;
    }
    band_solve(ab, nu, kl, ku, piv, rhs, 6);
    for (Py_ssize_t j = 0; j < nu; j++)
        for (int c = 0; c < 3; c++) {
            dp[3 * j + c] = rhs[6 * j + c];
            dr[3 * j + c] = rhs[6 * j + 3 + c];
        }
    memcpy(start, dr, sizeof(double) * 3 * nu);
    /* Chord steps with the linear factorisation while they contract fast. */
    double last = INFINITY;
    code = NEEDS_GN;
    for (int it = 0; it < chord_steps; it++) {
        batch_residual(n, col, interval, coef, c4, dq, dr, res);
        band_solve(ab, nu, kl, ku, piv, res, 3);
        double size = max_abs(res, 3 * nu);
        if (!isfinite(size) || size > CHORD_MAX_RATIO * last)
            break;
        for (Py_ssize_t j = 0; j < 3 * nu; j++)
            dr[j] -= res[j];
        if (size < GN_STEP_TOL_RAD || (last < INFINITY && size * size < GN_CHORD_STOP * last)) {
            code = DONE_BATCH;
            break;
        }
        /* A chord that contracts slowly (rough motion) is handed to Newton now: at this ratio
         * its remaining steps cost more than a fresh Jacobian, its factorisation and the two
         * or three steps Newton takes. */
        int slow = last < INFINITY && size > CHORD_NEWTON_RATIO * last;
        last = size;
        if (slow)
            break;
    }
    if (code == NEEDS_GN) {
        /* The chord stalled or is slow (rough motion: the Jacobian at w = 0 is too far from the
         * one at the solution): Newton from where it stopped, else from the linear start. */
        long steps = 0;
        s->newton_solves++;
        code = last < INFINITY ? newton_batch(n, col, interval, coef, c4, dq, dr, &steps)
                               : NEEDS_GN;
        s->newton_steps += steps;
        if (code == NEEDS_GN) {
            memcpy(dr, start, sizeof(double) * 3 * nu);
            code = newton_batch(n, col, interval, coef, c4, dq, dr, &steps);
            s->newton_steps += steps;
        }
        if (code == NEEDS_GN)
            memcpy(dr, start, sizeof(double) * 3 * nu);
    }
done:
    free(col); free(coef); free(ab); free(rhs); free(c4); free(dq); free(res); free(start);
    free(piv); free(tsec);
    return code;
}

/* ------------------------------------------------------------------ the append window */

static inline double *jb_block(State *s, Py_ssize_t i)
{
    return s->jb + 27 * ((i + s->jb_off) % s->rw);
}

/*
 * Re-solve the last W differences (columns first .. n) with the earlier ones fixed: the square
 * system of the window's relative rows and the end row. Returns 0, or WINDOW_FAILED (singular
 * Jacobian, a step out of the basin, no convergence): the caller re-solves the whole run.
 */
static int solve_window(State *s, Py_ssize_t first, const double *end)
{
    Py_ssize_t n = s->n - 1;  /* index of the newest difference column is s->n */
    Py_ssize_t w = s->w, ncol = s->n;  /* columns first .. ncol */
    Py_ssize_t lo = first - 1, hi = s->n - 1;  /* intervals of the relative rows */
    (void)n;
    double *work = s->work;
    double *ab = work;
    double *res = ab + W_BAND(w);
    double *start = res + 3 * w;
    double *c4 = start + 3 * w;
    double *lin = c4 + 4 * w;
    double *dq = lin + 3 * w;
    double *mat = dq + 4 * w;
    double *rhs = mat + w * w;
    double *probed = rhs + 3 * w;
    double *tw = probed + 3 * 10 * w;
    const double *p = s->p, *q = s->q;
    double *dp = s->dp, *dr = s->dr;
    double b[12];
    /* the knots the window's bases read (lo - 2 .. n - 1), each converted once */
    Py_ssize_t m_lo = lo - 2 > 0 ? lo - 2 : 0;
    for (Py_ssize_t m = m_lo; m < s->n; m++)
        tw[m - m_lo] = knot(s, m);
    for (Py_ssize_t r = 0; r < w - 1; r++) {
        Py_ssize_t i = lo + r;
        double k[6];
        for (int j = 0; j < 6; j++) {
            Py_ssize_t m = i - 2 + j;
            if (m < 0) m = 0;
            if (m > s->n - 1) m = s->n - 1;
            k[j] = tw[m - m_lo];
        }
        basis_knots(k, b);
        row_coefficients(b, c4 + 4 * r, lin + 3 * r);
        dinv_of(q, lo + r, dq + 4 * r);
    }
    /* Translation: one dense solve for the free values. */
    memset(mat, 0, sizeof(double) * w * w);
    memset(rhs, 0, sizeof(double) * 3 * w);
    for (Py_ssize_t r = 0; r < w - 1; r++) {
        for (int k = 0; k < 3; k++) {
            Py_ssize_t c = r - 1 + k;
            if (c >= 0)
                mat[r * w + c] = lin[3 * r + k];
        }
        for (int c = 0; c < 3; c++)
            rhs[3 * r + c] = p[3 * (lo + r + 1) + c] - p[3 * (lo + r) + c];
    }
    for (int c = 0; c < 3; c++)
        rhs[c] -= lin[0] * dp[3 * lo + c];
    for (int k = 0; k < 4; k++)
        mat[(w - 1) * w + w - 4 + k] = end[k];
    if (dense_solve(mat, w, rhs, 3) != 0)
        return WINDOW_FAILED;
    memcpy(dp + 3 * first, rhs, sizeof(double) * 3 * w);
    /* Rotation: forward-difference Jacobian blocks (fresh for the last rows, kept from earlier
     * appends for the older ones), band LU, warm-started chord steps; a stalled chord takes a
     * fully fresh Jacobian. */
    memcpy(start, dr + 3 * first, sizeof(double) * 3 * w);
    if (s->has_lastc)
        for (Py_ssize_t j = 0; j < 3 * w; j++)
            dr[3 * first + j] += s->lastc[j];
    const Py_ssize_t nf = WINDOW_FRESH_ROWS;
    const double fd = WINDOW_FD_STEP_RAD, inv_h = 1.0 / WINDOW_FD_STEP_RAD;
    const Py_ssize_t n3 = 3 * w;
    const int kl = WIN_KL, ku = WIN_KU, wd = 2 * WIN_KL + WIN_KU + 1;
    int have_lu = 0;
    double last = INFINITY, size = 0.0;
    int partial = s->jb_lo >= 0 && s->jb_lo <= lo && s->jb_hi >= hi - nf;
    for (int it = 0; it < GN_MAX_ITERATIONS; it++) {
        int fresh = !have_lu;
        for (Py_ssize_t r = 0; r < w - 1; r++) {
            Py_ssize_t i = lo + r;
            rel_residual(c4 + 4 * r, dr + 3 * i, dr + 3 * (i + 1), dr + 3 * (i + 2), dq + 4 * r,
                         res + 3 * r);
        }
        if (fresh) {
            Py_ssize_t r0 = partial ? w - 1 - nf : 0;
            for (Py_ssize_t r = r0; r < w - 1; r++) {
                Py_ssize_t i = lo + r;
                double *blk = jb_block(s, i);
                double wa[3], wb[3], wc[3];
                for (int kk = 0; kk < 3; kk++)
                    for (int bb = 0; bb < 3; bb++) {
                        memcpy(wa, dr + 3 * i, sizeof wa);
                        memcpy(wb, dr + 3 * (i + 1), sizeof wb);
                        memcpy(wc, dr + 3 * (i + 2), sizeof wc);
                        if (kk == 0) wa[bb] += fd;
                        else if (kk == 1) wb[bb] += fd;
                        else wc[bb] += fd;
                        double o[3];
                        rel_residual(c4 + 4 * r, wa, wb, wc, dq + 4 * r, o);
                        for (int a = 0; a < 3; a++)
                            blk[kk * 9 + a * 3 + bb] = (o[a] - res[3 * r + a]) * inv_h;
                    }
            }
            if (!partial) {
                s->jb_lo = lo;
                s->jb_lo_abs = lo + s->base;
            }
            s->jb_hi = hi;
            partial = 0;
            memset(ab, 0, sizeof(double) * W_BAND(w));
            for (Py_ssize_t r = 0; r < w - 1; r++) {
                const double *blk = jb_block(s, lo + r);
                for (int kk = 0; kk < 3; kk++) {
                    Py_ssize_t cb = r - 1 + kk;
                    if (cb < 0)
                        continue;
                    for (int a = 0; a < 3; a++)
                        for (int bb = 0; bb < 3; bb++)
                            BAND(ab, wd, kl, 3 * r + a, 3 * cb + bb) = blk[kk * 9 + a * 3 + bb];
                }
            }
            for (int k = 0; k < 4; k++)
                for (int c = 0; c < 3; c++)
                    BAND(ab, wd, kl, 3 * (w - 1) + c, 3 * (w - 4 + k) + c) = end[k];
            if (band_lu(ab, n3, kl, ku, s->ipiv) != 0)
                return WINDOW_FAILED;
            have_lu = 1;
        }
        for (int c = 0; c < 3; c++) {
            double v = 0.0;
            for (int k = 0; k < 4; k++)
                v += end[k] * dr[3 * (ncol - 3 + k) + c];
            res[3 * (w - 1) + c] = v;
        }
        band_solve(ab, n3, kl, ku, s->ipiv, res, 1);
        size = 0.0;
        int finite = 1;
        for (Py_ssize_t j = 0; j < n3; j++) {
            double a = fabs(res[j]);
            if (isnan(a) || isinf(a)) {
                finite = 0;
                break;
            }
            if (a > size)
                size = a;
        }
        if (!finite || !(size < WINDOW_DIVERGED_RAD))
            return WINDOW_FAILED;
        for (Py_ssize_t j = 0; j < n3; j++)
            dr[3 * first + j] -= res[j];
        if (size < GN_STEP_TOL_RAD || (!fresh && size * size < GN_CHORD_STOP * last)) {
            for (Py_ssize_t j = 0; j < n3; j++)
                s->lastc[j] = dr[3 * first + j] - start[j];
            s->has_lastc = 1;
            return 0;
        }
        if (!fresh && size > CHORD_REFRESH_RATIO * last && size > CHORD_REFRESH_MIN_RAD)
            have_lu = 0;
        last = size;
    }
    (void)probed;
    return WINDOW_FAILED;
}

static void reset_window(State *s)
{
    s->jb_lo = s->jb_hi = -1;
    s->jb_lo_abs = -1;
    s->has_lastc = 0;
}

/* The old schedule's compaction: drop the kept Jacobian blocks where it did. */
static void old_compact(State *s)
{
    Py_ssize_t cut = s->base + s->lo - KEEP_BEFORE;
    if (cut <= s->vbase)
        return;
    if (s->jb_lo >= 0 && s->jb_lo_abs < cut)
        s->jb_lo = s->jb_hi = s->jb_lo_abs = -1;
    s->vbase = cut;
    Py_ssize_t m = s->base + s->n - cut;
    Py_ssize_t want = m + m / 4 + 64;
    if (s->vcap > want + want / 4)
        s->vcap = want;
}

/* Re-solve everything (a batch build of the stored samples); the window's memory is reset. */
static int resolve_all(State *s, int chord_steps)
{
    memset(s->dp, 0, sizeof(double) * 3 * (s->n + 1));
    memset(s->dr, 0, sizeof(double) * 3 * (s->n + 1));
    reset_window(s);
    return solve_batch(s, chord_steps);
}

/* Shift the differences down so that KEEP_BEFORE samples precede the first served interval. */
static int compact(State *s)
{
    Py_ssize_t sh = s->lo - KEEP_BEFORE;
    if (sh <= 0)
        return 0;
    Py_ssize_t m = s->n - sh;
    /* the samples are not ours: the run starts sh rows later in the bound columns (their owner
     * may drop the rows before row0) */
    s->row0 += sh;
    repoint(s);
    memmove(s->dp, s->dp + 3 * sh, sizeof(double) * 3 * (m + 1));
    memmove(s->dr, s->dr + 3 * sh, sizeof(double) * 3 * (m + 1));
    /* The blocks the next windows read (their intervals are past lo) stay; jb_lo only has to
     * stay at or before them, as it was. */
    if (s->jb_lo >= 0) {
        s->jb_lo = s->jb_lo > sh ? s->jb_lo - sh : 0;
        s->jb_hi -= sh;
        s->jb_off = (s->jb_off + sh) % s->rw;
    }
    s->base += sh;
    s->n = m;
    s->lo -= sh;
    /* Give back what a burst of growth left over: capacity stays near (1 + 1 / SLACK_DIV) x the
     * samples kept. */
    Py_ssize_t want = m + m / SLACK_DIV + 64;
    if (s->cap > want + want / SLACK_DIV)
        return resize(s, want);
    return 0;
}

/* ------------------------------------------------------------------ Python API */

/*
 * View the columns t (float64 seconds or int64 nanoseconds, (R,)), p (R, 3) and q (R, 4), the
 * run's sample 0 at row row0: rows row0 .. row0 + n must exist. Views held before are released
 * (their owner may free them).
 */
static int bind_views(State *s, PyObject *ot, PyObject *op, PyObject *oq, Py_ssize_t row0,
                      Py_ssize_t n)
{
    Py_buffer vt, vp, vq;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT;
    if (PyObject_GetBuffer(ot, &vt, flags) < 0)
        return -1;
    if (PyObject_GetBuffer(op, &vp, flags) < 0) {
        PyBuffer_Release(&vt);
        return -1;
    }
    if (PyObject_GetBuffer(oq, &vq, flags) < 0) {
        PyBuffer_Release(&vt);
        PyBuffer_Release(&vp);
        return -1;
    }
    Py_ssize_t rows = vt.len / 8;
    const char *bad = NULL;
    if (!kind8(&vt))
        bad = "t must be a float64 or int64 buffer";
    else if (kind8(&vp) != 'd' || kind8(&vq) != 'd')
        bad = "p and q must be float64 buffers";
    else if (vp.len != 24 * rows || vq.len != 32 * rows)
        bad = "t, p and q must have the same rows (p 3 and q 4 values each)";
    else if (row0 < 0 || n < 0 || row0 + n > rows)
        bad = "the run's rows are outside the columns";
    if (bad) {
        PyErr_Format(PyExc_ValueError, "%s (rows %zd, run %zd..%zd)", bad, rows, row0, row0 + n);
        PyBuffer_Release(&vt);
        PyBuffer_Release(&vp);
        PyBuffer_Release(&vq);
        return -1;
    }
    release_views(s);
    s->vt = vt;
    s->vp = vp;
    s->vq = vq;
    s->bound = 1;
    s->row0 = row0;
    s->rows = rows;
    repoint(s);
    return 0;
}

/* State(t, p, q, row0, n, origin_ns, window): the run is rows row0 .. row0 + n of the columns. */
static int State_init_impl(State *self, PyObject *args, PyObject *kwds)
{
    PyObject *ot, *op, *oq;
    Py_ssize_t w, row0, n;
    long long origin;
    static char *kwlist[] = {"t", "p_xyz", "q_xyzw", "row0", "n", "origin_ns", "window", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOnnLn", kwlist, &ot, &op, &oq, &row0, &n,
                                     &origin, &w))
        return -1;
    if (w < 8) {
        PyErr_Format(PyExc_ValueError, "window must be >= 8, got %zd", w);
        return -1;
    }
    if (n < 2) {
        PyErr_Format(PyExc_ValueError, "at least 2 samples needed, got %zd", n);
        return -1;
    }
    state_free_arrays(self);
    if (bind_views(self, ot, op, oq, row0, n) < 0)
        return -1;
    self->origin = origin;
    self->w = w;
    self->n = n;
    self->lo = 0;
    self->rw = w + 16;
    self->jb_off = 0;
    reset_window(self);
    self->base = self->vbase = 0;
    self->newton_solves = self->newton_steps = 0;
    self->vcap = n + n / 4 + 64;
    int ok = resize(self, n + n / SLACK_DIV + 64) == 0;
    if (ok) {
        self->jb = malloc(sizeof(double) * 27 * self->rw);
        self->lastc = malloc(sizeof(double) * 3 * w);
        self->work = malloc(sizeof(double) * work_size(w));
        self->ipiv = malloc(sizeof(Py_ssize_t) * 3 * w);
        ok = self->jb && self->lastc && self->work && self->ipiv;
        if (!ok)
            PyErr_NoMemory();
    }
    return ok ? 0 : -1;
}

/* bind(t, p, q, row0): the columns moved (the run's sample 0 is now at row0). */
static PyObject *State_bind_impl(State *self, PyObject *args)
{
    PyObject *ot, *op, *oq;
    Py_ssize_t row0;
    if (!PyArg_ParseTuple(args, "OOOn", &ot, &op, &oq, &row0))
        return NULL;
    if (bind_views(self, ot, op, oq, row0, self->n) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *State_build_impl(State *self, PyObject *args)
{
    int steps = CHORD_MAX_STEPS;
    if (!PyArg_ParseTuple(args, "|i", &steps))
        return NULL;
    int code = resolve_all(self, steps);
    if (code < 0)
        return NULL;
    return PyLong_FromLong(code);
}

static void State_dealloc(State *self)
{
    state_free_arrays(self);
    if (self->lock)
        PyThread_free_lock(self->lock);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/*
 * append() -> result code: the run takes the next row of the bound columns (the caller wrote it
 * there, a later stamp, its quaternion sign-continuous).
 */
static PyObject *State_append_impl(State *self)
{
    State *s = self;
    if (s->row0 + s->n + 1 > s->rows) {
        PyErr_Format(PyExc_ValueError, "append: row %zd is outside the bound columns (%zd rows)",
                     s->row0 + s->n, s->rows);
        return NULL;
    }
    if (s->base + s->n + 1 - s->vbase > s->vcap) {
        Py_ssize_t vdead = s->base + s->lo - KEEP_BEFORE - s->vbase;
        if (vdead >= 16 && vdead >= (s->n - s->lo) / 8)
            old_compact(s);
        if (s->base + s->n + 1 - s->vbase > s->vcap)
            s->vcap = s->vcap + s->vcap / 4 + 32;
    }
    if (s->n + 1 > s->cap) {
        Py_ssize_t dead = s->lo - KEEP_BEFORE;
        if (dead >= 16 && dead >= (s->n - s->lo) / (2 * SLACK_DIV)) {
            if (compact(s) < 0)
                return NULL;
        }
        if (s->n + 1 > s->cap && resize(s, s->cap + s->cap / SLACK_DIV + 32) < 0)
            return NULL;
    }
    Py_ssize_t n = s->n;
    s->n = n = n + 1;
    /* Start the new translation difference from its neighbour and the rotation one where the
     * last relative row, linearised, puts it: a copy of its neighbour can sit in another basin. */
    for (int c = 0; c < 3; c++)
        s->dp[3 * n + c] = s->dp[3 * (n - 1) + c];
    double b[12], bl[12];
    Py_ssize_t i = n - 2;
    basis_at(s, n, i, b);
    double a0 = b[0], a1 = b[4];
    double e0 = b[0] + b[1] + b[2] + b[3], e1 = b[4] + b[5] + b[6] + b[7];
    double e2 = b[8] + b[9] + b[10] + b[11];
    double di[4], d[3];
    dinv_of(s->q, i, di);
    const double dc[4] = {-di[0], -di[1], -di[2], di[3]};
    qlog(dc, d);
    for (int c = 0; c < 3; c++) {
        double guess = d[c] - (e0 - a0) * s->dr[3 * i + c] - (e1 - a1) * s->dr[3 * (i + 1) + c];
        s->dr[3 * n + c] = e2 > 0.0 ? guess / e2 : s->dr[3 * (n - 1) + c];
    }
    Py_ssize_t first = n + 1 - s->w;
    int code;
    if (first < 4) {
        code = resolve_all(s, CHORD_MAX_STEPS);
    } else {
        /* The end row (not-a-knot at t_{n-2}) from the two newest bases. */
        basis_at(s, n, n - 3, bl);
        double t1 = knot(s, n - 1), t2 = knot(s, n - 2), t3 = knot(s, n - 3);
        double hm = 0.5 * (t1 - t3);
        double sl = hm / (t2 - t3), sr = hm / (t1 - t2);
        sl = sl * sl * sl;
        sr = sr * sr * sr;
        double end[4] = {-bl[3] * sl, b[3] * sr - bl[7] * sl, b[7] * sr - bl[11] * sl,
                         b[11] * sr};
        code = solve_window(s, first, end);
        if (code == WINDOW_FAILED)
            code = resolve_all(s, CHORD_MAX_STEPS);
    }
    if (code < 0)
        return NULL;
    return PyLong_FromLong(code);
}

static inline Py_ssize_t find_interval(const State *s, double x)
{
    /* bisect_right over t[lo .. n) minus one, clamped to [lo, n - 2] */
    Py_ssize_t a = s->lo, b = s->n;
    while (a < b) {
        Py_ssize_t m = (a + b) >> 1;
        if (x < knot(s, m))
            b = m;
        else
            a = m + 1;
    }
    Py_ssize_t i = a - 1;
    if (i < s->lo) i = s->lo;
    if (i > s->n - 2) i = s->n - 2;
    return i;
}

typedef struct {
    Py_ssize_t i;
    double t0, t1, h, ih, pc[12], rb[12], qb[4], dw[9];
} Interval;

static void load_interval(const State *s, Py_ssize_t i, Interval *iv)
{
    double b[12];
    basis_at(s, s->n, i, b);
    iv->i = i;
    iv->t0 = knot(s, i);
    iv->t1 = knot(s, i + 1);
    iv->h = iv->t1 - iv->t0;
    iv->ih = 1.0 / iv->h;
    const double *dp = s->dp + 3 * i;
    for (int j = 0; j < 4; j++)
        for (int c = 0; c < 3; c++)
            iv->pc[3 * j + c] = b[j] * dp[c] + b[4 + j] * dp[3 + c] + b[8 + j] * dp[6 + c];
    for (int c = 0; c < 3; c++)
        iv->pc[c] = s->p[3 * i + c];
    memcpy(iv->rb, b, sizeof b);
    iv->rb[0] = 0.0;
    memcpy(iv->dw, s->dr + 3 * i, sizeof iv->dw);
    double f[4];
    qexp_scaled(-b[4], s->dr + 3 * (i + 1), f);
    qmul(s->q + 4 * i, f, iv->qb);
}

/* Pose (and derivatives up to order) at x on interval iv; outputs may be NULL. */
static void eval_at(const Interval *iv, double x, int order, double *p, double *q, double *v,
                    double *om, double *acc, double *alp)
{
    double u = (x - iv->t0) * iv->ih;
    const double *pc = iv->pc, *rb = iv->rb, *dw = iv->dw;
    for (int c = 0; c < 3; c++)
        p[c] = ((pc[9 + c] * u + pc[6 + c]) * u + pc[3 + c]) * u + pc[c];
    double f[3][4], cur[4], tmp[4];
    memcpy(cur, iv->qb, sizeof cur);
    for (int k = 0; k < 3; k++) {
        double beta = ((rb[4 * k + 3] * u + rb[4 * k + 2]) * u + rb[4 * k + 1]) * u + rb[4 * k];
        qexp_scaled(beta, dw + 3 * k, f[k]);
        qmul(cur, f[k], tmp);
        memcpy(cur, tmp, sizeof cur);
    }
    memcpy(q, cur, sizeof cur);
    if (order < 1)
        return;
    double ih = iv->ih;
    double du[4] = {0.0, 1.0, 2.0 * u, 3.0 * u * u};
    for (int c = 0; c < 3; c++)
        v[c] = (du[1] * pc[3 + c] + du[2] * pc[6 + c] + du[3] * pc[9 + c]) * ih;
    double g[3][3];
    for (int k = 0; k < 3; k++) {
        double bd = (rb[4 * k + 1] * du[1] + rb[4 * k + 2] * du[2] + rb[4 * k + 3] * du[3]) * ih;
        for (int c = 0; c < 3; c++)
            g[k][c] = bd * dw[3 * k + c];
    }
    double om1[3] = {g[0][0], g[0][1], g[0][2]}, om2[3], om3[3], r1[3], r2[3];
    rot_t(f[1], om1, r1);
    for (int c = 0; c < 3; c++)
        om2[c] = r1[c] + g[1][c];
    rot_t(f[2], om2, r2);
    for (int c = 0; c < 3; c++)
        om3[c] = r2[c] + g[2][c];
    memcpy(om, om3, sizeof om3);
    if (order < 2)
        return;
    double dd[4] = {0.0, 0.0, 2.0, 6.0 * u};
    double ih2 = ih * ih;
    for (int c = 0; c < 3; c++)
        acc[c] = (dd[2] * pc[6 + c] + dd[3] * pc[9 + c]) * ih2;
    double gg[3][3];
    for (int k = 0; k < 3; k++) {
        double bdd = (rb[4 * k + 2] * dd[2] + rb[4 * k + 3] * dd[3]) * ih2;
        for (int c = 0; c < 3; c++)
            gg[k][c] = bdd * dw[3 * k + c];
    }
    double al2[3], al3[3], x1[3], x2[3];
    rot_t(f[1], gg[0], x1);
    cross(g[1], r1, x2);
    for (int c = 0; c < 3; c++)
        al2[c] = x1[c] - x2[c] + gg[1][c];
    rot_t(f[2], al2, x1);
    cross(g[2], r2, x2);
    for (int c = 0; c < 3; c++)
        al3[c] = x1[c] - x2[c] + gg[2][c];
    memcpy(alp, al3, sizeof al3);
}

/* one(t_s) -> ((x, y, z), (qx, qy, qz, qw)) */
static PyObject *State_one(State *self, PyObject *arg)
{
    double x = PyFloat_AsDouble(arg);
    if (x == -1.0 && PyErr_Occurred())
        return NULL;
    Interval iv;
    load_interval(self, find_interval(self, x), &iv);
    double p[3], q[4];
    eval_at(&iv, x, 0, p, q, NULL, NULL, NULL, NULL);
    return Py_BuildValue("((ddd)(dddd))", p[0], p[1], p[2], q[0], q[1], q[2], q[3]);
}

/* evaluate(x, order, p, q, v, w, a, alpha): fills the given float64 outputs (None: skipped). */
static PyObject *State_evaluate(State *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "evaluate(x, order, p, q, v, w, a, alpha)");
        return NULL;
    }
    long order = PyLong_AsLong(args[1]);
    if (order == -1 && PyErr_Occurred())
        return NULL;
    if (order < 0 || order > 2) {
        PyErr_Format(PyExc_ValueError, "order must be 0, 1 or 2, got %ld", order);
        return NULL;
    }
    Py_buffer bx, outs[6];
    int have[6] = {0, 0, 0, 0, 0, 0};
    if (get_doubles(args[0], &bx, -1, "x", 0) < 0)
        return NULL;
    Py_ssize_t m = bx.len / 8;
    static const int width[6] = {3, 4, 3, 3, 3, 3};
    int need = order == 0 ? 2 : (order == 1 ? 4 : 6);
    PyObject *result = NULL;
    for (int k = 0; k < need; k++) {
        if (args[2 + k] == Py_None) {
            PyErr_SetString(PyExc_ValueError, "an output needed by this order is None");
            goto done;
        }
        if (get_doubles(args[2 + k], &outs[k], width[k] * m, "output", 1) < 0)
            goto done;
        have[k] = 1;
    }
    {
        const double *x = bx.buf;
        double *o[6] = {NULL, NULL, NULL, NULL, NULL, NULL};
        for (int k = 0; k < need; k++)
            o[k] = outs[k].buf;
        Interval iv;
        iv.i = -1;
        /* Many stamps: the GIL let go, the state's lock held (no append or trim moves the
         * arrays meanwhile); the buffers stay held (no resize). The loop calls no Python. */
        PyThreadState *released = NULL;
        if (m >= EVAL_NOGIL_STAMPS && self->lock) {
            state_lock(self);
            released = PyEval_SaveThread();
        }
        for (Py_ssize_t j = 0; j < m; j++) {
            double xj = x[j];
            /* Sorted stamps stay in one interval for a while: test it before searching. */
            int inside = iv.i >= 0 && (xj >= iv.t0 || iv.i == self->lo)
                         && (xj < iv.t1 || iv.i == self->n - 2);
            if (!inside) {
                Py_ssize_t i = find_interval(self, xj);
                if (i != iv.i)
                    load_interval(self, i, &iv);
            }
            eval_at(&iv, xj, (int)order, o[0] + 3 * j, o[1] + 4 * j,
                    o[2] ? o[2] + 3 * j : NULL, o[3] ? o[3] + 3 * j : NULL,
                    o[4] ? o[4] + 3 * j : NULL, o[5] ? o[5] + 3 * j : NULL);
        }
        if (released) {
            PyEval_RestoreThread(released);
            state_unlock(self);
        }
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&bx);
    for (int k = 0; k < 6; k++)
        if (have[k])
            PyBuffer_Release(&outs[k]);
    return result;
}

/* trim(before_s): keep the bracket holding before_s and the append window's history. */
static PyObject *State_trim_impl(State *self, PyObject *arg)
{
    double before = PyFloat_AsDouble(arg);
    if (before == -1.0 && PyErr_Occurred())
        return NULL;
    State *s = self;
    Py_ssize_t a = s->lo, b = s->n;
    while (a < b) {
        Py_ssize_t m = (a + b) >> 1;
        if (before < knot(s, m))
            b = m;
        else
            a = m + 1;
    }
    Py_ssize_t k = a - 1;
    Py_ssize_t cap_k = s->n - 2 < s->n - s->w - 8 ? s->n - 2 : s->n - s->w - 8;
    if (k > cap_k) k = cap_k;
    if (k < s->lo) k = s->lo;
    s->lo = k;
    Py_ssize_t dead = s->lo - KEEP_BEFORE;
    Py_ssize_t held = s->n - s->lo;
    Py_ssize_t vdead = s->base + dead - s->vbase;
    if (vdead >= COMPACT_MIN / 4 && vdead >= held / 4)
        old_compact(s);
    if (dead >= COMPACT_MIN / 4 && dead >= held / SLACK_DIV && compact(s) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* read(which, start, out): copy rows start .. of 't', 'p', 'q', 'dp' or 'dr' into out. */
static PyObject *State_read(State *self, PyObject *args)
{
    const char *which;
    Py_ssize_t start;
    PyObject *out;
    if (!PyArg_ParseTuple(args, "snO", &which, &start, &out))
        return NULL;
    const double *src;
    int width;
    Py_ssize_t rows;
    if (!strcmp(which, "t")) { src = NULL; width = 1; rows = self->n; }
    else if (!strcmp(which, "p")) { src = self->p; width = 3; rows = self->n; }
    else if (!strcmp(which, "q")) { src = self->q; width = 4; rows = self->n; }
    else if (!strcmp(which, "dp")) { src = self->dp; width = 3; rows = self->n + 1; }
    else if (!strcmp(which, "dr")) { src = self->dr; width = 3; rows = self->n + 1; }
    else {
        PyErr_Format(PyExc_ValueError, "unknown array %s", which);
        return NULL;
    }
    Py_buffer v;
    if (get_doubles(out, &v, -1, "out", 1) < 0)
        return NULL;
    Py_ssize_t count = v.len / 8 / width;
    if (start < 0 || start + count > rows || count * width * 8 != v.len) {
        PyBuffer_Release(&v);
        PyErr_Format(PyExc_ValueError, "rows %zd..%zd of %s are outside 0..%zd", start,
                     start + count, which, rows);
        return NULL;
    }
    if (src) {
        memcpy(v.buf, src + width * start, v.len);
    } else {
        double *o = v.buf;
        for (Py_ssize_t j = 0; j < count; j++)
            o[j] = knot(self, start + j);
    }
    PyBuffer_Release(&v);
    Py_RETURN_NONE;
}

/* write_dr(values): set every rotation difference (n + 1 rows), e.g. from Gauss-Newton. */
static PyObject *State_write_dr_impl(State *self, PyObject *arg)
{
    Py_buffer v;
    if (get_doubles(arg, &v, 3 * (self->n + 1), "dr", 0) < 0)
        return NULL;
    memcpy(self->dr, v.buf, v.len);
    PyBuffer_Release(&v);
    reset_window(self);
    Py_RETURN_NONE;
}

/* The calls that change the state, under its lock (see State.lock). */
static int State_init(State *self, PyObject *args, PyObject *kwds)
{
    if (!self->lock && !(self->lock = PyThread_allocate_lock())) {
        PyErr_NoMemory();
        return -1;
    }
    state_lock(self);
    int r = State_init_impl(self, args, kwds);
    state_unlock(self);
    return r;
}

#define LOCKED(name, arg_decl, arg)                 \
    static PyObject *name(State *self, arg_decl)    \
    {                                               \
        state_lock(self);                           \
        PyObject *r = name##_impl(self, arg);       \
        state_unlock(self);                         \
        return r;                                   \
    }
LOCKED(State_bind, PyObject *args, args)
LOCKED(State_build, PyObject *args, args)
LOCKED(State_trim, PyObject *arg, arg)
LOCKED(State_write_dr, PyObject *arg, arg)
#undef LOCKED

static PyObject *State_append(State *self, PyObject *Py_UNUSED(arg))
{
    state_lock(self);
    PyObject *r = State_append_impl(self);
    state_unlock(self);
    return r;
}

static PyObject *State_get_n(State *self, void *Py_UNUSED(c)) { return PyLong_FromSsize_t(self->n); }
static PyObject *State_get_lo(State *self, void *Py_UNUSED(c)) { return PyLong_FromSsize_t(self->lo); }
static PyObject *State_get_newton(State *self, void *Py_UNUSED(c))
{
    return Py_BuildValue("(ll)", self->newton_solves, self->newton_steps);
}
static PyObject *State_get_nbytes(State *self, void *Py_UNUSED(c))
{
    /* the samples are the bound columns' (their owner counts them) */
    Py_ssize_t per = 8 * 6 * (self->cap + 1);
    Py_ssize_t fixed = 8 * (27 * self->rw + 3 * self->w + work_size(self->w))
                       + sizeof(Py_ssize_t) * 3 * self->w + sizeof(State);
    return PyLong_FromSsize_t(per + fixed);
}

static PyObject *State_get_row0(State *self, void *Py_UNUSED(c))
{
    return PyLong_FromSsize_t(self->row0);
}

static PyObject *State_first_time(State *self, void *Py_UNUSED(c))
{
    return PyFloat_FromDouble(knot(self, self->lo));
}

static PyMethodDef State_methods[] = {
    {"build", (PyCFunction)State_build, METH_VARARGS,
     "build([chord_steps]): solve every difference; result code."},
    {"append", (PyCFunction)State_append, METH_NOARGS,
     "append() -> result code: the run takes the next row of the bound columns."},
    {"bind", (PyCFunction)State_bind, METH_VARARGS,
     "bind(t, p, q, row0): view moved columns (the run's sample 0 at row row0)."},
    {"one", (PyCFunction)State_one, METH_O, "one(t_s) -> ((x, y, z), (qx, qy, qz, qw))."},
    {"evaluate", (PyCFunction)(void (*)(void))State_evaluate, METH_FASTCALL,
     "evaluate(x, order, p, q, v, w, a, alpha): fill the outputs."},
    {"trim", (PyCFunction)State_trim, METH_O, "trim(before_s)."},
    {"read", (PyCFunction)State_read, METH_VARARGS, "read(which, start, out)."},
    {"write_dr", (PyCFunction)State_write_dr, METH_O, "write_dr(values)."},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef State_getset[] = {
    {"n", (getter)State_get_n, NULL, "samples stored", NULL},
    {"lo", (getter)State_get_lo, NULL, "first interval served", NULL},
    {"newton", (getter)State_get_newton, NULL,
     "(batch solves that needed Newton, Newton steps taken)", NULL},
    {"nbytes", (getter)State_get_nbytes, NULL, "bytes allocated (the samples not counted)", NULL},
    {"row0", (getter)State_get_row0, NULL,
     "row of the bound columns holding the run's sample 0 (rows before it are not read)", NULL},
    {"first_t", (getter)State_first_time, NULL, "stamp of the first served sample", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject StateType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "pose_interp.core._ext._spline.State",
    .tp_basicsize = sizeof(State),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "State(t, p_xyz, q_xyzw, row0, n, origin_ns, window): one run of the spline "
              "method, reading its samples from the columns given (rows row0 .. row0 + n).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)State_init,
    .tp_dealloc = (destructor)State_dealloc,
    .tp_methods = State_methods,
    .tp_getset = State_getset,
};

static struct PyModuleDef spline_module = {
    PyModuleDef_HEAD_INIT, "_spline",
    "Compiled state and kernels of the spline method (see pose_interp/core/_ext/spline.c).",
    -1, NULL,
};

PyMODINIT_FUNC PyInit__spline(void)
{
    if (PyType_Ready(&StateType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&spline_module);
    if (!m)
        return NULL;
    Py_INCREF(&StateType);
    if (PyModule_AddObject(m, "State", (PyObject *)&StateType) < 0) {
        Py_DECREF(&StateType);
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddObject(m, "GN_STEP_TOL_RAD", PyFloat_FromDouble(GN_STEP_TOL_RAD));
    PyModule_AddObject(m, "GN_CHORD_STOP", PyFloat_FromDouble(GN_CHORD_STOP));
    PyModule_AddObject(m, "CHORD_REFRESH_RATIO", PyFloat_FromDouble(CHORD_REFRESH_RATIO));
    PyModule_AddObject(m, "CHORD_REFRESH_MIN_RAD", PyFloat_FromDouble(CHORD_REFRESH_MIN_RAD));
    PyModule_AddObject(m, "WINDOW_DIVERGED_RAD", PyFloat_FromDouble(WINDOW_DIVERGED_RAD));
    PyModule_AddObject(m, "GN_MAX_ITERATIONS", PyLong_FromLong(GN_MAX_ITERATIONS));
    PyModule_AddObject(m, "CHORD_MAX_RATIO", PyFloat_FromDouble(CHORD_MAX_RATIO));
    PyModule_AddObject(m, "CHORD_MAX_STEPS", PyLong_FromLong(CHORD_MAX_STEPS));
    PyModule_AddObject(m, "CHORD_NEWTON_RATIO", PyFloat_FromDouble(CHORD_NEWTON_RATIO));
    PyModule_AddObject(m, "WINDOW_FD_STEP_RAD", PyFloat_FromDouble(WINDOW_FD_STEP_RAD));
    PyModule_AddObject(m, "WINDOW_FRESH_ROWS", PyLong_FromLong(WINDOW_FRESH_ROWS));
    PyModule_AddObject(m, "COMPACT_MIN", PyLong_FromLong(COMPACT_MIN));
    PyModule_AddObject(m, "SLACK_DIV", PyLong_FromLong(SLACK_DIV));
    PyModule_AddObject(m, "DONE_WINDOW", PyLong_FromLong(DONE_WINDOW));
    PyModule_AddObject(m, "DONE_BATCH", PyLong_FromLong(DONE_BATCH));
    PyModule_AddObject(m, "NEEDS_GN", PyLong_FromLong(NEEDS_GN));
    PyModule_AddObject(m, "SINGULAR", PyLong_FromLong(SINGULAR));
    PyModule_AddObject(m, "DONE_NEWTON", PyLong_FromLong(DONE_NEWTON));
    PyModule_AddObject(m, "NEWTON_MAX_STEPS", PyLong_FromLong(NEWTON_MAX_STEPS));
    PyModule_AddObject(m, "NEWTON_CHECK_STEP_RAD", PyFloat_FromDouble(NEWTON_CHECK_STEP_RAD));
    PyModule_AddObject(m, "NEWTON_MAX_HALVINGS", PyLong_FromLong(NEWTON_MAX_HALVINGS));
    return m;
}
