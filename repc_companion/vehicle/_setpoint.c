/* Compiled attitude + thrust setpoint of the control loop (``attitude.thrust_vector_to_setpoint``).
 *
 * ``setpoint(ux, uy, uz, yaw, zyx_yaw_exact, consts)`` does in one call what
 * ``attitude._thrust_vector_to_setpoint_py`` does for 3 floats: the invalid-input fallback
 * (non-finite u or yaw: level at the yaw, 0 if not finite, hover thrust), the shrink of a
 * request beyond 1e6 m/s^2, limits 1-4 of ``_limit_thrust_vector``, the body axes of
 * ``_body_axes`` (both yaw constructions), ``frames.rotation_rows_to_quat`` (the pivot choice,
 * w >= 0), ``ThrustCurve.throttle`` / ``thrust_n`` and the "curve cannot produce this thrust"
 * branch (``math.isclose`` rel 1e-9, abs 1e-12), and the tilt. The same operations in the same
 * order, built with -ffp-contract=off (no FMA contraction); the 2-norms are
 * ``attitude._norm2``'s sqrt(x x + y y) (not ``math.hypot``, whose algorithm differs between
 * CPython versions, nor libm's ``hypot``); ``py_max`` / ``py_min`` are Python's
 * ``max`` / ``min`` of two floats (the first unless the second is strictly greater / less).
 * cos, sin, sqrt and atan2 are libm's, as ``math`` calls them for finite arguments.
 *
 * ``consts`` is the tuple ``attitude`` caches per (params, curve): tan(tilt_max), a_max =
 * T_max / mass, a_min = T_min / mass, mass, gravity, the curve's linear share a (1 - thr_mdl_fac)
 * and t_max_n
 * (computed by the same Python expressions as the reference).
 *
 * Returns ``(q (4-tuple), thrust_norm, thrust_n, u_applied (3-tuple), tilt_rad, tilt_clamped,
 * thrust_saturated, inverted_request, invalid_input)`` with the flags already masked by
 * invalid_input as the reference returns them; None when the quaternion cannot be normalized
 * (never for finite unit axes) or yaw is not convertible to a float: the caller then runs the
 * Python reference, which raises what it raises. Plain CPython API, no numpy C API.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>

#define SETPOINT_API 2
#define N_CONSTS 7

#define MIN_UP_ACC 1e-6       /* attitude._MIN_UP_ACC_M_S2 */
#define MIN_HORIZONTAL 1e-12  /* attitude._MIN_HORIZONTAL_M_S2 */
#define MAX_REQUEST 1e6       /* attitude._MAX_REQUEST_M_S2 */
#define EPS_NORM 1e-12        /* frames._EPS_NORM */

/* Python's max(a, b) / min(a, b) of two floats */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* attitude._norm2: sqrt(x x + y y), the same operations (the inputs are bounded by the
 * 1e6 shrink, so nothing overflows) */
static inline double norm2(double x, double y) { return sqrt(x * x + y * y); }

/* math.atan2 (mathmodule.c m_atan2) for the finite y >= 0, x > 0 used here, plus its
 * zero-y rule */
static double py_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return NAN;
    if (isinf(y) || isinf(x))
        return atan2(y, x);
    if (y == 0.0)
        return copysign(1.0, x) == 1.0 ? copysign(0.0, y) : copysign(Py_MATH_PI, y);
    return atan2(y, x);
}

/* math.isclose(a, b, rel_tol, abs_tol) */
static int py_isclose(double a, double b, double rel_tol, double abs_tol)
{
    if (a == b)
        return 1;
    if (isinf(a) || isinf(b))
        return 0;
    double diff = fabs(b - a);
    return ((diff <= fabs(rel_tol * b)) || (diff <= fabs(rel_tol * a))) || (diff <= abs_tol);
}

static inline void cross(const double *a, const double *b, double *out)
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static inline void unit(const double *a, double *out)
{
    double n = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    out[0] = a[0] / n;
    out[1] = a[1] / n;
    out[2] = a[2] / n;
}

typedef struct {
    double tan_tilt, a_max, a_min, mass, gravity, thr_a, curve_t_max;
} consts_t;

