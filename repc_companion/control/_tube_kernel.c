/* Compiled box bounds of the tube (DESIGN.md 2.3-2.4, eqs. 3, 7, 8) in one call.
 *
 * The belief recursion of ``tube.propagate_belief`` (eq. 3 under the ancillary loop,
 * A_k = A - B K_k), with C a row selection (C x = x[sel]: the state source measures some of
 * the states, as position and velocity here):
 *
 *   for k = 0..N-1:  P = A_k Sigma_k A_k^T + W
 *                    L = P[sel, sel] + V = Lc Lc^T (Cholesky)
 *                    Sigma_{k+1} = P - Y^T Y,  Y = Lc^-1 P[sel, :]   (= P - P C^T L^-1 C P)
 *                    (P and Sigma formed on the upper triangle and mirrored)
 *   dx[k] = sqrt(level * max(diag Sigma_k, 0))                    k = 0..N (eq. 7)
 *   du[k] = sqrt(level * max(diag(K_k Sigma_k K_k^T), 0))         k = 0..N-1 (eq. 8)
 *
 * with Sigma_0 itself at k = 0. The products skip the zero entries of A_k (the model's
 * position and velocity rows are sparse), and nothing depends on V but the 6 x 6 Cholesky, so
 * a V that changes every cycle (a real autopilot's reported covariance) costs the same as a
 * constant one. It returns False (and the caller runs numpy) when a Sigma_k has a non-finite
 * entry or a diagonal below -1e-12, or L is not positive definite. Plain CPython API + buffer
 * protocol, no numpy C API; the numpy code in tube.py is the reference the tests compare
 * against.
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

/* A contiguous int64 buffer of exactly n items. */
static int get_i64(PyObject *obj, Py_buffer *v, Py_ssize_t n, const char *name)
{
    if (PyObject_GetBuffer(obj, v, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    const char *f = v->format ? v->format : "B";
    while (*f == '@' || *f == '=' || *f == '<')
        f++;
    if (v->itemsize != 8 || (f[0] != 'q' && f[0] != 'l') || f[1] != '\0' || v->len != n * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous int64, got %zd bytes",
                     name, n, v->len);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

/* The bounds of one stage from its covariance sym (n, n) (Sigma_0 as given at stage 0);
 * 0, or -1 if not finite or a diagonal < -1e-12. gain (m, n) or NULL (last stage: no input
 * bound); ks (n) scratch. */
static int stage_bounds(const double *restrict sym, const double *restrict gain, double level,
                        double *restrict dx, double *restrict du, Py_ssize_t n, Py_ssize_t m,
                        double *restrict ks)
{
    int bad = 0;
    for (Py_ssize_t i = 0; i < n * n; i++)
        bad |= !isfinite(sym[i]);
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

/* Scratch of direct_box for n states and p measured ones (doubles). */
#define BOX_WORK(n, p) (3 * (n) * (n) + (n) + (p) * (p) + (p) * (n))

/* s (n, n): its upper triangle mirrored into the lower one. */
static void mirror_upper(double *restrict s, Py_ssize_t n)
{
    for (Py_ssize_t i = 1; i < n; i++)
        for (Py_ssize_t j = 0; j < i; j++)
            s[i * n + j] = s[j * n + i];
}

/* One step of eq. 3 on s (n, n), symmetric: s <- P - Y^T Y with P = A_k s A_k^T + W and
 * Y = Lc^-1 P[sel, :], both formed on the upper triangle and mirrored (exactly symmetric).
 * t, tt (n, n), lc (p, p), y (p, n) scratch; -1 when L = P[sel, sel] + V is not positive
 * definite (or not finite). */
static int direct_step(const double *restrict ak, const double *restrict w,
                       const long long *restrict sel, Py_ssize_t p, const double *restrict v,
                       double *restrict s, double *restrict t, double *restrict tt,
                       double *restrict lc, double *restrict y, Py_ssize_t n)
{
    /* t = A_k s, row by row over the nonzero entries of A_k */
    for (Py_ssize_t i = 0; i < n; i++) {
        double *restrict row = t + i * n;
        for (Py_ssize_t c = 0; c < n; c++)
            row[c] = 0.0;
        for (Py_ssize_t j = 0; j < n; j++) {
            double a = ak[i * n + j];
            if (a == 0.0)
                continue;
            const double *restrict sj = s + j * n;
#pragma omp simd
            for (Py_ssize_t c = 0; c < n; c++)
                row[c] += a * sj[c];
        }
    }
    /* tt = t^T = s A_k^T (s symmetric); P = A_k tt + W into s, upper triangle */
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < n; j++)
            tt[j * n + i] = t[i * n + j];
    for (Py_ssize_t i = 0; i < n; i++) {
        double *restrict row = s + i * n;
        for (Py_ssize_t c = i; c < n; c++)
            row[c] = w[i * n + c];
        for (Py_ssize_t j = 0; j < n; j++) {
            double a = ak[i * n + j];
            if (a == 0.0)
                continue;
            const double *restrict tj = tt + j * n;
#pragma omp simd
            for (Py_ssize_t c = i; c < n; c++)
                row[c] += a * tj[c];
        }
    }
    mirror_upper(s, n);
    if (p == 0)
        return 0;
    /* Lc Lc^T = P[sel, sel] + V, and Y = Lc^-1 P[sel, :] by forward substitution */
    for (Py_ssize_t a = 0; a < p; a++) {
        for (Py_ssize_t b = 0; b <= a; b++) {
            double acc = s[sel[a] * n + sel[b]] + v[a * p + b];
            for (Py_ssize_t q = 0; q < b; q++)
                acc -= lc[a * p + q] * lc[b * p + q];
            if (a == b) {
                if (!(acc > 0.0))
                    return -1;
                lc[a * p + a] = sqrt(acc);
            } else {
                lc[a * p + b] = acc / lc[b * p + b];
            }
        }
        double *restrict ya = y + a * n;
        memcpy(ya, s + sel[a] * n, (size_t)n * sizeof(double));
        for (Py_ssize_t q = 0; q < a; q++) {
            double l = lc[a * p + q];
            const double *restrict yq = y + q * n;
#pragma omp simd
            for (Py_ssize_t c = 0; c < n; c++)
                ya[c] -= l * yq[c];
        }
        double inv = 1.0 / lc[a * p + a];
#pragma omp simd
        for (Py_ssize_t c = 0; c < n; c++)
            ya[c] *= inv;
    }
    /* s = P - Y^T Y, upper triangle */
    for (Py_ssize_t a = 0; a < p; a++) {
        const double *restrict ya = y + a * n;
        for (Py_ssize_t i = 0; i < n; i++) {
            double yi = ya[i];
            if (yi == 0.0)
                continue;
            double *restrict row = s + i * n;
#pragma omp simd
            for (Py_ssize_t c = i; c < n; c++)
                row[c] -= yi * ya[c];
        }
    }
    mirror_upper(s, n);
    return 0;
}

/* The box bounds of Sigma_0..Sigma_N: acl (N, n, n) = A - B K_k, w (n, n), sel (p,), v (p, p),
 * s0 (n, n), gains (N, m, n); writes dx (N + 1, n), du (N, m). work: BOX_WORK(n, p). */
static int direct_box(const double *restrict acl, const double *restrict w,
                      const long long *restrict sel, Py_ssize_t p, const double *restrict v,
                      const double *restrict s0, const double *restrict gains, double level,
                      double *restrict dx, double *restrict du, Py_ssize_t N, Py_ssize_t n,
                      Py_ssize_t m, double *restrict work)
{
    double *s = work, *t = s + n * n, *tt = t + n * n, *ks = tt + n * n,
           *lc = ks + n, *y = lc + p * p;
    if (stage_bounds(s0, N > 0 ? gains : NULL, level, dx, du, n, m, ks) < 0)
        return -1;
    /* Sigma_0 symmetrized (the estimator's is, to rounding; the products use s = s^T) */
    for (Py_ssize_t i = 0; i < n; i++)
        for (Py_ssize_t j = 0; j < n; j++)
            s[i * n + j] = 0.5 * (s0[i * n + j] + s0[j * n + i]);
    for (Py_ssize_t k = 1; k <= N; k++) {
        if (direct_step(acl + (k - 1) * n * n, w, sel, p, v, s, t, tt, lc, y, n) < 0)
            return -1;
        if (stage_bounds(s, k < N ? gains + k * m * n : NULL, level, dx + k * n, du + k * m,
                         n, m, ks) < 0)
            return -1;
    }
    return 0;
}

static int sel_ok(const long long *sel, Py_ssize_t p, Py_ssize_t n)
{
    for (Py_ssize_t a = 0; a < p; a++)
        if (sel[a] < 0 || sel[a] >= n)
            return 0;
    return 1;
}

PyDoc_STRVAR(box_bounds_doc,
"box_bounds(acl, w, sel, v, sigma0, gains, dx, du, level, N, n, m, p) -> bool\n\n"
"acl (N, n, n) = A - B K_k, w (n, n), sel int64 (p,) (C = I[sel]), v (p, p), sigma0 (n, n),\n"
"gains (N, m, n) contiguous float64; writes dx (N + 1, n) and du (N, m). False when a\n"
"Sigma_k is not finite or has a diagonal < -1e-12, or P[sel, sel] + V is not positive\n"
"definite (the caller then runs numpy); dx, du are then partly written.");

static PyObject *box_bounds(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "box_bounds takes 13 arguments");
        return NULL;
    }
    double level = PyFloat_AsDouble(args[8]);
    Py_ssize_t N = PyLong_AsSsize_t(args[9]), n = PyLong_AsSsize_t(args[10]),
               m = PyLong_AsSsize_t(args[11]), p = PyLong_AsSsize_t(args[12]);
    if (PyErr_Occurred())
        return NULL;
    if (N < 0 || n < 1 || m < 0 || p < 0 || p > n || n > 4096) {
        PyErr_SetString(PyExc_ValueError, "box_bounds: bad dimensions");
        return NULL;
    }
    Py_buffer b[8];
    const Py_ssize_t size[8] = {N * n * n, n * n, p, p * p, n * n, N * m * n, (N + 1) * n,
                                N * m};
    const char *name[8] = {"acl", "w", "sel", "v", "sigma0", "gains", "dx", "du"};
    int held = 0, rc = -2;
    double *work = NULL;
    for (int i = 0; i < 8; i++) {
        int ok = i == 2 ? get_i64(args[i], &b[i], size[i], name[i])
                        : get_f64(args[i], &b[i], size[i], i >= 6, name[i]);
        if (ok < 0)
            goto done;
        held++;
    }
    if (!sel_ok(b[2].buf, p, n)) {
        PyErr_SetString(PyExc_ValueError, "box_bounds: sel out of range");
        goto done;
    }
    work = malloc((size_t)BOX_WORK(n, p) * sizeof(double));
    if (work == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    rc = direct_box(b[0].buf, b[1].buf, b[2].buf, p, b[3].buf, b[4].buf, b[5].buf, level,
                    b[6].buf, b[7].buf, N, n, m, work);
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


/* ---- the database-hit cycle ---------------------------------------------------------------
 *
 * RobustEPC.step's path when a known controller is optimal, in one call, for the daemon's
 * configuration (belief propagation, box tightening, box state and input sets, an affine
 * model): the covariance check, the stage-0 tightening and eq. 19's projection (a clip), the
 * box bounds of the tube (eqs. 3, 7, 8) with its tube rule, the tightened limits (eq. 9), the
 * emptiness test, the QP vectors h, gamma (eqs. 11-12), the unconstrained optimum and the
 * KKT test of one stored active set (eqs. 14, 16), and the applied, saturated command
 * (DESIGN.md 2.10). robust_epc.py's numpy step is the reference the tests compare against;
 * every case it treats differently (invalid covariance, x0 outside the nominal set, an empty
 * tightened set, a failed propagation, a non-finite command) returns a negative code and the
 * caller runs the numpy step. */

enum { HIT = 0, NOT_OPTIMAL = 1, BAD_COV = -1, OUTSIDE = -2, EMPTY = -3, NO_BOUNDS = -4,
       EMPTY_TIGHTENED = -5, BAD_COMMAND = -6, BAD_INPUT = -7, NOT_PLAIN = -8 };

/* lambda = minv r[idx] (dual test), then the primal rows r - cols lambda (active rows
 * excluded); on success u = u_unc - wcols lambda. 1 optimal, 0 not. */
static int kkt_check(const double *restrict r, const double *restrict u_unc,
                     const long long *restrict idx, const double *restrict minv,
                     const double *restrict cols, const double *restrict wcols, Py_ssize_t k,
                     Py_ssize_t rows, Py_ssize_t nu, double eps_p, double eps_d,
                     double *restrict lam, double *restrict u, double *restrict ra)
{
    for (Py_ssize_t i = 0; i < k; i++) {
        if (idx[i] < 0 || idx[i] >= rows)
            return 0;
        ra[i] = r[idx[i]];
    }
    for (Py_ssize_t i = 0; i < k; i++) {
        double v = 0.0;
        for (Py_ssize_t j = 0; j < k; j++)
            v += minv[i * k + j] * ra[j];
        if (!(v >= -eps_d)) /* also NaN */
            return 0;
        lam[i] = v;
    }
    Py_ssize_t a = 0; /* idx sorted ascending: skip the active rows while sweeping */
    for (Py_ssize_t row = 0; row < rows; row++) {
        if (a < k && idx[a] == row) {
            while (a < k && idx[a] == row)
                a++;
            continue;
        }
        double v = r[row];
        const double *restrict c = cols + row * k;
        for (Py_ssize_t j = 0; j < k; j++)
            v -= c[j] * lam[j];
        if (!(v <= eps_p))
            return 0;
    }
    for (Py_ssize_t i = 0; i < nu; i++) {
        double v = u_unc[i];
        const double *restrict w = wcols + i * k;
        for (Py_ssize_t j = 0; j < k; j++)
            v -= w[j] * lam[j];
        u[i] = v;
    }
    return 1;
}

/* y (rows) = M (rows, cols) v, row i of M at M + i ld (ld >= cols: a block of columns of a
 * wider matrix), four rows per pass with two accumulators each (a single reduction variable
 * makes the compiler keep it in memory: a store-to-load chain). */
static void matvec_ld(const double *restrict M, Py_ssize_t ld, const double *restrict v,
                      double *restrict y, Py_ssize_t rows, Py_ssize_t cols)
{
    Py_ssize_t i = 0;
    for (; i + 4 <= rows; i += 4) {
        const double *restrict r0 = M + i * ld, *restrict r1 = r0 + ld,
                               *restrict r2 = r1 + ld, *restrict r3 = r2 + ld;
        double a0 = 0.0, a1 = 0.0, a2 = 0.0, a3 = 0.0, b0 = 0.0, b1 = 0.0, b2 = 0.0, b3 = 0.0;
        Py_ssize_t j = 0;
        for (; j + 2 <= cols; j += 2) {
            double v0 = v[j], v1 = v[j + 1];
            a0 += r0[j] * v0;
            b0 += r0[j + 1] * v1;
            a1 += r1[j] * v0;
            b1 += r1[j + 1] * v1;
            a2 += r2[j] * v0;
            b2 += r2[j + 1] * v1;
            a3 += r3[j] * v0;
            b3 += r3[j + 1] * v1;
        }
        for (; j < cols; j++) {
            a0 += r0[j] * v[j];
            a1 += r1[j] * v[j];
            a2 += r2[j] * v[j];
            a3 += r3[j] * v[j];
        }
        y[i] = a0 + b0;
        y[i + 1] = a1 + b1;
        y[i + 2] = a2 + b2;
        y[i + 3] = a3 + b3;
    }
    for (; i < rows; i++) {
        const double *restrict row = M + i * ld;
        double a = 0.0, b = 0.0;
        Py_ssize_t j = 0;
        for (; j + 2 <= cols; j += 2) {
            a += row[j] * v[j];
            b += row[j + 1] * v[j + 1];
        }
        for (; j < cols; j++)
            a += row[j] * v[j];
        y[i] = a + b;
    }
}

static void matvec(const double *restrict M, const double *restrict v, double *restrict y,
                   Py_ssize_t rows, Py_ssize_t cols)
{
    matvec_ld(M, cols, v, y, rows, cols);
}

/* Box pairs: the tightened upper limit over the coefficient minus the lower one's, per pair
 * and stage; any negative width is an empty set (RobustEPC._limits_empty). */
static int widths_negative(const double *restrict lim, Py_ssize_t stages, Py_ssize_t nrows,
                           const long long *restrict pairs, const double *restrict pcoef,
                           Py_ssize_t npairs)
{
    for (Py_ssize_t k = 0; k < stages; k++)
        for (Py_ssize_t p = 0; p < npairs; p++) {
            double w = lim[k * nrows + pairs[p]] / pcoef[p]
                       - lim[k * nrows + pairs[npairs + p]] / pcoef[npairs + p];
            if (w < 0.0)
                return 1;
        }
    return 0;
}

struct hit_dims {
    Py_ssize_t N, n, m, rx, ru, tube, npx, npu, k, has_sat, p;
};

struct hit_bufs {
    const long long *col_x, *col_u, *pairs_x, *pairs_u, *idx;
    const double *coef_x, *coef_u, *gx_lim, *gu_lim, *tol_x, *pcoef_x, *pcoef_u, *gains,
        *a, *b, *e, *fh, *fgx, *fgu, *punc, *sat, *x0, *cov, *ref, *rho, *u_ref, *u_star,
        *minv, *cols, *wcols;
    double *mu0, *dx, *du, *h, *gamma, *z, *lam, *u_seq, *u_app, *flags, *work;
    const double *fhx, *pzx, *shift, *u_comp;
    double *ext, *u_ref_w;
    const double *acl, *wproc, *vmeas;  /* A - B K_k (N, n, n), W (n, n), V (p, p) */
    const long long *sel;               /* C = I[sel] (p,) */
    double level, eps_p, eps_d;
};

static int hit_kernel(const struct hit_dims *d, struct hit_bufs *b)
{
    const Py_ssize_t N = d->N, n = d->n, m = d->m, rx = d->rx, ru = d->ru;
    const Py_ssize_t nu = N * m, rows = N * rx + N * ru, nv = n + N * n + N * m;
    double *work = b->work;     /* BOX_WORK (box) | v (nv) | w (2n) | ra (k) | g0 (rx) ... */
    double *v = work + BOX_WORK(n, d->p), *w = v + nv, *ra = w + 2 * n,
           *g0 = ra + (d->k > 0 ? d->k : 0);
    double *lo = g0 + rx, *hi = lo + n;
    for (Py_ssize_t i = 0; i < n; i++)
        if (!isfinite(b->x0[i]) || !isfinite(b->rho[i]))
            return BAD_INPUT;
    for (Py_ssize_t i = 0; i < m; i++)
        if (!isfinite(b->u_star[i]))
            return BAD_INPUT;
    /* the per-stage input reference in deviations: u_ref = (u_ff - shift) + u_c (shift: u*
     * with the feed-forward, zeros without it: then u_ref = u_c at every stage) */
    double *u_ref = b->u_ref_w;
    for (Py_ssize_t k = 0; k < N; k++)
        for (Py_ssize_t i = 0; i < m; i++)
            u_ref[k * m + i] = (b->u_ref[k * m + i] - b->shift[i]) + b->u_comp[i];
    for (Py_ssize_t i = 0; i < N * m; i++)
        if (!isfinite(u_ref[i]))
            return BAD_INPUT;
    for (Py_ssize_t i = 0; i < N * n; i++)
        if (!isfinite(b->ref[i]))
            return BAD_INPUT;
    if (cov_check(b->cov, n, 1e-9, 1e-12, work) != 0)
        return BAD_COV;
    /* stage 0 (eqs. 7, 9): g0 = g - |G| sqrt(level max(diag Sigma_0, 0)) */
    for (Py_ssize_t j = 0; j < rx; j++) {
        double s = b->cov[b->col_x[j] * (n + 1)];
        g0[j] = b->gx_lim[j] - fabs(b->coef_x[j]) * sqrt(b->level * (s > 0.0 ? s : 0.0));
    }
    /* eq. 19: inside the tightened set -> mu0 = x0; inside the nominal one -> the clip onto
     * the tightened box; outside -> the caller's recovery path */
    int inside = 1, nominal = 1;
    for (Py_ssize_t j = 0; j < rx; j++) {
        double gx = b->coef_x[j] * b->x0[b->col_x[j]];
        inside &= gx <= g0[j] + b->tol_x[j];
        nominal &= gx <= b->gx_lim[j] + b->tol_x[j];
    }
    memcpy(b->mu0, b->x0, (size_t)n * sizeof(double));
    if (!inside) {
        if (!nominal)
            return OUTSIDE;
        for (Py_ssize_t i = 0; i < n; i++) {
            lo[i] = -INFINITY;
            hi[i] = INFINITY;
        }
        for (Py_ssize_t j = 0; j < rx; j++) {
            Py_ssize_t i = b->col_x[j];
            double bound = g0[j] / b->coef_x[j];
            if (b->coef_x[j] > 0.0)
                hi[i] = bound < hi[i] ? bound : hi[i];
            else
                lo[i] = bound > lo[i] ? bound : lo[i];
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            if (lo[i] > hi[i])
                return EMPTY;
            double x = b->x0[i];
            x = x > lo[i] ? x : lo[i]; /* np.clip: min(max(x, lo), hi) */
            b->mu0[i] = x < hi[i] ? x : hi[i];
        }
    }
    b->flags[0] = inside ? 0.0 : 1.0;
    /* the tube (eqs. 3, 7, 8) and its rule */
    if (direct_box(b->acl, b->wproc, b->sel, d->p, b->vmeas, b->cov, b->gains, b->level,
                   b->dx, b->du, N, n, m, work) < 0)
        return NO_BOUNDS;
    if (d->tube == 1) { /* monotone */
        for (Py_ssize_t k = 1; k <= N; k++)
            for (Py_ssize_t i = 0; i < n; i++)
                if (b->dx[(k - 1) * n + i] > b->dx[k * n + i])
                    b->dx[k * n + i] = b->dx[(k - 1) * n + i];
        for (Py_ssize_t k = 1; k < N; k++)
            for (Py_ssize_t i = 0; i < m; i++)
                if (b->du[(k - 1) * m + i] > b->du[k * m + i])
                    b->du[k * m + i] = b->du[(k - 1) * m + i];
    } else if (d->tube == 2 && N >= 1) { /* anchored */
        for (Py_ssize_t i = 0; i < n; i++)
            if (b->dx[i] > b->dx[n + i])
                b->dx[n + i] = b->dx[i];
    }
    /* eq. 9 for the box rows, written straight into gamma (limits first, vectors below) */
    double *gx_t = b->gamma, *gu_t = b->gamma + N * rx;
    for (Py_ssize_t k = 0; k < N; k++) {
        for (Py_ssize_t j = 0; j < rx; j++)
            gx_t[k * rx + j] = b->gx_lim[j]
                               - fabs(b->coef_x[j]) * b->dx[(k + 1) * n + b->col_x[j]];
        for (Py_ssize_t j = 0; j < ru; j++)
            gu_t[k * ru + j] = b->gu_lim[j] - fabs(b->coef_u[j]) * b->du[k * m + b->col_u[j]];
    }
    if (widths_negative(gu_t, N, ru, b->pairs_u, b->pcoef_u, d->npu) ||
        widths_negative(gx_t, N, rx, b->pairs_x, b->pcoef_x, d->npx))
        return EMPTY_TIGHTENED;
    /* c~ = c0 + rho (eq. 2), c0 = A mu0 + B u* + e - mu0 (the affine model's linearization) */
    double *ct = w + n;
    for (Py_ssize_t i = 0; i < n; i++) {
        double c = b->e[i];
        for (Py_ssize_t j = 0; j < n; j++)
            c += b->a[i * n + j] * b->mu0[j];
        for (Py_ssize_t j = 0; j < m; j++)
            c += b->b[i * m + j] * b->u_star[j];
        ct[i] = (c - b->mu0[i]) + b->rho[i];
    }
    /* h = Fh [c~; r - mu0; u_ref] ; gamma = [g~x - Fgx [mu0; c~]; g~u - Fgu u*] (eqs. 11-12)
     * and z = P_unc h, split by linearity: h = h_ext + Fhx [mu0; c~] with h_ext = Fh [0; r;
     * u_ref] and Fhx = [-sum_k Fh_r,k | Fh_c], z = z_ext + (P_unc Fhx) [mu0; c~]. The
     * reference part (h_ext, z_ext: the two big products) is cached in ext = [valid, r,
     * u_ref, h_ext, z_ext] and redone only when r or u_ref differ from the cached ones (the
     * look-ahead forms them after the previous send). */
    double *ref_c = b->ext + 1, *uref_c = ref_c + N * n, *h_ext = uref_c + N * m,
           *z_ext = h_ext + nu;
    if (b->ext[0] != 1.0 || memcmp(ref_c, b->ref, (size_t)(N * n) * sizeof(double)) != 0
        || memcmp(uref_c, u_ref, (size_t)(N * m) * sizeof(double)) != 0) {
        memcpy(v, b->ref, (size_t)(N * n) * sizeof(double));
        memcpy(v + N * n, u_ref, (size_t)(N * m) * sizeof(double));
        matvec_ld(b->fh + n, nv, v, h_ext, nu, nv - n);
        matvec(b->punc, h_ext, z_ext, nu + rows, nu);
        memcpy(ref_c, b->ref, (size_t)(N * n) * sizeof(double));
        memcpy(uref_c, u_ref, (size_t)(N * m) * sizeof(double));
        b->ext[0] = 1.0;
    }
    memcpy(w, b->mu0, (size_t)n * sizeof(double));
    matvec(b->fhx, w, b->h, nu, 2 * n);
    for (Py_ssize_t i = 0; i < nu; i++)
        b->h[i] += h_ext[i];
    for (Py_ssize_t i = 0; i < N * rx; i++) {
        const double *restrict row = b->fgx + i * 2 * n;
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < 2 * n; j++)
            acc += row[j] * w[j];
        gx_t[i] -= acc;
    }
    for (Py_ssize_t i = 0; i < N * ru; i++) {
        const double *restrict row = b->fgu + i * m;
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < m; j++)
            acc += row[j] * b->u_star[j];
        gu_t[i] -= acc;
    }
    /* z = P_unc h = [u_unc; Gamma u_unc]; r = Gamma u_unc - gamma, kept in z[nu:] */
    matvec(b->pzx, w, b->z, nu + rows, 2 * n);
    for (Py_ssize_t i = 0; i < nu + rows; i++)
        b->z[i] += z_ext[i];
    double *r = b->z + nu;
    for (Py_ssize_t i = 0; i < rows; i++)
        r[i] -= b->gamma[i];
    if (d->k < 0 || !kkt_check(r, b->z, b->idx, b->minv, b->cols, b->wcols, d->k, rows, nu,
                               b->eps_p, b->eps_d, b->lam, b->u_seq, ra))
        return NOT_OPTIMAL;
    return BAD_COMMAND + 1; /* hit: the command is formed by hit_command */
}

/* u = u_0 + u* - K_0 (x0 - mu0) (the K term only after a projection), saturated; its
 * finiteness. flags[1] = saturated. */
static int hit_command(const struct hit_dims *d, struct hit_bufs *b)
{
    const Py_ssize_t n = d->n, m = d->m;
    double s = 0.0;
    int sat = 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        double u = b->u_seq[i] + b->u_star[i];
        if (b->flags[0] != 0.0) {
            double kd = 0.0;
            for (Py_ssize_t j = 0; j < n; j++)
                kd += b->gains[i * n + j] * (b->x0[j] - b->mu0[j]);
            u -= kd;
        }
        if (d->has_sat) {
            double c = u > b->sat[i] ? u : b->sat[i];
            c = c < b->sat[m + i] ? c : b->sat[m + i];
            sat |= c != u;
            u = c;
        }
        b->u_app[i] = u;
        s += u;
    }
    b->flags[1] = sat ? 1.0 : 0.0;
    return isfinite(s) ? HIT : BAD_COMMAND;
}

