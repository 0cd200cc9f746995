/* Compiled controller state estimate of the control loop (``ControlCycle._estimate``).
 *
 * ``estimate(odom, a_filt, template, n, mapping, sources)`` computes, in one call, what
 * ``ControlCycle._estimate_py`` computes for a decoded ``codec.Odometry``:
 *
 *   x (n,)       [pos, vel] and, for n > 6, the first n - 6 thrust-acceleration states of
 *                ``ControlCycle._thrust_acc`` (the magnitude of a_filt along the body -z axis
 *                of q; a_filt itself when q is None or not finite);
 *   cov (n, n)   a copy of ``template`` with pose_cov[:3, :3] and vel_cov[:3, :3] on the
 *                diagonal blocks, or all NaN (``np.nan``) when a covariance is missing;
 *   V (6, 6)     ``measurement_noise``'s V: the variances of ``_block`` (floors, quality map
 *                ``best + (worst - best) * pow(1.0 - q / 100.0, exponent)``, the worst rule)
 *                and its ``_LAST_V`` cache: the SAME read-only V object when the six
 *                variances equal the last ones (compared as the Python's tuple == compares
 *                them), else a new ``np.diag(list)`` made read-only and stored there;
 *   cov_ok       ``pose_cov_info.usable and vel_cov_info.usable`` (the objects themselves,
 *                as ``and`` gives them), False when a covariance is missing;
 *   finite       every element of x is finite;
 *
 * and, when ``sources`` is true, the two blocks' sources ("covariance", "quality", "worst").
 * The same operations in the same order (no FMA contraction: built with -ffp-contract=off):
 * ``mag * 2 * (x*z + w*y)`` is ``(mag * 2.0) * ((x*z) + (w*y))``, the norm's sum is
 * ``(a0*a0 + a1*a1) + a2*a2``; ``**`` is C ``pow`` as in CPython's float_pow for these
 * operands (a base in [0, 1]). tests/service/test_estimate_native.py checks it bit for bit.
 *
 * It returns None, and the caller runs the Python reference, for what it does not do itself:
 * an array that is not an exact ``np.ndarray`` of C-contiguous native float64 with the
 * decoders' shape (pos/vel/a_filt (3,), q (4,), covariances (6, 6), template (n, n)), an n
 * outside 6..9, a quality that is not an exact int, a NoiseMapping number that is not an
 * exact float, a missing attribute, and, for n > 6 with a finite q, a NaN in a_filt (two NaNs
 * could meet in the norm, where which payload propagates depends on the operand order the
 * compiler picks).
 *
 * x and cov are WRITEABLE float64 arrays owning their data, as the Python's ``np.array`` /
 * ``template.copy()`` / ``np.full`` are: cov is ``template.copy()`` written through the
 * buffer protocol, x the copy of a private zero (n,) prototype written the same way. Read-only
 * was not proven safe: a grep of service/cycle.py, control/robust_epc.py and adaptation/
 * finds no in-place write into them today, but they flow into the controller, the learners
 * (``_to_learn``) and the look-ahead, where ``np.asarray`` aliases them, so a future
 * ``x[...] = `` would fail only at run time; writeable arrays keep the reference's contract.
 * V is read-only, as the reference's. (Copies rather than ``np.frombuffer``: after the loop's
 * sleep every numpy entry point is cold, and ``copy`` + the buffer protocol already used for
 * reading are fewer distinct ones.)
 *
 * ``configure(ndarray, x_protos, diag, nan, last_v, info_cls)`` is called once by
 * ``estimate_native``: ``np.ndarray`` (the exact type accepted), the four (n,) zero
 * prototypes of x (n = 6..9), ``np.diag``, ``np.nan`` (the NaN of a missing covariance),
 * ``measurement_noise._LAST_V`` and ``covariance.CovarianceInfo`` when its ``usable``
 * property is ``self.known and self.psd`` (its instances' ``usable`` is then read from the
 * two slots; any other object's through getattr), else None. Plain CPython API, no numpy C
 * API.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define ESTIMATE_API 1

static PyObject *ndarray_type = NULL, *np_diag = NULL, *last_v = NULL;
static PyObject *info_cls = NULL, *x_protos = NULL;
static double nan_value;
static PyObject *s_pos, *s_vel, *s_q, *s_pose_cov, *s_vel_cov, *s_pose_info, *s_vel_info,
    *s_quality, *s_usable, *s_known, *s_psd, *s_copy, *s_setflags, *s_write;
static PyObject *s_pos_best, *s_pos_worst, *s_vel_best, *s_vel_worst, *s_exponent;
static PyObject *src_cov, *src_quality, *src_worst;

/* obj is an exact np.ndarray of C-contiguous native float64 with shape (d0,) (d1 == 0) or
 * (d0, d1): copy it to out and return 1; 0 when not (no exception set); -1 on an error */
