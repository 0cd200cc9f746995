/* Compiled box bounds of the tube (DESIGN.md 2.3-2.4, eqs. 3, 7, 8) in one call.
 *
 * The fast belief propagation of ``tube.BeliefPropagator`` writes Sigma_1..Sigma_N as
 * Sigma_k = X_k Y_k^-1 with [X_k; Y_k] = Pi_k [Sigma_0; I] (Pi_k cached per model version and
 * measurement noise). This kernel does the per-cycle part for the box tightening:
 *
 *   for k = 1..N:  [X; Y] = Pi_{k-1} [Sigma_0; I];  Sigma_k = X Y^-1 (Gaussian elimination
 *                  with partial pivoting on [Y^T | X^T], i.e. Y^T Sigma_k^T = X^T),
 *                  symmetrized 0.5 (Sigma_k + Sigma_k^T)
 *   dx[k] = sqrt(level * max(diag Sigma_k, 0))                    k = 0..N (eq. 7)
 *   du[k] = sqrt(level * max(diag(K_k Sigma_k K_k^T), 0))         k = 0..N-1 (eq. 8)
 *
 * with Sigma_0 itself at k = 0. It returns False (and the caller runs the direct recursion)
 * when a Sigma_k has a non-finite entry, a diagonal below -1e-12, or Y is exactly singular:
 * the same conditions as the numpy fast path. Plain CPython API + buffer protocol, no numpy C
 * API; the numpy code in tube.py is the reference the tests compare against.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* A C-contiguous float64 buffer of exactly n items. */
static int get_f64(PyObject *obj, Py_buffer *v, Py_ssize_t n, int writable, const char *name)
{
    int flags = PyBUF_FORMAT | PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0)
        return -1;
    const char *f = v->format ? v->format : "B";
    while (*f == '@' || *f == '=' || *f == '<')
        f++;
    if (v->itemsize != 8 || f[0] != 'd' || f[1] != '\0' || v->len != n * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous float64, got %zd bytes",
                     name, n, v->len);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

/* The bounds of one stage from its covariance s (n, n), symmetrized as 0.5 (t + t^T) from
 * t = Sigma^T (t = s itself at stage 0, where Sigma_0 is used as given); 0, or -1 if not
 * finite or a diagonal < -1e-12. gain (m, n) or NULL (last stage: no input bound). */
static int stage_bounds(const double *restrict t, const double *restrict gain, double level,
                        double *restrict dx, double *restrict du, Py_ssize_t n, Py_ssize_t m,
                        double *restrict sym, double *restrict ks, int symmetrize)
{
    int bad = 0;
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < n; j++) {
            double v = symmetrize ? 0.5 * (t[i * n + j] + t[j * n + i]) : t[i * n + j];
            sym[i * n + j] = v;
            bad |= !isfinite(v);
        }
    if (bad)
        return -1;
    for (Py_ssize_t i = 0; i < n; i++) {
        double d = sym[i * n + i];
        if (d < -1e-12)
            return -1;
        dx[i] = sqrt(level * (d > 0.0 ? d : 0.0));
    }
    if (gain == NULL)
        return 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        const double *restrict k = gain + i * n;
        for (Py_ssize_t b = 0; b < n; b++)
            ks[b] = 0.0;
        Py_ssize_t a = 0; /* ks = K_i Sigma (a row), two rows per pass */
        for (; a + 2 <= n; a += 2) {
            double k0 = k[a], k1 = k[a + 1];
            const double *restrict r0 = sym + a * n, *restrict r1 = r0 + n;
#pragma omp simd
            for (Py_ssize_t b = 0; b < n; b++)
                ks[b] += k0 * r0[b] + k1 * r1[b];
        }
        for (; a < n; a++) {
            double ka = k[a];
            const double *restrict row = sym + a * n;
#pragma omp simd
            for (Py_ssize_t b = 0; b < n; b++)
                ks[b] += ka * row[b];
        }
        double v = 0.0;
        for (Py_ssize_t b = 0; b < n; b++)
            v += ks[b] * k[b];
        du[i] = sqrt(level * (v > 0.0 ? v : 0.0));
    }
    return 0;
}

