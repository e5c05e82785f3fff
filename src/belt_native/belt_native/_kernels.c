/* Compiled kernels of beltdrive's control loop (see belt_native/__init__.py).
 *
 * rk4_hold: the plant's RK4 hold step, operation for operation the arithmetic of
 *   belt_core.integrators.integrate_hold (built with -ffp-contract=off, so it rounds the same).
 * MpcKernel: the condensed delta-u QP of belt_core.mpc_qp_daqp around DAQP, on arrays the
 *   Python backend owns (DAQP's Model reads H, f, A and the bounds from those same arrays):
 *   linearise() writes the stage models, condense() the QP, extract() the plan and its cost;
 *   step() does all of it around DAQP's update() and solve() (bind()'s Model) in one call.
 *   attach() lets step() call DAQP's own C functions on that Model's workspace instead of its
 *   Python methods (see "DAQP below its Python wrapper").
 *
 * Plain Python C API and the buffer protocol only (no numpy headers): the arrays are handed
 * over once, as float64 C-contiguous buffers of checked sizes, and kept for the object's life.
 */
#define PY_SSIZE_T_CLEAN /* Python.h comes first; it also declares POSIX (clock_gettime) */
#include <Python.h>
#include <dlfcn.h>
#include <math.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

#ifndef BELT_KERNELS_SHA256
#define BELT_KERNELS_SHA256 "" /* built outside setup.py: belt_native treats it as stale */
#endif

#define CANCEL_LIMIT 1e-6 /* |s| Ts^2 below which the closed-form ZOH loses digits (linearize.py) */

/* ------------------------------------------------------------------ plant: RK4 hold step */

static int get_doubles(PyObject *const *args, Py_ssize_t n, double *out)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(args[i]);
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

/* The constant arguments of a hold step (belt_core.integrators.rk4_args's tuple). */
typedef struct {
    double dt, d, mu, w2, k2, k3, b, b_load;
    long substeps, disturbed;
    double amp, freq, phase, load, t_load;
} Rk4Args;

/* args[0..14]: dt, substeps, d, mu, omega0_sq, k2, k3, b, b_load, disturbed, amp, freq,
 * phase, load_torque, load_time */
static int parse_rk4_args(PyObject *const *args, Rk4Args *r)
{
    double q[8], dist[5];
    if (get_doubles(args, 1, &r->dt) < 0)
        return -1;
    r->substeps = PyLong_AsLong(args[1]);
    if (r->substeps == -1 && PyErr_Occurred())
        return -1;
    if (r->substeps < 1) {
        PyErr_Format(PyExc_ValueError, "substeps=%ld is invalid: must be >= 1", r->substeps);
        return -1;
    }
    if (get_doubles(args + 2, 7, q) < 0)
        return -1;
    r->d = q[0]; r->mu = q[1]; r->w2 = q[2]; r->k2 = q[3]; r->k3 = q[4]; r->b = q[5];
    r->b_load = q[6];
    r->disturbed = PyLong_AsLong(args[9]);
    if (r->disturbed == -1 && PyErr_Occurred())
        return -1;
    if (get_doubles(args + 10, 5, dist) < 0)
        return -1;
    r->amp = dist[0]; r->freq = dist[1]; r->phase = dist[2]; r->load = dist[3];
    r->t_load = dist[4];
    return 0;
}

/* One hold interval from (t, *pa, *pv) with torque u: integrate_hold's arithmetic.
 * disturbed = 0: the branch of integrate_hold without a disturbance (also for is_zero);
 * else the Disturbance's accel(): b * drive_torque(t) + b_load * load_torque(t). */