/* The hit path's constant arrays, bound once per model version (``hit_plan``): acquiring a
 * numpy buffer costs ~1 us right after the loop's sleep, and a cycle used to acquire 46. */
#define PLAN_NARGS 28   /* dims, consts, then the arrays below */
#define PLAN_NBUF 26
enum { P_COL_X, P_COEF_X, P_COL_U, P_COEF_U, P_GX_LIM, P_GU_LIM, P_TOL_X, P_PAIRS_X, P_PCOEF_X,
       P_PAIRS_U, P_PCOEF_U, P_GAINS, P_A, P_B, P_E, P_FH, P_FGX, P_FGU, P_PUNC, P_SAT, P_FHX,
       P_PZX, P_EXT, P_ACL, P_W, P_SEL };

typedef struct {
    PyObject_HEAD
    struct hit_dims d;          /* k is set per run */
    double level, eps_p, eps_d;
    Py_buffer bufs[PLAN_NBUF];
    int held;                   /* bufs[0 .. held - 1] are acquired */
    double *work;               /* scratch for the largest active set (k = rows) */
} HitPlan;

static void plan_dealloc(HitPlan *p)
{
    for (int i = p->held - 1; i >= 0; i--)
        PyBuffer_Release(&p->bufs[i]);
    free(p->work);
    PyObject_Free(p);
}

