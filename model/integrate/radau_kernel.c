/* The simplified Newton iteration of Radau IIA on the impact stage (3.19)-(3.37), compiled.

   Loaded by model/integrate/kernel.py through ctypes; model/integrate/radau.py
   (CompiledBackend) calls it when it is available and runs its numpy code otherwise. The
   arithmetic is that of NumpyBackend._newton and ImpactSystem.rhs, and the Wagner condition
   (3.37) is `contact_speed` below, the mirror of model/dynamics/wagner.py (compared by
   tests/test_kernel.py), with one change: the iteration matrices
   mu/h I - J are not factorised as 2N x 2N matrices. J is the linear part L/a' plus a rank
   one term (impact.py, `jacobian`):

       J = [[0, M0^-1], [-K/alpha, 0]] / a' - u g^T,      u = (dy/dt) / a'^2,  g = grad a'

   so with s = mu/h the system (s I - L/a') x = r reduces to the N x N system

       (s^2 a'^2 M0 + K/alpha) x_b = a' r_q + s a'^2 M0 r_b,    x_q = a' M0 (s x_b - r_b)

   and the rank-one term is added by Sherman-Morrison. This is 8x fewer flops than the
   2N x 2N factorisation, and every call is a loop over small arrays with no interpreter in
   it: on these 20 x 20 problems the numpy version spends most of its time in call overhead.

   With an entry motion (docs/physics.md "Entry motion", M.7) the unknowns are y = (b, p, t),
   n = 2N + 1: the stage right-hand sides take b' and v from the momenta (M21) (free drop:
   one more Cholesky solve and two dot products; prescribed speed: v(t) from its cubic
   pieces), and the linear part gains the t column wt with M0 = G^-1 (M23). Its t row is
   zero, so x_t = r_t / s and the same N x N elimination runs with r_b + wt x_t / a' in place
   of r_b; Sherman-Morrison then works on vectors of length 2N + 1. At constant speed every
   operation is the one it was before the motions existed (NULL motion, n = 2N).

   Arrays are row-major (C order), complex numbers are numpy's complex128 (two doubles).
   Every function returns 0 on success; the caller checks shapes and dtypes. */

#include <complex.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef double complex cplx;

#define PI_4 0.78539816339744830962
#define PI 3.14159265358979323846

static double cabs1(cplx z) { return fabs(creal(z)) + fabs(cimag(z)); }

/* (3.37), (M9): num = v - Q.bdot and den = pi/4 + Q'.b (dynamics/wagner.py contact_speed;
   v = 1 at constant speed). */
static void contact_speed(int N, const double *b, const double *bdot, const double *Q,
                          const double *dQ, double v, double *num, double *den)
{
    double nu = v, de = PI_4;
    for (int r = 0; r < N; r++) { nu -= Q[r] * bdot[r]; de += dQ[r] * b[r]; }
    *num = nu;
    *den = de;
}

/* contact_speed at K points (rows of K x N arrays, speeds v (K), 1 if v is NULL), for the
   test against the Python one. */
int wagner(int K, int N, const double *b, const double *bdot, const double *Q,
           const double *dQ, const double *v, double *num, double *den)
{
    for (int k = 0; k < K; k++) {
        size_t o = (size_t)k * N;
        contact_speed(N, b + o, bdot + o, Q + o, dQ + o, v ? v[k] : 1.0, num + k, den + k);
    }
    return 0;
}

/* The entry motion (model/dynamics/motion.py BoundMotion, ImpactSystem.compiled_inputs), as
   kernel.py's MotionArrays fills it (a ctypes Structure of this layout): kind (1 free drop,
   2 prescribed speed), the number of pieces np, whether the last piece goes on past its end,
   mu, G, v_c, t_c, 2 pi / gamma, and pointers to the np + 1 breaks and np x 4 coefficients
   c0..c3 of the prescribed speed v(t) = c0 + c1 s + c2 s^2 + c3 s^3, s = t - t_i (the
   buffers of motion.Pieces themselves: an input gains a piece every communication step, and
   a copy of all of them at each would cost the run's length) and to the N values gs P.
   NULL: the constant speed of the paper, y = (b, q); otherwise y = (b, p, t). */
typedef struct {
    int kind, np, extrapolate;
    double mu, G, v_c, t_c, c2pg;
    const double *breaks, *coef;
    const double *gP;     /* gs P: the load the shell is in equilibrium with at contact */
} Motion;

enum { FREE_DROP = 1, PRESCRIBED = 2 };

/* v(t) and v'(t) of a prescribed speed (Pieces.values): the piece of the last break <= t,
   clipped to the first and the last piece, found by bisection. */
static void speed_at(const Motion *mo, double t, double *v, double *vd)
{
    int lo = 0, hi = mo->np;
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if (mo->breaks[mid] <= t) lo = mid; else hi = mid;
    }
    const double *c = mo->coef + 4 * (size_t)lo;
    double s = t - mo->breaks[lo];
    *v = c[0] + s * (c[1] + s * (c[2] + s * c[3]));
    if (vd) *vd = c[1] + s * (2.0 * c[2] + s * 3.0 * c[3]);
}

/* Whether a prescribed speed is known at t (Pieces.ensure would not need to add pieces):
   an input's or the samples' last piece goes on past its end (Pieces.extrapolate; the
   solver truncates the step there). */
static int speed_known(const Motion *mo, double t)
{
    return mo->np > 0 && (mo->extrapolate || !(t > mo->breaks[mo->np]));
}

/* speed_at for the test against the Python one (Pieces.values): v, v' at K times. */
int prescribed_speed(int K, const Motion *mot, const double *t, double *v, double *vd)
{
    Motion mo = *mot;
    if (mo.kind != PRESCRIBED || mo.np < 1) return 1;
    for (int k = 0; k < K; k++) speed_at(&mo, t[k], v + k, vd + k);
    return 0;
}

/* LU with partial pivoting in place; piv[k] is the row swapped with row k (LAPACK's getrf
   convention, 0-based). Returns k + 1 if the k-th pivot is zero. */
static int lu_factor(int n, cplx *A, int *piv)
{
    for (int k = 0; k < n; k++) {
        int p = k;
        double best = cabs1(A[k * n + k]);
        for (int i = k + 1; i < n; i++) {
            double v = cabs1(A[i * n + k]);
            if (v > best) { best = v; p = i; }
        }
        piv[k] = p;
        if (!(best > 0.0)) return k + 1;          /* zero or NaN pivot */
        if (p != k) {
            for (int j = 0; j < n; j++) {
                cplx t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t;
            }
        }
        cplx inv = 1.0 / A[k * n + k];
        for (int i = k + 1; i < n; i++) {
            cplx l = A[i * n + k] * inv;
            A[i * n + k] = l;
            if (l != 0.0) {
                const cplx *rk = A + k * n;
                cplx *ri = A + i * n;
                for (int j = k + 1; j < n; j++) ri[j] -= l * rk[j];
            }
        }
    }
    return 0;
}

static void lu_solve(int n, const cplx *LU, const int *piv, cplx *x)
{
    for (int k = 0; k < n; k++) {
        if (piv[k] != k) { cplx t = x[k]; x[k] = x[piv[k]]; x[piv[k]] = t; }
    }
    for (int i = 1; i < n; i++) {
        cplx acc = x[i];
        const cplx *ri = LU + i * n;
        for (int j = 0; j < i; j++) acc -= ri[j] * x[j];
        x[i] = acc;
    }
    for (int i = n - 1; i >= 0; i--) {
        cplx acc = x[i];
        const cplx *ri = LU + i * n;
        for (int j = i + 1; j < n; j++) acc -= ri[j] * x[j];
        x[i] = acc / ri[i];
    }
}

/* lu_solve for four systems (LU_k = LU + k ldu, piv_k = piv + k ldp, x_k = x + k ldx), the
   substitutions side by side so that their sums overlap; each the same operations in the
   same order as lu_solve's. */