/* attitude._limit_thrust_vector: u in place; returns the three flags through the pointers */
static void limit_thrust_vector(double *u, const consts_t *k, int *tilt_clamped,
                                int *thrust_saturated, int *inverted)
{
    double big = py_max(py_max(fabs(u[0]), fabs(u[1])), fabs(u[2]));
    if (big > MAX_REQUEST) {
        double f = MAX_REQUEST / big;
        u[0] = u[0] * f;
        u[1] = u[1] * f;
        u[2] = u[2] * f;
    }
    double up = -u[2];
    double h_norm = norm2(u[0], u[1]);
    double h0, h1;
    if (h_norm > MIN_HORIZONTAL) {
        h0 = u[0] / h_norm;
        h1 = u[1] / h_norm;
    } else {
        h0 = h1 = 0.0;
        h_norm = 0.0;
    }
    *inverted = up <= 0.0;
    *tilt_clamped = 0;
    if (up < MIN_UP_ACC)
        up = MIN_UP_ACC;
    if (h_norm > up * k->tan_tilt) {
        h_norm = up * k->tan_tilt;
        *tilt_clamped = 1;
    }
    *thrust_saturated = 0;
    double mag = norm2(up, h_norm);
    if (mag > k->a_max) {
        *thrust_saturated = 1;
        if (up >= k->a_max) {
            up = k->a_max;
            h_norm = 0.0;
        } else {
            h_norm = sqrt(py_max(k->a_max * k->a_max - up * up, 0.0));
        }
    } else if (mag < k->a_min) {
        *thrust_saturated = 1;
        double scale = k->a_min / mag;
        up *= scale;
        h_norm *= scale;
    }
    u[0] = h0 * h_norm;
    u[1] = h1 * h_norm;
    u[2] = -up;
}

/* frames.rotation_rows_to_quat of the rows r (row-major 3 x 3); 0, or -1 when it would raise */
static int rotation_rows_to_quat(const double *r, double *q)
{
    double trace = r[0] + r[4] + r[8];
    int k = 0;
    if (trace == trace) {
        double best = trace;
        if (r[0] > best) { k = 1; best = r[0]; }
        if (r[4] > best) { k = 2; best = r[4]; }
        if (r[8] > best) { k = 3; best = r[8]; }
    }
    double s;
    if (k == 0) {
        s = 2.0 * sqrt(py_max(1.0 + trace, 0.0));
        q[0] = 0.25 * s;
        q[1] = (r[7] - r[5]) / s;
        q[2] = (r[2] - r[6]) / s;
        q[3] = (r[3] - r[1]) / s;
    } else if (k == 1) {
        s = 2.0 * sqrt(py_max(1.0 + r[0] - r[4] - r[8], 0.0));
        q[0] = (r[7] - r[5]) / s;
        q[1] = 0.25 * s;
        q[2] = (r[1] + r[3]) / s;
        q[3] = (r[2] + r[6]) / s;
    } else if (k == 2) {
        s = 2.0 * sqrt(py_max(1.0 + r[4] - r[0] - r[8], 0.0));
        q[0] = (r[2] - r[6]) / s;
        q[1] = (r[1] + r[3]) / s;
        q[2] = 0.25 * s;
        q[3] = (r[5] + r[7]) / s;
    } else {
        s = 2.0 * sqrt(py_max(1.0 + r[8] - r[0] - r[4], 0.0));
        q[0] = (r[3] - r[1]) / s;
        q[1] = (r[2] + r[6]) / s;
        q[2] = (r[5] + r[7]) / s;
        q[3] = 0.25 * s;
    }
    double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (!isfinite(norm) || norm < EPS_NORM)
        return -1;
    double f = q[0] < 0.0 ? -1.0 / norm : 1.0 / norm;
    q[0] = q[0] * f;
    q[1] = q[1] * f;
    q[2] = q[2] * f;
    q[3] = q[3] * f;
    return 0;
}

/* ThrustCurve.throttle (scalar path) of a non-NaN thrust */
static double curve_throttle(const consts_t *k, double thrust_n)
{
    double a = k->thr_a;
    double r = py_min(py_max(thrust_n / k->curve_t_max, 0.0), 1.0);
    if (!(r > 0.0))
        return 0.0;
    double den = a + sqrt(a * a + 4.0 * (1.0 - a) * r);
    return py_min(py_max(2.0 * r / (den > 0.0 ? den : 1.0), 0.0), 1.0);
}

/* ThrustCurve.thrust_n (scalar path) */
static double curve_thrust_n(const consts_t *k, double throttle)
{
    double a = k->thr_a;
    double s = throttle == throttle ? py_min(py_max(throttle, 0.0), 1.0) : NAN;
    return k->curve_t_max * (a * s + (1.0 - a) * s * s);
}