static PyTypeObject HitPlanType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "repc_companion.control._tube_kernel.HitPlan",
    .tp_basicsize = sizeof(HitPlan),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_dealloc = (destructor)plan_dealloc,
    .tp_doc = "The hit path's constant arrays (hit_plan); held until the plan is dropped.",
};

PyDoc_STRVAR(hit_plan_doc,
"hit_plan(dims, consts, col_x, coef_x, col_u, coef_u, gx_lim, gu_lim, tol_x, pairs_x,\n"
"         pcoef_x, pairs_u, pcoef_u, gains, a, b, e, fh, fgx, fgu, p_unc, sat, fhx, pzx,\n"
"         ext, acl, w, sel) -> HitPlan\n\n"
"dims int64 (10,): N, n, m, rx, ru, tube (0 paper, 1 monotone, 2 anchored), box pairs of\n"
"the state and input rows, p (measured states), has_sat. acl (N, n, n) = A - B K_k, w (n, n)\n"
"the process noise, sel int64 (p,): the belief recursion's C = I[sel]. consts float64 (3,): level, eps_primal,\n"
"eps_dual. The arrays are held (not copied) while the plan lives: they must not change,\n"
"except ext (writable, 1 + Nn + Nm + Nm + Nm + rows) = [valid, ref, u_ref, h_ext, z_ext],\n"
"the kernel's cache of the reference part of h and z, reused while ref and u_ref are the\n"
"cached ones (bit for bit). fhx (Nm, 2n) = [-sum_k Fh_r,k | Fh_c], pzx (Nm + rows, 2n) =\n"
"p_unc fhx.");