static void lu_solve4(int n, const cplx *LU, const int *piv, cplx *x, size_t ldu, size_t ldp,
                      size_t ldx)
{
    const cplx *U0 = LU, *U1 = U0 + ldu, *U2 = U1 + ldu, *U3 = U2 + ldu;
    cplx *x0 = x, *x1 = x0 + ldx, *x2 = x1 + ldx, *x3 = x2 + ldx;
    for (int q = 0; q < 4; q++) {
        const int *pv = piv + q * ldp;
        cplx *xq = x + q * ldx;
        for (int k = 0; k < n; k++)
            if (pv[k] != k) { cplx t = xq[k]; xq[k] = xq[pv[k]]; xq[pv[k]] = t; }
    }
    for (int i = 1; i < n; i++) {
        size_t o = (size_t)i * n;
        cplx a0 = x0[i], a1 = x1[i], a2 = x2[i], a3 = x3[i];
        for (int j = 0; j < i; j++) {
            a0 -= U0[o + j] * x0[j]; a1 -= U1[o + j] * x1[j];
            a2 -= U2[o + j] * x2[j]; a3 -= U3[o + j] * x3[j];
        }
        x0[i] = a0; x1[i] = a1; x2[i] = a2; x3[i] = a3;
    }
    for (int i = n - 1; i >= 0; i--) {
        size_t o = (size_t)i * n;
        cplx a0 = x0[i], a1 = x1[i], a2 = x2[i], a3 = x3[i];
        for (int j = i + 1; j < n; j++) {
            a0 -= U0[o + j] * x0[j]; a1 -= U1[o + j] * x1[j];
            a2 -= U2[o + j] * x2[j]; a3 -= U3[o + j] * x3[j];
        }
        x0[i] = a0 / U0[o + i]; x1[i] = a1 / U1[o + i];
        x2[i] = a2 / U2[o + i]; x3[i] = a3 / U3[o + i];
    }
}

/* The iteration matrices of one factorisation: K systems s_k I - J, k = 0 the real one.
   With motion (wt not NULL) y = (b, p, t) has n = 2N + 1 entries and the linear part
   L = [[0, G, wt], [-K/alpha, 0, 0], [0, 0, 0]] its t column wt (ImpactSystem
   jacobian_parts); M0 is then G^-1 (M_free for a free drop, M for a prescribed speed). */
typedef struct {
    int N, K, n;         /* n = 2N, or 2N + 1 with motion */
    const cplx *LU;      /* K x N x N: s_k^2 a'^2 M0 + K/alpha, factorised */
    const int *piv;      /* K x N */
    const cplx *sv;      /* K: s_k = mu_k / h */
    const cplx *w;       /* K x n: (s_k I - L/a')^-1 u */
    const cplx *den;     /* K: 1 + g.w_k */
    const double *M0;    /* N x N */
    const double *g;     /* n */
    double adot;
    const double *wt;    /* N: the t column of L (db'/dt), NULL at constant speed */
} Iter;

/* y = A x, A real N x N (row-major), x real (matvec_real) or complex (matvec), y not aliasing
   x: four rows at a time so that their sums overlap, each summed over j in order from 0 as
   a plain loop does. One definition for both types. */
#define MATVEC(NAME, T)                                                                      \
    static void NAME(int N, const double *A, const T *x, T *y)                                \
    {                                                                                        \
        int i = 0;                                                                           \
        for (; i + 4 <= N; i += 4) {                                                         \
            const double *a0 = A + (size_t)i * N, *a1 = a0 + N, *a2 = a1 + N, *a3 = a2 + N;  \
            T c0 = 0.0, c1 = 0.0, c2 = 0.0, c3 = 0.0;                                        \
            for (int j = 0; j < N; j++) {                                                    \
                c0 += a0[j] * x[j]; c1 += a1[j] * x[j];                                      \
                c2 += a2[j] * x[j]; c3 += a3[j] * x[j];                                      \
            }                                                                                \
            y[i] = c0; y[i + 1] = c1; y[i + 2] = c2; y[i + 3] = c3;                          \
        }                                                                                    \
        for (; i < N; i++) {                                                                 \
            T c = 0.0;                                                                       \
            for (int j = 0; j < N; j++) c += A[(size_t)i * N + j] * x[j];                    \
            y[i] = c;                                                                        \
        }                                                                                    \
    }
MATVEC(matvec_real, double)
MATVEC(matvec, cplx)
#undef MATVEC

/* x = (s I - L/a')^-1 r, without the rank-one term, is linear_rhs, the LU solve of x_b and
   linear_rest; tmp has 2N entries. With the t column (docs/physics.md, end of M.7): the t
   row of L is zero, so x_t = r_t / s, and the b, p rows are the constant-speed elimination
   with r_b replaced by r_b + wt x_t / a'. linear_rhs returns r_b so replaced (or r). */
static const cplx *linear_rhs(const Iter *it, int k, const cplx *r, cplx *x, cplx *tmp,
                              cplx *xt)
{
    int N = it->N;
    cplx s = it->sv[k];
    double ad = it->adot;
    const cplx *rb = r;
    *xt = 0.0;
    if (it->wt) {
        cplx *rt = tmp + N;
        *xt = r[2 * N] / s;
        cplx c = *xt / ad;
        for (int j = 0; j < N; j++) rt[j] = r[j] + c * it->wt[j];
        rb = rt;
    }
    matvec(N, it->M0, rb, x);
    for (int i = 0; i < N; i++) x[i] = ad * r[N + i] + s * ad * ad * x[i];
    return rb;
}

static void linear_rest(const Iter *it, int k, const cplx *rb, cplx *x, cplx *tmp, cplx xt)
{
    int N = it->N;
    cplx s = it->sv[k];
    for (int j = 0; j < N; j++) tmp[j] = s * x[j] - rb[j];
    matvec(N, it->M0, tmp, x + N);
    for (int i = 0; i < N; i++) x[N + i] = it->adot * x[N + i];
    if (it->wt) x[2 * N] = xt;
}

static void solve_linear(const Iter *it, int k, const cplx *r, cplx *x, cplx *tmp)
{
    int N = it->N;
    cplx xt;
    const cplx *rb = linear_rhs(it, k, r, x, tmp, &xt);
    lu_solve(N, it->LU + (size_t)k * N * N, it->piv + (size_t)k * N, x);
    linear_rest(it, k, rb, x, tmp, xt);
}

/* x -= (g.x / den_k) w_k: the rank-one term (Sherman-Morrison). */
static void rank_one(const Iter *it, int k, cplx *x)
{
    int n = it->n;
    cplx gx = 0.0;
    for (int j = 0; j < n; j++) gx += it->g[j] * x[j];
    cplx c = gx / it->den[k];
    const cplx *w = it->w + (size_t)k * n;
    for (int j = 0; j < n; j++) x[j] -= c * w[j];
}

/* x = (s_k I - J)^-1 r by Sherman-Morrison (x may not alias r; tmp has 2N entries). */
static void solve_iter(const Iter *it, int k, const cplx *r, cplx *x, cplx *tmp)
{
    solve_linear(it, k, r, x, tmp);
    rank_one(it, k, x);
}

/* solve_iter for k = 0 .. K - 1 (x_k = x + k n from r_k = r + k n; tmp has 2 K N entries),
   four LU solves side by side (lu_solve4): the same values as K calls of solve_iter. */
static void solve_iter_all(const Iter *it, const cplx *r, cplx *x, cplx *tmp)
{
    int N = it->N, n = it->n, K = it->K;
    const cplx *rb[K];
    cplx xt[K];
    for (int k = 0; k < K; k++)
        rb[k] = linear_rhs(it, k, r + (size_t)k * n, x + (size_t)k * n, tmp + (size_t)k * 2 * N,
                           &xt[k]);
    int k = 0;
    for (; k + 4 <= K; k += 4) {
        size_t o = (size_t)k * N * N, p = (size_t)k * N;
        lu_solve4(N, it->LU + o, it->piv + p, x + (size_t)k * n, (size_t)N * N, N, n);
    }
    for (; k < K; k++)
        lu_solve(N, it->LU + (size_t)k * N * N, it->piv + (size_t)k * N, x + (size_t)k * n);
    for (k = 0; k < K; k++) {
        linear_rest(it, k, rb[k], x + (size_t)k * n, tmp + (size_t)k * 2 * N, xt[k]);
        rank_one(it, k, x + (size_t)k * n);
    }
}

