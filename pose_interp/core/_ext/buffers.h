/*
 * The float64 buffer check shared by spline.c and covariance.c (include after Python.h): a
 * C-contiguous float64 buffer of `count` values (`count` < 0: any length), or -1 with the
 * exception set naming `what`.
 */
#ifndef POSE_INTERP_BUFFERS_H
#define POSE_INTERP_BUFFERS_H

#include <string.h>

static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *what,
                       int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    if (view->itemsize != 8 || !view->format || strcmp(view->format, "d") != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a float64 buffer", what);
        PyBuffer_Release(view);
        return -1;
    }
    if (count >= 0 && view->len != (Py_ssize_t)(count * 8)) {
        PyErr_Format(PyExc_ValueError, "%s must hold %zd float64 values, got %zd", what, count,
                     view->len / 8);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

#endif