static void rk4_core(const Rk4Args *r, double t, double *pa, double *pv, double u)
{
    double a = *pa, v = *pv;
    const double d = r->d, mu = r->mu, w2 = r->w2, k2 = r->k2, k3 = r->k3, b = r->b;
    const double b_load = r->b_load;
    const long substeps = r->substeps;
    const double h = r->dt / (double)substeps;
    const double hh = 0.5 * h;
    const double h6 = h / 6.0;
    const double c = 2.0 * d * mu;
    const double bu = b * u;
    if (!r->disturbed) {
        for (long i = 0; i < substeps; i++) {
            double k1v = bu - c * v - a * (w2 + a * (k2 + a * k3));
            double a2 = a + hh * v, v2 = v + hh * k1v;
            double k2v = bu - c * v2 - a2 * (w2 + a2 * (k2 + a2 * k3));
            double a3 = a + hh * v2, v3 = v + hh * k2v;
            double k3v = bu - c * v3 - a3 * (w2 + a3 * (k2 + a3 * k3));
            double a4 = a + h * v3, v4 = v + h * k3v;
            double k4v = bu - c * v4 - a4 * (w2 + a4 * (k2 + a4 * k3));
            a += h6 * (v + 2.0 * v2 + 2.0 * v3 + v4);
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
    } else {
        const double amp = r->amp, freq = r->freq, phase = r->phase;
        const double load = r->load, t_load = r->t_load;
        const double pi = 3.141592653589793; /* math.pi */
        for (long i = 0; i < substeps; i++) {
            double tt[3], f[3];
            double ts = t + (double)i * h;
            tt[0] = ts;
            tt[1] = ts + hh;
            tt[2] = ts + h;
            for (int j = 0; j < 3; j++) {
                double drive = (amp == 0.0) ? 0.0 : amp * sin(2.0 * pi * freq * tt[j] + phase);
                double lt = (tt[j] >= t_load) ? load : 0.0;
                f[j] = bu + (b * drive + b_load * lt);
            }
            double k1v = f[0] - c * v - a * (w2 + a * (k2 + a * k3));
            double a2 = a + hh * v, v2 = v + hh * k1v;
            double k2v = f[1] - c * v2 - a2 * (w2 + a2 * (k2 + a2 * k3));
            double a3 = a + hh * v2, v3 = v + hh * k2v;
            double k3v = f[1] - c * v3 - a3 * (w2 + a3 * (k2 + a3 * k3));
            double a4 = a + h * v3, v4 = v + h * k3v;
            double k4v = f[2] - c * v4 - a4 * (w2 + a4 * (k2 + a4 * k3));
            a += h6 * (v + 2.0 * v2 + 2.0 * v3 + v4);
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
    }
    *pa = a;
    *pv = v;
}

/* rk4_hold(t, a, v, u, dt, substeps, d, mu, omega0_sq, k2, k3, b, b_load,
 *          disturbed, amp, freq, phase, load_torque, load_time) -> (a, v) */
static PyObject *rk4_hold(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 19) {
        PyErr_SetString(PyExc_TypeError, "rk4_hold takes 19 arguments");
        return NULL;
    }
    double head[4];
    Rk4Args r;
    if (get_doubles(args, 4, head) < 0 || parse_rk4_args(args + 4, &r) < 0)
        return NULL;
    double a = head[1], v = head[2];
    rk4_core(&r, head[0], &a, &v, head[3]);
    return Py_BuildValue("(dd)", a, v);
}

/* ------------------------------------------------------------------ DAQP below its Python wrapper
 *
 * The daqp wheel (0.11.0, pinned in both locks) is one Cython module with DAQP's C library
 * linked in and its functions exported. attach() finds two of them in that already loaded
 * module (dlopen RTLD_NOLOAD of daqp.__file__, dlsym) and calls them on the workspace the
 * Model set up (settings, soft weights and all): exactly what Model.update and Model.solve do,
 * minus their Python argument handling, plus DAQP's own early exit for a QP whose
 * unconstrained optimum is feasible (the update flag daqp.solve's set-up uses; Model.update
 * does not pass it). Only these layouts of DAQP 0.11.0 are assumed, and attach() checks them
 * against what it can see before it accepts the Model (belt_core checks the version first):
 * the problem struct, the result struct, the workspace's first four fields, and the Model
 * object's first two (Cython lays out a cdef class's attributes in declaration order). */

typedef struct {
    int n, m, ms;
    double *h, *f, *a, *bupper, *blower;
    int *sense, *break_points;
    int nh, problem_type;
} DaqpProblem;

typedef struct {
    double *x, *lam;
    double fval, soft_slack;
    int exitflag, iter, nodes;
    double solve_time, setup_time;
} DaqpResult;

typedef struct { /* the leading fields of DAQPWorkspace */
    DaqpProblem *qp;
    int n, m, ms;
} DaqpWorkHead;

typedef struct { /* the leading fields of the Cython object daqp.Model */
    PyObject_HEAD
    DaqpWorkHead *work;
    DaqpProblem qp;
} DaqpModelHead;

typedef int (*daqp_update_fn)(int mask, void *work, DaqpProblem *qp);
typedef void (*daqp_solve_fn)(DaqpResult *res, void *work);

/* DAQP_UPDATE_* of DAQP's constants.h */
enum { UPD_RINV = 1, UPD_M = 2, UPD_V = 4, UPD_D = 8, UPD_SENSE = 16, UPD_UNCONSTRAINED = 64 };

/* ------------------------------------------------------------------ MPC kernel */

enum { B_WTERM, B_XR, B_MA, B_MB, B_ME, B_GM, B_XF, B_H, B_F, B_A, B_BL, B_BU, N_BUF };
static const char *const BUF_NAMES[N_BUF] = {
    "w_term", "xi_ref", "a_d", "b_d", "e_d", "g", "xf", "h", "f", "a", "b_lower", "b_upper"};

typedef struct {
    PyObject_HEAD
    int n;          /* horizon N */
    int euler;      /* discretisation: 0 zoh, 1 euler */
    double ts, w2, k2, k3, c, b;         /* sample time, plant coefficients */
    double qa, qad, r2, u_max, y_max[2], rho;
    double c0;      /* constant part of the cost of the last condense() */
    Py_buffer buf[N_BUF];
    int nbuf;       /* how many buffers are held */
    /* bind(): DAQP's Model.update and Model.solve, and update's keyword arguments (the same
     * arrays as the buffers above) for a warm and a cold start */
    PyObject *update, *solve, *kw_warm, *kw_cold, *no_args;
    /* attach(): DAQP's C functions on the bound Model's workspace */
    PyObject *model;      /* held: the workspace lives as long as the Model */
    void *lib;            /* dlopen handle of the daqp module (RTLD_NOLOAD) */
    daqp_update_fn daqp_update;
    daqp_solve_fn daqp_solve;
    int *sense0;          /* the cold-start sense (bind's kw_cold['sense'], kept alive there) */
    double *x;            /* DAQP's primal solution (N) */
    int unconstrained;    /* pass DAQP_UPDATE_unconstrained */
} MpcKernel;

static void kernel_release(MpcKernel *k)
{
    for (int i = 0; i < k->nbuf; i++)
        PyBuffer_Release(&k->buf[i]);
    k->nbuf = 0;
}

static void kernel_detach(MpcKernel *k)
{
    Py_CLEAR(k->model);
    if (k->lib)
        dlclose(k->lib);
    k->lib = NULL;
    k->daqp_update = NULL;
    k->daqp_solve = NULL;
    k->sense0 = NULL;
    PyMem_Free(k->x);
    k->x = NULL;
}

static void kernel_unbind(MpcKernel *k)
{
    kernel_detach(k);
    Py_CLEAR(k->update);
    Py_CLEAR(k->solve);
    Py_CLEAR(k->kw_warm);
    Py_CLEAR(k->kw_cold);
    Py_CLEAR(k->no_args);
}

static void kernel_dealloc(MpcKernel *k)
{
    kernel_unbind(k);
    kernel_release(k);
    Py_TYPE(k)->tp_free((PyObject *)k);
}

/* A float64 C-contiguous writable buffer of exactly `count` items into view. */
static int take_buffer(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *name,
                       int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    const char *fmt = view->format ? view->format : "B";
    if (view->itemsize != 8 || !(strcmp(fmt, "d") == 0 || strcmp(fmt, "<d") == 0 ||
                                 strcmp(fmt, "=d") == 0)) {
        PyErr_Format(PyExc_TypeError, "%s must be a float64 array", name);
        PyBuffer_Release(view);
        return -1;
    }
    if (view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must have %zd elements, not %zd", name, count,
                     view->len / 8);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int kernel_init(MpcKernel *k, PyObject *args, PyObject *kwds)
{
    PyObject *obj[N_BUF];
    (void)kwds;
    kernel_unbind(k);
    kernel_release(k);
    if (!PyArg_ParseTuple(args, "iidddddddddddddOOOOOOOOOOOO", &k->n, &k->euler, &k->ts,
                          &k->w2, &k->k2, &k->k3, &k->c, &k->b, &k->qa, &k->qad, &k->r2,
                          &k->u_max, &k->y_max[0], &k->y_max[1], &k->rho,
                          &obj[0], &obj[1], &obj[2], &obj[3], &obj[4], &obj[5], &obj[6],
                          &obj[7], &obj[8], &obj[9], &obj[10], &obj[11]))
        return -1;
    if (k->n < 1) {
        PyErr_SetString(PyExc_ValueError, "horizon must be >= 1");
        return -1;
    }
    const Py_ssize_t n = k->n;
    const Py_ssize_t sizes[N_BUF] = {9, 3 * n, 4 * n, 2 * n, 2 * n, 3 * n * n, 3 * n, n * n, n,
                                     3 * n * n, 4 * n, 4 * n};
    for (int i = 0; i < N_BUF; i++) {
        if (take_buffer(obj[i], &k->buf[i], sizes[i], BUF_NAMES[i], i != B_WTERM && i != B_XR)
            < 0) {
            kernel_release(k);
            return -1;
        }
        k->nbuf = i + 1;
    }
    k->c0 = 0.0;
    return 0;
}

#define BUF(k, i) ((double *)(k)->buf[i].buf)

/* Closed-form ZOH of the 2x2 model (linearize._zoh_columns / discretize), same arithmetic. */
static void zoh(double s, double c, double e2, double b, double ts, double *ad, double *bd,
                double *ed)
{
    double sigma = -0.5 * c;
    double disc = 0.25 * c * c - s;
    double cc, ss;
    if (disc < 0.0) {
        double om = sqrt(-disc);
        cc = cos(om * ts);
        ss = sin(om * ts) / om;
    } else if (disc > 0.0) {
        double om = sqrt(disc);
        cc = cosh(om * ts);
        ss = sinh(om * ts) / om;
    } else {
        cc = 1.0;
        ss = ts;
    }
    double ex = exp(sigma * ts);
    double p00 = ex * (cc - sigma * ss);
    double p01 = ex * ss;
    double p10 = -ex * s * ss;
    double p11 = ex * (cc + sigma * ss);
    double g0 = (1.0 - p11 - c * p01) / s;
    double g1 = p01;
    ad[0] = p00; ad[1] = p01; ad[2] = p10; ad[3] = p11;
    bd[0] = g0 * b; bd[1] = g1 * b;
    ed[0] = g0 * e2; ed[1] = g1 * e2;
}

/* The stage models about alpha0 (k = 1) or, with a plan ((N+1) x 3, row-major), stage i > 0
 * about plan[i + 1][0] (k = N), as linearize.linearize + discretize. Returns k, or -1 (nothing
 * usable written) when a stage needs the matrix exponential (|s| Ts^2 tiny: the reference's
 * discretize_expm). */
static int do_linearise(MpcKernel *k, double alpha0, double w, const double *plan)
{
    const int stages = plan ? k->n : 1;
    double *ma = BUF(k, B_MA), *mb = BUF(k, B_MB), *me = BUF(k, B_ME);
    const double ts = k->ts, c = k->c;
    for (int i = 0; i < stages; i++) {
        double al = (i == 0) ? alpha0 : plan[3 * (i + 1)];
        double s = k->w2 + al * (2.0 * k->k2 + 3.0 * k->k3 * al);
        double e2 = al * al * (k->k2 + 2.0 * k->k3 * al) + w;
        double *ad = ma + 4 * i, *bd = mb + 2 * i, *ed = me + 2 * i;
        if (k->euler) {
            ad[0] = 1.0; ad[1] = ts; ad[2] = -ts * s; ad[3] = 1.0 - ts * c;
            bd[0] = 0.0; bd[1] = ts * k->b;
            ed[0] = 0.0; ed[1] = ts * e2;
        } else {
            if (fabs(s) * ts * ts < CANCEL_LIMIT)
                return -1;
            zoh(s, c, e2, k->b, ts, ad, bd, ed);
        }
    }
    return stages;
}

/* G, xf, H, f, the soft rows of A and the bounds from the `stages` stage models (1: one model
 * over the horizon; N: stage i's), as DaqpCondensedQp.update. Returns c0 (the cost's
 * constant part). */
static double do_condense(MpcKernel *k, int stages, const double *xi0)
{
    const int n = k->n;
    const double *ma = BUF(k, B_MA), *mb = BUF(k, B_MB), *me = BUF(k, B_ME);
    const double *pt = BUF(k, B_WTERM), *xr = BUF(k, B_XR);
    double *g = BUF(k, B_GM), *xf = BUF(k, B_XF), *h = BUF(k, B_H), *f = BUF(k, B_F);
    double *am = BUF(k, B_A), *bl = BUF(k, B_BL), *bu = BUF(k, B_BU);
    const int cols = n;
    /* G[3i + r][j]: block (i, j) = Abar_i ... Abar_{j+1} Bbar_j for j <= i, else 0; row block
     * i from row block i - 1 by Abar_i, plus Bbar_i in column i. xf: the free response. */
    double fr[3] = {xi0[0], xi0[1], xi0[2]};
    for (int i = 0; i < n; i++) {
        int st = (stages == 1) ? 0 : i;
        const double *ad = ma + 4 * st, *bd = mb + 2 * st, *ed = me + 2 * st;
        double *row0 = g + (size_t)(3 * i) * cols, *row1 = row0 + cols, *row2 = row1 + cols;
        if (i == 0) {
            memset(row0, 0, sizeof(double) * 3 * cols);
        } else {
            const double *p0 = row0 - 3 * cols, *p1 = p0 + cols, *p2 = p1 + cols;
            for (int j = 0; j < i; j++) {
                double x0 = p0[j], x1 = p1[j], x2 = p2[j];
                row0[j] = ad[0] * x0 + ad[1] * x1 + bd[0] * x2;
                row1[j] = ad[2] * x0 + ad[3] * x1 + bd[1] * x2;
                row2[j] = x2;
            }
            for (int j = i; j < cols; j++)
                row0[j] = row1[j] = row2[j] = 0.0;
        }
        row0[i] = bd[0];
        row1[i] = bd[1];
        row2[i] = 1.0;
        double f0 = ad[0] * fr[0] + ad[1] * fr[1] + bd[0] * fr[2] + ed[0];
        double f1 = ad[2] * fr[0] + ad[3] * fr[1] + bd[1] * fr[2] + ed[1];
        fr[0] = f0;
        fr[1] = f1;
        xf[3 * i] = f0;
        xf[3 * i + 1] = f1;
        xf[3 * i + 2] = fr[2];
    }
    /* H = 2 (G' W G + r_du I) and f = 2 G' W dx, W = diag(q_alpha, q_alpha_dot, 0) on stages
     * 0..N-2 and w_term (P, full 3x3) on the last. With one model G is block Toeplitz
     * (block (s, j) = g_{s-j}), and the stage part S(i, j) = sum_{s >= max(i, j)}^{N-2}
     * g_{s-i}' Q g_{s-j} obeys S(i, j) = S(i+1, j+1) + g_{N-2-i}' Q g_{N-2-j}: O(N^2). With
     * stage models the sum is written out: O(N^3). */
    const double qa = k->qa, qad = k->qad;
    const int last = n - 1;
    const double *t0 = g + (size_t)(3 * last) * cols, *t1 = t0 + cols, *t2 = t1 + cols;
    double dxn[3], pdx[3];
    for (int r = 0; r < 3; r++)
        dxn[r] = xf[3 * last + r] - xr[3 * last + r];
    for (int r = 0; r < 3; r++)
        pdx[r] = pt[3 * r] * dxn[0] + pt[3 * r + 1] * dxn[1] + pt[3 * r + 2] * dxn[2];
    if (stages == 1) {
        /* h[i][j] (i <= j) = S(i, j), diagonal by diagonal from the bottom right */
        for (int d = 0; d < n; d++) {
            for (int i = last - d; i >= 0; i--) {
                int j = i + d;
                double acc = 0.0;
                if (j < last) {
                    const double *ga = g + (size_t)(3 * (last - 1 - i)) * cols;
                    const double *gb = g + (size_t)(3 * (last - 1 - j)) * cols;
                    acc = h[(size_t)(i + 1) * cols + j + 1] /* S(i+1, j+1); 0 at j+1 = N-1 */
                        + qa * ga[0] * gb[0] + qad * ga[cols] * gb[cols];
                }
                h[(size_t)i * cols + j] = acc;
            }
        }
    }
    for (int j = 0; j < cols; j++) {
        /* P g_j, g_j the terminal block's column j */
        double pg0 = pt[0] * t0[j] + pt[1] * t1[j] + pt[2] * t2[j];
        double pg1 = pt[3] * t0[j] + pt[4] * t1[j] + pt[5] * t2[j];
        double pg2 = pt[6] * t0[j] + pt[7] * t1[j] + pt[8] * t2[j];
        for (int i = 0; i <= j; i++) {
            double acc = t0[i] * pg0 + t1[i] * pg1 + t2[i] * pg2;
            if (stages == 1) {
                acc += h[(size_t)i * cols + j];
            } else {
                for (int s = j; s < last; s++) {
                    const double *r0 = g + (size_t)(3 * s) * cols, *r1 = r0 + cols;
                    acc += qa * r0[i] * r0[j] + qad * r1[i] * r1[j];
                }
            }
            h[(size_t)i * cols + j] = 2.0 * acc;
        }
        double acc = pg0 * dxn[0] + pg1 * dxn[1] + pg2 * dxn[2];
        for (int s = j; s < last; s++) {
            const double *r0 = g + (size_t)(3 * s) * cols, *r1 = r0 + cols;
            acc += qa * r0[j] * (xf[3 * s] - xr[3 * s])
                 + qad * r1[j] * (xf[3 * s + 1] - xr[3 * s + 1]);
        }
        f[j] = 2.0 * acc;
    }
    for (int j = 0; j < cols; j++) { /* the lower triangle, then r_du on the diagonal */
        for (int i = 0; i < j; i++)
            h[(size_t)j * cols + i] = h[(size_t)i * cols + j];
        h[(size_t)j * cols + j] += k->r2;
    }
    double c0 = dxn[0] * pdx[0] + dxn[1] * pdx[1] + dxn[2] * pdx[2];
    for (int s = 0; s < last; s++) {
        double d0 = xf[3 * s] - xr[3 * s], d1 = xf[3 * s + 1] - xr[3 * s + 1];
        c0 += qa * d0 * d0 + qad * d1 * d1;
    }
    k->c0 = c0;
    /* The rows of A below the cumulative-sum rows (constant): alpha_i, alpha_dot_i of G. */
    for (int s = 0; s < n; s++) {
        memcpy(am + (size_t)(n + 2 * s) * cols, g + (size_t)(3 * s) * cols, sizeof(double) * cols);
        memcpy(am + (size_t)(n + 2 * s + 1) * cols, g + (size_t)(3 * s + 1) * cols,
               sizeof(double) * cols);
    }
    const double u0 = xi0[2];
    for (int i = 0; i < n; i++) {
        bl[n + i] = -k->u_max - u0;
        bu[n + i] = k->u_max - u0;
    }
    for (int s = 0; s < n; s++) {
        for (int r = 0; r < 2; r++) {
            bl[2 * n + 2 * s + r] = -k->y_max[r] - xf[3 * s + r];
            bu[2 * n + 2 * s + r] = k->y_max[r] - xf[3 * s + r];
        }
    }
    return c0;
}

/* The plan pred ((N+1) x 3, row 0 = xi0) = xf + G x, the sparse QP's objective at it (slacks
 * at their optimal values) into *cost and the largest slack max(|y| - y_max, 0) into *smax,
 * as DaqpCondensedQp.solve. */
static void do_extract(MpcKernel *k, const double *x, double *pred, const double *xi0,
                       double *cost_out, double *smax_out)
{
    const int n = k->n;
    const double *g = BUF(k, B_GM), *xf = BUF(k, B_XF), *xr = BUF(k, B_XR), *pt = BUF(k, B_WTERM);
    const int cols = n;
    pred[0] = xi0[0];
    pred[1] = xi0[1];
    pred[2] = xi0[2];
    double cost = 0.0, ssum = 0.0, ssq = 0.0, smax = 0.0;
    for (int s = 0; s < n; s++) {
        double *out = pred + 3 * (s + 1);
        for (int r = 0; r < 3; r++) {
            const double *row = g + (size_t)(3 * s + r) * cols;
            double acc = 0.0;
            for (int j = 0; j <= s; j++)
                acc += row[j] * x[j];
            out[r] = acc + xf[3 * s + r];
        }
        for (int r = 0; r < 2; r++) {
            double v = fabs(out[r]) - k->y_max[r];
            double sl = v > 0.0 ? v : 0.0;
            ssum += sl;
            ssq += sl * sl;
            if (sl > smax)
                smax = sl;
        }
        double d0 = out[0] - xr[3 * s], d1 = out[1] - xr[3 * s + 1], d2 = out[2] - xr[3 * s + 2];
        if (s < n - 1) {
            cost += k->qa * d0 * d0 + k->qad * d1 * d1;
        } else {
            cost += d0 * (pt[0] * d0 + pt[1] * d1 + pt[2] * d2)
                  + d1 * (pt[3] * d0 + pt[4] * d1 + pt[5] * d2)
                  + d2 * (pt[6] * d0 + pt[7] * d1 + pt[8] * d2);
        }
    }
    double xx = 0.0;
    for (int j = 0; j < n; j++)
        xx += x[j] * x[j];
    *cost_out = cost + 0.5 * k->r2 * xx + k->rho * (ssum + ssq);
    *smax_out = smax;
}

static int get_plan(MpcKernel *k, PyObject *obj, Py_buffer *view, const double **plan)
{
    *plan = NULL;
    if (obj == Py_None)
        return 0;
    if (take_buffer(obj, view, 3 * (Py_ssize_t)(k->n + 1), "plan", 0) < 0)
        return -1;
    *plan = (const double *)view->buf;
    return 1;
}

/* linearise(alpha0, w, plan) -> k (1, N, or -1: a stage needs the matrix exponential) */
static PyObject *kernel_linearise(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "linearise(alpha0, w, plan) takes 3 arguments");
        return NULL;
    }
    double v[2];
    if (get_doubles(args, 2, v) < 0)
        return NULL;
    Py_buffer pv;
    const double *plan;
    int held = get_plan(k, args[2], &pv, &plan);
    if (held < 0)
        return NULL;
    int result = do_linearise(k, v[0], v[1], plan);
    if (held)
        PyBuffer_Release(&pv);
    return PyLong_FromLong(result);
}