/* x = (L L^T)^-1 x in place, L lower (row-major): the solves with M = I + gamma S. */
static void chol_solve(int N, const double *L, double *x)
{
    for (int r = 0; r < N; r++) {
        double acc = x[r];
        for (int c = 0; c < r; c++) acc -= L[r * N + c] * x[c];
        x[r] = acc / L[r * N + r];
    }
    for (int r = N - 1; r >= 0; r--) {
        double acc = x[r];
        for (int c = r + 1; c < N; c++) acc -= L[c * N + r] * x[c];
        x[r] = acc / L[r * N + r];
    }
}

/* chol_solve for the s stages at once (L_i = L + i N^2, x_i = x + i stride): four
   substitutions side by side, so that their sums overlap; each the same operations in the
   same order as chol_solve's. */
static void chol_solve_stages(int s, int N, const double *L, double *x, int stride)
{
    int i = 0;
    for (; i + 4 <= s; i += 4) {
        const double *L0 = L + (size_t)i * N * N, *L1 = L0 + (size_t)N * N;
        const double *L2 = L1 + (size_t)N * N, *L3 = L2 + (size_t)N * N;
        double *x0 = x + (size_t)i * stride, *x1 = x0 + stride, *x2 = x1 + stride;
        double *x3 = x2 + stride;
        for (int r = 0; r < N; r++) {
            double a0 = x0[r], a1 = x1[r], a2 = x2[r], a3 = x3[r];
            size_t o = (size_t)r * N;
            for (int c = 0; c < r; c++) {
                a0 -= L0[o + c] * x0[c]; a1 -= L1[o + c] * x1[c];
                a2 -= L2[o + c] * x2[c]; a3 -= L3[o + c] * x3[c];
            }
            x0[r] = a0 / L0[o + r]; x1[r] = a1 / L1[o + r];
            x2[r] = a2 / L2[o + r]; x3[r] = a3 / L3[o + r];
        }
        for (int r = N - 1; r >= 0; r--) {
            double a0 = x0[r], a1 = x1[r], a2 = x2[r], a3 = x3[r];
            for (int c = r + 1; c < N; c++) {
                size_t o = (size_t)c * N + r;
                a0 -= L0[o] * x0[c]; a1 -= L1[o] * x1[c];
                a2 -= L2[o] * x2[c]; a3 -= L3[o] * x3[c];
            }
            size_t d = (size_t)r * N + r;
            x0[r] = a0 / L0[d]; x1[r] = a1 / L1[d]; x2[r] = a2 / L2[d]; x3[r] = a3 / L3[d];
        }
    }
    for (; i < s; i++) chol_solve(N, L + (size_t)i * N * N, x + (size_t)i * stride);
}

/* x = Re (s_k I - J)^-1 r for a real r of length n; returns -1 out of memory. */
static int solve_real(const Iter *it, int k, const double *r, double *x)
{
    int n = it->n;
    cplx *buf = calloc((size_t)(2 * n + 2 * it->N), sizeof(cplx));
    if (!buf) return -1;
    for (int j = 0; j < n; j++) buf[j] = r[j];
    solve_iter(it, k, buf, buf + n, buf + 2 * n);
    for (int j = 0; j < n; j++) x[j] = creal(buf[n + j]);
    free(buf);
    return 0;
}

/* Factorise the K iteration matrices for s_k = sv[k]. u, g: n = 2N + extra (extra = 1 with
   motion, then wt (N) is the t column of L). Outputs LU, piv, w, den. Returns 0, or 1 + k
   for a singular matrix k. */
int radau_factor(int N, int K, int extra, const cplx *sv, double adot, const double *M0,
                 const double *Kalpha, const double *u, const double *g, const double *wt,
                 cplx *LU, int *piv, cplx *w, cplx *den)
{
    int n = 2 * N + extra;
    cplx *ur = malloc(sizeof(cplx) * (size_t)(n + 2 * N));
    if (!ur) return -1;
    cplx *tmp = ur + n;
    for (int j = 0; j < n; j++) ur[j] = u[j];
    Iter it = {N, K, n, LU, piv, sv, w, den, M0, g, adot, extra ? wt : NULL};
    for (int k = 0; k < K; k++) {
        cplx s2 = sv[k] * sv[k] * adot * adot;
        cplx *C = LU + (size_t)k * N * N;
        for (int i = 0; i < N * N; i++) C[i] = s2 * M0[i] + Kalpha[i];
        if (lu_factor(N, C, piv + (size_t)k * N)) { free(ur); return 1 + k; }
        cplx *wk = w + (size_t)k * n;
        solve_linear(&it, k, ur, wk, tmp);
        cplx gw = 1.0;
        for (int j = 0; j < n; j++) gw += g[j] * wk[j];
        if (gw == 0.0) { free(ur); return 1 + k; }
        den[k] = gw;
    }
    free(ur);
    return 0;
}

/* x = Re (s_k I - J)^-1 r for a real r (the error estimate uses k = 0, the real mu). */
int radau_solve(int N, int K, int extra, int k, const cplx *sv, double adot, const double *M0,
                const double *g, const cplx *LU, const int *piv, const cplx *w,
                const cplx *den, const double *wt, const double *r, double *x)
{
    if (k < 0 || k >= K) return 1;
    Iter it = {N, K, 2 * N + extra, LU, piv, sv, w, den, M0, g, adot, extra ? wt : NULL};
    return solve_real(&it, k, r, x);
}

/* dy/da at the s stages (ImpactSystem.rhs): returns 1 if a stage lies where a' <= 0 or
   anything is not finite (the Newton iteration then fails and the step is retried). */
static int stage_rhs(int s, int N, const double *L, const double *Q, const double *dQ,
                     const double *f, const double *Kalpha, double gamma, const double *y,
                     const double *Z, double *F, double *Y)
{
    int n = 2 * N;
    for (int i = 0; i < s; i++) {
        const double *Zi = Z + (size_t)i * n, *fi = f + (size_t)i * N;
        double *Yi = Y + (size_t)i * n, *Fi = F + (size_t)i * n;
        for (int j = 0; j < n; j++) Yi[j] = y[j] + Zi[j];
        for (int r = 0; r < N; r++) Fi[r] = Yi[N + r] - gamma * fi[r];
    }
    chol_solve_stages(s, N, L, F, n);                       /* db/dt = M^-1 (q - gamma f) */
    for (int i = 0; i < s; i++) {
        const double *b = Y + (size_t)i * n;
        const double *Qi = Q + (size_t)i * N, *dQi = dQ + (size_t)i * N;
        double *Fi = F + (size_t)i * n;
        double num, den;
        contact_speed(N, b, Fi, Qi, dQi, 1.0, &num, &den);
        if (!(num > 0.0) || !isfinite(num * den)) return 1;
        double inv_adot = den / num;
        matvec_real(N, Kalpha, b, Fi + N);
        for (int r = 0; r < N; r++) {
            Fi[N + r] = -Fi[N + r] * inv_adot;
            Fi[r] *= inv_adot;
        }
        for (int j = 0; j < n; j++) if (!isfinite(Fi[j])) return 1;
    }
    return 0;
}

/* The stage tables of a motion system (stage_tables with P): e = P - gamma f, u = M^-1 e and,
   for a free drop, m_eff = mu + 4 a^3 / 3 - (2 pi / gamma) e.u, at each stage. */
typedef struct {
    const double *e, *u, *meff;
} MotionTables;

/* b' and v from the momenta at one point (ImpactSystem._velocities, (M21)): x1 = M^-1 p,
   free drop v = (Pi + (2 pi/gamma) e.x1) / m_eff with Pi = mu (v_c + G (t - t_c)) (M19),
   prescribed v = v(t); b' = x1 + u v. bdot receives b', *v the speed. */
static void velocities(int N, const Motion *mo, const double *L, const double *e,
                       const double *u, double meff, const double *p, double t, double *bdot,
                       double *v)
{
    for (int r = 0; r < N; r++) bdot[r] = p[r];
    chol_solve(N, L, bdot);                                    /* x1 = M^-1 p */
    double vv;
    if (mo->kind == FREE_DROP) {
        double ex = 0.0;
        for (int r = 0; r < N; r++) ex += e[r] * bdot[r];
        double Pi = mo->mu * (mo->v_c + mo->G * (t - mo->t_c));
        vv = (Pi + mo->c2pg * ex) / meff;
    } else {
        speed_at(mo, t, &vv, NULL);
    }
    for (int r = 0; r < N; r++) bdot[r] += u[r] * vv;
    *v = vv;
}