static int read_f64(PyObject *obj, Py_ssize_t d0, Py_ssize_t d1, double *out)
{
    if ((PyObject *)Py_TYPE(obj) != ndarray_type)
        return 0;
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return 0;
    }
    int ok = view.itemsize == 8 && view.format != NULL && strcmp(view.format, "d") == 0
             && view.ndim == (d1 ? 2 : 1) && view.shape != NULL && view.shape[0] == d0
             && (d1 == 0 || view.shape[1] == d1) && view.len == 8 * d0 * (d1 ? d1 : 1);
    if (ok)
        memcpy(out, view.buf, (size_t)view.len);
    PyBuffer_Release(&view);
    return ok;
}

/* getattr(obj, name) as a new reference; NULL with no exception set when it has none */
static PyObject *attr(PyObject *obj, PyObject *name)
{
    PyObject *v = PyObject_GetAttr(obj, name);
    if (v == NULL)
        PyErr_Clear();
    return v;
}

/* info.usable (a new reference; NULL with no exception: decline, Python raises) */
static PyObject *usable_of(PyObject *info)
{
    if (info_cls == NULL || (PyObject *)Py_TYPE(info) != info_cls)
        return attr(info, s_usable);
    /* CovarianceInfo.usable: return self.known and self.psd */
    PyObject *known = attr(info, s_known);
    if (known == NULL)
        return NULL;
    int t = PyObject_IsTrue(known);
    if (t < 0) {
        PyErr_Clear();
        Py_DECREF(known);
        return NULL;
    }
    if (!t)
        return known;
    Py_DECREF(known);
    return attr(info, s_psd);
}

/* a float attribute of the NoiseMapping; 0 when not an exact float */
static int mapping_float(PyObject *m, PyObject *name, double *out)
{
    PyObject *v = attr(m, name);
    if (v == NULL)
        return 0;
    int ok = PyFloat_CheckExact(v);
    if (ok)
        *out = PyFloat_AS_DOUBLE(v);
    Py_DECREF(v);
    return ok;
}

/* measurement_noise._block: three variances, the source */
static PyObject *block(const double *cov, int usable, int q_in_range, long quality,
                       double best, double worst, double exponent, double *var)
{
    if (cov != NULL && usable) {
        double d0 = cov[0], d1 = cov[7], d2 = cov[14];
        if (d0 - d0 == 0.0 && d1 - d1 == 0.0 && d2 - d2 == 0.0) { /* all finite */
            double f = best * best;
            var[0] = d0 > f ? d0 : f;
            var[1] = d1 > f ? d1 : f;
            var[2] = d2 > f ? d2 : f;
            return src_cov;
        }
    }
    if (q_in_range) {
        /* sigma_from_quality: best + (worst - best) * (1.0 - q / 100.0) ** exponent */
        double s = best + (worst - best) * pow(1.0 - (double)quality / 100.0, exponent);
        var[0] = var[1] = var[2] = s * s;
        return src_quality;
    }
    var[0] = var[1] = var[2] = worst * worst;
    return src_worst;
}

