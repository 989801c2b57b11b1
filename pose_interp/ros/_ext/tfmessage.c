/*
 * The transforms of a serialized tf2_msgs/TFMessage, read from its CDR (XCDR1) bytes.
 *
 * ros/cdr.py reads every other type in Python with struct; a TFMessage can hold thousands of
 * transforms (a TF storm: anyone may publish /tf), and reading them one by one in Python cost
 * 6 to 20 us each, all holding the GIL (benchmarks/bench_tf_storm.py). Here:
 *
 *   count(buf) -> int       walks the whole message and checks it (lengths within the buffer,
 *                           every string NUL-terminated and UTF-8), building nothing; raises
 *                           ValueError for anything it cannot read (the caller then goes the
 *                           slow way, rclpy, which refuses what is truly malformed), so a
 *                           message is taken whole or not at all;
 *   read(buf, at, k)        -> (list, at): up to k transforms from offset at (8: the first) as
 *                           (t_ns, (px, py, pz), (qx, qy, qz, qw), frame_id, child_frame_id),
 *                           exactly what ros/cdr.py's Python reader gives, and the offset of the
 *                           next one; a name equal to the previous transform's is the same str
 *                           object (its hash computed once for the tree's dictionaries).
 *
 * The layout, as cdr.py's: a 4-byte encapsulation header (00 01 little-endian, 00 00 big), the
 * uint32 count, then per transform: the header (int32 sec, uint32 nanosec, string frame_id),
 * the string child_frame_id, 7 doubles; each field aligned to its size from the end of the
 * encapsulation header; a string is a uint32 length (its NUL included) and the bytes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#define HEADER 4

typedef struct {
    const unsigned char *buf;
    Py_ssize_t len;
    int swap;
} Reader;

/* One transform's fields: where its strings and doubles are. */
typedef struct {
    int32_t sec;
    uint32_t nanosec;
    Py_ssize_t frame_at, frame_len, child_at, child_len, values_at;
} Fields;

static int host_little(void) {
    const uint16_t one = 1;
    return *(const unsigned char *)&one == 1;
}

static Py_ssize_t align(Py_ssize_t at, Py_ssize_t size) {
    return HEADER + ((at - HEADER + size - 1) & -size);
}

static int u32(const Reader *r, Py_ssize_t at, uint32_t *out) {
    uint32_t v;
    if (at < 0 || at > r->len - 4) return -1;
    memcpy(&v, r->buf + at, 4);
    *out = r->swap ? __builtin_bswap32(v) : v;
    return 0;
}

static double f64(const Reader *r, Py_ssize_t at) {
    uint64_t v;
    double d;
    memcpy(&v, r->buf + at, 8);
    if (r->swap) v = __builtin_bswap64(v);
    memcpy(&d, &v, 8);
    return d;
}

/* A string at at: its bytes (NUL excluded) and the offset after it; -1 if it cannot be one. */
static int string(const Reader *r, Py_ssize_t *at, Py_ssize_t *start, Py_ssize_t *size) {
    uint32_t n;
    *at = align(*at, 4);
    if (u32(r, *at, &n) < 0) return -1;
    *at += 4;
    if (n < 1 || (Py_ssize_t)n > r->len - *at || r->buf[*at + n - 1] != 0) return -1;
    *start = *at;
    *size = (Py_ssize_t)n - 1;
    *at += n;
    return 0;
}

static int walk(const Reader *r, Py_ssize_t *at, Fields *f) {
    uint32_t sec, nanosec;
    *at = align(*at, 4);
    if (u32(r, *at, &sec) < 0 || u32(r, *at + 4, &nanosec) < 0) return -1;
    f->sec = (int32_t)sec;
    f->nanosec = nanosec;
    *at += 8;
    if (string(r, at, &f->frame_at, &f->frame_len) < 0) return -1;
    if (string(r, at, &f->child_at, &f->child_len) < 0) return -1;
    *at = align(*at, 8);
    if (*at > r->len - 56) return -1;
    f->values_at = *at;
    *at += 56;
    return 0;
}

static int open_reader(Py_buffer *view, Reader *r) {
    r->buf = (const unsigned char *)view->buf;
    r->len = view->len;
    if (r->len < HEADER + 4 || r->buf[0] != 0 || (r->buf[1] != 0 && r->buf[1] != 1)) {
        PyErr_SetString(PyExc_ValueError, "not a CDR buffer this reader knows");
        return -1;
    }
    r->swap = (r->buf[1] == 1) != host_little();
    return 0;
}

static int ascii(const unsigned char *s, Py_ssize_t n) {
    for (Py_ssize_t i = 0; i < n; i++)
        if (s[i] & 0x80) return 0;
    return 1;
}