/* dy/da at the s stages with motion, y = (b, p, t) (ImpactSystem.rhs, (M22)):
   dy/da = (b', -K b / alpha, 1) / a' with a' from (M9). Returns 1 as stage_rhs does, and -3
   (with *t_need the largest stage time) if a prescribed speed is not known that far yet: the
   caller adds pieces (Pieces.ensure) and repeats the attempt. */
static int stage_rhs_motion(int s, int N, const Motion *mo, const MotionTables *mt,
                            const double *L, const double *Q, const double *dQ,
                            const double *Kalpha, const double *y, const double *Z, double *F,
                            double *Y, double *t_need)
{
    int n = 2 * N + 1;
    if (mo->kind == PRESCRIBED) {
        double tmax = -INFINITY;
        int known = 1;
        for (int i = 0; i < s; i++) {
            double t = y[2 * N] + Z[(size_t)i * n + 2 * N];
            if (t > tmax) tmax = t;
            if (!speed_known(mo, t)) known = 0;
        }
        if (!known) { *t_need = tmax; return -3; }
    }
    for (int i = 0; i < s; i++) {
        const double *Zi = Z + (size_t)i * n;
        for (int j = 0; j < n; j++) Y[j] = y[j] + Zi[j];
        const double *b = Y, *p = Y + N;
        const double *Qi = Q + (size_t)i * N, *dQi = dQ + (size_t)i * N;
        double *Fi = F + (size_t)i * n;
        double v, num, den;
        velocities(N, mo, L + (size_t)i * N * N, mt->e + (size_t)i * N, mt->u + (size_t)i * N,
                   mt->meff ? mt->meff[i] : 0.0, p, Y[2 * N], Fi, &v);
        contact_speed(N, b, Fi, Qi, dQi, v, &num, &den);
        if (!(num > 0.0) || !isfinite(num * den)) return 1;
        double inv_adot = den / num;
        matvec_real(N, Kalpha, b, Fi + N);
        for (int r = 0; r < N; r++) {
            Fi[N + r] = -(Fi[N + r] + mo->gP[r]) * inv_adot;
            Fi[r] *= inv_adot;
        }
        Fi[2 * N] = inv_adot;
        for (int j = 0; j < n; j++) if (!isfinite(Fi[j])) return 1;
    }
    return 0;
}

/* The stage right-hand sides at Y_i = y + Z_i alone (stage_rhs or, with mot, stage_rhs_motion:
   what the Newton iteration evaluates), for the test against ImpactSystem.rhs. Returns
   their status (0, 1 a' <= 0 or not finite, -3 a prescribed speed not known at *t_need). */
int stage_rhs_at(int s, int N, const double *Kalpha, double gamma, const double *y,
                 const double *Z, const double *Q, const double *dQ, const double *f,
                 const double *L, const Motion *mot, const double *e, const double *u,
                 const double *meff, double *F, double *t_need)
{
    int n = 2 * N + (mot ? 1 : 0);
    double *Y = malloc(sizeof(double) * (size_t)s * n);      /* stage_rhs: one per stage */
    if (!Y) return -2;
    int status;
    if (mot) {
        Motion mo = *mot;
        MotionTables mt = {e, u, meff};
        status = stage_rhs_motion(s, N, &mo, &mt, L, Q, dQ, Kalpha, y, Z, F, Y, t_need);
    } else {
        status = stage_rhs(s, N, L, Q, dQ, f, Kalpha, gamma, y, Z, F, Y);
    }
    free(Y);
    return status;
}

/* NumpyBackend._newton: simplified Newton in the eigen-coordinates W = V^-1 Z of A^-1.
   Z (s x 2N) holds the starting guess and receives the last iterate. m = (s - 1) / 2.
   out[0] = iterations completed, out[1] = last rate (NaN before the second), out[2] = stage
   evaluations. Returns 1 converged, 0 not converged, -1 a stage with a' <= 0 or not finite,
   -2 out of memory, -3 a prescribed speed not known as far as a stage's time (*t_need).
   With motion (mo not NULL) y = (b, p, t) and the stage right-hand sides are
   stage_rhs_motion's. */
static int newton_iter(int s, int N, int m, const double *L, const double *Q, const double *dQ,
                 const double *f, const double *Kalpha, double gamma, const double *y,
                 double *Z, const double *VI_r, const double *V_r, const cplx *VI_c,
                 const cplx *V_c, const cplx *sv, double adot, const double *M0,
                 const double *g, const cplx *LU, const int *piv, const cplx *w,
                 const cplx *den, const double *wt, const Motion *mo, const MotionTables *mt,
                 const double *scale, double tol, int maxiter, double *out, double *t_need)
{
    int n = 2 * N + (mo ? 1 : 0), K = m + 1;
    size_t nd = 2 * (size_t)s * n, nc = (size_t)K * (3 * n + 2 * N);
    double *dbuf = malloc(sizeof(double) * nd);
    cplx *cbuf = malloc(sizeof(cplx) * nc);
    if (!dbuf || !cbuf) { free(dbuf); free(cbuf); return -2; }
    double *F = dbuf, *Y = F + (size_t)s * n;
    cplx *W = cbuf, *R = W + (size_t)K * n, *D = R + (size_t)K * n, *tmpc = D + (size_t)K * n;
    Iter it = {N, K, n, LU, piv, sv, w, den, M0, g, adot, mo ? wt : NULL};
    /* W[0] the real coordinates (imaginary part 0), W[1..m] the complex ones */
    for (int j = 0; j < n; j++) {
        double acc = 0.0;
        for (int i = 0; i < s; i++) acc += VI_r[i] * Z[(size_t)i * n + j];
        W[j] = acc;
    }
    for (int p = 0; p < m; p++)
        for (int j = 0; j < n; j++) {
            cplx acc = 0.0;
            for (int i = 0; i < s; i++) acc += VI_c[p * s + i] * Z[(size_t)i * n + j];
            W[(size_t)(p + 1) * n + j] = acc;
        }
    double dW_old = -1.0, rate = NAN;
    int status = 0, done = 0, nfev = 0;
    for (int iter = 0; iter < maxiter; iter++) {
        int bad = mo ? stage_rhs_motion(s, N, mo, mt, L, Q, dQ, Kalpha, y, Z, F, Y, t_need)
                     : stage_rhs(s, N, L, Q, dQ, f, Kalpha, gamma, y, Z, F, Y);
        if (bad == -3) {
            status = -3;
            break;
        }
        nfev += s;
        if (bad) {
            status = -1;
            break;
        }
        double sum = 0.0;
        for (int k = 0; k < K; k++) {
            cplx *Rk = R + (size_t)k * n;
            for (int j = 0; j < n; j++) {
                cplx acc = 0.0;
                if (k == 0)
                    for (int i = 0; i < s; i++) acc += VI_r[i] * F[(size_t)i * n + j];
                else
                    for (int i = 0; i < s; i++) acc += VI_c[(k - 1) * s + i] * F[(size_t)i * n + j];
                Rk[j] = acc - sv[k] * W[(size_t)k * n + j];
            }
            if (k == 0) for (int j = 0; j < n; j++) Rk[j] = creal(Rk[j]);
        }
        solve_iter_all(&it, R, D, tmpc);
        for (int k = 0; k < K; k++) {
            cplx *Dk = D + (size_t)k * n;
            if (k == 0) for (int j = 0; j < n; j++) Dk[j] = creal(Dk[j]);
            for (int j = 0; j < n; j++) {
                double re = creal(Dk[j]) / scale[j], im = cimag(Dk[j]) / scale[j];
                sum += re * re + im * im;
            }
        }
        double dW_norm = sqrt(sum / ((double)s * n));
        if (!isfinite(dW_norm)) { status = 0; break; }
        if (dW_old >= 0.0) {
            rate = dW_norm / dW_old;
            if (rate >= 1.0 || pow(rate, maxiter - iter) / (1.0 - rate) * dW_norm > tol) {
                status = 0;
                break;
            }
        }
        for (size_t j = 0; j < (size_t)K * n; j++) W[j] += D[j];
        for (int i = 0; i < s; i++)
            for (int j = 0; j < n; j++) {
                double acc = V_r[i] * creal(W[j]);
                cplx c = 0.0;
                for (int p = 0; p < m; p++) c += V_c[i * m + p] * W[(size_t)(p + 1) * n + j];
                Z[(size_t)i * n + j] = acc + 2.0 * creal(c);
            }
        done = iter + 1;
        if (dW_norm == 0.0 || (dW_old >= 0.0 && rate / (1.0 - rate) * dW_norm < tol)) {
            status = 1;
            break;
        }
        dW_old = dW_norm;
    }
    out[0] = done;
    out[1] = rate;
    out[2] = nfev;
    free(dbuf);
    free(cbuf);
    return status;
}