/* proto.copy() (a new C-contiguous array owning its data) with a writeable buffer of shape
 * (d0,) / (d0, d1) in *view (released by the caller); 1, 0 when proto is not an exact
 * ndarray of float64 of that shape (nothing to release), -1 on an error */
static int fresh_copy(PyObject *proto, Py_ssize_t d0, Py_ssize_t d1, PyObject **out,
                      Py_buffer *view)
{
    if ((PyObject *)Py_TYPE(proto) != ndarray_type)
        return 0;
    PyObject *arr = PyObject_CallMethodNoArgs(proto, s_copy);
    if (arr == NULL)
        return -1;
    if ((PyObject *)Py_TYPE(arr) != ndarray_type) {
        Py_DECREF(arr);
        return 0;
    }
    if (PyObject_GetBuffer(arr, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Clear();
        Py_DECREF(arr);
        return 0;
    }
    if (!(view->itemsize == 8 && view->format != NULL && strcmp(view->format, "d") == 0
          && view->ndim == (d1 ? 2 : 1) && view->shape != NULL && view->shape[0] == d0
          && (d1 == 0 || view->shape[1] == d1) && view->len == 8 * d0 * (d1 ? d1 : 1))) {
        PyBuffer_Release(view);
        Py_DECREF(arr);
        return 0;
    }
    *out = arr;
    return 1;
}

/* the V of measurement_noise for these six variances, with its _LAST_V cache (new ref) */
static PyObject *noise_v(const double *var)
{
    if (!PyList_CheckExact(last_v) || PyList_GET_SIZE(last_v) < 1) {
        PyErr_SetString(PyExc_RuntimeError, "estimate: _LAST_V is not the one-slot list");
        return NULL;
    }
    PyObject *last = PyList_GET_ITEM(last_v, 0);
    PyObject *key = NULL;
    if (last != Py_None) {
        /* last[0] == key, as the Python compares them */
        PyObject *k = NULL;
        int eq = -1;
        if (PyTuple_CheckExact(last) && PyTuple_GET_SIZE(last) >= 1) {
            k = PyTuple_GET_ITEM(last, 0);
            Py_INCREF(k);
        } else {
            PyObject *zero = PyLong_FromLong(0);
            if (zero == NULL)
                return NULL;
            k = PyObject_GetItem(last, zero);
            Py_DECREF(zero);
            if (k == NULL)
                return NULL;
        }
        int fast = PyTuple_CheckExact(k) && PyTuple_GET_SIZE(k) == 6;
        for (int i = 0; fast && i < 6; i++)
            fast = PyFloat_CheckExact(PyTuple_GET_ITEM(k, i));
        if (fast) {
            /* tuple == of two 6-tuples of floats: identity (never: key's floats are new)
             * or float ==, element by element */
            eq = 1;
            for (int i = 0; i < 6; i++)
                eq &= PyFloat_AS_DOUBLE(PyTuple_GET_ITEM(k, i)) == var[i];
        } else {
            key = PyTuple_New(6);
            if (key == NULL) {
                Py_DECREF(k);
                return NULL;
            }
            for (int i = 0; i < 6; i++) {
                PyObject *f = PyFloat_FromDouble(var[i]);
                if (f == NULL) {
                    Py_DECREF(k);
                    Py_DECREF(key);
                    return NULL;
                }
                PyTuple_SET_ITEM(key, i, f);
            }
            PyObject *r = PyObject_RichCompare(k, key, Py_EQ);
            eq = r == NULL ? -1 : PyObject_IsTrue(r);
            Py_XDECREF(r);
        }
        Py_DECREF(k);
        if (eq < 0) {
            Py_XDECREF(key);
            return NULL;
        }
        if (eq) {
            Py_XDECREF(key);
            PyObject *one = PyLong_FromLong(1);
            if (one == NULL)
                return NULL;
            PyObject *v = PyObject_GetItem(last, one); /* last[1] */
            Py_DECREF(one);
            return v;
        }
    }
    /* V = np.diag(pos + vel); V.setflags(write=False); _LAST_V[0] = (key, V) */
    PyObject *lst = PyList_New(6);
    if (lst == NULL) {
        Py_XDECREF(key);
        return NULL;
    }
    for (int i = 0; i < 6; i++) {
        PyObject *f = PyFloat_FromDouble(var[i]);
        if (f == NULL) {
            Py_DECREF(lst);
            Py_XDECREF(key);
            return NULL;
        }
        PyList_SET_ITEM(lst, i, f);
    }
    if (key == NULL) {
        key = PyList_AsTuple(lst);
        if (key == NULL) {
            Py_DECREF(lst);
            return NULL;
        }
    }
    PyObject *V = PyObject_CallOneArg(np_diag, lst);
    Py_DECREF(lst);
    if (V == NULL) {
        Py_DECREF(key);
        return NULL;
    }
    PyObject *setflags = PyObject_GetAttr(V, s_setflags);
    PyObject *res = NULL;
    if (setflags != NULL) {
        PyObject *args[2] = {NULL, Py_False};
        PyObject *kw = PyTuple_Pack(1, s_write);
        if (kw != NULL)
            res = PyObject_Vectorcall(setflags, args + 1, 0 | PY_VECTORCALL_ARGUMENTS_OFFSET,
                                      kw);
        Py_XDECREF(kw);
        Py_DECREF(setflags);
    }
    if (res == NULL) {
        Py_DECREF(key);
        Py_DECREF(V);
        return NULL;
    }
    Py_DECREF(res);
    PyObject *entry = PyTuple_Pack(2, key, V);
    Py_DECREF(key);
    if (entry == NULL || PyList_SetItem(last_v, 0, entry) < 0) { /* steals entry */
        Py_DECREF(V);
        return NULL;
    }
    return V;
}

enum { A_POS, A_VEL, A_Q, A_POSE_COV, A_VEL_COV, A_POSE_INFO, A_VEL_INFO, A_QUALITY, N_ATTRS };

static PyObject *estimate(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError,
                        "estimate(odom, a_filt, template, n, mapping, sources)");
        return NULL;
    }
    if (x_protos == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "estimate: configure() was not called");
        return NULL;
    }
    PyObject *odom = args[0], *mapping = args[4];
    if (!PyLong_CheckExact(args[3]))
        Py_RETURN_NONE;
    long n = PyLong_AsLong(args[3]);
    if (n == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (n < 6 || n > 9)
        Py_RETURN_NONE;
    int want_sources = PyObject_IsTrue(args[5]);
    if (want_sources < 0)
        return NULL;

    PyObject *names[N_ATTRS] = {s_pos, s_vel, s_q, s_pose_cov, s_vel_cov, s_pose_info,
                                s_vel_info, s_quality};
    PyObject *a[N_ATTRS] = {NULL};
    PyObject *pu = NULL, *vu = NULL, *result = NULL, *xa = NULL, *ca = NULL;
    int declined = 1;
    for (int k = 0; k < N_ATTRS; k++) {
        if (k == A_Q && n == 6)
            continue; /* the Python reads q only for the lag states */
        a[k] = attr(odom, names[k]);
        if (a[k] == NULL)
            goto done;
    }

    double x[9], a_f[3], q[4], pose[36], velc[36];
    double best_p = 0.0, worst_p = 0.0, best_v = 0.0, worst_v = 0.0, expo = 0.0;
    int r;
    if ((r = read_f64(a[A_POS], 3, 0, x)) <= 0 || (r = read_f64(a[A_VEL], 3, 0, x + 3)) <= 0)
        goto maybe_error;
    int have_pose = a[A_POSE_COV] != Py_None, have_vel = a[A_VEL_COV] != Py_None;
    if (have_pose && (r = read_f64(a[A_POSE_COV], 6, 6, pose)) <= 0)
        goto maybe_error;
    if (have_vel && (r = read_f64(a[A_VEL_COV], 6, 6, velc)) <= 0)
        goto maybe_error;
    if (!PyLong_CheckExact(a[A_QUALITY]))
        goto done;
    int overflow;
    long quality = PyLong_AsLongAndOverflow(a[A_QUALITY], &overflow);
    if (quality == -1 && PyErr_Occurred())
        goto error;
    int q_in_range = !overflow && 0 <= quality && quality <= 100;
    if (!mapping_float(mapping, s_pos_best, &best_p) ||
        !mapping_float(mapping, s_pos_worst, &worst_p) ||
        !mapping_float(mapping, s_vel_best, &best_v) ||
        !mapping_float(mapping, s_vel_worst, &worst_v) ||
        !mapping_float(mapping, s_exponent, &expo))
        goto done;
    if ((pu = usable_of(a[A_POSE_INFO])) == NULL || (vu = usable_of(a[A_VEL_INFO])) == NULL)
        goto done;
    int pu_true = PyObject_IsTrue(pu), vu_true = PyObject_IsTrue(vu);
    if (pu_true < 0 || vu_true < 0)
        goto error;

    /* the lag states: ControlCycle._thrust_acc()[: n - 6] */
    if (n > 6) {
        if ((r = read_f64(args[1], 3, 0, a_f)) <= 0)
            goto maybe_error;
        double acc[3] = {a_f[0], a_f[1], a_f[2]};
        if (a[A_Q] != Py_None) {
            if ((r = read_f64(a[A_Q], 4, 0, q)) <= 0)
                goto maybe_error;
            double w = q[0], qx = q[1], qy = q[2], qz = q[3];
            if (isfinite(w) && isfinite(qx) && isfinite(qy) && isfinite(qz)) {
                if (isnan(a_f[0]) || isnan(a_f[1]) || isnan(a_f[2]))
                    goto done; /* NaN may meet NaN: the Python decides the payload */
                double a0 = a_f[0], a1 = a_f[1], a2 = a_f[2];
                double mag = -sqrt(a0 * a0 + a1 * a1 + a2 * a2);
                double m2 = mag * 2.0;
                acc[0] = m2 * (qx * qz + w * qy);
                acc[1] = m2 * (qy * qz - w * qx);
                acc[2] = mag * (1.0 - 2.0 * (qx * qx + qy * qy));
            }
        }
        for (long k = 6; k < n; k++)
            x[k] = acc[k - 6];
    }
    int finite = 1;
    for (long k = 0; k < n; k++)
        finite &= isfinite(x[k]) != 0;

    int have_both = have_pose && have_vel;
    PyObject *ok = have_both ? (pu_true ? vu : pu) : Py_False;
    double var[6];
    PyObject *pos_src = block(have_pose ? pose : NULL, pu_true, q_in_range, quality, best_p,
                              worst_p, expo, var);
    PyObject *vel_src = block(have_vel ? velc : NULL, vu_true, q_in_range, quality, best_v,
                              worst_v, expo, var + 3);

    /* cov = template.copy() with the two blocks, or all NaN (np.full's values) */
    Py_buffer view;
    if ((r = fresh_copy(args[2], n, n, &ca, &view)) <= 0)
        goto maybe_error;
    double *c = (double *)view.buf;
    if (have_both) {
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                c[n * i + j] = pose[6 * i + j];
                c[n * (3 + i) + 3 + j] = velc[6 * i + j];
            }
    } else {
        for (long k = 0; k < n * n; k++)
            c[k] = nan_value;
    }
    PyBuffer_Release(&view);
    /* x: a fresh (n,) float64 array (the prototype's copy) */
    if ((r = fresh_copy(PyTuple_GET_ITEM(x_protos, n - 6), n, 0, &xa, &view)) <= 0)
        goto maybe_error;
    memcpy(view.buf, x, (size_t)n * 8);
    PyBuffer_Release(&view);

    /* V (its cache: nothing may decline after this) */
    declined = 0;
    PyObject *V = noise_v(var);
    if (V == NULL)
        goto error;
    PyObject *fin = finite ? Py_True : Py_False;
    result = want_sources ? PyTuple_Pack(7, xa, ca, V, ok, fin, pos_src, vel_src)
                          : PyTuple_Pack(5, xa, ca, V, ok, fin);
    Py_DECREF(V);
    goto done;

