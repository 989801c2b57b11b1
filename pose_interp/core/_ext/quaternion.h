/*
 * Unit-quaternion primitives shared by the compiled kernels (xyzw order, as everywhere in
 * pose_interp): the product, exp and log of so3.py in plain C. Each kernel includes this header;
 * static inline keeps one copy of the source and lets each module inline its own.
 */
#ifndef POSE_INTERP_QUATERNION_H
#define POSE_INTERP_QUATERNION_H

#include <math.h>

/* Below this the closed forms lose digits; the series are used (the same as so3.py). */
#ifndef SMALL_ANGLE_RAD
#define SMALL_ANGLE_RAD 1e-6
#endif

static inline void qmul(const double *a, const double *b, double *o)
{
    double ax = a[0], ay = a[1], az = a[2], aw = a[3];
    double bx = b[0], by = b[1], bz = b[2], bw = b[3];
    o[0] = aw * bx + ax * bw + ay * bz - az * by;
    o[1] = aw * by - ax * bz + ay * bw + az * bx;
    o[2] = aw * bz + ax * by - ay * bx + az * bw;
    o[3] = aw * bw - ax * bx - ay * by - az * bz;
}

/* q = Exp(v), v a rotation vector (rad). */
static inline void qexp(const double *v, double *q)
{
    double angle = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    double k = angle < SMALL_ANGLE_RAD ? 0.5 - angle * angle / 48.0 : sin(0.5 * angle) / angle;
    q[0] = v[0] * k;
    q[1] = v[1] * k;
    q[2] = v[2] * k;
    q[3] = cos(0.5 * angle);
}

/* v = Log(q), the shorter way round (q and -q give the same v). */
static inline void qlog(const double *q, double *v)
{
    double x = q[0], y = q[1], z = q[2], w = q[3];
    if (w < 0.0) {
        x = -x; y = -y; z = -z; w = -w;
    }
    double s = sqrt(x * x + y * y + z * z);
    double k = s < 0.5 * SMALL_ANGLE_RAD ? 2.0 / w * (1.0 + s * s / (3.0 * w * w))
                                         : 2.0 * atan2(s, w) / s;
    v[0] = x * k;
    v[1] = y * k;
    v[2] = z * k;
}

#endif