static PyObject *tuple_of(const double *v, Py_ssize_t n)
{
    PyObject *t = PyTuple_New(n);
    if (t == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static int as_double(PyObject *o, double *out)
{
    if (PyFloat_CheckExact(o)) {
        *out = PyFloat_AS_DOUBLE(o);
        return 0;
    }
    *out = PyFloat_AsDouble(o);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

static PyObject *setpoint(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 6 || !PyTuple_CheckExact(args[5]) || PyTuple_GET_SIZE(args[5]) != N_CONSTS) {
        PyErr_SetString(PyExc_TypeError,
                        "setpoint(ux, uy, uz, yaw, zyx_yaw_exact, consts (7 floats))");
        return NULL;
    }
    double u[3], yaw, c[N_CONSTS];
    for (int i = 0; i < 3; i++)
        if (as_double(args[i], &u[i]) < 0)
            return NULL;
    for (int i = 0; i < N_CONSTS; i++)
        if (as_double(PyTuple_GET_ITEM(args[5], i), &c[i]) < 0)
            return NULL;
    if (as_double(args[3], &yaw) < 0) {  /* the Python reference raises its own error */
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    int zyx = PyObject_IsTrue(args[4]);
    if (zyx < 0)
        return NULL;
    consts_t k = {c[0], c[1], c[2], c[3], c[4], c[5], c[6]};

    int invalid = !(isfinite(u[0]) && isfinite(u[1]) && isfinite(u[2]) && isfinite(yaw));
    if (invalid) {
        if (!isfinite(yaw))
            yaw = 0.0;
        u[0] = 0.0;
        u[1] = 0.0;
        u[2] = -k.gravity;
    }
    int tilt_clamped, thrust_sat, inverted;
    limit_thrust_vector(u, &k, &tilt_clamped, &thrust_sat, &inverted);
    double mag = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
    double z_b[3] = {-u[0] / mag, -u[1] / mag, -u[2] / mag};

    /* attitude._body_axes */
    double cy = cos(yaw), sy = sin(yaw), x_b[3], y_b[3], tmp[3];
    if (zyx) {
        double y_c[3] = {-sy, cy, 0.0};
        cross(y_c, z_b, tmp);
        unit(tmp, x_b);
        cross(z_b, x_b, y_b);
    } else {
        double x_c[3] = {cy, sy, 0.0};
        cross(z_b, x_c, tmp);
        unit(tmp, y_b);
        cross(y_b, z_b, x_b);
    }
    double rows[9] = {x_b[0], y_b[0], z_b[0], x_b[1], y_b[1], z_b[1], x_b[2], y_b[2], z_b[2]};
    double q[4];
    if (rotation_rows_to_quat(rows, q) < 0)
        Py_RETURN_NONE;

    double thrust_n = k.mass * mag;
    double thrust_norm = curve_throttle(&k, thrust_n);
    double realized_n = curve_thrust_n(&k, thrust_norm);
    if (!py_isclose(realized_n, thrust_n, 1e-9, 1e-12)) {
        thrust_sat = 1;
        double f = realized_n / thrust_n;
        u[0] = u[0] * f;
        u[1] = u[1] * f;
        u[2] = u[2] * f;
        thrust_n = realized_n;
    }
    double tilt = py_atan2(norm2(z_b[0], z_b[1]), z_b[2]);

    PyObject *qt = tuple_of(q, 4), *ut = tuple_of(u, 3);
    if (qt == NULL || ut == NULL) {
        Py_XDECREF(qt);
        Py_XDECREF(ut);
        return NULL;
    }
    return Py_BuildValue("(NddNdNNNN)", qt, thrust_norm, thrust_n, ut, tilt,
                         PyBool_FromLong(tilt_clamped && !invalid),
                         PyBool_FromLong(thrust_sat && !invalid),
                         PyBool_FromLong(inverted && !invalid), PyBool_FromLong(invalid));
}

static PyMethodDef methods[] = {
    {"setpoint", (PyCFunction)(void (*)(void))setpoint, METH_FASTCALL,
     "setpoint(ux, uy, uz, yaw, zyx_yaw_exact, consts) -> (q, thrust_norm, thrust_n, "
     "u_applied, tilt_rad, tilt_clamped, thrust_saturated, inverted_request, invalid_input) "
     "or None (run the Python reference)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_setpoint",
    "Compiled attitude + thrust setpoint of the control loop (see setpoint_native).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__setpoint(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "API", SETPOINT_API) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
