/* Compiled ODOMETRY (331) builder of the UDP fast path (``frames.decode_frame``), and the
 * packer of the setpoint that goes back (SET_ATTITUDE_TARGET, 82; ``attitude_target_frame``,
 * at the end of this file): the link's compiled state-in / setpoint-out path.
 *
 * ``odometry(data, start)`` takes the datagram (bytes) and the start of a MAVLink 2 ODOMETRY
 * frame whose CRC the caller has checked, zero-extends a payload truncated by the sender
 * (MAVLink 2 trailing-zero truncation; a longer payload is cut to the dialect's 233 bytes, as
 * ``struct.unpack_from`` does) and builds the ``codec.Odometry`` that
 * ``codec.odometry_from_fields`` builds, bit for bit: the same float32 -> double conversion
 * (``PyFloat_Unpack4`` for NaNs), the same operations in the same order (no FMA contraction:
 * built with -ffp-contract=off), the same CovarianceInfo objects, one read-only float64 array
 * (``np.frombuffer`` of a bytes object) with the same views.
 *
 * It returns None, and the caller runs the Python builder, for everything it does not do
 * exactly: an unsupported frame_id / child_frame_id (the Python builder raises DecodeError),
 * a covariance that needs the PSD test (a non-zero finite off-diagonal) and a BODY_FRD
 * velocity with a non-finite component (NaN payloads could meet in the rotation, where which
 * one propagates depends on operand order in machine code).
 *
 * ``configure(cls, fields, frombuffer, infos, nan)`` is called once by
 * ``odometry_native``: the Odometry class (a frozen slots dataclass: its instances are filled
 * through the slots' member descriptors, as its generated ``__init__`` does with
 * ``object.__setattr__``), its 16 field names in order, ``np.frombuffer``, the CovarianceInfo
 * constants (UNKNOWN_FIRST_NAN, NON_FINITE_DIAGONAL, NEGATIVE_DIAGONAL, KNOWN_FULL,
 * KNOWN_PARTIAL) and ``math.nan`` (the NaN of an unknown attitude).
 * Plain CPython API, no numpy C API.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define ODOMETRY_API 6

#define HEADER_LEN 10
#define PAYLOAD_LEN 233 /* "<Qfff4fffffff21f21fBBBBb" */
#define OFF_TIME 0
#define OFF_POS 8
#define OFF_Q 20
#define OFF_VEL 36
#define OFF_RATES 48
#define OFF_POSE_COV 60
#define OFF_VEL_COV 144
#define OFF_FRAME 228
#define OFF_CHILD 229
#define OFF_RESET 230
#define OFF_EST 231
#define OFF_QUALITY 232

#define FRAME_GLOBAL 0
#define FRAME_LOCAL_NED 1
#define FRAME_BODY_NED 8
#define FRAME_BODY_FRD 12
#define FRAME_LOCAL_FRD 20

enum { INFO_UNKNOWN, INFO_NON_FINITE, INFO_NEGATIVE, INFO_FULL, INFO_PARTIAL, N_INFOS,
       INFO_NEEDS_PSD = -1 };

#define N_FIELDS 16
enum { F_TIME, F_FRAME, F_CHILD, F_POS, F_Q, F_VEL, F_RATES, F_POSE_COV, F_POSE_INFO,
       F_VEL_COV, F_VEL_INFO, F_RESET, F_QUALITY, F_EST, F_SRC_SYS, F_SRC_COMP };

static PyTypeObject *odo_type = NULL;
static PyObject *descrs[N_FIELDS];
static PyObject *frombuffer = NULL;
static PyObject *infos[N_INFOS];
static PyObject *str_reshape = NULL, *six = NULL;
static PyObject *sl_pos, *sl_q, *sl_vel, *sl_rates, *sl_cov_a, *sl_cov_b;
static double nan_value;

/* little-endian float32 at p as struct's "<f" gives it */
static inline double f32(const unsigned char *p)
{
    float f;
    memcpy(&f, p, 4);
    if (f != f)
        return PyFloat_Unpack4((const char *)p, 1);
    return (double)f;
}