static PyObject *hit_plan(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != PLAN_NARGS) {
        PyErr_SetString(PyExc_TypeError, "hit_plan takes 28 arguments");
        return NULL;
    }
    Py_buffer bd;
    if (get_i64(args[0], &bd, 10, "dims") < 0)
        return NULL;
    const long long *di = bd.buf;
    struct hit_dims d = {di[0], di[1], di[2], di[3], di[4], di[5], di[6], di[7], -1, di[9],
                         di[8]};
    PyBuffer_Release(&bd);
    const Py_ssize_t N = d.N, n = d.n, m = d.m, rx = d.rx, ru = d.ru;
    if (N < 1 || n < 1 || m < 1 || rx < 0 || ru < 0 || n > 512 || N > 4096 || d.npx < 0
        || d.npu < 0 || d.p < 0 || d.p > n) {
        PyErr_SetString(PyExc_ValueError, "hit_plan: bad dimensions");
        return NULL;
    }
    Py_buffer bc;
    if (get_f64(args[1], &bc, 3, 0, "consts") < 0)
        return NULL;
    const double *cs = bc.buf;
    const double level = cs[0], eps_p = cs[1], eps_d = cs[2];
    PyBuffer_Release(&bc);
    const Py_ssize_t nu = N * m, rows = N * (rx + ru), nv = n + N * n + N * m;
    const Py_ssize_t size[PLAN_NBUF] = {
        rx, rx, ru, ru, rx, ru, rx, 2 * d.npx, 2 * d.npx, 2 * d.npu, 2 * d.npu,
        N * m * n, n * n, n * m, n, nu * nv, N * rx * 2 * n, N * ru * m, (nu + rows) * nu,
        d.has_sat ? 2 * m : 0, nu * 2 * n, (nu + rows) * 2 * n,
        1 + N * n + N * m + nu + nu + rows, N * n * n, n * n, d.p};
    const char kind[PLAN_NBUF + 1] = "ififfffififfffffffffffwffi";
    HitPlan *p = PyObject_New(HitPlan, &HitPlanType);
    if (p == NULL)
        return NULL;
    p->d = d;
    p->level = level, p->eps_p = eps_p, p->eps_d = eps_d;
    p->held = 0;
    p->work = NULL;
    for (int i = 0; i < PLAN_NBUF; i++) {
        int ok = kind[i] == 'i'
                     ? get_i64(args[2 + i], &p->bufs[i], size[i], "int64 argument")
                     : get_f64(args[2 + i], &p->bufs[i], size[i], kind[i] == 'w',
                               "float64 argument");
        if (ok < 0) {
            PyErr_Format(PyExc_ValueError, "hit_plan: argument %d has the wrong size or type",
                         2 + i);
            Py_DECREF(p);
            return NULL;
        }
        p->held = i + 1;
    }
    if (!sel_ok(p->bufs[P_SEL].buf, d.p, n)) {
        PyErr_SetString(PyExc_ValueError, "hit_plan: sel out of range");
        Py_DECREF(p);
        return NULL;
    }
    p->work = malloc((size_t)(BOX_WORK(n, d.p) + nv + 2 * n + rows + rx + 2 * n + N * m)
                     * sizeof(double));
    if (p->work == NULL) {
        Py_DECREF(p);
        return PyErr_NoMemory();
    }
    return (PyObject *)p;
}

