/* Compiled per-step kernels of the online learners (issue 3): one C call per update and one
 * per prediction, on state arrays owned by the Python objects (numpy arrays, buffer protocol).
 *
 * The pure-numpy implementations in issgpr.py / lwpr.py are the reference; the tests assert
 * that these kernels give the same fields, weights and predictions (to ~1e-10 relative).
 * Nothing here allocates after construction: the state lives in preallocated numpy arrays,
 * the scratch space is allocated once per kernel.
 *
 * IssgprKernel  ISSGPR with the Sherman-Morrison update of P = G^-1 (gram_update "inverse")
 *               in packed upper-triangle storage (column j holds P[0..j, j]). The rank-1
 *               downdate P <- P - c v v^T of a sample is applied lazily, during the next
 *               update's pass over P that also computes P phi: one read-modify-write sweep of
 *               s (s + 1) / 2 doubles per sample (s = 2 D) instead of two.
 * LwprKernel    LWPR with shared fixed-metric fields: activation of every field, field
 *               creation, the bounded incremental-PLS updates and the bounded prediction.
 */
#define PY_SSIZE_T_CLEAN
#define _GNU_SOURCE /* sincos */
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { ST_ACCEPTED = 0, ST_NONFINITE = 1, ST_NUMERICS = 2 };

#define LWPR_TINY 1e-300

/* ---- buffers ---------------------------------------------------------------------------- */

typedef struct {
    Py_buffer view;
    int held;
} Buf;

/* Format code of a buffer without byte-order prefix ('d', 'l', 'q', ...), 0 if none. */
static char fmt_code(const Py_buffer *v)
{
    const char *f = v->format;
    if (f == NULL)
        return 'B';
    while (*f == '@' || *f == '=' || *f == '<')
        f++;
    return (f[0] != '\0' && f[1] == '\0') ? f[0] : 0;
}

/* Acquire a C-contiguous buffer of n float64 ('d') or int64 ('i') items. */
static int buf_get(PyObject *obj, Buf *b, Py_ssize_t n, char kind, const char *name)
{
    if (PyObject_GetBuffer(obj, &b->view, PyBUF_WRITABLE | PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    b->held = 1;
    char c = fmt_code(&b->view);
    int ok = b->view.itemsize == 8 && b->view.len == n * 8
             && (kind == 'd' ? c == 'd' : (c == 'l' || c == 'q'));
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous %s, got %zd bytes (format %s)",
                     name, n, kind == 'd' ? "float64" : "int64", b->view.len,
                     b->view.format ? b->view.format : "?");
        return -1;
    }
    return 0;
}

static void buf_release(Buf *b)
{
    if (b->held) {
        PyBuffer_Release(&b->view);
        b->held = 0;
    }
}

/* A read-only float64 vector argument of length n: the buffer itself when it is contiguous
 * float64, else ``conv(obj)`` (np.ascontiguousarray(obj, dtype=float)) held in *tmp. */
