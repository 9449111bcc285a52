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

   Arrays are row-major (C order), complex numbers are numpy's complex128 (two doubles).
   Every function returns 0 on success; the caller checks shapes and dtypes. */

#include <complex.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef double complex cplx;

#define PI_4 0.78539816339744830962

static double cabs1(cplx z) { return fabs(creal(z)) + fabs(cimag(z)); }

/* (3.37): num = 1 - Q.bdot and den = pi/4 + Q'.b (dynamics/wagner.py contact_speed). */
static void contact_speed(int N, const double *b, const double *bdot, const double *Q,
                          const double *dQ, double *num, double *den)
{
    double nu = 1.0, de = PI_4;
    for (int r = 0; r < N; r++) { nu -= Q[r] * bdot[r]; de += dQ[r] * b[r]; }
    *num = nu;
    *den = de;
}

/* contact_speed at K points (rows of K x N arrays), for the test against the Python one. */
int wagner(int K, int N, const double *b, const double *bdot, const double *Q,
           const double *dQ, double *num, double *den)
{
    for (int k = 0; k < K; k++) {
        size_t o = (size_t)k * N;
        contact_speed(N, b + o, bdot + o, Q + o, dQ + o, num + k, den + k);
    }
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

/* The iteration matrices of one factorisation: K systems s_k I - J, k = 0 the real one. */
typedef struct {
    int N, K;
    const cplx *LU;      /* K x N x N: s_k^2 a'^2 M0 + K/alpha, factorised */
    const int *piv;      /* K x N */
    const cplx *sv;      /* K: s_k = mu_k / h */
    const cplx *w;       /* K x 2N: (s_k I - L/a')^-1 u */
    const cplx *den;     /* K: 1 + g.w_k */
    const double *M0;    /* N x N */
    const double *g;     /* 2N */
    double adot;
} Iter;

/* x = (s I - L/a')^-1 r, without the rank-one term; tmp has N entries. */
static void solve_linear(const Iter *it, int k, const cplx *r, cplx *x, cplx *tmp)
{
    int N = it->N;
    cplx s = it->sv[k];
    double ad = it->adot;
    const double *M0 = it->M0;
    for (int i = 0; i < N; i++) {
        cplx acc = 0.0;
        for (int j = 0; j < N; j++) acc += M0[i * N + j] * r[j];
        x[i] = ad * r[N + i] + s * ad * ad * acc;
    }
    lu_solve(N, it->LU + (size_t)k * N * N, it->piv + (size_t)k * N, x);
    for (int j = 0; j < N; j++) tmp[j] = s * x[j] - r[j];
    for (int i = 0; i < N; i++) {
        cplx acc = 0.0;
        for (int j = 0; j < N; j++) acc += M0[i * N + j] * tmp[j];
        x[N + i] = ad * acc;
    }
}

/* x = (s_k I - J)^-1 r by Sherman-Morrison (x may not alias r). */
static void solve_iter(const Iter *it, int k, const cplx *r, cplx *x, cplx *tmp)
{
    int n = 2 * it->N;
    solve_linear(it, k, r, x, tmp);
    cplx gx = 0.0;
    for (int j = 0; j < n; j++) gx += it->g[j] * x[j];
    cplx c = gx / it->den[k];
    const cplx *w = it->w + (size_t)k * n;
    for (int j = 0; j < n; j++) x[j] -= c * w[j];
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

/* x = Re (s_k I - J)^-1 r for a real r of length 2N; returns -1 out of memory. */
static int solve_real(const Iter *it, int k, const double *r, double *x)
{
    int n = 2 * it->N;
    cplx *buf = calloc((size_t)(2 * n + it->N), sizeof(cplx));
    if (!buf) return -1;
    for (int j = 0; j < n; j++) buf[j] = r[j];
    solve_iter(it, k, buf, buf + n, buf + 2 * n);
    for (int j = 0; j < n; j++) x[j] = creal(buf[n + j]);
    free(buf);
    return 0;
}

/* Factorise the K iteration matrices for s_k = sv[k]. u, g: 2N. Outputs LU, piv, w, den.
   Returns 0, or 1 + k for a singular matrix k. */
int radau_factor(int N, int K, const cplx *sv, double adot, const double *M0,
                 const double *Kalpha, const double *u, const double *g,
                 cplx *LU, int *piv, cplx *w, cplx *den)
{
    int n = 2 * N;
    cplx *ur = malloc(sizeof(cplx) * (size_t)(n + N));
    if (!ur) return -1;
    cplx *tmp = ur + n;
    for (int j = 0; j < n; j++) ur[j] = u[j];
    Iter it = {N, K, LU, piv, sv, w, den, M0, g, adot};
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
int radau_solve(int N, int K, int k, const cplx *sv, double adot, const double *M0,
                const double *g, const cplx *LU, const int *piv, const cplx *w,
                const cplx *den, const double *r, double *x)
{
    if (k < 0 || k >= K) return 1;
    Iter it = {N, K, LU, piv, sv, w, den, M0, g, adot};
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
        const double *Zi = Z + (size_t)i * n;
        for (int j = 0; j < n; j++) Y[j] = y[j] + Zi[j];
        const double *b = Y, *q = Y + N;
        const double *fi = f + (size_t)i * N, *Qi = Q + (size_t)i * N, *dQi = dQ + (size_t)i * N;
        const double *Li = L + (size_t)i * N * N;
        double *Fi = F + (size_t)i * n;
        for (int r = 0; r < N; r++) Fi[r] = q[r] - gamma * fi[r];
        chol_solve(N, Li, Fi);                              /* db/dt = M^-1 (q - gamma f) */
        double num, den;
        contact_speed(N, b, Fi, Qi, dQi, &num, &den);
        if (!(num > 0.0) || !isfinite(num * den)) return 1;
        double inv_adot = den / num;
        for (int r = 0; r < N; r++) {
            double acc = 0.0;
            for (int c = 0; c < N; c++) acc += Kalpha[r * N + c] * b[c];
            Fi[N + r] = -acc * inv_adot;
            Fi[r] *= inv_adot;
        }
        for (int j = 0; j < n; j++) if (!isfinite(Fi[j])) return 1;
    }
    return 0;
}

/* NumpyBackend._newton: simplified Newton in the eigen-coordinates W = V^-1 Z of A^-1.
   Z (s x 2N) holds the starting guess and receives the last iterate. m = (s - 1) / 2.
   out[0] = iterations completed, out[1] = last rate (NaN before the second), out[2] = stage
   evaluations. Returns 1 converged, 0 not converged, -1 a stage with a' <= 0 or not finite,
   -2 out of memory. */
static int newton_iter(int s, int N, int m, const double *L, const double *Q, const double *dQ,
                 const double *f, const double *Kalpha, double gamma, const double *y,
                 double *Z, const double *VI_r, const double *V_r, const cplx *VI_c,
                 const cplx *V_c, const cplx *sv, double adot, const double *M0,
                 const double *g, const cplx *LU, const int *piv, const cplx *w,
                 const cplx *den, const double *scale, double tol, int maxiter, double *out)
{
    int n = 2 * N, K = m + 1;
    size_t nd = (size_t)s * n + n, nc = (size_t)K * n * 3 + N;
    double *dbuf = malloc(sizeof(double) * nd);
    cplx *cbuf = malloc(sizeof(cplx) * nc);
    if (!dbuf || !cbuf) { free(dbuf); free(cbuf); return -2; }
    double *F = dbuf, *Y = F + (size_t)s * n;
    cplx *W = cbuf, *R = W + (size_t)K * n, *D = R + (size_t)K * n, *tmpc = D + (size_t)K * n;
    Iter it = {N, K, LU, piv, sv, w, den, M0, g, adot};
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
        nfev += s;
        if (stage_rhs(s, N, L, Q, dQ, f, Kalpha, gamma, y, Z, F, Y)) {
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
            cplx *Dk = D + (size_t)k * n;
            solve_iter(&it, k, Rk, Dk, tmpc);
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

/* Q, Q', S, f and the Cholesky factor L of M = I + gamma S at the s points a (what
   HydroTables.at gives, and L where ImpactSystem.tables_at takes M^-1): Chebyshev panels
   of degree `order` for (Q, Q')
   (coef_QdQ: P x (order+1) x 2N, interleaved) and Q (coef_Q: P x (order+1) x N), and S, f
   as their values at the panel breaks plus a G-point Gauss rule from the break to a. */
int stage_tables(int s, int N, int P, int order, int G, const double *a, const double *breaks,
                 const double *coef_QdQ, const double *coef_Q, const double *S_breaks,
                 const double *f_breaks, const double *gs, const double *gw, double gamma,
                 double *Q, double *dQ, double *f, double *S, double *L)
{
    int nb = order + 1;
    double *T = malloc(sizeof(double) * ((size_t)nb + (size_t)G * N + (size_t)G));
    if (!T) return -2;
    double *Qg = T + nb, *wt = Qg + (size_t)G * N;
    int info = 0;
    for (int i = 0; i < s && !info; i++) {
        double x = a[i];
        int lo_i = 0, hi_i = P;                 /* the last break <= x, clipped to a panel */
        while (hi_i - lo_i > 1) {
            int mid = (lo_i + hi_i) / 2;
            if (breaks[mid] <= x) lo_i = mid; else hi_i = mid;
        }
        int j = lo_i;
        double lo = breaks[j], hi = breaks[j + 1];
        double *Qi = Q + (size_t)i * N, *dQi = dQ + (size_t)i * N, *fi = f + (size_t)i * N;
        double *Si = S + (size_t)i * N * N;
        /* Chebyshev basis at t: T_k by the three-term recurrence */
        double t = (2.0 * x - lo - hi) / (hi - lo);
        t = t < -1.0 ? -1.0 : (t > 1.0 ? 1.0 : t);
        T[0] = 1.0;
        if (nb > 1) T[1] = t;
        for (int k = 2; k < nb; k++) T[k] = 2.0 * t * T[k - 1] - T[k - 2];
        const double *cq = coef_QdQ + (size_t)j * nb * 2 * N;
        for (int r = 0; r < N; r++) { Qi[r] = 0.0; dQi[r] = 0.0; }
        for (int k = 0; k < nb; k++) {
            const double *row = cq + (size_t)k * 2 * N;
            for (int r = 0; r < N; r++) { Qi[r] += T[k] * row[2 * r]; dQi[r] += T[k] * row[2 * r + 1]; }
        }
        /* S and f: the break's values plus Gauss quadrature of (2/pi) x^2 Q Q^T over [lo, a] */
        double half = 0.5 * (x - lo);
        const double *c0 = coef_Q + (size_t)j * nb * N;
        for (int gq = 0; gq < G; gq++) {
            double xg = lo + half * (gs[gq] + 1.0);
            double tg = (2.0 * xg - lo - hi) / (hi - lo);
            tg = tg < -1.0 ? -1.0 : (tg > 1.0 ? 1.0 : tg);
            double *q = Qg + (size_t)gq * N;
            T[0] = 1.0;
            if (nb > 1) T[1] = tg;
            for (int k = 2; k < nb; k++) T[k] = 2.0 * tg * T[k - 1] - T[k - 2];
            for (int r = 0; r < N; r++) q[r] = 0.0;
            for (int k = 0; k < nb; k++) {
                const double *row = c0 + (size_t)k * N;
                for (int r = 0; r < N; r++) q[r] += T[k] * row[r];
            }
            wt[gq] = (2.0 / 3.14159265358979323846) * half * gw[gq] * xg * xg;
        }
        const double *Sb = S_breaks + (size_t)j * N * N, *fb = f_breaks + (size_t)j * N;
        for (int r = 0; r < N; r++) {
            double acc = 0.0;
            for (int gq = 0; gq < G; gq++) acc += wt[gq] * Qg[(size_t)gq * N + r];
            fi[r] = fb[r] - acc;
        }
        for (int r = 0; r < N * N; r++) Si[r] = Sb[r];
        for (int gq = 0; gq < G; gq++) {
            const double *q = Qg + (size_t)gq * N;
            for (int r = 0; r < N; r++) {
                double v = wt[gq] * q[r];
                double *Sr = Si + (size_t)r * N;
                for (int c = r; c < N; c++) Sr[c] += v * q[c];
            }
        }
        for (int r = 0; r < N; r++)
            for (int c = 0; c < r; c++) Si[r * N + c] = Si[c * N + r];
        /* Cholesky factor of M = I + gamma S, lower, row-major (M is symmetric positive
           definite: a failure means the tables are broken) */
        double *Li = L + (size_t)i * N * N;
        for (int r = 0; r < N; r++) {
            for (int c = 0; c <= r; c++) {
                double acc = gamma * Si[r * N + c] + (r == c ? 1.0 : 0.0);
                for (int k = 0; k < c; k++) acc -= Li[r * N + k] * Li[c * N + k];
                if (r == c) {
                    if (!(acc > 0.0)) { info = 1; break; }
                    Li[r * N + r] = sqrt(acc);
                } else {
                    Li[r * N + c] = acc / Li[c * N + c];
                }
            }
            if (info) break;
            for (int c = r + 1; c < N; c++) Li[r * N + c] = 0.0;
        }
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
    contact_speed(N, b, bdot, Q, dQ, &num, &den);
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

/* The error scale of RadauIIA.scale: per block (b, then q), max(atol, rtol * largest entry
   of the block in y0 and y1). */
static void block_scale(int N, const double *y0, const double *y1, double rtol, double atol_b,
                        double atol_q, double *scale)
{
    double sb = 0.0, sq = 0.0;
    for (int j = 0; j < N; j++) {
        sb = fmax(sb, fmax(fabs(y0[j]), fabs(y1[j])));
        sq = fmax(sq, fmax(fabs(y0[N + j]), fabs(y1[N + j])));
    }
    sb = fmax(atol_b, rtol * sb);
    sq = fmax(atol_q, rtol * sq);
    for (int j = 0; j < N; j++) { scale[j] = sb; scale[N + j] = sq; }
}

/* One attempt of a Radau IIA step of size h from y, as RadauIIA.step makes it, on the stage
   tables Q..L (stage_tables at a + c h): the starting guess (the previous step's collocation
   polynomial extrapolated, or 0 without Zprev), the simplified Newton iteration and, if it
   converged, the embedded error estimate.

   meth: nodes c, VI_real, V_real, VI_complex, V_complex, error weights, dense matrix.
   vec (3 x 2N out): the filtered error, Z^T e / h and the error scale. out (4): iterations,
   last rate (NaN before the second), stage evaluations, error norm.
   Returns 1 (converged, error estimated), 0 (Newton not converged), -1 (a stage with a' <= 0
   or a value not finite), -2 (out of memory). */
int radau_attempt(int s, int N, int m, double h, double h_prev, const void *const *meth,
                  const double *Kalpha, double gamma, const double *y, const double *f0,
                  const double *Zprev, const cplx *sv, double adot, const double *M0,
                  const double *g, const cplx *LU, const int *piv, const cplx *w,
                  const cplx *den, double rtol, double atol_b, double atol_q, double tol,
                  int maxiter, const double *Q, const double *dQ, const double *f,
                  const double *L, double *Z, double *vec, double *out)
{
    int n = 2 * N;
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
    block_scale(N, y, y, rtol, atol_b, atol_q, scale);
    int status = newton_iter(s, N, m, L, Q, dQ, f, Kalpha, gamma, y, Z, meth[1], meth[2],
                             meth[3], meth[4], sv, adot, M0, g, LU, piv, w, den, scale, tol,
                             maxiter, out);
    out[3] = NAN;
    if (status != 1) return status;
    const double *z1 = Z + (size_t)(s - 1) * n;
    double *y1 = err;                          /* y1 first, in the space of err */
    for (int j = 0; j < n; j++) y1[j] = y[j] + z1[j];
    block_scale(N, y, y1, rtol, atol_b, atol_q, scale);
    for (int j = 0; j < n; j++) {
        double acc = 0.0;
        for (int i = 0; i < s; i++) acc += Z[(size_t)i * n + j] * ew[i];
        ZE[j] = acc / h;
    }
    Iter it = {N, m + 1, LU, piv, sv, w, den, M0, g, adot};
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