#define RUN_NARGS 15

PyDoc_STRVAR(hit_run_doc,
"hit_run(plan, k, v, x0, cov, ref, rho, u_ff, u_star, shift, u_comp, idx, minv, cols,\n"
"        wcols, buf) -> int\n\n"
"One cycle of the hit path for the plan's model version and one candidate active set of\n"
"size k (idx int64 (k,), minv (k, k), cols (rows, k), wcols (Nm, k); k = -1: no candidate,\n"
"with empty arrays: only the QP is formed), for the measurement noise v (p, p). The\n"
"per-stage input reference in deviations from u* is u_ref = (u_ff - shift) + u_comp\n"
"(u_ff (N, m), shift (m,), u_comp (m,)).\n"
"Writes buf (writable, n + (N+1) n + Nm + Nm + rows + (Nm + rows) + (Nm + m + 2) + max(k, 0))\n"
"= [mu0 | dx (N+1, n) | du (N, m) | h | gamma | z = [u_unc; r] | u_seq (Nm), u_app (m),\n"
"projected, saturated | lam (k)].\n"
"0: the active set is optimal (the command is in buf); 1: not optimal (mu0 .. z valid);\n"
"negative: a case the numpy step treats (nothing valid), -8 among them: an array argument\n"
"that is not C-contiguous float64 (int64 for idx) of the expected shape.");