/* condense(k, alpha0, alpha_dot0, u0) -> c0 */
static PyObject *kernel_condense(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "condense(k, alpha0, alpha_dot0, u0) takes 4 arguments");
        return NULL;
    }
    long stages = PyLong_AsLong(args[0]);
    if (stages == -1 && PyErr_Occurred())
        return NULL;
    double xi0[3];
    if (get_doubles(args + 1, 3, xi0) < 0)
        return NULL;
    if (stages != 1 && stages != k->n) {
        PyErr_Format(PyExc_ValueError, "k=%ld is invalid: must be 1 or N=%d", stages, k->n);
        return NULL;
    }
    return PyFloat_FromDouble(do_condense(k, (int)stages, xi0));
}

/* extract(x, pred, alpha0, alpha_dot0, u0) -> (cost, largest slack) */
static PyObject *kernel_extract(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "extract(x, pred, alpha0, alpha_dot0, u0) takes 5 "
                                         "arguments");
        return NULL;
    }
    double xi0[3], cost, smax;
    if (get_doubles(args + 2, 3, xi0) < 0)
        return NULL;
    Py_buffer xv, pv;
    if (take_buffer(args[0], &xv, k->n, "x", 0) < 0)
        return NULL;
    if (take_buffer(args[1], &pv, 3 * (Py_ssize_t)(k->n + 1), "pred", 1) < 0) {
        PyBuffer_Release(&xv);
        return NULL;
    }
    do_extract(k, (const double *)xv.buf, (double *)pv.buf, xi0, &cost, &smax);
    PyBuffer_Release(&xv);
    PyBuffer_Release(&pv);
    return Py_BuildValue("(dd)", cost, smax);
}