/* codec.unit_quat */
static void unit_quat(const double *in, double *out)
{
    double w = in[0], x = in[1], y = in[2], z = in[3];
    double n2 = w * w + x * x + y * y + z * z;
    if (!(isfinite(n2) && n2 > 1e-18)) {
        out[0] = out[1] = out[2] = out[3] = nan_value;
        return;
    }
    double inv = 1.0 / sqrt(n2);
    out[0] = w * inv;
    out[1] = x * inv;
    out[2] = y * inv;
    out[3] = z * inv;
}

/* codec._rotation_rows of an already unit quaternion q (normalized again there) */
static void rotation_rows(const double *q, double *r)
{
    double u[4];
    unit_quat(q, u);
    double w = u[0], x = u[1], y = u[2], z = u[3];
    r[0] = 1.0 - 2.0 * (y * y + z * z);
    r[1] = 2.0 * (x * y - w * z);
    r[2] = 2.0 * (x * z + w * y);
    r[3] = 2.0 * (x * y + w * z);
    r[4] = 1.0 - 2.0 * (x * x + z * z);
    r[5] = 2.0 * (y * z - w * x);
    r[6] = 2.0 * (x * z - w * y);
    r[7] = 2.0 * (y * z + w * x);
    r[8] = 1.0 - 2.0 * (x * x + y * y);
}

/* codec._mat3: c = a b, row-major 3 x 3 */
static void mat3(const double *a, const double *b, double *c)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* codec._rotate_velocity_cov: sq (36,) in place */
static void rotate_velocity_cov(double *sq, const double *r)
{
    static const int lin_idx[9] = {0, 1, 2, 6, 7, 8, 12, 13, 14};
    static const int cross_idx[9] = {3, 4, 5, 9, 10, 11, 15, 16, 17};
    double l[9], x[9], rl[9], rt[9], lin[9];
    for (int k = 0; k < 9; k++) {
        l[k] = sq[lin_idx[k]];
        x[k] = sq[cross_idx[k]];
    }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            rt[3 * i + j] = r[3 * j + i];
    mat3(r, l, rl);
    mat3(rl, rt, lin);
    double rx[9];
    mat3(r, x, rx);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            sq[6 * i + j] = lin[3 * i + j];
            sq[6 * i + 3 + j] = rx[3 * i + j];
            sq[6 * (3 + i) + j] = rx[3 * j + i];
        }
}

/* covariance.unpack_upper_triangle_square for n = 6 of the 21 float32 at p, without the PSD
 * test: an INFO_* code, the square (36,) in sq when known; INFO_NEEDS_PSD when an
 * off-diagonal is non-zero after the NaN replacement (the Python path decides). */
static int unpack_cov(const unsigned char *p, double *sq)
{
    double tri[21];
    for (int k = 0; k < 21; k++)
        tri[k] = f32(p + 4 * k);
    if (tri[0] != tri[0])
        return INFO_UNKNOWN;
    static const int diag_idx[6] = {0, 6, 11, 15, 18, 20};
    int finite = 1, negative = 0;
    for (int i = 0; i < 6; i++)
        finite &= isfinite(tri[diag_idx[i]]) != 0;
    if (!finite)
        return INFO_NON_FINITE;
    for (int i = 0; i < 6; i++)
        negative |= tri[diag_idx[i]] < 0.0;
    if (negative)
        return INFO_NEGATIVE;
    int full = 1;
    for (int i = 0, k = 0; i < 6; i++)
        for (int j = i; j < 6; j++, k++) {
            double v = tri[k];
            if (i != j) {
                if (!(v - v == 0.0)) { /* NaN or inf: not reported */
                    full = 0;
                    v = 0.0;
                } else if (v != 0.0) {
                    return INFO_NEEDS_PSD;
                }
            }
            sq[6 * i + j] = v;
            sq[6 * j + i] = v;
        }
    return full ? INFO_FULL : INFO_PARTIAL;
}

/* obj.<field k> = value (a new reference, consumed; NULL: the error of making it) */
static int set_field(PyObject *obj, int k, PyObject *value)
{
    if (value == NULL)
        return -1;
    int rc = Py_TYPE(descrs[k])->tp_descr_set(descrs[k], obj, value);
    Py_DECREF(value);
    return rc;
}