static PyObject *hit_run(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != RUN_NARGS + 1) {
        PyErr_SetString(PyExc_TypeError, "hit_run takes 16 arguments");
        return NULL;
    }
    if (Py_TYPE(args[0]) != &HitPlanType) {
        PyErr_SetString(PyExc_TypeError, "hit_run: the first argument must be a HitPlan");
        return NULL;
    }
    HitPlan *p = (HitPlan *)args[0];
    struct hit_dims d = p->d;
    d.k = PyLong_AsSsize_t(args[1]);
    if (d.k == -1 && PyErr_Occurred())
        return NULL;
    const Py_ssize_t N = d.N, n = d.n, m = d.m, rx = d.rx, ru = d.ru;
    const Py_ssize_t nu = N * m, rows = N * (rx + ru);
    if (d.k < -1 || d.k > rows) {
        PyErr_SetString(PyExc_ValueError, "hit_run: bad active-set size");
        return NULL;
    }
    const Py_ssize_t k = d.k > 0 ? d.k : 0;
    const Py_ssize_t base = n + (N + 1) * n + nu + nu + rows + (nu + rows) + (nu + m + 2);
    /* v, x0, cov, ref, rho, u_ff, u_star, shift, u_comp, idx, minv, cols, wcols, buf: their
     * shapes (the numpy step tests shapes, so the same numbers in another shape are its) */
    const Py_ssize_t shape[RUN_NARGS - 1][4] = {
        {2, d.p, d.p}, {1, n}, {2, n, n}, {2, N, n}, {1, n}, {2, N, m}, {1, m}, {1, m},
        {1, m}, {1, k}, {2, k, k}, {2, rows, k}, {2, nu, k}, {1, base + k}};
    const char kind[RUN_NARGS] = "fffffffffifffw";
    Py_buffer bufs[RUN_NARGS - 1];
    const void *ptr[RUN_NARGS - 1] = {0};
    int held = 0, rc = -100;
    for (int i = 0; i < RUN_NARGS - 1; i++) {
        const Py_ssize_t *sh = shape[i];
        Py_ssize_t size = 1;
        for (int j = 1; j <= sh[0]; j++)
            size *= sh[j];
        int ok = kind[i] == 'i' ? get_i64(args[2 + i], &bufs[i], size, "int64 argument")
                                : get_f64(args[2 + i], &bufs[i], size, kind[i] == 'w',
                                          "float64 argument");
        if (ok == 0) {
            int same = bufs[i].ndim == sh[0] && bufs[i].shape != NULL;
            for (int j = 0; same && j < sh[0]; j++)
                same = bufs[i].shape[j] == sh[j + 1];
            if (!same) {
                PyBuffer_Release(&bufs[i]);
                PyErr_SetString(PyExc_ValueError, "shape");
                ok = -1;
            }
        }
        if (ok < 0) {
            /* not a C-contiguous float64 (int64) buffer of the expected size: the numpy step
             * takes this cycle (the caller no longer tests every array itself) */
            PyErr_Clear();
            rc = NOT_PLAIN;
            goto done;
        }
        held = i + 1;
        ptr[i] = bufs[i].buf;
    }