/* bind(model, kw_warm, kw_cold): DAQP's set-up Model and the keyword arguments of its update()
 * for a warm start (the working set kept) and a cold one (sense reset). */
static PyObject *kernel_bind(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3 || !PyDict_Check(args[1]) || !PyDict_Check(args[2])) {
        PyErr_SetString(PyExc_TypeError, "bind(model, kw_warm, kw_cold): two dicts");
        return NULL;
    }
    PyObject *update = PyObject_GetAttrString(args[0], "update");
    if (update == NULL)
        return NULL;
    PyObject *solve = PyObject_GetAttrString(args[0], "solve");
    if (solve == NULL) {
        Py_DECREF(update);
        return NULL;
    }
    PyObject *no_args = PyTuple_New(0);
    if (no_args == NULL) {
        Py_DECREF(update);
        Py_DECREF(solve);
        return NULL;
    }
    kernel_unbind(k);
    k->update = update;
    k->solve = solve;
    k->no_args = no_args;
    Py_INCREF(args[1]);
    k->kw_warm = args[1];
    Py_INCREF(args[2]);
    k->kw_cold = args[2];
    Py_RETURN_NONE;
}

/* attach(model, path) -> '' (DAQP's C functions in use from now on) or why not (nothing
 * changed): the bound Model (after its setup), the path of the loaded daqp module. */