static PyObject *square_view(PyObject *arr, PyObject *slice)
{
    PyObject *flat = PyObject_GetItem(arr, slice);
    if (flat == NULL)
        return NULL;
    PyObject *args[3] = {flat, six, six};
    PyObject *out = PyObject_VectorcallMethod(str_reshape, args,
                                              3 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    Py_DECREF(flat);
    return out;
}

static PyObject *build(const unsigned char *frame, Py_ssize_t start, Py_ssize_t n);

static PyObject *odometry(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "odometry(data, start)");
        return NULL;
    }
    if (odo_type == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "odometry: configure() was not called");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0]))
        Py_RETURN_NONE;
    Py_ssize_t start = PyLong_AsSsize_t(args[1]);
    if (start == -1 && PyErr_Occurred())
        return NULL;
    return build((const unsigned char *)PyBytes_AS_STRING(args[0]), start,
                 PyBytes_GET_SIZE(args[0]));
}

/* MAVLink's X.25 CRC (CRC-16/MCRF4XX) of p[0 .. len), then one more byte */
static uint16_t crc_x25(const unsigned char *p, Py_ssize_t len, unsigned char extra)
{
    uint16_t crc = 0xFFFF;
    for (Py_ssize_t i = 0; i <= len; i++) {
        unsigned char b = i < len ? p[i] : extra;
        unsigned char t = (unsigned char)(b ^ (crc & 0xFF));
        t = (unsigned char)(t ^ (t << 4));
        crc = (uint16_t)((crc >> 8) ^ ((uint16_t)t << 8) ^ ((uint16_t)t << 3) ^ (t >> 4));
    }
    return crc;
}

static long sat_crc_extra = -1;   /* SET_ATTITUDE_TARGET's CRC_EXTRA (configure) */
#define MSG_ID 331