static int vec_get(PyObject *obj, Py_buffer *v, PyObject **tmp, Py_ssize_t n, PyObject *conv,
                   const char *name)
{
    *tmp = NULL;
    if (PyObject_GetBuffer(obj, v, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) == 0) {
        if (v->itemsize == 8 && fmt_code(v) == 'd') {
            if (v->len == n * 8)
                return 0;
            PyBuffer_Release(v);
            PyErr_Format(PyExc_ValueError, "%s must have %zd values, got %zd", name, n,
                         v->len / 8);
            return -1;
        }
        PyBuffer_Release(v);
    }
    PyErr_Clear();
    *tmp = PyObject_CallOneArg(conv, obj);
    if (*tmp == NULL)
        return -1;
    if (PyObject_GetBuffer(*tmp, v, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) {
        Py_CLEAR(*tmp);
        return -1;
    }
    if (v->len != n * 8 || fmt_code(v) != 'd') {
        PyErr_Format(PyExc_ValueError, "%s must have %zd values, got %zd", name, n, v->len / 8);
        PyBuffer_Release(v);
        Py_CLEAR(*tmp);
        return -1;
    }
    return 0;
}

static void vec_release(Py_buffer *v, PyObject *tmp)
{
    PyBuffer_Release(v);
    Py_XDECREF(tmp);
}

static double *scratch(Py_ssize_t n)
{
    size_t bytes = (size_t)(n > 0 ? n : 1) * sizeof(double);
    bytes = (bytes + 63) / 64 * 64;
    double *p = aligned_alloc(64, bytes);
    if (p != NULL)
        memset(p, 0, bytes);
    return p;
}

/* A new float64 array of n items (``empty(n)``) and its data pointer. */
static PyObject *new_vec(PyObject *empty, PyObject *n_obj, double **data)
{
    PyObject *out = PyObject_CallOneArg(empty, n_obj);
    if (out == NULL)
        return NULL;
    Py_buffer v;
    if (PyObject_GetBuffer(out, &v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) {
        Py_DECREF(out);
        return NULL;
    }
    *data = (double *)v.buf;
    PyBuffer_Release(&v); /* the array keeps its memory; we hold a reference to it */
    return out;
}

static PyObject *status_obj(PyObject *statuses, int code)
{
    PyObject *s = PyTuple_GET_ITEM(statuses, code);
    Py_INCREF(s);
    return s;
}

static int check_statuses(PyObject *statuses)
{
    if (!PyTuple_Check(statuses) || PyTuple_GET_SIZE(statuses) != 3) {
        PyErr_SetString(PyExc_TypeError, "statuses must be a 3-tuple (accepted, nonfinite, numerics)");
        return -1;
    }
    return 0;
}

/* ---- ISSGPR ----------------------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_freq, d, p, s;
    double scale;
    Buf freq;     /* (D, d) frequencies w_j */
    Buf weights;  /* (s, p) */
    Buf packed;   /* (s (s + 1) / 2,) stored upper triangle of P, column after column */
    Buf pend_v;   /* (s,) pending rank-1 term v of P = P_stored - c v v^T */
    Buf pend_c;   /* (1,) its coefficient c (0: none pending) */
    Buf counts;   /* int64 (1,): samples accepted */
    double *phi, *y;
    PyObject *statuses, *empty, *conv, *p_obj;
} IssgprKernel;

static void issgpr_release(IssgprKernel *k)
{
    buf_release(&k->freq);
    buf_release(&k->weights);
    buf_release(&k->packed);
    buf_release(&k->pend_v);
    buf_release(&k->pend_c);
    buf_release(&k->counts);
    free(k->phi);
    free(k->y);
    k->phi = k->y = NULL;
    Py_CLEAR(k->statuses);
    Py_CLEAR(k->empty);
    Py_CLEAR(k->conv);
    Py_CLEAR(k->p_obj);
}

static void issgpr_dealloc(IssgprKernel *k)
{
    issgpr_release(k);
    Py_TYPE(k)->tp_free((PyObject *)k);
}

static int issgpr_init(IssgprKernel *k, PyObject *args, PyObject *kwds)
{
    PyObject *freq, *weights, *packed, *pend_v, *pend_c, *counts, *statuses, *empty, *conv;
    Py_ssize_t n_freq, d, p;
    double scale;
    static char *kw[] = {"frequencies", "weights", "packed", "pending_v", "pending_c", "counts",
                         "n_frequencies", "n_inputs", "n_outputs", "scale", "statuses",
                         "empty", "asarray", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOnnndOOO", kw, &freq, &weights, &packed,
                                     &pend_v, &pend_c, &counts, &n_freq, &d, &p, &scale,
                                     &statuses, &empty, &conv))
        return -1;
    issgpr_release(k);
    if (n_freq < 1 || d < 1 || p < 1) {
        PyErr_SetString(PyExc_ValueError, "n_frequencies, n_inputs, n_outputs must be >= 1");
        return -1;
    }
    if (check_statuses(statuses) < 0)
        return -1;
    Py_ssize_t s = 2 * n_freq;
    k->n_freq = n_freq;
    k->d = d;
    k->p = p;
    k->s = s;
    k->scale = scale;
    if (buf_get(freq, &k->freq, n_freq * d, 'd', "frequencies") < 0
        || buf_get(weights, &k->weights, s * p, 'd', "weights") < 0
        || buf_get(packed, &k->packed, s * (s + 1) / 2, 'd', "packed") < 0
        || buf_get(pend_v, &k->pend_v, s, 'd', "pending_v") < 0
        || buf_get(pend_c, &k->pend_c, 1, 'd', "pending_c") < 0
        || buf_get(counts, &k->counts, 1, 'i', "counts") < 0)
        return -1;
    k->phi = scratch(s);
    k->y = scratch(s);
    k->p_obj = PyLong_FromSsize_t(p);
    if (k->phi == NULL || k->y == NULL || k->p_obj == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    Py_INCREF(statuses);
    Py_INCREF(empty);
    Py_INCREF(conv);
    k->statuses = statuses;
    k->empty = empty;
    k->conv = conv;
    return 0;
}

/* phi(z) = scale [cos(W z), sin(W z)] (2D,). */
static void issgpr_features(const IssgprKernel *k, const double *z, double *phi)
{
    const double *f = (const double *)k->freq.view.buf;
    const Py_ssize_t n_freq = k->n_freq, d = k->d;
    for (Py_ssize_t j = 0; j < n_freq; j++) {
        const double *fj = f + j * d;
        double a = 0.0;
        for (Py_ssize_t q = 0; q < d; q++)
            a += fj[q] * z[q];
        double sn, cs;
        sincos(a, &sn, &cs);
        phi[j] = k->scale * cs;
        phi[n_freq + j] = k->scale * sn;
    }
}

/* y = P phi with P = P_stored - c v v^T; the pending term is folded into P_stored on the way:
 * one sequential read-modify-write sweep of the packed triangle (memory bound at D = 200:
 * 640 kB). Four columns at a time share the loads of v, phi and y; GCC/Clang vector
 * extensions (SSE2 / NEON, AVX2 through target_clones where available) do four rows at once. */
typedef double v4d __attribute__((vector_size(32)));

/* unaligned 4-double load / store (macros: no vector-typed function arguments) */
#define LD4(dst, p) memcpy(&(dst), (p), sizeof(v4d))
#define ST4(p, x) memcpy((p), &(x), sizeof(v4d))

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define SWEEP_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define SWEEP_CLONES
#endif

SWEEP_CLONES
static void issgpr_sweep(Py_ssize_t s, double *restrict ap, const double *restrict v, double c,
                         const double *restrict phi, double *restrict y)
{
    memset(y, 0, (size_t)s * sizeof(double));
    Py_ssize_t j0 = 0;
    for (; j0 + 4 <= s; j0 += 4) {
        double *cl[4];
        double cv[4], ph[4];
        v4d acc[4];
        for (int t = 0; t < 4; t++) {
            cl[t] = ap + (j0 + t) * (j0 + t + 1) / 2;
            cv[t] = c * v[j0 + t];
            ph[t] = phi[j0 + t];
            acc[t] = (v4d){0.0, 0.0, 0.0, 0.0};
        }
        Py_ssize_t i = 0;
        for (; i + 4 <= j0; i += 4) { /* rows 0 .. j0-1: common to the four columns */
            v4d vv, pp, yy;
            LD4(vv, v + i);
            LD4(pp, phi + i);
            LD4(yy, y + i);
            for (int t = 0; t < 4; t++) {
                v4d x;
                __builtin_prefetch(cl[t] + i + 64, 1);
                LD4(x, cl[t] + i);
                x -= cv[t] * vv;
                ST4(cl[t] + i, x);
                acc[t] += x * pp;
                yy += x * ph[t];
            }
            ST4(y + i, yy);
        }
        double tail[4];
        for (int t = 0; t < 4; t++)
            tail[t] = (acc[t][0] + acc[t][1]) + (acc[t][2] + acc[t][3]);
        for (; i < j0; i++) { /* leftover common rows */
            for (int t = 0; t < 4; t++) {
                const double x = cl[t][i] - cv[t] * v[i];
                cl[t][i] = x;
                tail[t] += x * phi[i];
                y[i] += x * ph[t];
            }
        }
        for (int t = 0; t < 4; t++) { /* the small triangle rows j0 .. j0+t of column j0+t */
            const Py_ssize_t j = j0 + t;
            for (Py_ssize_t r = j0; r < j; r++) {
                const double x = cl[t][r] - cv[t] * v[r];
                cl[t][r] = x;
                tail[t] += x * phi[r];
                y[r] += x * ph[t];
            }
            const double x = cl[t][j] - cv[t] * v[j];
            cl[t][j] = x;
            y[j] += tail[t] + x * ph[t];
        }
    }
    for (Py_ssize_t j = j0; j < s; j++) { /* the last s mod 4 columns */
        double *col = ap + j * (j + 1) / 2, acc = 0.0;
        const double cvj = c * v[j], phj = phi[j];
        for (Py_ssize_t i = 0; i < j; i++) {
            const double x = col[i] - cvj * v[i];
            col[i] = x;
            acc += x * phi[i];
            y[i] += x * phj;
        }
        const double x = col[j] - cvj * v[j];
        col[j] = x;
        y[j] += acc + x * phj;
    }
}

static int all_finite(const double *x, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

static PyObject *issgpr_update(IssgprKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "update(zeta, rho)");
        return NULL;
    }
    Py_buffer zv, rv;
    PyObject *zt, *rt;
    if (vec_get(args[0], &zv, &zt, k->d, k->conv, "zeta") < 0)
        return NULL;
    if (vec_get(args[1], &rv, &rt, k->p, k->conv, "rho") < 0) {
        vec_release(&zv, zt);
        return NULL;
    }
    const double *z = zv.buf, *rho = rv.buf;
    int code = ST_ACCEPTED;
    if (!all_finite(z, k->d) || !all_finite(rho, k->p)) {
        code = ST_NONFINITE;
        goto done;
    }
    const Py_ssize_t s = k->s, p = k->p;
    double *phi = k->phi, *y = k->y;
    double *w = k->weights.view.buf, *v = k->pend_v.view.buf, *c = k->pend_c.view.buf;
    issgpr_features(k, z, phi);
    issgpr_sweep(s, k->packed.view.buf, v, *c, phi, y); /* y = P phi */
    *c = 0.0; /* the pending term is now in the stored triangle: P itself is unchanged */
    double quad = 0.0;
    for (Py_ssize_t i = 0; i < s; i++)
        quad += phi[i] * y[i];
    const double den = 1.0 + quad; /* >= 1 in exact arithmetic */
    if (!(isfinite(den) && den >= 0.5)) {
        code = ST_NUMERICS;
        goto done;
    }
    /* Sherman-Morrison: P_new = P - (P phi)(P phi)^T / den, kept pending; gain k = P phi / den */
    double err[16], *e = p <= 16 ? err : NULL;
    double *e_heap = NULL;
    if (e == NULL) {
        e = e_heap = malloc((size_t)p * sizeof(double));
        if (e == NULL) {
            vec_release(&zv, zt);
            vec_release(&rv, rt);
            return PyErr_NoMemory();
        }
    }
    for (Py_ssize_t o = 0; o < p; o++)
        e[o] = rho[o];
    for (Py_ssize_t i = 0; i < s; i++)
        for (Py_ssize_t o = 0; o < p; o++)
            e[o] -= phi[i] * w[i * p + o]; /* a-priori error rho - phi^T w */
    for (Py_ssize_t i = 0; i < s; i++) {
        const double g = y[i] / den;
        for (Py_ssize_t o = 0; o < p; o++)
            w[i * p + o] += g * e[o]; /* w_new = w + k e^T: exact recursive ridge */
    }
    free(e_heap);
    memcpy(v, y, (size_t)s * sizeof(double));
    *c = 1.0 / den;
    ((int64_t *)k->counts.view.buf)[0] += 1;
done:
    vec_release(&zv, zt);
    vec_release(&rv, rt);
    return status_obj(k->statuses, code);
}