/* Gaussian elimination with partial pivoting (the LU of Y^T applied to the right-hand sides)
 * on aug = [Y^T | X^T] (n, 2n) in place; on success aug[:, n:] = Y^-T X^T = Sigma^T. */
static int solve_aug(double *restrict aug, Py_ssize_t n)
{
    Py_ssize_t w = 2 * n;
    for (Py_ssize_t c = 0; c < n; c++) {
        Py_ssize_t p = c;
        double best = fabs(aug[c * w + c]);
        for (Py_ssize_t r = c + 1; r < n; r++) {
            double v = fabs(aug[r * w + c]);
            if (v > best) {
                best = v;
                p = r;
            }
        }
        if (!(best > 0.0))
            return -1; /* exactly singular (or NaN) Y: numpy's solve raises here too */
        if (p != c)
            for (Py_ssize_t j = c; j < w; j++) {
                double t = aug[c * w + j];
                aug[c * w + j] = aug[p * w + j];
                aug[p * w + j] = t;
            }
        const double *restrict prow = aug + c * w;
        double inv = 1.0 / prow[c];
        for (Py_ssize_t r = c + 1; r < n; r++) {
            double *restrict row = aug + r * w;
            double l = row[c] * inv;
            if (l != 0.0) {
#pragma omp simd
                for (Py_ssize_t j = c + 1; j < w; j++)
                    row[j] -= l * prow[j];
            }
        }
    }
    for (Py_ssize_t r = n - 1; r >= 0; r--) {
        double *restrict row = aug + r * w;
        Py_ssize_t j = r + 1;
        for (; j + 2 <= n; j += 2) {
            double u0 = row[j], u1 = row[j + 1];
            const double *restrict s0 = aug + j * w + n, *restrict s1 = s0 + w;
#pragma omp simd
            for (Py_ssize_t c = 0; c < n; c++)
                row[n + c] -= u0 * s0[c] + u1 * s1[c];
        }
        for (; j < n; j++) {
            double u = row[j];
            const double *restrict sol = aug + j * w + n;
#pragma omp simd
            for (Py_ssize_t c = 0; c < n; c++)
                row[n + c] -= u * sol[c];
        }
        double inv = 1.0 / row[r];
#pragma omp simd
        for (Py_ssize_t c = 0; c < n; c++)
            row[n + c] *= inv;
    }
    return 0;
}

/* qt (N, 2n, 2n): Q_k = Pi_k^T with its column halves swapped ([Y^T | X^T] = [S0^T I] Q_k). */
static int box_kernel(const double *restrict qt, const double *restrict s0,
                      const double *restrict gains, double level, double *restrict dx,
                      double *restrict du, Py_ssize_t N, Py_ssize_t n, Py_ssize_t m,
                      double *restrict work)
{
    Py_ssize_t w = 2 * n;
    double *aug = work, *sym = work + w * n, *ks = sym + n * n;
    if (stage_bounds(s0, N > 0 ? gains : NULL, level, dx, du, n, m, sym, ks, 0) < 0)
        return -1;
    for (Py_ssize_t k = 1; k <= N; k++) {
        const double *restrict q = qt + (k - 1) * w * w;
        /* aug row r = Q[n + r, :] + sum_l Sigma_0[l, r] Q[l, :]  (= [Y^T | X^T] row r) */
        for (Py_ssize_t r = 0; r < n; r++) {
            double *restrict row = aug + r * w;
            memcpy(row, q + (n + r) * w, (size_t)w * sizeof(double));
            Py_ssize_t l = 0;
            /* four terms per pass: a store-to-load chain through row[] per term otherwise */
            for (; l + 4 <= n; l += 4) {
                double a0 = s0[l * n + r], a1 = s0[(l + 1) * n + r],
                       a2 = s0[(l + 2) * n + r], a3 = s0[(l + 3) * n + r];
                const double *restrict q0 = q + l * w, *restrict q1 = q0 + w,
                                       *restrict q2 = q1 + w, *restrict q3 = q2 + w;
#pragma omp simd
                for (Py_ssize_t c = 0; c < w; c++)
                    row[c] += (a0 * q0[c] + a1 * q1[c]) + (a2 * q2[c] + a3 * q3[c]);
            }
            for (; l < n; l++) {
                double a = s0[l * n + r];
                const double *restrict ql = q + l * w;
#pragma omp simd
                for (Py_ssize_t c = 0; c < w; c++)
                    row[c] += a * ql[c];
            }
        }
        if (solve_aug(aug, n) < 0)
            return -1;
        /* Sigma^T sits in aug[:, n:]: compact it to (n, n) in sym's place via ks-free copy */
        for (Py_ssize_t r = 0; r < n; r++)
            memmove(aug + r * n, aug + r * w + n, (size_t)n * sizeof(double));
        if (stage_bounds(aug, k < N ? gains + k * m * n : NULL, level, dx + k * n, du + k * m,
                         n, m, sym, ks, 1) < 0)
            return -1;
    }
    return 0;
}