/* Python's own strict UTF-8 decoder decides for a name that is not plain ASCII (rare). */
static int utf8_ok(const unsigned char *s, Py_ssize_t n) {
    PyObject *text;
    if (ascii(s, n)) return 1;
    text = PyUnicode_DecodeUTF8((const char *)s, n, "strict");
    if (text == NULL) {
        PyErr_Clear();
        return 0;
    }
    Py_DECREF(text);
    return 1;
}

static PyObject *count_transforms(PyObject *Py_UNUSED(self), PyObject *arg) {
    Py_buffer view;
    Reader r;
    uint32_t n;
    Py_ssize_t at = HEADER + 4;
    Fields f;
    if (PyObject_GetBuffer(arg, &view, PyBUF_SIMPLE) < 0) return NULL;
    if (open_reader(&view, &r) < 0) goto fail;
    if (u32(&r, HEADER, &n) < 0) goto bad;
    for (uint32_t i = 0; i < n; i++) {
        if (walk(&r, &at, &f) < 0 || !utf8_ok(r.buf + f.frame_at, f.frame_len)
                || !utf8_ok(r.buf + f.child_at, f.child_len))
            goto bad;
    }
    PyBuffer_Release(&view);
    return PyLong_FromUnsignedLong(n);
bad:
    PyErr_SetString(PyExc_ValueError, "not a TFMessage this reader can read");
fail:
    PyBuffer_Release(&view);
    return NULL;
}

/* The name at (start, size), or the previous one when its bytes are the same. */
static PyObject *name(const Reader *r, Py_ssize_t start, Py_ssize_t size, Py_ssize_t *last_at,
                      Py_ssize_t *last_len, PyObject **last) {
    if (*last != NULL && size == *last_len
            && memcmp(r->buf + start, r->buf + *last_at, (size_t)size) == 0) {
        Py_INCREF(*last);
        return *last;
    }
    PyObject *text = PyUnicode_DecodeUTF8((const char *)r->buf + start, size, "strict");
    if (text == NULL) return NULL;
    Py_XDECREF(*last);
    Py_INCREF(text);
    *last = text;
    *last_at = start;
    *last_len = size;
    return text;
}

static PyObject *read_transforms(PyObject *Py_UNUSED(self), PyObject *args) {
    Py_buffer view;
    Reader r;
    Py_ssize_t at, k;
    PyObject *out = NULL, *last_frame = NULL, *last_child = NULL;
    Py_ssize_t frame_at = 0, frame_len = 0, child_at = 0, child_len = 0;
    if (!PyArg_ParseTuple(args, "y*nn", &view, &at, &k)) return NULL;
    if (open_reader(&view, &r) < 0) goto done;
    out = PyList_New(0);
    if (out == NULL) goto done;
    for (Py_ssize_t i = 0; i < k && at < r.len; i++) {
        Fields f;
        double v[7];
        PyObject *item;
        if (walk(&r, &at, &f) < 0) {
            PyErr_SetString(PyExc_ValueError, "not a TFMessage this reader can read");
            goto fail;
        }
        for (int j = 0; j < 7; j++) v[j] = f64(&r, f.values_at + 8 * j);
        PyObject *frame = name(&r, f.frame_at, f.frame_len, &frame_at, &frame_len, &last_frame);
        if (frame == NULL) goto fail;
        PyObject *child = name(&r, f.child_at, f.child_len, &child_at, &child_len, &last_child);
        if (child == NULL) {
            Py_DECREF(frame);
            goto fail;
        }
        item = Py_BuildValue("(L(ddd)(dddd)NN)",
                             (long long)f.sec * 1000000000LL + (long long)f.nanosec,
                             v[0], v[1], v[2], v[3], v[4], v[5], v[6], frame, child);
        if (item == NULL) goto fail;
        if (PyList_Append(out, item) < 0) {
            Py_DECREF(item);
            goto fail;
        }
        Py_DECREF(item);
    }
    Py_XDECREF(last_frame);
    Py_XDECREF(last_child);
    PyBuffer_Release(&view);
    return Py_BuildValue("(Nn)", out, at);
fail:
    Py_CLEAR(out);
done:
    Py_XDECREF(last_frame);
    Py_XDECREF(last_child);
    PyBuffer_Release(&view);
    return NULL;
}

static PyMethodDef methods[] = {
    {"count", count_transforms, METH_O, "count(buf) -> the transforms of a TFMessage, all checked."},
    {"read", read_transforms, METH_VARARGS,
     "read(buf, at, k) -> (up to k transforms from offset at, the next offset)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "tfmessage",
    "The transforms of a serialized TFMessage (see ros/cdr.py).", -1, methods,
};

PyMODINIT_FUNC PyInit_tfmessage(void) { return PyModule_Create(&module); }