static PyObject *issgpr_predict(IssgprKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "predict(zeta)");
        return NULL;
    }
    Py_buffer zv;
    PyObject *zt;
    if (vec_get(args[0], &zv, &zt, k->d, k->conv, "zeta") < 0)
        return NULL;
    double *out;
    PyObject *res = new_vec(k->empty, k->p_obj, &out);
    if (res != NULL) {
        const Py_ssize_t s = k->s, p = k->p;
        const double *w = k->weights.view.buf;
        issgpr_features(k, zv.buf, k->phi);
        for (Py_ssize_t o = 0; o < p; o++)
            out[o] = 0.0;
        for (Py_ssize_t i = 0; i < s; i++)
            for (Py_ssize_t o = 0; o < p; o++)
                out[o] += k->phi[i] * w[i * p + o];
    }
    vec_release(&zv, zt);
    return res;
}

static PyMethodDef issgpr_methods[] = {
    {"update", (PyCFunction)(void (*)(void))issgpr_update, METH_FASTCALL,
     "update(zeta (d,), rho (p,)) -> SampleStatus; the state arrays are updated in place."},
    {"predict", (PyCFunction)(void (*)(void))issgpr_predict, METH_FASTCALL,
     "predict(zeta (d,)) -> new float64 array (p,): phi(zeta)^T w."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject IssgprKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "repc_companion.adaptation._kernels.IssgprKernel",
    .tp_basicsize = sizeof(IssgprKernel),
    .tp_dealloc = (destructor)issgpr_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "ISSGPR update/predict on caller-owned state arrays (gram_update inverse, packed).",
    .tp_methods = issgpr_methods,
    .tp_init = (initproc)issgpr_init,
    .tp_new = PyType_GenericNew,
};

/* ---- LWPR ------------------------------------------------------------------------------- */

typedef struct {
    PyObject_HEAD
    Py_ssize_t d, p, r, cap, width, max_upd, max_pred;
    Py_ssize_t off_u, off_ss, off_sr, off_sz, off_x0, off_b0; /* offsets in a field's row */
    double lam, ridge, w_gen, w_prune;
    int replace; /* when_full: 1 replace_least_recent, 0 refuse */
    Buf inv_scale; /* (d,) */
    Buf c;         /* (cap, d) centres, scaled units */
    Buf c_sq;      /* (cap,) |c_j|^2 (kept for the numpy path's batched distance) */
    Buf stats;     /* (cap, width) */
    Buf offset;    /* (cap, p) */
    Buf slope;     /* (cap, p, d) */
    Buf last_used; /* int64 (cap,) */
    Buf counts;    /* int64 (4,): n_fields, n_samples, n_refused, n_replaced */
    double *d2, *selw, *s, *rows, *offs, *slps, *zi, *vr, *uh, *pq;
    Py_ssize_t *idx;
    PyObject *statuses, *empty, *conv, *p_obj;
} LwprKernel;

enum { C_FIELDS = 0, C_SAMPLES = 1, C_REFUSED = 2, C_REPLACED = 3 };

static void lwpr_release(LwprKernel *k)
{
    buf_release(&k->inv_scale);
    buf_release(&k->c);
    buf_release(&k->c_sq);
    buf_release(&k->stats);
    buf_release(&k->offset);
    buf_release(&k->slope);
    buf_release(&k->last_used);
    buf_release(&k->counts);
    double **bufs[] = {&k->d2, &k->selw, &k->s, &k->rows, &k->offs, &k->slps, &k->zi, &k->vr, &k->uh, &k->pq};
    for (size_t i = 0; i < sizeof(bufs) / sizeof(bufs[0]); i++) {
        free(*bufs[i]);
        *bufs[i] = NULL;
    }
    free(k->idx);
    k->idx = NULL;
    Py_CLEAR(k->statuses);
    Py_CLEAR(k->empty);
    Py_CLEAR(k->conv);
    Py_CLEAR(k->p_obj);
}

static void lwpr_dealloc(LwprKernel *k)
{
    lwpr_release(k);
    Py_TYPE(k)->tp_free((PyObject *)k);
}

static int lwpr_init(LwprKernel *k, PyObject *args, PyObject *kwds)
{
    PyObject *inv_scale, *c, *c_sq, *stats, *offset, *slope, *last_used, *counts, *statuses,
        *empty, *conv;
    Py_ssize_t d, p, r, cap, max_upd, max_pred;
    double lam, ridge, w_gen, w_prune;
    int replace;
    static char *kw[] = {"inv_scale", "centres", "centres_sq", "stats", "offset", "slope",
                         "last_used", "counts", "n_inputs", "n_outputs", "n_projections",
                         "max_fields", "max_updates_per_step", "max_predict_fields",
                         "forgetting", "pls_ridge", "w_gen", "w_prune_min", "replace",
                         "statuses", "empty", "asarray", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOOnnnnnnddddpOOO", kw, &inv_scale, &c,
                                     &c_sq, &stats, &offset, &slope, &last_used, &counts, &d,
                                     &p, &r, &cap, &max_upd, &max_pred, &lam, &ridge, &w_gen,
                                     &w_prune, &replace, &statuses, &empty, &conv))
        return -1;
    lwpr_release(k);
    if (d < 1 || p < 1 || r < 1 || cap < 1 || max_upd < 1 || max_pred < 1) {
        PyErr_SetString(PyExc_ValueError, "LwprKernel sizes must be >= 1");
        return -1;
    }
    if (check_statuses(statuses) < 0)
        return -1;
    k->d = d;
    k->p = p;
    k->r = r;
    k->cap = cap;
    k->max_upd = max_upd < cap ? max_upd : cap;
    k->max_pred = max_pred < cap ? max_pred : cap;
    k->lam = lam;
    k->ridge = ridge;
    k->w_gen = w_gen;
    k->w_prune = w_prune;
    k->replace = replace;
    /* the row layout of lwpr._Layout: W, u (p r d), SS (p r), SR (p r), SZ (p r d), x0, beta0 */
    k->off_u = 1;
    k->off_ss = k->off_u + p * r * d;
    k->off_sr = k->off_ss + p * r;
    k->off_sz = k->off_sr + p * r;
    k->off_x0 = k->off_sz + p * r * d;
    k->off_b0 = k->off_x0 + d;
    k->width = k->off_b0 + p;
    if (buf_get(inv_scale, &k->inv_scale, d, 'd', "inv_scale") < 0
        || buf_get(c, &k->c, cap * d, 'd', "centres") < 0
        || buf_get(c_sq, &k->c_sq, cap, 'd', "centres_sq") < 0
        || buf_get(stats, &k->stats, cap * k->width, 'd', "stats") < 0
        || buf_get(offset, &k->offset, cap * p, 'd', "offset") < 0
        || buf_get(slope, &k->slope, cap * p * d, 'd', "slope") < 0
        || buf_get(last_used, &k->last_used, cap, 'i', "last_used") < 0
        || buf_get(counts, &k->counts, 4, 'i', "counts") < 0)
        return -1;
    const Py_ssize_t ku = k->max_upd > k->max_pred ? k->max_upd : k->max_pred;
    k->d2 = scratch(cap);
    k->selw = scratch(ku);
    k->s = scratch(d);
    k->rows = scratch(k->max_upd * k->width);
    k->offs = scratch(k->max_upd * p);
    k->slps = scratch(k->max_upd * p * d);
    k->zi = scratch(d);
    k->vr = scratch(d);
    k->uh = scratch(r * d);
    k->pq = scratch(r * d);
    k->idx = malloc((size_t)ku * sizeof(Py_ssize_t));
    k->p_obj = PyLong_FromSsize_t(p);
    if (!k->d2 || !k->selw || !k->s || !k->rows || !k->offs || !k->slps || !k->zi || !k->vr || !k->uh
        || !k->pq || !k->idx || !k->p_obj) {
        PyErr_NoMemory();
        return -1;
    }
    Py_INCREF(statuses);
    Py_INCREF(empty);
    Py_INCREF(conv);
    k->statuses = statuses;
    k->empty = empty;
    k->conv = conv;
    return 0;
}