static PyObject *build(const unsigned char *frame, Py_ssize_t start, Py_ssize_t n)
{
    if (start < 0 || start + HEADER_LEN > n)
        Py_RETURN_NONE;
    frame += start;
    Py_ssize_t mlen = frame[1];
    if (start + HEADER_LEN + mlen > n)
        Py_RETURN_NONE;
    unsigned char p[PAYLOAD_LEN];
    if (mlen >= PAYLOAD_LEN) {
        memcpy(p, frame + HEADER_LEN, PAYLOAD_LEN);
    } else {
        memcpy(p, frame + HEADER_LEN, (size_t)mlen);
        memset(p + mlen, 0, (size_t)(PAYLOAD_LEN - mlen));
    }

    int frame_id = p[OFF_FRAME], child = p[OFF_CHILD];
    if (frame_id != FRAME_LOCAL_NED && frame_id != FRAME_LOCAL_FRD)
        Py_RETURN_NONE; /* DecodeError: the Python builder raises it */
    /* BODY_NED (retired) is BODY_FRD for velocities (MAVLink's MAV_FRAME definition) */
    int body = child == FRAME_BODY_FRD || child == FRAME_BODY_NED;
    if (!body && child != FRAME_LOCAL_NED && child != FRAME_LOCAL_FRD && child != FRAME_GLOBAL)
        Py_RETURN_NONE;

    double buf[85];
    double *pos = buf, *q = buf + 3, *vel = buf + 7, *rates = buf + 10;
    double qraw[4], pose_sq[36], vel_sq[36];
    for (int k = 0; k < 3; k++) {
        pos[k] = f32(p + OFF_POS + 4 * k);
        vel[k] = f32(p + OFF_VEL + 4 * k);
        rates[k] = f32(p + OFF_RATES + 4 * k);
    }
    for (int k = 0; k < 4; k++)
        qraw[k] = f32(p + OFF_Q + 4 * k);
    unit_quat(qraw, q);
    int vel_info = unpack_cov(p + OFF_VEL_COV, vel_sq);
    if (vel_info == INFO_NEEDS_PSD)
        Py_RETURN_NONE;
    if (body) {
        if (!(isfinite(vel[0]) && isfinite(vel[1]) && isfinite(vel[2])))
            Py_RETURN_NONE;
        double r[9], v0 = vel[0], v1 = vel[1], v2 = vel[2];
        rotation_rows(q, r);
        vel[0] = r[0] * v0 + r[1] * v1 + r[2] * v2;
        vel[1] = r[3] * v0 + r[4] * v1 + r[5] * v2;
        vel[2] = r[6] * v0 + r[7] * v1 + r[8] * v2;
        if (vel_info >= INFO_FULL)
            rotate_velocity_cov(vel_sq, r);
    }
    int pose_info = unpack_cov(p + OFF_POSE_COV, pose_sq);
    if (pose_info == INFO_NEEDS_PSD)
        Py_RETURN_NONE;
    int pose_known = pose_info >= INFO_FULL, vel_known = vel_info >= INFO_FULL;
    Py_ssize_t len = 13;
    if (pose_known) {
        memcpy(buf + len, pose_sq, sizeof pose_sq);
        len += 36;
    }
    if (vel_known) {
        memcpy(buf + len, vel_sq, sizeof vel_sq);
        len += 36;
    }

    uint64_t time_usec;
    memcpy(&time_usec, p + OFF_TIME, 8); /* little endian host (checked at import) */

    PyObject *bytes = PyBytes_FromStringAndSize((const char *)buf, len * 8);
    if (bytes == NULL)
        return NULL;
    PyObject *arr = PyObject_CallOneArg(frombuffer, bytes);
    Py_DECREF(bytes);
    if (arr == NULL)
        return NULL;
    PyObject *obj = odo_type->tp_alloc(odo_type, 0);
    if (obj == NULL)
        goto fail;
    if (set_field(obj, F_TIME, PyLong_FromUnsignedLongLong(time_usec)) < 0 ||
        set_field(obj, F_FRAME, PyLong_FromLong(frame_id)) < 0 ||
        set_field(obj, F_CHILD, PyLong_FromLong(child)) < 0 ||
        set_field(obj, F_POS, PyObject_GetItem(arr, sl_pos)) < 0 ||
        set_field(obj, F_Q, PyObject_GetItem(arr, sl_q)) < 0 ||
        set_field(obj, F_VEL, PyObject_GetItem(arr, sl_vel)) < 0 ||
        set_field(obj, F_RATES, PyObject_GetItem(arr, sl_rates)) < 0)
        goto fail;
    if (set_field(obj, F_POSE_COV, pose_known ? square_view(arr, sl_cov_a)
                                              : Py_NewRef(Py_None)) < 0 ||
        set_field(obj, F_POSE_INFO, Py_NewRef(infos[pose_info])) < 0 ||
        set_field(obj, F_VEL_COV, vel_known ? square_view(arr, pose_known ? sl_cov_b : sl_cov_a)
                                            : Py_NewRef(Py_None)) < 0 ||
        set_field(obj, F_VEL_INFO, Py_NewRef(infos[vel_info])) < 0 ||
        set_field(obj, F_RESET, PyLong_FromLong(p[OFF_RESET])) < 0 ||
        set_field(obj, F_QUALITY, PyLong_FromLong((signed char)p[OFF_QUALITY])) < 0 ||
        set_field(obj, F_EST, PyLong_FromLong(p[OFF_EST])) < 0 ||
        set_field(obj, F_SRC_SYS, PyLong_FromLong(frame[5])) < 0 ||
        set_field(obj, F_SRC_COMP, PyLong_FromLong(frame[6])) < 0)
        goto fail;
    Py_DECREF(arr);
    return obj;
fail:
    /* set_field consumed its value; the later ones were not made (|| short-circuits) */
    Py_XDECREF(obj);
    Py_DECREF(arr);
    return NULL;
}