PyDoc_STRVAR(box_bounds_doc,
"box_bounds(qt, sigma0, gains, dx, du, level, N, n, m) -> bool\n\n"
"qt (N, 2n, 2n) = Pi_k^T with column halves swapped, sigma0 (n, n), gains (N, m, n)\n"
"contiguous float64; writes dx (N + 1, n) and du (N, m). False when a Sigma_k is not\n"
"finite, has a diagonal < -1e-12 or Y_k is singular (the caller then runs the direct\n"
"recursion); dx, du are then partly written.");

static PyObject *box_bounds(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "box_bounds takes 9 arguments");
        return NULL;
    }
    double level = PyFloat_AsDouble(args[5]);
    Py_ssize_t N = PyLong_AsSsize_t(args[6]), n = PyLong_AsSsize_t(args[7]),
               m = PyLong_AsSsize_t(args[8]);
    if (PyErr_Occurred())
        return NULL;
    if (N < 0 || n < 1 || m < 0 || n > 4096) {
        PyErr_SetString(PyExc_ValueError, "box_bounds: bad dimensions");
        return NULL;
    }
    Py_buffer b[5];
    int held = 0, rc = -2;
    double *work = NULL;
    if (get_f64(args[0], &b[0], N * 4 * n * n, 0, "qt") < 0)
        goto done;
    held++;
    if (get_f64(args[1], &b[1], n * n, 0, "sigma0") < 0)
        goto done;
    held++;
    if (get_f64(args[2], &b[2], N * m * n, 0, "gains") < 0)
        goto done;
    held++;
    if (get_f64(args[3], &b[3], (N + 1) * n, 1, "dx") < 0)
        goto done;
    held++;
    if (get_f64(args[4], &b[4], N * m, 1, "du") < 0)
        goto done;
    held++;
    work = malloc((size_t)(3 * n * n + n) * sizeof(double));
    if (work == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    rc = box_kernel(b[0].buf, b[1].buf, b[2].buf, level, b[3].buf, b[4].buf, N, n, m, work);
done:
    free(work);
    while (held > 0)
        PyBuffer_Release(&b[--held]);
    if (rc == -2)
        return NULL;
    return PyBool_FromLong(rc == 0);
}

/* ---- covariance check ------------------------------------------------------------------ */

/* The decision of tube.covariance_problem in one pass over sigma (n, n) plus a Cholesky of
 * sigma + jitter I (lower triangle, as np.linalg.cholesky): 0 usable, 1 not finite,
 * 2 not symmetric, 3 negative variance, 4 not positive semidefinite, 5 undecided (entries
 * above 1e150: the caller runs numpy). */