/* The panel of x (the last break <= x, clipped to the P panels: ChebyshevPanels.locate). */
static int panel_of(double x, int P, const double *breaks)
{
    int lo = 0, hi = P;
    while (hi - lo > 1) {
        int mid = (lo + hi) / 2;
        if (breaks[mid] <= x) lo = mid; else hi = mid;
    }
    return lo;
}

/* Chebyshev basis T_0..T_{nb-1} at x on the panel [lo, hi] (x clipped to it), by the
   three-term recurrence (ChebyshevPanels.basis computes cos(k arccos t): equal to rounding). */
static void cheb_basis(double x, double lo, double hi, int nb, double *T)
{
    double t = (2.0 * x - lo - hi) / (hi - lo);
    t = t < -1.0 ? -1.0 : (t > 1.0 ? 1.0 : t);
    T[0] = 1.0;
    if (nb > 1) T[1] = t;
    for (int k = 2; k < nb; k++) T[k] = 2.0 * t * T[k - 1] - T[k - 2];
}

/* The hydrodynamic tables, as stage_tables reads them. */
typedef struct {
    int N, P, order, G;
    const double *breaks, *coef_QdQ, *coef_Q, *S_breaks, *f_breaks, *gs, *gw;
} Hydro;

/* Q(x) alone (HydroTables.Q), from coef_Q; T holds order + 1 doubles of scratch. */
static void hydro_Q(const Hydro *hy, double x, double *Q, double *T)
{
    int nb = hy->order + 1, N = hy->N, j = panel_of(x, hy->P, hy->breaks);
    cheb_basis(x, hy->breaks[j], hy->breaks[j + 1], nb, T);
    const double *c0 = hy->coef_Q + (size_t)j * nb * N;
    for (int r = 0; r < N; r++) Q[r] = 0.0;
    for (int k = 0; k < nb; k++) {
        const double *row = c0 + (size_t)k * N;
        for (int r = 0; r < N; r++) Q[r] += T[k] * row[r];
    }
}

/* Doubles of scratch tables_point needs: the basis at x and at the G Gauss points, Q at the
   Gauss points, the same weighted, and the weights. */
static size_t tables_scratch(const Hydro *hy)
{
    size_t nb = (size_t)hy->order + 1, G = (size_t)hy->G, N = (size_t)hy->N;
    return nb + G * nb + 2 * G * N + G;
}

/* C (rows x cols, ld ldc) = A (rows x K, entry (i, k) at A[i ai + k ak]) B (K x cols, ld ldb)
   by tiles of 4 x 4 held in registers. Each entry is summed over k in order from 0, as the
   plain triple loop does: the same values to the last bit, fewer loads and stores. */
static void tile_product(int rows, int cols, int K, const double *A, int ai, int ak,
                         const double *B, int ldb, double *C, int ldc)
{
    for (int i0 = 0; i0 < rows; i0 += 4) {
        int ni = rows - i0 < 4 ? rows - i0 : 4;
        for (int j0 = 0; j0 < cols; j0 += 4) {
            int nj = cols - j0 < 4 ? cols - j0 : 4;
            if (ni == 4 && nj == 4) {
                double c[4][4] = {{0.0}};
                for (int k = 0; k < K; k++) {
                    const double *b = B + (size_t)k * ldb + j0;
                    for (int i = 0; i < 4; i++) {
                        double a = A[(size_t)(i0 + i) * ai + (size_t)k * ak];
                        for (int j = 0; j < 4; j++) c[i][j] += a * b[j];
                    }
                }
                for (int i = 0; i < 4; i++)
                    for (int j = 0; j < 4; j++) C[(size_t)(i0 + i) * ldc + j0 + j] = c[i][j];
            } else {
                for (int i = i0; i < i0 + ni; i++)
                    for (int j = j0; j < j0 + nj; j++) {
                        double c = 0.0;
                        for (int k = 0; k < K; k++)
                            c += A[(size_t)i * ai + (size_t)k * ak] * B[(size_t)k * ldb + j];
                        C[(size_t)i * ldc + j] = c;
                    }
            }
        }
    }
}

/* Q, Q', f, S and L (the lower Cholesky factor of M = I + gamma S, row-major) at one point x
   (HydroTables.at, ImpactSystem.tables_at). T is scratch of tables_scratch(hy) doubles.
   Returns 1 if M is not positive definite (the tables are broken). */
static int tables_point(const Hydro *hy, double gamma, double x, double *Qi, double *dQi,
                        double *fi, double *Si, double *Li, double *T)
{
    int nb = hy->order + 1, N = hy->N, G = hy->G;
    double *Tg = T + nb, *Qg = Tg + (size_t)G * nb, *Wg = Qg + (size_t)G * N;
    double *wt = Wg + (size_t)G * N;
    int j = panel_of(x, hy->P, hy->breaks);
    double lo = hy->breaks[j], hi = hy->breaks[j + 1];
    cheb_basis(x, lo, hi, nb, T);
    const double *cq = hy->coef_QdQ + (size_t)j * nb * 2 * N;
    for (int r = 0; r < N; r++) { Qi[r] = 0.0; dQi[r] = 0.0; }
    for (int k = 0; k < nb; k++) {
        const double *row = cq + (size_t)k * 2 * N;
        for (int r = 0; r < N; r++) { Qi[r] += T[k] * row[2 * r]; dQi[r] += T[k] * row[2 * r + 1]; }
    }
    /* S and f: the break's values plus Gauss quadrature of (2/pi) x^2 Q Q^T over [lo, a];
       Q at the Gauss points is their bases times the panel's coefficients */
    double half = 0.5 * (x - lo);
    const double *c0 = hy->coef_Q + (size_t)j * nb * N;
    /* the bases at the Gauss points by degree (Tg[k G + gq]), cheb_basis's recurrence for
       all points at once */
    for (int gq = 0; gq < G; gq++) {
        double xg = lo + half * (hy->gs[gq] + 1.0);
        double t = (2.0 * xg - lo - hi) / (hi - lo);
        Tg[gq] = 1.0;
        if (nb > 1) Tg[G + gq] = t < -1.0 ? -1.0 : (t > 1.0 ? 1.0 : t);
        wt[gq] = (2.0 / 3.14159265358979323846) * half * hy->gw[gq] * xg * xg;
    }
    for (int k = 2; k < nb; k++) {
        const double *t = Tg + G, *p1 = Tg + (size_t)(k - 1) * G, *p2 = Tg + (size_t)(k - 2) * G;
        double *tk = Tg + (size_t)k * G;
        for (int gq = 0; gq < G; gq++) tk[gq] = 2.0 * t[gq] * p1[gq] - p2[gq];
    }
    tile_product(G, N, nb, Tg, 1, G, c0, N, Qg, N);
    const double *Sb = hy->S_breaks + (size_t)j * N * N, *fb = hy->f_breaks + (size_t)j * N;
    for (int r = 0; r < N; r++) {
        double acc = 0.0;
        for (int gq = 0; gq < G; gq++) acc += wt[gq] * Qg[(size_t)gq * N + r];
        fi[r] = fb[r] - acc;
    }
    /* S = S_break + sum over the Gauss points of (w q_r) q_c, in their order: W^T Qg by
       tiles of the upper triangle, then mirrored */
    for (int gq = 0; gq < G; gq++)
        for (int r = 0; r < N; r++) Wg[(size_t)gq * N + r] = wt[gq] * Qg[(size_t)gq * N + r];
    for (int r = 0; r < N * N; r++) Si[r] = Sb[r];
    for (int r0 = 0; r0 < N; r0 += 4) {
        int nr = N - r0 < 4 ? N - r0 : 4;
        for (int c0_ = r0; c0_ < N; c0_ += 4) {
            int nc = N - c0_ < 4 ? N - c0_ : 4;
            if (nr == 4 && nc == 4) {
                double c[4][4];
                for (int i = 0; i < 4; i++)
                    for (int jj = 0; jj < 4; jj++) c[i][jj] = Si[(size_t)(r0 + i) * N + c0_ + jj];
                for (int gq = 0; gq < G; gq++) {
                    const double *w = Wg + (size_t)gq * N + r0, *q = Qg + (size_t)gq * N + c0_;
                    for (int i = 0; i < 4; i++)
                        for (int jj = 0; jj < 4; jj++) c[i][jj] += w[i] * q[jj];
                }
                for (int i = 0; i < 4; i++)
                    for (int jj = 0; jj < 4; jj++) Si[(size_t)(r0 + i) * N + c0_ + jj] = c[i][jj];
            } else {
                for (int r = r0; r < r0 + nr; r++)
                    for (int c = c0_; c < c0_ + nc; c++) {
                        double acc = Si[(size_t)r * N + c];
                        for (int gq = 0; gq < G; gq++)
                            acc += Wg[(size_t)gq * N + r] * Qg[(size_t)gq * N + c];
                        Si[(size_t)r * N + c] = acc;
                    }
            }
        }
    }
    for (int r = 0; r < N; r++)
        for (int c = 0; c < r; c++) Si[r * N + c] = Si[c * N + r];
    /* Cholesky factor of M = I + gamma S, lower, row-major (M is symmetric positive
       definite: a failure means the tables are broken), by columns: M's lower triangle is
       written into L first, then the entries below each diagonal, independent sums, are
       taken four at a time so that their additions overlap (each still summed over k in
       order: the row-by-row loop's values to the last bit) */
    for (int r = 0; r < N; r++) {
        for (int c = 0; c <= r; c++)
            Li[r * N + c] = gamma * Si[r * N + c] + (r == c ? 1.0 : 0.0);
        for (int c = r + 1; c < N; c++) Li[r * N + c] = 0.0;
    }
    for (int c = 0; c < N; c++) {
        double *Lc = Li + (size_t)c * N;
        double acc = Lc[c];
        for (int k = 0; k < c; k++) acc -= Lc[k] * Lc[k];
        if (!(acc > 0.0)) return 1;
        double d = Lc[c] = sqrt(acc);
        int r = c + 1;
        for (; r + 4 <= N; r += 4) {
            double *L0 = Li + (size_t)r * N, *L1 = L0 + N, *L2 = L1 + N, *L3 = L2 + N;
            double a0 = L0[c], a1 = L1[c], a2 = L2[c], a3 = L3[c];
            for (int k = 0; k < c; k++) {
                a0 -= L0[k] * Lc[k]; a1 -= L1[k] * Lc[k];
                a2 -= L2[k] * Lc[k]; a3 -= L3[k] * Lc[k];
            }
            L0[c] = a0 / d; L1[c] = a1 / d; L2[c] = a2 / d; L3[c] = a3 / d;
        }
        for (; r < N; r++) {
            double *Lr = Li + (size_t)r * N, a0 = Lr[c];
            for (int k = 0; k < c; k++) a0 -= Lr[k] * Lc[k];
            Lr[c] = a0 / d;
        }
    }
    return 0;
}