static PyObject *kernel_attach(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyUnicode_Check(args[1])) {
        PyErr_SetString(PyExc_TypeError, "attach(model, path): the Model and a str");
        return NULL;
    }
    if (k->update == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "attach() before bind()");
        return NULL;
    }
    PyObject *model = args[0];
    PyTypeObject *tp = Py_TYPE(model);
    if (strcmp(tp->tp_name, "daqp.Model") != 0 || tp->tp_basicsize < (Py_ssize_t)sizeof(DaqpModelHead))
        return PyUnicode_FromFormat("not a daqp.Model of the known layout (%s, %zd bytes)",
                                    tp->tp_name, tp->tp_basicsize);
    /* the cold-start sense: kw_cold['sense'], int32, 4N */
    PyObject *sense = PyDict_GetItemString(k->kw_cold, "sense");
    Py_buffer sv;
    if (sense == NULL || PyObject_GetBuffer(sense, &sv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return PyUnicode_FromString("bind()'s kw_cold has no sense array");
    }
    int sense_ok = sv.itemsize == 4 && sv.len == 16 * (Py_ssize_t)k->n && sv.format &&
                   (strcmp(sv.format, "i") == 0 || strcmp(sv.format, "<i") == 0 ||
                    strcmp(sv.format, "=i") == 0);
    int *sense0 = (int *)sv.buf;
    PyBuffer_Release(&sv); /* kw_cold keeps the array alive while bound */
    if (!sense_ok)
        return PyUnicode_FromString("the sense array is not int32 of 4N items");
    const DaqpModelHead *head = (const DaqpModelHead *)model;
    const DaqpWorkHead *work = head->work;
    const DaqpProblem *qp = &head->qp;
    const int n = k->n;
    if (work == NULL || work->qp != qp)
        return PyUnicode_FromString("the Model's workspace does not point at its problem "
                                    "(not set up, or another layout)");
    if (work->n != n || work->m != 4 * n || work->ms != n || qp->n != n || qp->m != 4 * n ||
        qp->ms != n || qp->nh != 0 || qp->problem_type != 0)
        return PyUnicode_FromString("the Model's sizes are not this QP's");
    if (qp->h != BUF(k, B_H) || qp->f != BUF(k, B_F) || qp->a != BUF(k, B_A) ||
        qp->bupper != BUF(k, B_BU) || qp->blower != BUF(k, B_BL))
        return PyUnicode_FromString("the Model does not read this kernel's arrays");
    /* (its sense: bind()'s array after setup(), the workspace's own after a warm update()) */
    const char *path = PyUnicode_AsUTF8(args[1]);
    if (path == NULL)
        return NULL;
    void *lib = dlopen(path, RTLD_NOW | RTLD_NOLOAD);
    if (lib == NULL)
        return PyUnicode_FromFormat("dlopen(%s) of the loaded module failed", path);
    daqp_update_fn upd = (daqp_update_fn)dlsym(lib, "daqp_update_ldp");
    daqp_solve_fn sol = (daqp_solve_fn)dlsym(lib, "daqp_solve");
    if (upd == NULL || sol == NULL) {
        dlclose(lib);
        return PyUnicode_FromString("the daqp module exports no daqp_update_ldp / daqp_solve");
    }
    double *x = PyMem_Malloc(sizeof(double) * (size_t)n);
    if (x == NULL) {
        dlclose(lib);
        return PyErr_NoMemory();
    }
    kernel_detach(k);
    k->lib = lib;
    k->daqp_update = upd;
    k->daqp_solve = sol;
    k->sense0 = sense0;
    k->x = x;
    k->unconstrained = 1;
    Py_INCREF(model);
    k->model = model;
    return PyUnicode_FromString("");
}

/* DAQP's update and solve in C on the attached workspace, as Model.update(H, f, A, bupper,
 * blower[, sense]) and Model.solve() do; into *res (res->x = k->x). A warm start keeps the
 * workspace's constraint states (Model.update points the problem's sense at them and marks
 * it updated, which copies them onto themselves: the same). */
static void direct_solve(MpcKernel *k, int warm, int unconstrained, DaqpResult *res)
{
    DaqpModelHead *head = (DaqpModelHead *)k->model;
    int mask = UPD_RINV | UPD_M | UPD_V | UPD_D;
    if (unconstrained)
        mask |= UPD_UNCONSTRAINED;
    if (!warm) {
        head->qp.sense = k->sense0;
        mask |= UPD_SENSE;
    }
    k->daqp_update(mask, head->work, &head->qp); /* its flag, like Model.update's, unused */
    memset(res, 0, sizeof(*res));
    res->x = k->x;
    res->lam = NULL;
    k->daqp_solve(res, head->work);
}

/* direct(warm, unconstrained) -> (flag, iterations, x): one direct update + solve on the
 * current data (the attach self-test of belt_core, and tests). */