static int cov_check(const double *restrict s, Py_ssize_t n, double sym_tol, double psd_tol,
                     double *restrict l)
{
    double sum = 0.0, amax = 0.0, asym = 0.0, dmin = INFINITY, dmax = -INFINITY;
    for (Py_ssize_t i = 0; i < n * n; i++) {
        sum += s[i];
        double v = fabs(s[i]);
        amax = v > amax ? v : amax;
    }
    if (!isfinite(sum))
        return 1;
    if (amax > 1e150)
        return 5; /* sums/products may overflow differently from numpy: let numpy decide */
    for (Py_ssize_t i = 0; i < n; i++) {
        double d = s[i * n + i];
        dmin = d < dmin ? d : dmin;
        dmax = d > dmax ? d : dmax;
        for (Py_ssize_t j = i + 1; j < n; j++) {
            double v = fabs(s[i * n + j] - s[j * n + i]);
            asym = v > asym ? v : asym;
        }
    }
    double scale = amax > 1.0 ? amax : 1.0;
    if (asym > sym_tol * scale)
        return 2;
    if (dmin < 0.0)
        return 3;
    double jitter = psd_tol * scale + 1e-15 + 1e-12 * dmax;
    for (Py_ssize_t j = 0; j < n; j++) { /* Cholesky-Crout, lower: l[i][j], j <= i */
        double d = s[j * n + j] + jitter;
        for (Py_ssize_t k = 0; k < j; k++)
            d -= l[j * n + k] * l[j * n + k];
        if (!(d > 0.0))
            return 4; /* also NaN, as LAPACK potrf */
        double ljj = sqrt(d), inv = 1.0 / ljj;
        l[j * n + j] = ljj;
        for (Py_ssize_t i = j + 1; i < n; i++) {
            double v = s[i * n + j];
            for (Py_ssize_t k = 0; k < j; k++)
                v -= l[i * n + k] * l[j * n + k];
            l[i * n + j] = v * inv;
        }
    }
    return 0;
}

PyDoc_STRVAR(covariance_check_doc,
"covariance_check(sigma, n, sym_tol, psd_tol) -> int\n\n"
"sigma (n, n) contiguous float64: 0 usable, 1 not finite, 2 not symmetric, 3 negative\n"
"variance, 4 not positive semidefinite (tube.covariance_problem's tests, in its order),\n"
"5 undecided (entries above 1e150: run the numpy check).");

static PyObject *covariance_check(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "covariance_check takes 4 arguments");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[1]);
    double sym_tol = PyFloat_AsDouble(args[2]), psd_tol = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred())
        return NULL;
    if (n < 1 || n > 4096) {
        PyErr_SetString(PyExc_ValueError, "covariance_check: bad dimension");
        return NULL;
    }
    Py_buffer v;
    if (get_f64(args[0], &v, n * n, 0, "sigma") < 0)
        return NULL;
    double stack[256], *l = n * n <= 256 ? stack : malloc((size_t)(n * n) * sizeof(double));
    if (l == NULL) {
        PyBuffer_Release(&v);
        return PyErr_NoMemory();
    }
    int code = cov_check(v.buf, n, sym_tol, psd_tol, l);
    if (l != stack)
        free(l);
    PyBuffer_Release(&v);
    return PyLong_FromLong(code);
}

static PyMethodDef tube_methods[] = {
    {"box_bounds", (PyCFunction)(void (*)(void))box_bounds, METH_FASTCALL, box_bounds_doc},
    {"covariance_check", (PyCFunction)(void (*)(void))covariance_check, METH_FASTCALL,
     covariance_check_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef tube_module = {
    PyModuleDef_HEAD_INIT, "_tube_kernel",
    "Compiled box bounds of the tube (eqs. 3, 7, 8); tube.py's numpy path is the reference.",
    -1, tube_methods,
};

/* Bumped with every change of a function's arguments; kernels.py refuses another value
 * (a stale build after an update then runs numpy instead of raising in the loop). */
#define TUBE_KERNEL_API 2

PyMODINIT_FUNC PyInit__tube_kernel(void)
{
    PyObject *m = PyModule_Create(&tube_module);
    if (m != NULL && PyModule_AddIntConstant(m, "API", TUBE_KERNEL_API) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