/* e = P - gamma f, u = M^-1 e and, with a free drop (mu finite, meff not NULL),
   m_eff = mu + 4 x^3/3 - (2 pi/gamma) e.u at one point (ImpactSystem._velocities). */
static void motion_point(int N, double gamma, double x, const double *fi, const double *Li,
                         const double *Pm, double mu, double *ei, double *ui, double *meff)
{
    for (int r = 0; r < N; r++) { ei[r] = Pm[r] - gamma * fi[r]; ui[r] = ei[r]; }
    chol_solve(N, Li, ui);
    if (meff) {
        double eu = 0.0;
        for (int r = 0; r < N; r++) eu += ei[r] * ui[r];
        *meff = mu + (4.0 / 3.0) * (x * x * x) - (2.0 * PI / gamma) * eu;
    }
}

/* Q, Q', S, f and the Cholesky factor L of M = I + gamma S at the s points a (what
   HydroTables.at gives, and L where ImpactSystem.tables_at takes M^-1): Chebyshev panels
   of degree `order` for (Q, Q')
   (coef_QdQ: P x (order+1) x 2N, interleaved) and Q (coef_Q: P x (order+1) x N), and S, f
   as their values at the panel breaks plus a G-point Gauss rule from the break to a.
   With motion (Pm = int psi r dr, N, not NULL) also e = Pm - gamma f and u = M^-1 e, and
   with meff not NULL (a free drop of mass mu) m_eff = mu + 4 a^3/3 - (2 pi/gamma) e.u
   (ImpactSystem._velocities). */
int stage_tables(int s, int N, int P, int order, int G, const double *a, const double *breaks,
                 const double *coef_QdQ, const double *coef_Q, const double *S_breaks,
                 const double *f_breaks, const double *gs, const double *gw, double gamma,
                 double *Q, double *dQ, double *f, double *S, double *L, const double *Pm,
                 double mu, double *e, double *u, double *meff)
{
    Hydro hy = {N, P, order, G, breaks, coef_QdQ, coef_Q, S_breaks, f_breaks, gs, gw};
    double *T = malloc(sizeof(double) * tables_scratch(&hy));
    if (!T) return -2;
    int info = 0;
    for (int i = 0; i < s && !info; i++) {
        size_t o = (size_t)i * N, o2 = (size_t)i * N * N;
        info = tables_point(&hy, gamma, a[i], Q + o, dQ + o, f + o, S + o2, L + o2, T);
        if (!info && Pm)
            motion_point(N, gamma, a[i], f + o, L + o2, Pm, mu, e + o, u + o,
                         meff ? meff + i : NULL);
    }
    free(T);
    return info;
}

/* The end point of a step, at the last stage (c = 1) of its tables: what
   ImpactSystem.point and jacobian_parts give there. out (8N + 2 + N^2 values):
   db/dt = M^-1 (q - gamma f), M^-1 Q, num = 1 - Q.db/dt, den = pi/4 + Q'.b, the slope dy/da,
   u = (dy/dt) / a'^2, g = grad a' = (-(num/den^2) Q', -M^-1 Q / den) and M = I + gamma S.
   Nothing is checked: the caller judges num and den (a' may be <= 0 or not finite). */
int end_point(int N, const double *L, const double *Q, const double *dQ, const double *f,
              const double *S, const double *Kalpha, double gamma, const double *y,
              double *out)
{
    const double *b = y, *q = y + N;
    double *bdot = out, *MQ = out + N, *slope = out + 2 * N + 2, *u = slope + 2 * N;
    double *g = u + 2 * N, *M = g + 2 * N;
    for (int r = 0; r < N; r++) { bdot[r] = q[r] - gamma * f[r]; MQ[r] = Q[r]; }
    chol_solve(N, L, bdot);
    chol_solve(N, L, MQ);
    double num, den;
    contact_speed(N, b, bdot, Q, dQ, 1.0, &num, &den);
    out[2 * N] = num;
    out[2 * N + 1] = den;
    double adot = num / den;
    for (int r = 0; r < N; r++) {
        double kb = 0.0;
        for (int c = 0; c < N; c++) kb += Kalpha[r * N + c] * b[c];
        slope[r] = bdot[r] / adot;
        slope[N + r] = -kb / adot;
        u[r] = bdot[r] / (adot * adot);
        u[N + r] = -kb / (adot * adot);
        g[r] = -(num / (den * den)) * dQ[r];
        g[N + r] = -MQ[r] / den;
    }
    for (int r = 0; r < N * N; r++) M[r] = gamma * S[r];
    for (int r = 0; r < N; r++) M[r * N + r] += 1.0;
    return 0;
}

/* end_point with motion, y = (b, p, t), n = 2N + 1 (ImpactSystem.point and jacobian_parts
   (M23) there; e, u, meff of the stage tables, a the abscissa). out (3N + 4 + 3n + N^2
   values): db/dt (N), M^-1 Q (N), num, den, v, v' (v' = dv/dt at fixed p: mu G / m_eff for
   a free drop, the prescribed v'(t)), the slope dy/da (n), u = (dy/dt) / a'^2 (n),
   g = grad a' (n), the t column wt = u_e dv/dt (N) and G^-1 (N x N): M_free = M - (2 pi/
   gamma) e e^T / (mu + 4 a^3/3) for a free drop (M17c), M for a prescribed speed. The
   prescribed speed must be known at t (Pieces.ensure first); nothing else is checked. */