/* |s - c_j|^2 for the n fields into k->d2; returns the smallest (inf if n = 0). The
 * activation w_j = exp(-|s - c_j|^2 / 2) is monotone in it, so only the selected fields need
 * the exponential. */
static double lwpr_distances(LwprKernel *k, const double *s, Py_ssize_t n)
{
    const double *c = k->c.view.buf;
    const Py_ssize_t d = k->d;
    double best = INFINITY;
    for (Py_ssize_t j = 0; j < n; j++) {
        const double *cj = c + j * d;
        double dist2 = 0.0;
        for (Py_ssize_t q = 0; q < d; q++) {
            const double t = s[q] - cj[q];
            dist2 += t * t;
        }
        k->d2[j] = dist2;
        if (dist2 < best)
            best = dist2;
    }
    return best;
}

/* The at most kmax most activated of n fields (smallest distances), then those with
 * w > w_prune_min, as LWPR._select: indices into k->idx, activations into k->selw. */
static Py_ssize_t lwpr_select(LwprKernel *k, Py_ssize_t n, Py_ssize_t kmax)
{
    Py_ssize_t cnt = 0;
    Py_ssize_t *idx = k->idx;
    const double *d2 = k->d2;
    for (Py_ssize_t j = 0; j < n; j++) {
        const double dj = d2[j];
        if (cnt == kmax && !(dj < d2[idx[cnt - 1]]))
            continue;
        Py_ssize_t pos = cnt < kmax ? cnt++ : kmax - 1; /* sorted ascending insertion */
        while (pos > 0 && d2[idx[pos - 1]] > dj) {
            idx[pos] = idx[pos - 1];
            pos--;
        }
        idx[pos] = j;
    }
    Py_ssize_t m = 0;
    for (Py_ssize_t t = 0; t < cnt; t++) {
        const double w = exp(-0.5 * d2[idx[t]]);
        if (w > k->w_prune) {
            idx[m] = idx[t];
            k->selw[m++] = w;
        }
    }
    return m;
}