static PyObject *configure(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *cls, *fields, *fb, *info_seq;
    double nan_in;
    long sat_extra;
    if (!PyArg_ParseTuple(args, "O!O!OO!dl", &PyType_Type, &cls, &PyTuple_Type, &fields, &fb,
                          &PyTuple_Type, &info_seq, &nan_in, &sat_extra))
        return NULL;
    if (sat_extra < 0 || sat_extra > 255) {
        PyErr_SetString(PyExc_ValueError, "configure: crc_extra must be a byte");
        return NULL;
    }
    if (PyTuple_GET_SIZE(fields) != N_FIELDS || PyTuple_GET_SIZE(info_seq) != N_INFOS) {
        PyErr_SetString(PyExc_ValueError, "configure: 16 field names and 5 infos expected");
        return NULL;
    }
    PyObject *new_descrs[N_FIELDS];
    for (int k = 0; k < N_FIELDS; k++) {
        PyObject *d = PyObject_GetAttr(cls, PyTuple_GET_ITEM(fields, k));
        if (d == NULL)
            goto bad;
        if (Py_TYPE(d)->tp_descr_set == NULL) {
            PyErr_Format(PyExc_ValueError, "configure: %R is not a slot", d);
            Py_DECREF(d);
            goto bad;
        }
        new_descrs[k] = d;
        continue;
    bad:
        for (int i = 0; i < k; i++)
            Py_DECREF(new_descrs[i]);
        return NULL;
    }
    for (int k = 0; k < N_FIELDS; k++) {
        Py_XSETREF(descrs[k], new_descrs[k]);
    }
    for (int k = 0; k < N_INFOS; k++) {
        Py_INCREF(PyTuple_GET_ITEM(info_seq, k));
        Py_XSETREF(infos[k], PyTuple_GET_ITEM(info_seq, k));
    }
    Py_INCREF(fb);
    Py_XSETREF(frombuffer, fb);
    Py_INCREF(cls);
    Py_XSETREF(odo_type, (PyTypeObject *)cls);
    nan_value = nan_in;
    sat_crc_extra = sat_extra;
    Py_RETURN_NONE;
}

/* ---- a whole datagram: frames.split_frames + the checks of frames.decode_frame ---- */

/* split_frames kinds and decode_frame statuses (frames.py; configure checks them) */
enum { K_V2, K_V1, K_GARBAGE, K_TRUNCATED };
enum { S_DECODED, S_NOT_HOT, S_BAD_CRC, S_BAD_FLAGS, S_DEFERRED, S_CHECKED };
#define MAX_HOT 16
static long hot_ids[MAX_HOT], hot_extra[MAX_HOT];
static int n_hot = 0;

/* append (kind, a, b, status or None, value or None) to list; value's reference is taken */
static int chunk(PyObject *list, int kind, Py_ssize_t a, Py_ssize_t b, int status,
                 PyObject *value)
{
    PyObject *u = PyTuple_New(5);
    if (u == NULL) {
        Py_XDECREF(value);
        return -1;
    }
    PyObject *items[4] = {PyLong_FromLong(kind), PyLong_FromSsize_t(a), PyLong_FromSsize_t(b),
                          status < 0 ? Py_NewRef(Py_None) : PyLong_FromLong(status)};
    int bad = 0;
    for (int k = 0; k < 4; k++) {
        bad |= items[k] == NULL;
        PyTuple_SET_ITEM(u, k, items[k] != NULL ? items[k] : Py_NewRef(Py_None));
    }
    PyTuple_SET_ITEM(u, 4, value != NULL ? value : Py_NewRef(Py_None));
    int rc = bad ? -1 : PyList_Append(list, u);
    Py_DECREF(u);
    return rc;
}

static PyObject *set_hot(PyObject *self, PyObject *hot)
{
    (void)self;
    if (!PyTuple_Check(hot) || PyTuple_GET_SIZE(hot) < 1 || PyTuple_GET_SIZE(hot) > MAX_HOT) {
        PyErr_SetString(PyExc_ValueError, "set_hot: a tuple of 1..16 (id, crc_extra) pairs");
        return NULL;
    }
    Py_ssize_t nh = PyTuple_GET_SIZE(hot);
    long ids[MAX_HOT], ex[MAX_HOT];
    for (Py_ssize_t k = 0; k < nh; k++) {
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(hot, k), "ll", &ids[k], &ex[k]))
            return NULL;
        if (ids[k] < 0 || ids[k] > 0xFFFFFF || ex[k] < 0 || ex[k] > 255) {
            PyErr_SetString(PyExc_ValueError, "set_hot: bad (message id, crc_extra)");
            return NULL;
        }
    }
    for (Py_ssize_t k = 0; k < nh; k++) {
        hot_ids[k] = ids[k];
        hot_extra[k] = ex[k];
    }
    n_hot = (int)nh;
    Py_RETURN_NONE;
}