#define PB(i) (p->bufs[i].buf)
    double *o = (double *)ptr[13], *work = p->work;
    double *mu0 = o, *dx = mu0 + n, *du = dx + (N + 1) * n, *h = du + nu, *gamma = h + nu,
           *z = gamma + rows, *out = z + nu + rows, *lam = out + nu + m + 2;
    struct hit_bufs b = {
        .col_x = PB(P_COL_X), .col_u = PB(P_COL_U), .pairs_x = PB(P_PAIRS_X),
        .pairs_u = PB(P_PAIRS_U), .idx = ptr[9],
        .coef_x = PB(P_COEF_X), .coef_u = PB(P_COEF_U), .gx_lim = PB(P_GX_LIM),
        .gu_lim = PB(P_GU_LIM), .tol_x = PB(P_TOL_X), .pcoef_x = PB(P_PCOEF_X),
        .pcoef_u = PB(P_PCOEF_U), .gains = PB(P_GAINS), .a = PB(P_A),
        .b = PB(P_B), .e = PB(P_E), .fh = PB(P_FH), .fgx = PB(P_FGX), .fgu = PB(P_FGU),
        .punc = PB(P_PUNC), .sat = PB(P_SAT), .x0 = ptr[1], .cov = ptr[2], .ref = ptr[3],
        .rho = ptr[4], .u_ref = ptr[5], .u_star = ptr[6], .minv = ptr[10], .cols = ptr[11],
        .wcols = ptr[12],
        .mu0 = mu0, .dx = dx, .du = du, .h = h, .gamma = gamma, .z = z, .lam = lam,
        .u_seq = out, .u_app = out + nu, .flags = out + nu + m, .work = work,
        .fhx = PB(P_FHX), .pzx = PB(P_PZX), .shift = ptr[7], .u_comp = ptr[8],
        .ext = PB(P_EXT), .u_ref_w = work + BOX_WORK(n, d.p) + (n + N * n + N * m) + 2 * n
                                     + rows + rx + 2 * n,
        .acl = PB(P_ACL), .wproc = PB(P_W), .sel = PB(P_SEL), .vmeas = ptr[0],
        .level = p->level, .eps_p = p->eps_p, .eps_d = p->eps_d};