int end_point_motion(int N, const Motion *mot, double a, const double *L, const double *Q,
                     const double *dQ, const double *S, const double *e, const double *ue,
                     const double *meff, const double *Kalpha, double gamma, const double *y,
                     double *out)
{
    Motion mo = *mot;
    int n = 2 * N + 1;
    const double *b = y, *p = y + N;
    double t = y[2 * N];
    double *bdot = out, *MQ = out + N, *slope = out + 2 * N + 4, *u = slope + n;
    double *g = u + n, *wt = g + n, *Gi = wt + N;
    double m_eff = mo.kind == FREE_DROP ? meff[0] : 0.0;
    double v, dv_dt;
    velocities(N, &mo, L, e, ue, m_eff, p, t, bdot, &v);
    if (mo.kind == FREE_DROP) dv_dt = mo.mu * mo.G / m_eff;
    else speed_at(&mo, t, &v, &dv_dt);
    for (int r = 0; r < N; r++) MQ[r] = Q[r];
    chol_solve(N, L, MQ);
    double num, den;
    contact_speed(N, b, bdot, Q, dQ, v, &num, &den);
    out[2 * N] = num;
    out[2 * N + 1] = den;
    out[2 * N + 2] = v;
    out[2 * N + 3] = dv_dt;
    double adot = num / den, Qu = 0.0;
    for (int r = 0; r < N; r++) Qu += Q[r] * ue[r];
    for (int r = 0; r < N; r++) {
        double kb = 0.0;
        for (int c = 0; c < N; c++) kb += Kalpha[r * N + c] * b[c];
        slope[r] = bdot[r] / adot;
        slope[N + r] = -(kb + mo.gP[r]) / adot;
        u[r] = bdot[r] / (adot * adot);
        u[N + r] = -(kb + mo.gP[r]) / (adot * adot);
        wt[r] = ue[r] * dv_dt;
        double dv_dp = mo.kind == FREE_DROP ? mo.c2pg * ue[r] / m_eff : 0.0;
        g[r] = -(num / (den * den)) * dQ[r];
        g[N + r] = (dv_dp * (1.0 - Qu) - MQ[r]) / den;
    }
    slope[2 * N] = 1.0 / adot;
    u[2 * N] = 1.0 / (adot * adot);
    g[2 * N] = dv_dt * (1.0 - Qu) / den;
    for (int r = 0; r < N * N; r++) Gi[r] = gamma * S[r];
    for (int r = 0; r < N; r++) Gi[r * N + r] += 1.0;
    if (mo.kind == FREE_DROP) {
        double c = mo.c2pg / (mo.mu + (4.0 / 3.0) * (a * a * a));
        for (int r = 0; r < N; r++)
            for (int k = 0; k < N; k++) Gi[r * N + k] -= c * e[r] * e[k];
    }
    return 0;
}

/* The error scale of RadauIIA.scale: per block (b, then q or p, then t with motion:
   extra = 1), max(atol, rtol * largest entry of the block in y0 and y1). */
static void block_scale(int N, int extra, const double *y0, const double *y1, double rtol,
                        double atol_b, double atol_q, double atol_t, double *scale)
{
    double sb = 0.0, sq = 0.0;
    for (int j = 0; j < N; j++) {
        sb = fmax(sb, fmax(fabs(y0[j]), fabs(y1[j])));
        sq = fmax(sq, fmax(fabs(y0[N + j]), fabs(y1[N + j])));
    }
    sb = fmax(atol_b, rtol * sb);
    sq = fmax(atol_q, rtol * sq);
    for (int j = 0; j < N; j++) { scale[j] = sb; scale[N + j] = sq; }
    if (extra) scale[2 * N] = fmax(atol_t, rtol * fmax(fabs(y0[2 * N]), fabs(y1[2 * N])));
}

/* One attempt of a Radau IIA step of size h from y, as RadauIIA.step makes it, on the stage
   tables Q..L (stage_tables at a + c h): the starting guess (the previous step's collocation
   polynomial extrapolated, or 0 without Zprev), the simplified Newton iteration and, if it
   converged, the embedded error estimate.

   meth: nodes c, VI_real, V_real, VI_complex, V_complex, error weights, dense matrix.
   With motion (mot not NULL) y = (b, p, t) has n = 2N + 1 entries, wt is the t
   column of the iteration matrices and e, u, meff (NULL but for a free drop) are the stage
   tables of the motion; otherwise n = 2N and these are not read.
   vec (3 x n out): the filtered error, Z^T e / h and the error scale. out (5): iterations,
   last rate (NaN before the second), stage evaluations, error norm, and with status -3 the
   time the prescribed speed must reach.
   Returns 1 (converged, error estimated), 0 (Newton not converged), -1 (a stage with a' <= 0
   or a value not finite), -2 (out of memory), -3 (a prescribed speed not known as far as a
   stage's time out[4]: add pieces and repeat the attempt). */
int radau_attempt(int s, int N, int m, double h, double h_prev, const void *const *meth,
                  const double *Kalpha, double gamma, const double *y, const double *f0,
                  const double *Zprev, const cplx *sv, double adot, const double *M0,
                  const double *g, const cplx *LU, const int *piv, const cplx *w,
                  const cplx *den, const double *wt, double rtol, double atol_b,
                  double atol_q, double atol_t, double tol, int maxiter, const double *Q,
                  const double *dQ, const double *f, const double *L, const Motion *mot,
                  const double *e, const double *u, const double *meff, double *Z,
                  double *vec, double *out)
{
    Motion mo = {0};
    MotionTables mt = {e, u, meff};
    if (mot) mo = *mot;
    int extra = mot ? 1 : 0, n = 2 * N + extra;
    const double *c = meth[0], *ew = meth[5], *D = meth[6];
    /* starting guess */
    if (Zprev) {
        const double *zl = Zprev + (size_t)(s - 1) * n;
        for (int i = 0; i < s; i++) {
            double x = (h_prev + h * c[i]) / h_prev;
            for (int j = 0; j < n; j++) {
                double acc = 0.0, xp = x;
                for (int k = 0; k < s; k++) {
                    double qp = 0.0;
                    for (int l = 0; l < s; l++) qp += Zprev[(size_t)l * n + j] * D[l * s + k];
                    acc += qp * xp;
                    xp *= x;
                }
                Z[(size_t)i * n + j] = acc - zl[j];
            }
        }
    } else {
        memset(Z, 0, sizeof(double) * (size_t)s * n);
    }
    double *err = vec, *ZE = vec + n, *scale = vec + 2 * n;
    block_scale(N, extra, y, y, rtol, atol_b, atol_q, atol_t, scale);
    out[4] = NAN;
    int status = newton_iter(s, N, m, L, Q, dQ, f, Kalpha, gamma, y, Z, meth[1], meth[2],
                             meth[3], meth[4], sv, adot, M0, g, LU, piv, w, den, wt,
                             mot ? &mo : NULL, &mt, scale, tol, maxiter, out, out + 4);
    out[3] = NAN;
    if (status != 1) return status;
    const double *z1 = Z + (size_t)(s - 1) * n;
    double *y1 = err;                          /* y1 first, in the space of err */
    for (int j = 0; j < n; j++) y1[j] = y[j] + z1[j];
    block_scale(N, extra, y, y1, rtol, atol_b, atol_q, atol_t, scale);
    for (int j = 0; j < n; j++) {
        double acc = 0.0;
        for (int i = 0; i < s; i++) acc += Z[(size_t)i * n + j] * ew[i];
        ZE[j] = acc / h;
    }
    Iter it = {N, m + 1, n, LU, piv, sv, w, den, M0, g, adot, mot ? wt : NULL};
    double *err0 = y1;                        /* y1 is no longer needed: f0 + Z^T e / h */
    for (int j = 0; j < n; j++) err0[j] = f0[j] + ZE[j];
    double *filtered = malloc(sizeof(double) * (size_t)n);
    if (!filtered || solve_real(&it, 0, err0, filtered)) { free(filtered); return -2; }
    double sum = 0.0;
    for (int j = 0; j < n; j++) {
        err[j] = filtered[j];
        double e = err[j] / scale[j];
        sum += e * e;
    }
    free(filtered);
    out[3] = sqrt(sum / n);
    return 1;
}