/* scan_datagram(data, build_odometry) -> [(kind, start, end, status, value)], or None when
 * data is not bytes. The chunks of frames.split_frames; for a MAVLink 2 frame the status of
 * frames.decode_frame's checks (NOT_HOT, BAD_FLAGS, BAD_CRC) or CHECKED (a hot message whose
 * flags and CRC are good: decode_checked builds it), and DECODED with the Odometry when
 * build_odometry and odometry() builds it; status None for the other kinds. */
static PyObject *scan_datagram(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "scan_datagram(data, build_odometry)");
        return NULL;
    }
    if (odo_type == NULL || n_hot == 0) {
        PyErr_SetString(PyExc_RuntimeError, "scan_datagram: configure() and set_hot() were not called");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0]))
        Py_RETURN_NONE;
    int build_odo = PyObject_IsTrue(args[1]);
    if (build_odo < 0)
        return NULL;
    const unsigned char *d = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    Py_ssize_t n = PyBytes_GET_SIZE(args[0]), i = 0;
    PyObject *out = PyList_New(0);
    if (out == NULL)
        return NULL;
    while (i < n) {
        unsigned char magic = d[i];
        if (magic != 0xFD && magic != 0xFE) {
            Py_ssize_t j = i + 1;
            while (j < n && d[j] != 0xFD && d[j] != 0xFE)
                j++;
            if (chunk(out, K_GARBAGE, i, j, -1, NULL) < 0)
                goto fail;
            i = j;
            continue;
        }
        if (n - i < 3) {
            if (chunk(out, K_TRUNCATED, i, n, -1, NULL) < 0)
                goto fail;
            break;
        }
        int v2 = magic == 0xFD;
        Py_ssize_t end = v2 ? i + HEADER_LEN + 2 + d[i + 1] + ((d[i + 2] & 1) ? 13 : 0)
                            : i + 6 + 2 + d[i + 1];
        if (end > n) {
            if (chunk(out, K_TRUNCATED, i, n, -1, NULL) < 0)
                goto fail;
            break;
        }
        if (!v2) {
            if (chunk(out, K_V1, i, end, -1, NULL) < 0)
                goto fail;
            i = end;
            continue;
        }
        const unsigned char *f = d + i;
        long mid = f[7] | f[8] << 8 | (long)f[9] << 16;
        int h = -1;
        for (int k = 0; k < n_hot; k++)
            if (hot_ids[k] == mid)
                h = k;
        int status;
        PyObject *value = NULL;
        if (h < 0) {
            status = S_NOT_HOT;
        } else if (f[2] & ~1) {
            status = S_BAD_FLAGS;
        } else {
            Py_ssize_t stop = HEADER_LEN + f[1];
            if (crc_x25(f + 1, stop - 1, (unsigned char)hot_extra[h]) !=
                (f[stop] | f[stop + 1] << 8)) {
                status = S_BAD_CRC;
            } else {
                status = S_CHECKED;
                if (mid == MSG_ID && build_odo) {
                    value = build(d, i, n);
                    if (value == NULL)
                        goto fail;
                    if (value == Py_None)
                        Py_CLEAR(value);   /* the Python builder decides */
                    else
                        status = S_DECODED;
                }
            }
        }
        if (chunk(out, K_V2, i, end, status, value) < 0)
            goto fail;
        i = end;
    }
    return out;
fail:
    Py_DECREF(out);
    return NULL;
}

/* ---- SET_ATTITUDE_TARGET (82) out: the frame frames.set_attitude_target_frame packs ---- */

#define SAT_ID 82
#define SAT_LEN 39 /* "<I4fffffBBB" */

/* one float of q: a Python float (or int) as float() converts it; -1 on anything else */
static int q_item(PyObject *o, double *v)
{
    if (PyFloat_CheckExact(o)) {
        *v = PyFloat_AS_DOUBLE(o);
        return 0;
    }
    if (PyLong_CheckExact(o)) {
        *v = PyLong_AsDouble(o);
        if (*v == -1.0 && PyErr_Occurred()) {
            PyErr_Clear();
            return -1;
        }
        return 0;
    }
    return -1;
}

static void put_f32(unsigned char *p, double v)
{
    float f = (float)v;
    memcpy(p, &f, 4);
}