/* Field j placed at s (scaled): centre, |c|^2, zeroed statistics and local model. */
static void lwpr_place(LwprKernel *k, Py_ssize_t j, const double *s)
{
    const Py_ssize_t d = k->d, p = k->p;
    double *c = (double *)k->c.view.buf + j * d, sq = 0.0;
    for (Py_ssize_t q = 0; q < d; q++) {
        c[q] = s[q];
        sq += s[q] * s[q];
    }
    ((double *)k->c_sq.view.buf)[j] = sq;
    memset((double *)k->stats.view.buf + j * k->width, 0, (size_t)k->width * sizeof(double));
    memset((double *)k->offset.view.buf + j * p, 0, (size_t)p * sizeof(double));
    memset((double *)k->slope.view.buf + j * p * d, 0, (size_t)(p * d) * sizeof(double));
}

static double dot(const double *a, const double *b, Py_ssize_t n)
{
    double t = 0.0;
    for (Py_ssize_t i = 0; i < n; i++)
        t += a[i] * b[i];
    return t;
}

/* Incremental PLS step of one field (row: its statistics, in place) at scaled input s,
 * outputs y, activation w, centre cen; writes the refreshed local model (offset (p,),
 * slope (p, d)). The same recursion as LWPR._pls_update (see there for the equations). */