static PyObject *kernel_direct(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "direct(warm, unconstrained) takes 2 arguments");
        return NULL;
    }
    if (k->model == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "direct() before attach()");
        return NULL;
    }
    int warm = PyObject_IsTrue(args[0]), unc = PyObject_IsTrue(args[1]);
    if (warm < 0 || unc < 0)
        return NULL;
    DaqpResult res;
    direct_solve(k, warm, unc, &res);
    PyObject *x = PyTuple_New(k->n);
    if (x == NULL)
        return NULL;
    for (int j = 0; j < k->n; j++) {
        PyObject *v = PyFloat_FromDouble(k->x[j]);
        if (v == NULL) {
            Py_DECREF(x);
            return NULL;
        }
        PyTuple_SET_ITEM(x, j, v);
    }
    return Py_BuildValue("(iiN)", res.exitflag, res.iter, x);
}

/* detach(): back to the Model's Python methods */
static PyObject *kernel_detach_m(MpcKernel *k, PyObject *unused)
{
    (void)unused;
    kernel_detach(k);
    Py_RETURN_NONE;
}

static PyObject *kernel_get_attached(MpcKernel *k, void *closure)
{
    (void)closure;
    return PyBool_FromLong(k->model != NULL);
}

static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* One step's outcome (step_core) */
typedef struct {
    long flag, its;
    double own, du0, cost, smax;
} StepOut;

/* The whole step: linearise (about xi0, or with a plan along it), condense, DAQP's update and
 * solve (its C functions when attached, else the bound Model's methods; timed as `own` like
 * the reference times them), and on success (flag > 0, finite x) the plan into pred (N+1
 * rows), its cost and largest slack (du0, cost, slack nan when not solved or x not finite).
 * v = {alpha0, alpha_dot0, u0, w}. Returns 0, 1 when a stage needs the matrix exponential
 * (nothing solved: the caller runs the reference step), -1 with an exception set. */
static int step_core(MpcKernel *k, const double v[4], const double *plan, int warm,
                     double *pred, StepOut *out)
{
    int stages = do_linearise(k, v[0], v[3], plan);
    if (stages < 0)
        return 1;
    const double xi0[3] = {v[0], v[1], v[2]};
    do_condense(k, stages, xi0);
    out->du0 = out->cost = out->smax = NAN;
    double t0 = now_s();
    const double *x;
    PyObject *res = NULL;
    Py_buffer xv;
    int held = 0;
    if (k->model != NULL) {
        DaqpResult dr;
        direct_solve(k, warm, k->unconstrained, &dr);
        out->own = now_s() - t0;
        out->flag = dr.exitflag;
        out->its = dr.iter;
        x = k->x;
    } else {
        PyObject *r = PyObject_Call(k->update, k->no_args, warm ? k->kw_warm : k->kw_cold);
        if (r == NULL)
            return -1;
        Py_DECREF(r);
        res = PyObject_Call(k->solve, k->no_args, NULL);
        if (res == NULL)
            return -1;
        out->own = now_s() - t0;
        if (!PyTuple_Check(res) || PyTuple_GET_SIZE(res) < 4) {
            Py_DECREF(res);
            PyErr_SetString(PyExc_TypeError, "DAQP's solve() did not return (x, fval, flag, info)");
            return -1;
        }
        out->flag = PyLong_AsLong(PyTuple_GET_ITEM(res, 2));
        if (out->flag == -1 && PyErr_Occurred()) {
            Py_DECREF(res);
            return -1;
        }
        PyObject *info = PyTuple_GET_ITEM(res, 3);
        PyObject *its_obj = PyDict_Check(info) ? PyDict_GetItemString(info, "iterations") : NULL;
        out->its = its_obj ? PyLong_AsLong(its_obj) : -1;
        if (out->its == -1 && PyErr_Occurred()) {
            Py_DECREF(res);
            return -1;
        }
        x = NULL;
        if (out->flag > 0) {
            if (take_buffer(PyTuple_GET_ITEM(res, 0), &xv, k->n, "x", 0) < 0) {
                Py_DECREF(res);
                return -1;
            }
            held = 1;
            x = (const double *)xv.buf;
        }
    }
    if (out->flag > 0) {
        int finite = 1;
        for (int j = 0; j < k->n; j++)
            finite &= isfinite(x[j]) != 0;
        if (finite) { /* else du0 stays nan: the caller's failed-solve branch */
            out->du0 = x[0];
            do_extract(k, x, pred, xi0, &out->cost, &out->smax);
        }
    }
    if (held)
        PyBuffer_Release(&xv);
    Py_XDECREF(res);
    return 0;
}

/* step(alpha0, alpha_dot0, u0, w, plan, warm, pred) -> None when a stage needs the matrix
 * exponential (the caller runs the reference step), else (flag, iterations, own, du0, cost,
 * slack) of step_core, the plan in pred. */
static PyObject *kernel_step(MpcKernel *k, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError,
                        "step(alpha0, alpha_dot0, u0, w, plan, warm, pred) takes 7 arguments");
        return NULL;
    }
    if (k->update == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "step() before bind()");
        return NULL;
    }
    double v[4];
    if (get_doubles(args, 4, v) < 0)
        return NULL;
    int warm = PyObject_IsTrue(args[5]);
    if (warm < 0)
        return NULL;
    Py_buffer plv, prv;
    const double *plan;
    int held = get_plan(k, args[4], &plv, &plan);
    if (held < 0)
        return NULL;
    if (take_buffer(args[6], &prv, 3 * (Py_ssize_t)(k->n + 1), "pred", 1) < 0) {
        if (held)
            PyBuffer_Release(&plv);
        return NULL;
    }
    StepOut o;
    int rc = step_core(k, v, plan, warm, (double *)prv.buf, &o);
    if (held)
        PyBuffer_Release(&plv);
    PyBuffer_Release(&prv);
    if (rc < 0)
        return NULL;
    if (rc > 0)
        Py_RETURN_NONE;
    return Py_BuildValue("(lldddd)", o.flag, o.its, o.own, o.du0, o.cost, o.smax);
}

/* ------------------------------------------------------------------ the headless closed loop
 *
 * closed_loop(kern, rk4, consts, st, ist, xs, us, cf, its, noise, plan0, plan1) -> why:
 * belt_core.simulate's loop (its docstring has it) from tick ist[L_K] on, in C where it can
 * be. The plant ticks always run here (rk4_core, the PlantSim step: actuator saturation, time
 * from the tick count). A control instant runs here only with a fused MPC kernel and only its
 * common case, MpcController.compute's fast path with a solved QP: state plausible, the QP set
 * up (bound), no stage needing the matrix exponential, DAQP solved with a finite x. Then
 * the command is min(max(du0, -du_max), du_max) on the clipped u_prev, saturated, the plan
 * kept for the next step, the row recorded (the slack below slack_tol as 0). Anything else
 * returns to Python before the step (L_CONTROL: Python runs the whole control step, then
 * calls again with ist[L_DONE] = 1) or, for a QP that DAQP did not solve, after it (L_FINISH:
 * the outcome in st and ist, Python finishes the step through the controller's fallback).
 * The command acting at tick k is that of the latest control step j with j m + delay <= k
 * (u = 0 before the first acts): the simulate loop's in-flight queue.
 *
 * kern: an MpcKernel or None (every control step in Python); rk4: rk4_args's tuple;
 * consts: (t0, dt, the actuator's u_max, the controller model's u_max, du_max, w, slack_tol,
 * m (0: open loop, no control instants), delay, warm_start, trajectory);
 * st (float64, L_NST), ist (int64, L_NIST): the loop's state between calls;
 * xs (K+1, 2), us (K+1): x_k and the applied torque; cf (J, 7): t, y0, y1, u, du, wall time
 * and slack of control step j; its (J, int64) its iterations; noise (J, 2) or None: the
 * measurement noise of control step j; plan0, plan1 ((N+1, 3), or None without kern): the
 * plan buffers (ist[L_PLAN]: which one holds the plan, -1 none). */