static int byte_arg(PyObject *o, long max, long *v)
{
    *v = PyLong_AsLong(o);
    if (*v == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return -1;
    }
    return *v < 0 || *v > max ? -1 : 0;
}

/* attitude_target_frame(q, thrust_norm, type_mask, seq, src_system, src_component,
 *                       time_boot_ms, target_system, target_component) -> bytes | None
 * The unsigned SET_ATTITUDE_TARGET frame of codec.attitude_target_values (q normalized as
 * _unit_setpoint_quat does, thrust clipped to [0, 1], zero body rates) and
 * frames.set_attitude_target_frame (a non-zero type_mask: nothing to strip), or None where
 * the Python decides (q not 4 floats in a tuple, list or float64 buffer; non-finite values; a
 * norm below 1e-6; THRUST_BODY_SET; type_mask 0; an integer out of its wire range). */
static PyObject *attitude_target_frame(PyObject *self, PyObject *const *args,
                                       Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "attitude_target_frame takes 9 arguments");
        return NULL;
    }
    if (sat_crc_extra < 0) {
        PyErr_SetString(PyExc_RuntimeError, "attitude_target_frame: configure() was not called");
        return NULL;
    }
    double q[4];
    PyObject *qo = args[0];
    if (PyTuple_CheckExact(qo) || PyList_CheckExact(qo)) {
        if (PySequence_Fast_GET_SIZE(qo) != 4)
            Py_RETURN_NONE;
        PyObject **items = PySequence_Fast_ITEMS(qo);
        for (int k = 0; k < 4; k++)
            if (q_item(items[k], &q[k]) < 0)
                Py_RETURN_NONE;
    } else {
        Py_buffer b;
        if (PyObject_GetBuffer(qo, &b, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
            PyErr_Clear();
            Py_RETURN_NONE;
        }
        const char *f = b.format ? b.format : "B";
        while (*f == '@' || *f == '=' || *f == '<')
            f++;
        int ok = b.ndim == 1 && b.itemsize == 8 && f[0] == 'd' && f[1] == '\0' && b.len == 32;
        if (ok)
            memcpy(q, b.buf, sizeof q);
        PyBuffer_Release(&b);
        if (!ok)
            Py_RETURN_NONE;
    }
    double t = PyFloat_AsDouble(args[1]);
    if (t == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    long mask, seq, sys_id, comp_id, tsys, tcomp;
    if (byte_arg(args[2], 255, &mask) < 0 || byte_arg(args[3], 255, &seq) < 0 ||
        byte_arg(args[4], 255, &sys_id) < 0 || byte_arg(args[5], 255, &comp_id) < 0 ||
        byte_arg(args[7], 255, &tsys) < 0 || byte_arg(args[8], 255, &tcomp) < 0)
        Py_RETURN_NONE;
    unsigned long long boot = PyLong_AsUnsignedLongLong(args[6]);
    if (boot == (unsigned long long)-1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (boot > 0xFFFFFFFFull || mask == 0 || (mask & 32) /* THRUST_BODY_SET */ || !isfinite(t))
        Py_RETURN_NONE;
    for (int k = 0; k < 4; k++)
        if (!isfinite(q[k]))
            Py_RETURN_NONE;
    /* _unit_setpoint_quat: the sum order of numpy's q @ q */
    double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (norm < 1e-6)
        Py_RETURN_NONE;
    /* min(1.0, max(0.0, thrust)) as Python evaluates it */
    double v = t > 0.0 ? t : 0.0;
    v = v < 1.0 ? v : 1.0;
    unsigned char fr[HEADER_LEN + SAT_LEN + 2];
    fr[0] = 0xFD;
    fr[1] = SAT_LEN;
    fr[2] = 0;
    fr[3] = 0;
    fr[4] = (unsigned char)seq;
    fr[5] = (unsigned char)sys_id;
    fr[6] = (unsigned char)comp_id;
    fr[7] = SAT_ID & 0xFF;
    fr[8] = (SAT_ID >> 8) & 0xFF;
    fr[9] = (SAT_ID >> 16) & 0xFF;
    unsigned char *p = fr + HEADER_LEN;
    uint32_t b32 = (uint32_t)boot;
    memcpy(p, &b32, 4); /* little endian host (checked at import) */
    for (int k = 0; k < 4; k++)
        put_f32(p + 4 + 4 * k, q[k] / norm);
    for (int k = 0; k < 3; k++)
        put_f32(p + 20 + 4 * k, 0.0);
    put_f32(p + 32, v);
    p[36] = (unsigned char)tsys;
    p[37] = (unsigned char)tcomp;
    p[38] = (unsigned char)mask;
    uint16_t crc = crc_x25(fr + 1, HEADER_LEN - 1 + SAT_LEN, (unsigned char)sat_crc_extra);
    fr[HEADER_LEN + SAT_LEN] = crc & 0xFF;
    fr[HEADER_LEN + SAT_LEN + 1] = crc >> 8;
    return PyBytes_FromStringAndSize((const char *)fr, sizeof fr);
}

static PyMethodDef methods[] = {
    {"odometry", (PyCFunction)(void (*)(void))odometry, METH_FASTCALL,
     "odometry(data, start) -> codec.Odometry, or None: the Python builder decides"},
    {"scan_datagram", (PyCFunction)(void (*)(void))scan_datagram, METH_FASTCALL,
     "scan_datagram(data, build_odometry) -> [(kind, start, end, status, value)] or None:\n"
     "frames.split_frames with frames.decode_frame's checks per MAVLink 2 frame"},
    {"attitude_target_frame", (PyCFunction)(void (*)(void))attitude_target_frame,
     METH_FASTCALL,
     "attitude_target_frame(q, thrust_norm, type_mask, seq, src_system, src_component,\n"
     "time_boot_ms, target_system, target_component) -> bytes, or None: the Python packs"},
    {"configure", configure, METH_VARARGS,
     "configure(cls, fields, frombuffer, infos, nan, sat_crc_extra): the objects odometry()\n"
     "builds with and SET_ATTITUDE_TARGET's CRC_EXTRA (the hot messages': set_hot)"},
    {"set_hot", set_hot, METH_O,
     "set_hot(pairs): the (message id, crc_extra) of frames.decode_frame's hot messages"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_odometry",
    "Compiled ODOMETRY builder of the UDP fast path (see odometry_native).", -1, methods,
    NULL, NULL, NULL, NULL,
};

static PyObject *slice(Py_ssize_t a, Py_ssize_t b)
{
    PyObject *pa = PyLong_FromSsize_t(a), *pb = PyLong_FromSsize_t(b), *s = NULL;
    if (pa != NULL && pb != NULL)
        s = PySlice_New(pa, pb, NULL);
    Py_XDECREF(pa);
    Py_XDECREF(pb);
    return s;
}

/* the payload is read with memcpy: odometry_native refuses a big-endian host */
static int host_little_endian(void)
{
    const uint16_t one = 1;
    unsigned char b;
    memcpy(&b, &one, 1);
    return b == 1;
}

PyMODINIT_FUNC PyInit__odometry(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
    str_reshape = PyUnicode_InternFromString("reshape");
    six = PyLong_FromLong(6);
    sl_pos = slice(0, 3);
    sl_q = slice(3, 7);
    sl_vel = slice(7, 10);
    sl_rates = slice(10, 13);
    sl_cov_a = slice(13, 49);
    sl_cov_b = slice(49, 85);
    if (str_reshape == NULL || six == NULL || sl_pos == NULL || sl_q == NULL ||
        sl_vel == NULL || sl_rates == NULL || sl_cov_a == NULL || sl_cov_b == NULL ||
        PyModule_AddIntConstant(m, "API", ODOMETRY_API) < 0 ||
        PyModule_AddIntConstant(m, "PAYLOAD_LEN", PAYLOAD_LEN) < 0 ||
        PyModule_AddIntConstant(m, "MSG_ID", MSG_ID) < 0 ||
        PyModule_AddIntConstant(m, "SAT_ID", SAT_ID) < 0 ||
        PyModule_AddIntConstant(m, "STATUS_CHECKED", S_CHECKED) < 0 ||
        PyModule_AddIntConstant(m, "SAT_LEN", SAT_LEN) < 0 ||
        PyModule_AddIntConstant(m, "HOST_LITTLE_ENDIAN", host_little_endian()) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