static void lwpr_pls(LwprKernel *k, double *row, const double *s, const double *y, double w,
                     const double *cen, double *offset, double *slope)
{
    const Py_ssize_t d = k->d, p = k->p, R = k->r;
    const double lam = k->lam, ridge = k->ridge;
    double *x0 = row + k->off_x0, *b0 = row + k->off_b0;
    const double a_new = w / (lam * row[0] + w);
    for (Py_ssize_t q = 0; q < d; q++)
        x0[q] += a_new * (s[q] - x0[q]); /* x0 <- (lam W x0 + w s) / (lam W + w) */
    for (Py_ssize_t o = 0; o < p; o++)
        b0[o] += a_new * (y[o] - b0[o]);
    if (lam != 1.0)
        for (Py_ssize_t i = 0; i < k->off_x0; i++)
            row[i] *= lam; /* W, u, SS, SR, SZ <- lam * (...) */
    row[0] += w;
    double *zi = k->zi, *vr = k->vr, *uh = k->uh, *pq = k->pq;
    for (Py_ssize_t o = 0; o < p; o++) {
        for (Py_ssize_t q = 0; q < d; q++)
            zi[q] = s[q] - x0[q];
        double res = y[o] - b0[o];
        double *sl = slope + o * d;
        memset(sl, 0, (size_t)d * sizeof(double));
        for (Py_ssize_t r = 0; r < R; r++) {
            const Py_ssize_t pr = o * R + r;
            double *u = row + k->off_u + pr * d, *sz = row + k->off_sz + pr * d;
            double *ss = row + k->off_ss + pr, *sr = row + k->off_sr + pr;
            const double wres = w * res;
            for (Py_ssize_t q = 0; q < d; q++)
                u[q] += wres * zi[q];
            double nrm2 = dot(u, u, d);
            const double inv_nrm = 1.0 / sqrt(nrm2 > LWPR_TINY ? nrm2 : LWPR_TINY);
            double *uhr = uh + r * d;
            for (Py_ssize_t q = 0; q < d; q++)
                uhr[q] = u[q] * inv_nrm;
            const double proj = dot(zi, uhr, d); /* s_r */
            const double qw = w * proj;
            *ss += qw * proj;
            *sr += qw * res;
            for (Py_ssize_t q = 0; q < d; q++)
                sz[q] += qw * zi[q];
            const double inv_ss = 1.0 / (*ss + ridge);
            const double beta = *sr * inv_ss;
            memcpy(vr, uhr, (size_t)d * sizeof(double));
            for (Py_ssize_t t = r - 1; t >= 0; t--) { /* apply (I - p_t uh_t^T) from the left */
                const double a = dot(vr, pq + t * d, d);
                for (Py_ssize_t q = 0; q < d; q++)
                    vr[q] -= a * uh[t * d + q];
            }
            for (Py_ssize_t q = 0; q < d; q++)
                sl[q] += beta * vr[q];
            if (r + 1 < R) { /* deflate for the next projection */
                double *pr_ = pq + r * d;
                for (Py_ssize_t q = 0; q < d; q++) {
                    pr_[q] = sz[q] * inv_ss;
                    zi[q] -= proj * pr_[q];
                }
                res -= proj * beta;
            }
        }
        double off = b0[o];
        for (Py_ssize_t q = 0; q < d; q++)
            off += sl[q] * (cen[q] - x0[q]);
        offset[o] = off;
    }
}