enum { L_DONE_ALL = 0, L_CONTROL = 1, L_FINISH = 2 };
enum { L_K, L_DONE, L_PLAN, L_PLAN_AGE, L_WARM, L_LAST_C, L_FLAG, L_ITS, L_NIST };
enum { L_A, L_V, L_U, L_OWN, L_DU0, L_COST, L_SLACK, L_XI0, L_XI1, L_XI2, L_UPREV, L_NST = 11 };

static PyTypeObject MpcKernelType;

static int take_int64(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@')
        f++;
    if (view->itemsize != 8 || !(strcmp(f, "q") == 0 || strcmp(f, "l") == 0)) {
        PyErr_Format(PyExc_TypeError, "%s must be an int64 array", name);
        PyBuffer_Release(view);
        return -1;
    }
    if (view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must have %zd elements, not %zd", name, count,
                     view->len / 8);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static inline double clip(double u, double lim)
{
    return u > lim ? lim : (u < -lim ? -lim : u);
}

static PyObject *closed_loop(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "closed_loop takes 12 arguments");
        return NULL;
    }
    MpcKernel *kern = NULL;
    if (args[0] != Py_None) {
        if (!PyObject_TypeCheck(args[0], &MpcKernelType)) {
            PyErr_SetString(PyExc_TypeError, "kern must be an MpcKernel or None");
            return NULL;
        }
        kern = (MpcKernel *)args[0];
        if (kern->update == NULL) {
            PyErr_SetString(PyExc_RuntimeError, "closed_loop() with a kernel before bind()");
            return NULL;
        }
    }
    if (!PyTuple_Check(args[1]) || PyTuple_GET_SIZE(args[1]) != 15 || !PyTuple_Check(args[2]) ||
        PyTuple_GET_SIZE(args[2]) != 11) {
        PyErr_SetString(PyExc_TypeError, "rk4 must be a 15-tuple and consts an 11-tuple");
        return NULL;
    }
    Rk4Args r;
    if (parse_rk4_args(&PyTuple_GET_ITEM(args[1], 0), &r) < 0)
        return NULL;
    double cd[7];
    long ci[4];
    if (get_doubles(&PyTuple_GET_ITEM(args[2], 0), 7, cd) < 0)
        return NULL;
    for (int i = 0; i < 4; i++) {
        ci[i] = PyLong_AsLong(PyTuple_GET_ITEM(args[2], 7 + i));
        if (ci[i] == -1 && PyErr_Occurred())
            return NULL;
    }
    const double t0 = cd[0], dt = cd[1], u_act = cd[2], u_max = cd[3], du_max = cd[4];
    const double w = cd[5], slack_tol = cd[6];
    const long m = ci[0], delay = ci[1];
    const int warm_start = ci[2] != 0, traj = ci[3] != 0, control = m > 0;
    if (m < 0 || delay < 0) {
        PyErr_SetString(PyExc_ValueError, "m (0: open loop) and delay must be >= 0");
        return NULL;
    }
    Py_buffer v_st, v_ist, v_xs, v_us, v_cf, v_its, v_noise, v_p0, v_p1;
    int n_views = 0;
    Py_buffer *views[9];
    PyObject *result = NULL;
#define TAKE(call, view)         \
    do {                         \
        if ((call) < 0)          \
            goto done;           \
        views[n_views++] = view; \
    } while (0)
    TAKE(take_buffer(args[3], &v_st, L_NST, "st", 1), &v_st);
    TAKE(take_int64(args[4], &v_ist, L_NIST, "ist"), &v_ist);
    if (PyObject_GetBuffer(args[6], &v_us, PyBUF_C_CONTIGUOUS) < 0)
        goto done;
    const Py_ssize_t n_ticks = v_us.len / 8 - 1;
    PyBuffer_Release(&v_us);
    if (n_ticks < 1) {
        PyErr_SetString(PyExc_ValueError, "us must have K + 1 >= 2 elements");
        goto done;
    }
    const Py_ssize_t n_ctrl = control ? (n_ticks + m - 1) / m : 0;
    TAKE(take_buffer(args[5], &v_xs, 2 * (n_ticks + 1), "xs", 1), &v_xs);
    TAKE(take_buffer(args[6], &v_us, n_ticks + 1, "us", 1), &v_us);
    TAKE(take_buffer(args[7], &v_cf, 7 * n_ctrl, "cf", 1), &v_cf);
    TAKE(take_int64(args[8], &v_its, n_ctrl, "its"), &v_its);
    const double *noise = NULL;
    if (args[9] != Py_None) {
        TAKE(take_buffer(args[9], &v_noise, 2 * n_ctrl, "noise", 0), &v_noise);
        noise = (const double *)v_noise.buf;
    }
    double *plans[2] = {NULL, NULL};
    if (kern != NULL) {
        const Py_ssize_t np_ = 3 * (Py_ssize_t)(kern->n + 1);
        TAKE(take_buffer(args[10], &v_p0, np_, "plan0", 1), &v_p0);
        TAKE(take_buffer(args[11], &v_p1, np_, "plan1", 1), &v_p1);
        plans[0] = (double *)v_p0.buf;
        plans[1] = (double *)v_p1.buf;
    }