/* y at x on a step with the polynomial dense output y = sum_j coef[j] s^j,
   s = (x - a0) / (a1 - a0) (Step.y_many): Horner's rule, y0 at or before a0, y1 at or
   after a1 (a1 wins if a0 = a1). */
static void dense_at(int n, int m, const double *coef, const double *y0, const double *y1,
                     double a0, double a1, double x, double *y)
{
    if (x >= a1) { memcpy(y, y1, sizeof(double) * (size_t)n); return; }
    if (x <= a0) { memcpy(y, y0, sizeof(double) * (size_t)n); return; }
    double s = (x - a0) / (a1 - a0);
    const double *last = coef + (size_t)(m - 1) * n;
    for (int j = 0; j < n; j++) y[j] = last[j];
    for (int k = m - 2; k >= 0; k--) {
        const double *c = coef + (size_t)k * n;
        for (int j = 0; j < n; j++) y[j] = y[j] * s + c[j];
    }
}

/* The impact stage at K output times (Solver._impact_states: the root of (3.20) by
   Solver._wetted_radius, then ImpactSystem.kinematics with accel and B (3.40)), each time
   tau[k] inside the step step_of[k]: steps have their dense output coef[i] (m x n), ends
   y0[i], y1[i] (n) and ends[i] = (a0, a1, t(a0), t(a1)).

   The root t(a) = tau: a safeguarded secant from the step's ends, through the last two
   iterates while it stays inside the bracket, false position on the bracket otherwise,
   bisection if that falls outside too; it stops on its residual, step or bracket, as
   _wetted_radius does, operation for operation. t(a) = pi a / 4 + b.Q(a) + t0 at constant
   speed (mot NULL), the time unknown y[2N] with motion (mot as MotionArrays fills it; a
   prescribed speed must be known at every tau: Pieces.ensure first). Pm = int psi r dr.

   out (K x (8 + n + 4N)), per time: a, a', num = v - Q.b', z (3.20), (M8), v, v', B (3.40),
   e.M^-1 e (e = Pm - gamma f, the shell's part of the interface mass (M41)), y(a) (n),
   b' (N), b'' (3.35), (M16) (N), f(a) (N), K b / alpha (N).
   Returns 0, 1 if I + gamma S is not positive definite, -2 out of memory. */
int impact_states(int K, int N, int m, const double *tau, const int *step_of,
                  const double *const *coef, const double *const *y0,
                  const double *const *y1, const double *ends, int P, int order, int G,
                  const double *breaks, const double *coef_QdQ, const double *coef_Q,
                  const double *S_breaks, const double *f_breaks, const double *gs,
                  const double *gw, const double *Kalpha, double gamma, double t0,
                  const Motion *mot, const double *Pm, double *out)
{
    Hydro hy = {N, P, order, G, breaks, coef_QdQ, coef_Q, S_breaks, f_breaks, gs, gw};
    Motion mo = {0};
    if (mot) mo = *mot;
    int n = 2 * N + (mot ? 1 : 0), width = 8 + n + 4 * N;
    size_t nT = tables_scratch(&hy);
    double *buf = malloc(sizeof(double) * (nT + 2 * (size_t)N * N + 6 * (size_t)N));
    if (!buf) return -2;
    double *T = buf, *S = T + nT, *L = S + (size_t)N * N, *Q = L + (size_t)N * N;
    double *dQ = Q + N, *e = dQ + N, *u = e + N, *x1 = u + N, *r_b = x1 + N;
    const double eps = 2.220446049250313e-16;
    int info = 0;
    for (int k = 0; k < K && !info; k++) {
        int i = step_of[k];
        const double *cf = coef[i], *ya = y0[i], *yb = y1[i], *en = ends + 4 * (size_t)i;
        double tk = tau[k], lo = en[0], hi = en[1];
        double g_lo = en[2] - tk, g_hi = en[3] - tk;
        double *o = out + (size_t)k * width, *Y = o + 8, *bdot = Y + n, *bddot = bdot + N;
        double *f = bddot + N, *Kab = f + N;
        double a = g_hi <= 0 ? hi : lo;
        dense_at(n, m, cf, ya, yb, en[0], en[1], a, Y);
        if (g_hi > 0 && g_lo < 0) {                     /* Solver._wetted_radius */
            double prev_a = lo, prev_g = g_lo, cur_a = hi, cur_g = g_hi;
            for (int it = 0; it < 60; it++) {
                double den = cur_g - prev_g;
                double x = den != 0 ? cur_a - cur_g * (cur_a - prev_a) / den : NAN;
                if (!(lo < x && x < hi)) {
                    double fp = lo - g_lo * (hi - lo) / (g_hi - g_lo);
                    x = (lo < fp && fp < hi) ? fp : 0.5 * (lo + hi);
                }
                dense_at(n, m, cf, ya, yb, en[0], en[1], x, Y);
                double t;
                if (mot) {
                    t = Y[2 * N];
                } else {                                                   /* (3.20) */
                    hydro_Q(&hy, x, Q, T);
                    double bq = 0.0;
                    for (int r = 0; r < N; r++) bq += Y[r] * Q[r];
                    t = 0.25 * PI * x + bq + t0;
                }
                double g = t - tk;
                a = x;
                if (g < 0) { lo = x; g_lo = g; }
                else if (g > 0) { hi = x; g_hi = g; }
                double step_size = fabs(x - cur_a);
                prev_a = cur_a; prev_g = cur_g; cur_a = x; cur_g = g;
                if (fabs(g) <= 2 * eps * tk || step_size <= 2 * eps * x || hi - lo <= 4 * eps * x)
                    break;
            }
        }
        /* ImpactSystem.kinematics(accel=True) at (a, Y) */
        info = tables_point(&hy, gamma, a, Q, dQ, f, S, L, T);
        if (info) break;
        const double *b = Y;
        double v = 1.0, vdot = 0.0, meff = 0.0, eu = 0.0;
        motion_point(N, gamma, a, f, L, Pm, mot ? mo.mu : 0.0, e, u,
                     mot && mo.kind == FREE_DROP ? &meff : NULL);
        for (int r = 0; r < N; r++) eu += e[r] * u[r];
        if (!mot) {
            for (int r = 0; r < N; r++) bdot[r] = Y[N + r] - gamma * f[r];
            chol_solve(N, L, bdot);                                        /* (3.19) */
        } else {
            velocities(N, &mo, L, e, u, meff, Y + N, Y[2 * N], x1, &v);    /* (M21) */
            for (int r = 0; r < N; r++) bdot[r] = x1[r];
            if (mo.kind != FREE_DROP) speed_at(&mo, Y[2 * N], &v, &vdot);
        }
        double num, den;
        contact_speed(N, b, bdot, Q, dQ, v, &num, &den);                   /* (3.37), (M9) */
        double adot = num / den, bq = 0.0;
        for (int r = 0; r < N; r++) bq += b[r] * Q[r];
        double z = 0.25 * PI * a + bq;                                     /* (3.20), (M8) */
        double c = gamma * adot * num * (2.0 * (a * a) / PI);
        for (int r = 0; r < N; r++) {
            double acc = 0.0;
            for (int j = 0; j < N; j++) acc += Kalpha[r * N + j] * b[j];
            Kab[r] = acc;
            r_b[r] = -acc + c * Q[r] - (mot ? mo.gP[r] : 0.0);
            bddot[r] = r_b[r];
        }
        chol_solve(N, L, bddot);                                            /* (3.35) */
        double B = (2.0 / PI) * a * adot * num;                             /* (3.40) */
        if (mot) {
            if (mo.kind == FREE_DROP) {                                     /* (M16) */
                double ur = 0.0;
                for (int r = 0; r < N; r++) ur += u[r] * r_b[r];
                vdot = (mo.mu * mo.G - 2 * PI * a * B + mo.c2pg * ur) / meff;
            }
            for (int r = 0; r < N; r++) bddot[r] += u[r] * vdot;
        }
        o[0] = a; o[1] = adot; o[2] = num; o[3] = z; o[4] = v; o[5] = vdot; o[6] = B;
        o[7] = eu;
    }
    free(buf);
    return info;
}