static PyObject *lwpr_update(LwprKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "update(zeta, rho)");
        return NULL;
    }
    Py_buffer zv, rv;
    PyObject *zt, *rt;
    if (vec_get(args[0], &zv, &zt, k->d, k->conv, "zeta") < 0)
        return NULL;
    if (vec_get(args[1], &rv, &rt, k->p, k->conv, "rho") < 0) {
        vec_release(&zv, zt);
        return NULL;
    }
    const double *z = zv.buf, *y = rv.buf;
    const Py_ssize_t d = k->d, p = k->p, width = k->width;
    int64_t *cnt = k->counts.view.buf, *last = k->last_used.view.buf;
    int code = ST_ACCEPTED;
    double total = 0.0; /* as the numpy path: any NaN/Inf (or an absurd overflow) */
    for (Py_ssize_t q = 0; q < d; q++)
        total += z[q];
    for (Py_ssize_t o = 0; o < p; o++)
        total += y[o];
    if (!isfinite(total)) {
        code = ST_NONFINITE;
        goto done;
    }
    double *s = k->s;
    const double *inv = k->inv_scale.view.buf;
    for (Py_ssize_t q = 0; q < d; q++)
        s[q] = z[q] * inv[q];
    Py_ssize_t n = (Py_ssize_t)cnt[C_FIELDS];
    const double d2min = lwpr_distances(k, s, n);
    if (n == 0 || exp(-0.5 * d2min) < k->w_gen) { /* no field activated above w_gen: a new one at s */
        Py_ssize_t j = -1;
        if (n < k->cap) {
            j = n++;
            cnt[C_FIELDS] = n;
        } else if (k->replace) {
            j = 0;
            for (Py_ssize_t i = 1; i < n; i++)
                if (last[i] < last[j])
                    j = i;
            cnt[C_REPLACED] += 1;
        } else {
            cnt[C_REFUSED] += 1;
        }
        if (j >= 0) {
            lwpr_place(k, j, s);
            k->d2[j] = 0.0; /* w = 1 */
        }
    }
    const Py_ssize_t m = lwpr_select(k, n, k->max_upd);
    cnt[C_SAMPLES] += 1;
    if (m == 0)
        goto done; /* nothing close enough; the cap was hit */
    const double *stats = k->stats.view.buf, *cen = k->c.view.buf;
    double check = 0.0;
    for (Py_ssize_t t = 0; t < m; t++) {
        const Py_ssize_t j = k->idx[t];
        double *row = k->rows + t * width;
        memcpy(row, stats + j * width, (size_t)width * sizeof(double));
        lwpr_pls(k, row, s, y, k->selw[t], cen + j * d, k->offs + t * p, k->slps + t * p * d);
        for (Py_ssize_t i = 0; i < p; i++)
            check += k->offs[t * p + i];
        for (Py_ssize_t i = 0; i < p * d; i++)
            check += k->slps[t * p * d + i];
    }
    if (!isfinite(check)) {
        code = ST_NUMERICS; /* nothing was written back */
        goto done;
    }
    for (Py_ssize_t t = 0; t < m; t++) {
        const Py_ssize_t j = k->idx[t];
        memcpy((double *)k->stats.view.buf + j * width, k->rows + t * width,
               (size_t)width * sizeof(double));
        memcpy((double *)k->offset.view.buf + j * p, k->offs + t * p, (size_t)p * sizeof(double));
        memcpy((double *)k->slope.view.buf + j * p * d, k->slps + t * p * d,
               (size_t)(p * d) * sizeof(double));
        last[j] = cnt[C_SAMPLES];
    }