maybe_error:
    if (r == 0)
        goto done; /* declined */
error:
    declined = 0;  /* result stays NULL: the exception propagates */
done:
    Py_XDECREF(xa);
    Py_XDECREF(ca);
    for (int k = 0; k < N_ATTRS; k++)
        Py_XDECREF(a[k]);
    Py_XDECREF(pu);
    Py_XDECREF(vu);
    if (declined)
        Py_RETURN_NONE;
    return result;
}

static PyObject *configure(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *nd, *protos, *dg, *lv, *ic;
    double nan_in;
    if (!PyArg_ParseTuple(args, "O!O!OdO!O", &PyType_Type, &nd, &PyTuple_Type, &protos, &dg,
                          &nan_in, &PyList_Type, &lv, &ic))
        return NULL;
    if (ic != Py_None && !PyType_Check(ic)) {
        PyErr_SetString(PyExc_TypeError, "configure: info_cls must be a type or None");
        return NULL;
    }
    if (PyTuple_GET_SIZE(protos) != 4) {
        PyErr_SetString(PyExc_ValueError, "configure: 4 prototypes (n = 6..9) expected");
        return NULL;
    }
    Py_INCREF(nd);
    Py_XSETREF(ndarray_type, nd);
    Py_INCREF(protos);
    Py_XSETREF(x_protos, protos);
    Py_INCREF(dg);
    Py_XSETREF(np_diag, dg);
    Py_INCREF(lv);
    Py_XSETREF(last_v, lv);
    if (ic == Py_None) {
        Py_CLEAR(info_cls);
    } else {
        Py_INCREF(ic);
        Py_XSETREF(info_cls, ic);
    }
    nan_value = nan_in;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"estimate", (PyCFunction)(void (*)(void))estimate, METH_FASTCALL,
     "estimate(odom, a_filt, template, n, mapping, sources) -> (x, cov, V, cov_ok, finite)\n"
     "(+ pos_source, vel_source when sources), or None: the Python reference decides"},
    {"configure", configure, METH_VARARGS,
     "configure(ndarray, x_protos, diag, nan, last_v, info_cls): the objects estimate()\n"
     "builds and caches with"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_estimate",
    "Compiled state estimate of the control loop (see estimate_native).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__estimate(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL)
        return NULL;
#define INTERN(var, text) (((var) = PyUnicode_InternFromString(text)) == NULL)
    if (INTERN(s_pos, "pos_ned_m") || INTERN(s_vel, "vel_ned_m_s") || INTERN(s_q, "q_wxyz") ||
        INTERN(s_pose_cov, "pose_cov") || INTERN(s_vel_cov, "vel_cov") ||
        INTERN(s_pose_info, "pose_cov_info") || INTERN(s_vel_info, "vel_cov_info") ||
        INTERN(s_quality, "quality_pct") || INTERN(s_usable, "usable") ||
        INTERN(s_known, "known") || INTERN(s_psd, "psd") || INTERN(s_copy, "copy") ||
        INTERN(s_setflags, "setflags") || INTERN(s_write, "write") ||
        INTERN(s_pos_best, "sigma_pos_best_m") || INTERN(s_pos_worst, "sigma_pos_worst_m") ||
        INTERN(s_vel_best, "sigma_vel_best_m_s") || INTERN(s_vel_worst, "sigma_vel_worst_m_s") ||
        INTERN(s_exponent, "exponent") || INTERN(src_cov, "covariance") ||
        INTERN(src_quality, "quality") || INTERN(src_worst, "worst") ||
        PyModule_AddIntConstant(m, "API", ESTIMATE_API) < 0) {
        Py_DECREF(m);
        return NULL;
    }
#undef INTERN
    return m;
}