#undef TAKE
    double *st = (double *)v_st.buf, *xs = (double *)v_xs.buf, *us = (double *)v_us.buf;
    double *cf = (double *)v_cf.buf;
    long long *ist = (long long *)v_ist.buf, *its = (long long *)v_its.buf;
    double a = st[L_A], v = st[L_V], u_app = st[L_U];
    long why = L_DONE_ALL;
    Py_ssize_t k = (Py_ssize_t)ist[L_K];
    if (k < 0 || k > n_ticks) {
        PyErr_SetString(PyExc_ValueError, "ist[k] is out of range");
        goto done;
    }
    for (; k < n_ticks; k++) {
        const double t = t0 + (double)k * dt; /* PlantSim: t0 + ticks * dt */
        if (control && k % m == 0 && !ist[L_DONE]) {
            const Py_ssize_t j = k / m;
            why = L_CONTROL;
            if (kern == NULL)
                break;
            const double y0 = noise ? a + noise[2 * j] : a;
            const double y1 = noise ? v + noise[2 * j + 1] : v;
            if (!(fabs(y0) <= 1e6 && fabs(y1) <= 1e6) || !isfinite(u_app))
                break; /* compute()'s checks: Python reports it */
            const double u_prev = u_app, u0 = clip(u_prev, u_max);
            const int cur = (int)ist[L_PLAN];
            const double *plan = (traj && cur >= 0 && ist[L_PLAN_AGE] == 0 && kern->n > 1)
                                     ? plans[cur] : NULL;
            double *pred = plans[cur == 0 ? 1 : 0];
            const double vv[4] = {y0, y1, u0, w};
            const double tw = now_s();
            StepOut o;
            int rc = step_core(kern, vv, plan, ist[L_WARM] && warm_start, pred, &o);
            if (rc < 0)
                goto done;
            if (rc > 0)
                break; /* the matrix exponential: Python runs the reference step */
            if (o.flag <= 0 || o.du0 != o.du0) { /* not solved: Python's fallback */
                st[L_OWN] = o.own;
                st[L_XI0] = y0;
                st[L_XI1] = y1;
                st[L_XI2] = u0;
                st[L_UPREV] = u_prev;
                ist[L_FLAG] = o.flag;
                ist[L_ITS] = o.its;
                why = L_FINISH;
                break;
            }
            ist[L_WARM] = 1;
            const double slack = o.smax <= slack_tol ? 0.0 : o.smax;
            const double du = o.du0 < -du_max ? -du_max : (o.du0 > du_max ? du_max : o.du0);
            const double u = clip(u0 + du, u_max);
            ist[L_PLAN] = cur == 0 ? 1 : 0;
            ist[L_PLAN_AGE] = 0;
            ist[L_LAST_C] = 1;
            ist[L_ITS] = o.its;
            st[L_OWN] = o.own;
            st[L_DU0] = o.du0;
            st[L_COST] = o.cost;
            st[L_SLACK] = slack;
            double *row = cf + 7 * j;
            row[0] = t;
            row[1] = y0;
            row[2] = y1;
            row[3] = u;
            row[4] = u - u_prev;
            row[5] = now_s() - tw;
            row[6] = slack;
            its[j] = o.its;
            why = L_DONE_ALL;
        }
        ist[L_DONE] = 0;
        double u_hold = 0.0; /* SAFE_TORQUE until the first command acts */
        if (control && k >= delay)
            u_hold = cf[7 * ((k - delay) / m) + 3];
        u_app = isfinite(u_hold) ? clip(u_hold, u_act) : 0.0; /* PlantSim.actuate */
        rk4_core(&r, t, &a, &v, u_app);
        xs[2 * (k + 1)] = a;
        xs[2 * (k + 1) + 1] = v;
        us[k] = u_app;
    }
    if (k == n_ticks) {
        us[n_ticks] = u_app;
        why = L_DONE_ALL;
    }
    ist[L_K] = k;
    st[L_A] = a;
    st[L_V] = v;
    st[L_U] = u_app;
    result = PyLong_FromLong(why);
done:
    for (int i = 0; i < n_views; i++)
        PyBuffer_Release(views[i]);
    return result;
}

static PyObject *kernel_get_c0(MpcKernel *k, void *closure)
{
    (void)closure;
    return PyFloat_FromDouble(k->c0);
}

static PyMethodDef kernel_methods[] = {
    {"linearise", (PyCFunction)(void (*)(void))kernel_linearise, METH_FASTCALL,
     "linearise(alpha0, w, plan) -> k (1, N, or -1: a stage needs the matrix exponential)"},
    {"condense", (PyCFunction)(void (*)(void))kernel_condense, METH_FASTCALL,
     "condense(k, alpha0, alpha_dot0, u0) -> c0, the constant part of the cost"},
    {"extract", (PyCFunction)(void (*)(void))kernel_extract, METH_FASTCALL,
     "extract(x, pred, alpha0, alpha_dot0, u0) -> (cost, largest slack)"},
    {"bind", (PyCFunction)(void (*)(void))kernel_bind, METH_FASTCALL,
     "bind(model, kw_warm, kw_cold): DAQP's Model and its update() keywords"},
    {"attach", (PyCFunction)(void (*)(void))kernel_attach, METH_FASTCALL,
     "attach(model, path) -> '' (step() calls DAQP's C functions on the bound Model's "
     "workspace from now on) or why not"},
    {"direct", (PyCFunction)(void (*)(void))kernel_direct, METH_FASTCALL,
     "direct(warm, unconstrained) -> (flag, iterations, x): one update + solve in C"},
    {"detach", (PyCFunction)kernel_detach_m, METH_NOARGS,
     "detach(): step() calls the Model's Python methods again"},
    {"step", (PyCFunction)(void (*)(void))kernel_step, METH_FASTCALL,
     "step(alpha0, alpha_dot0, u0, w, plan, warm, pred) -> None or (flag, iterations, own, "
     "du0, cost, slack)"},
    {NULL, NULL, 0, NULL}};

static PyGetSetDef kernel_getset[] = {
    {"c0", (getter)kernel_get_c0, NULL, "constant part of the cost of the last condense()", NULL},
    {"attached", (getter)kernel_get_attached, NULL, "whether step() calls DAQP in C", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject MpcKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "belt_native._kernels.MpcKernel",
    .tp_basicsize = sizeof(MpcKernel),
    .tp_dealloc = (destructor)kernel_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "MpcKernel(N, euler, ts, omega0_sq, k2, k3, c, b, q_alpha, q_alpha_dot, 2 r_du, "
              "u_max, alpha_max, alpha_dot_max, rho, w_term, xi_ref, a_d, b_d, e_d, g, xf, h, "
              "f, a, b_lower, b_upper): the condensed QP's kernels on these float64 arrays",
    .tp_methods = kernel_methods,
    .tp_getset = kernel_getset,
    .tp_init = (initproc)kernel_init,
    .tp_new = PyType_GenericNew,
};

static PyMethodDef module_methods[] = {
    {"closed_loop", (PyCFunction)(void (*)(void))closed_loop, METH_FASTCALL,
     "closed_loop(kern, rk4, consts, st, ist, xs, us, cf, its, noise, plan0, plan1) -> why "
     "(0 done, 1 a control step for Python, 2 a failed solve for Python to finish)"},
    {"rk4_hold", (PyCFunction)(void (*)(void))rk4_hold, METH_FASTCALL,
     "rk4_hold(t, a, v, u, dt, substeps, d, mu, omega0_sq, k2, k3, b, b_load, disturbed, amp, "
     "freq, phase, load_torque, load_time) -> (a, v)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "belt_native._kernels",
    "Compiled kernels of beltdrive's control loop (see belt_native).", -1, module_methods,
    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kernels(void)
{
    if (PyType_Ready(&MpcKernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module_def);
    if (m == NULL)
        return NULL;
    if (PyModule_AddStringConstant(m, "SOURCE_SHA256", BELT_KERNELS_SHA256) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&MpcKernelType);
    if (PyModule_AddObject(m, "MpcKernel", (PyObject *)&MpcKernelType) < 0) {
        Py_DECREF(&MpcKernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