done:
    vec_release(&zv, zt);
    vec_release(&rv, rt);
    return status_obj(k->statuses, code);
}

static PyObject *lwpr_predict(LwprKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "predict(zeta)");
        return NULL;
    }
    Py_buffer zv;
    PyObject *zt;
    if (vec_get(args[0], &zv, &zt, k->d, k->conv, "zeta") < 0)
        return NULL;
    double *out;
    PyObject *res = new_vec(k->empty, k->p_obj, &out);
    if (res == NULL)
        goto done;
    const Py_ssize_t d = k->d, p = k->p;
    const double *z = zv.buf;
    for (Py_ssize_t o = 0; o < p; o++)
        out[o] = 0.0;
    const Py_ssize_t n = (Py_ssize_t)((int64_t *)k->counts.view.buf)[C_FIELDS];
    double total = 0.0;
    for (Py_ssize_t q = 0; q < d; q++)
        total += z[q];
    if (n == 0 || !isfinite(total))
        goto done;
    double *s = k->s;
    const double *inv = k->inv_scale.view.buf;
    for (Py_ssize_t q = 0; q < d; q++)
        s[q] = z[q] * inv[q];
    lwpr_distances(k, s, n);
    const Py_ssize_t m = lwpr_select(k, n, k->max_pred);
    if (m == 0)
        goto done;
    const double *off = k->offset.view.buf, *slp = k->slope.view.buf, *cen = k->c.view.buf;
    double wsum = 0.0;
    double *ds = k->zi;
    for (Py_ssize_t t = 0; t < m; t++) {
        const Py_ssize_t j = k->idx[t];
        const double wj = k->selw[t];
        wsum += wj;
        for (Py_ssize_t q = 0; q < d; q++)
            ds[q] = s[q] - cen[j * d + q];
        for (Py_ssize_t o = 0; o < p; o++) /* yhat_j = alpha_j + beta_j^T (s - m_j) */
            out[o] += wj * (off[j * p + o] + dot(slp + (j * p + o) * d, ds, d));
    }
    for (Py_ssize_t o = 0; o < p; o++)
        out[o] /= wsum; /* the paper's sum_j w_j yhat_j / W */
done:
    vec_release(&zv, zt);
    return res;
}

static PyMethodDef lwpr_methods[] = {
    {"update", (PyCFunction)(void (*)(void))lwpr_update, METH_FASTCALL,
     "update(zeta (d,), rho (p,)) -> SampleStatus; the state arrays are updated in place."},
    {"predict", (PyCFunction)(void (*)(void))lwpr_predict, METH_FASTCALL,
     "predict(zeta (d,)) -> new float64 array (p,), zeros where no field is activated."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LwprKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "repc_companion.adaptation._kernels.LwprKernel",
    .tp_basicsize = sizeof(LwprKernel),
    .tp_dealloc = (destructor)lwpr_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "LWPR update/predict on caller-owned state arrays (fixed-metric shared fields).",
    .tp_methods = lwpr_methods,
    .tp_init = (initproc)lwpr_init,
    .tp_new = PyType_GenericNew,
};

/* ---- module ----------------------------------------------------------------------------- */

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled per-step kernels of ISSGPR and LWPR (the numpy implementations are the reference).",
    -1, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    if (PyType_Ready(&IssgprKernelType) < 0 || PyType_Ready(&LwprKernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&kernels_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&IssgprKernelType);
    Py_INCREF(&LwprKernelType);
    if (PyModule_AddObject(m, "IssgprKernel", (PyObject *)&IssgprKernelType) < 0
        || PyModule_AddObject(m, "LwprKernel", (PyObject *)&LwprKernelType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