#undef PB
    rc = hit_kernel(&d, &b);
    if (rc == BAD_COMMAND + 1)
        rc = hit_command(&d, &b);
done:
    for (int i = held - 1; i >= 0; i--)
        PyBuffer_Release(&bufs[i]);
    if (rc == -100)
        return NULL;
    return PyLong_FromLong(rc);
}

PyDoc_STRVAR(kkt_doc,
"kkt(z, idx, minv, cols, wcols, eps_primal, eps_dual, nu, lam, u) -> bool\n\n"
"The KKT test of one stored active set (eqs. 14, 16) against z = [u_unc (nu); r (rows)]:\n"
"idx int64 (k,) ascending, minv (k, k) = (G_aa)^-1, cols (rows, k) = G[:, a],\n"
"wcols (nu, k) = H^-1 Gamma_a^T. Writes lam (k) and u (nu) when optimal.");

static PyObject *kkt(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "kkt takes 10 arguments");
        return NULL;
    }
    double eps_p = PyFloat_AsDouble(args[5]), eps_d = PyFloat_AsDouble(args[6]);
    Py_ssize_t nu = PyLong_AsSsize_t(args[7]);
    if (PyErr_Occurred())
        return NULL;
    Py_buffer bz, bi;
    if (PyObject_GetBuffer(args[0], &bz, PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    if (PyObject_GetBuffer(args[1], &bi, PyBUF_C_CONTIGUOUS) < 0) {
        PyBuffer_Release(&bz);
        return NULL;
    }
    Py_ssize_t rows = bz.len / 8 - nu, k = bi.len / 8;
    PyBuffer_Release(&bz);
    PyBuffer_Release(&bi);
    if (nu < 0 || rows < 0 || k > rows) {
        PyErr_SetString(PyExc_ValueError, "kkt: bad dimensions");
        return NULL;
    }
    const Py_ssize_t size[10] = {nu + rows, k, k * k, rows * k, nu * k, 0, 0, 0, k, nu};
    Py_buffer b[10];
    int held = 0, rc = -1;
    double stack[64], *ra = k <= 64 ? stack : malloc((size_t)(k ? k : 1) * sizeof(double));
    if (ra == NULL)
        return PyErr_NoMemory();
    for (int i = 0; i < 10; i++) {
        if (i >= 5 && i <= 7)
            continue;
        int ok = i == 1 ? get_i64(args[i], &b[i], size[i], "idx")
                        : get_f64(args[i], &b[i], size[i], i >= 8, "kkt argument");
        if (ok < 0)
            goto done;
        held |= 1 << i;
    }
    const double *z = b[0].buf;
    rc = kkt_check(z + nu, z, b[1].buf, b[2].buf, b[3].buf, b[4].buf, k, rows, nu, eps_p,
                   eps_d, b[8].buf, b[9].buf, ra);
done:
    if (ra != stack)
        free(ra);
    for (int i = 0; i < 10; i++)
        if (held & (1 << i))
            PyBuffer_Release(&b[i]);
    if (rc < 0)
        return NULL;
    return PyBool_FromLong(rc);
}

static PyMethodDef tube_methods[] = {
    {"box_bounds", (PyCFunction)(void (*)(void))box_bounds, METH_FASTCALL, box_bounds_doc},
    {"covariance_check", (PyCFunction)(void (*)(void))covariance_check, METH_FASTCALL,
     covariance_check_doc},
    {"hit_plan", (PyCFunction)(void (*)(void))hit_plan, METH_FASTCALL, hit_plan_doc},
    {"hit_run", (PyCFunction)(void (*)(void))hit_run, METH_FASTCALL, hit_run_doc},
    {"kkt", (PyCFunction)(void (*)(void))kkt, METH_FASTCALL, kkt_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef tube_module = {
    PyModuleDef_HEAD_INIT, "_tube_kernel",
    "Compiled box bounds of the tube (eqs. 3, 7, 8); tube.py's numpy path is the reference.",
    -1, tube_methods,
};

/* Bumped with every change of a function's arguments; kernels.py refuses another value
 * (a stale build after an update then runs numpy instead of raising in the loop). */
#define TUBE_KERNEL_API 9

PyMODINIT_FUNC PyInit__tube_kernel(void)
{
    if (PyType_Ready(&HitPlanType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&tube_module);
    if (m != NULL && PyModule_AddIntConstant(m, "API", TUBE_KERNEL_API) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
