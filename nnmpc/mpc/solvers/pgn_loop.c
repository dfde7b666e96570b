/* Projected Levenberg–Marquardt on the box [-1, 1]^d, one row at a time, over the generated
 * functions nnmpc_der and nnmpc_fields (nnmpc/mpc/solvers/codegen.py, docs/model.md#codegen).
 *
 * Per row: the free set (a coordinate at a bound whose gradient points outward is fixed), the
 * damped Gauss-Newton step (H_f + (floor + mu) I) s = g_f by Cholesky (H is PSD), the candidate
 * clip(x - s) evaluated with its derivatives, accepted when it lowers J by at least 1e-4 of the
 * model's predicted decrease; mu halves after a good prediction, doubles after a poor one and
 * grows x4 after a rejection. A row stops when the Newton decrement 1/2 g_f' H_f^-1 g_f is below
 * tol (1 + |J|), its free gradient below gtol, mu is beyond 1e12 |lambda|_max, or after max_iter
 * iterations (then up to extra_iter more while the decrement is above extra_tol (1 + |J|)).
 */
#include <math.h>
#include <string.h>

typedef long long int casadi_int;

int nnmpc_der(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int nnmpc_fields(const double** arg, double** res, casadi_int* iw, double* w, int mem);

#define EDGE (1.0 - 1e-12)
#define MU_MAX 1e12
#define DMAX 64

enum { O_MAX_ITER, O_EXTRA_ITER, O_TOL, O_GTOL, O_INITIAL_DAMPING, O_FLOOR, O_EXTRA_TOL, O_COUNT };

static casadi_int* IW; /* integer work of the generated functions (set per call of nnmpc_solve) */

static int der(const double* x, const double* p, double* f, double* g, double* h, double* w) {
    const double* arg[2] = {x, p};
    double* res[3] = {f, g, h};
    return nnmpc_der(arg, res, IW, w, 0);
}

static int finite_all(const double* v, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* Cholesky of A + shift I (d x d, row-major) into L; 0 if not positive definite. */
static int cholesky(const double* a, double shift, int d, double* l) {
    for (int i = 0; i < d; ++i) {
        for (int j = 0; j <= i; ++j) {
            double s = a[i * d + j] + (i == j ? shift : 0.0);
            for (int k = 0; k < j; ++k) s -= l[i * d + k] * l[j * d + k];
            if (i == j) {
                if (!(s > 0.0)) return 0;
                l[i * d + i] = sqrt(s);
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    return 1;
}

static void cholesky_solve(const double* l, const double* b, int d, double* out) {
    for (int i = 0; i < d; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= l[i * d + k] * out[k];
        out[i] = s / l[i * d + i];
    }
    for (int i = d - 1; i >= 0; --i) {
        double s = out[i];
        for (int k = i + 1; k < d; ++k) s -= l[k * d + i] * out[k];
        out[i] = s / l[i * d + i];
    }
}

/* The largest eigenvalue of the PSD matrix A (power iteration from the ones vector). */
static double top_eigenvalue(const double* a, int d) {
    double v[DMAX], av[DMAX], lam = 0.0;
    for (int i = 0; i < d; ++i) v[i] = 1.0 / sqrt((double)d);
    for (int it = 0; it < 32; ++it) {
        double norm = 0.0;
        for (int i = 0; i < d; ++i) {
            double s = 0.0;
            for (int j = 0; j < d; ++j) s += a[i * d + j] * v[j];
            av[i] = s;
            norm += s * s;
        }
        norm = sqrt(norm);
        if (!(norm > 0.0)) return 0.0;
        lam = norm;
        for (int i = 0; i < d; ++i) v[i] = av[i] / norm;
    }
    for (int i = 0; i < d; ++i)
        if (a[i * d + i] > lam) lam = a[i * d + i];
    return lam;
}

/* The free-set model at x: g_f, H_f (fixed coordinates: unit diagonal), its largest eigenvalue. */
static double free_model(const double* x, const double* g, const double* h, int d, double* gf, double* hf) {
    int free_[DMAX];
    for (int i = 0; i < d; ++i) {
        free_[i] = !(fabs(x[i]) >= EDGE && x[i] * g[i] < 0.0);
        gf[i] = free_[i] ? g[i] : 0.0;
    }
    for (int i = 0; i < d; ++i)
        for (int j = 0; j < d; ++j)
            hf[i * d + j] = (free_[i] && free_[j]) ? h[i * d + j] : (i == j ? 1.0 : 0.0);
    return top_eigenvalue(hf, d);
}

/* Solve one row from x (in place); returns the number of derivative evaluations. */
static int solve_row(double* x, const double* p, const double* opt, int d, double* f_out, long long* iters,
                     int* converged, double* w) {
    double g[DMAX], h[DMAX * DMAX], gf[DMAX], hf[DMAX * DMAX], l[DMAX * DMAX], s[DMAX];
    double cand[DMAX], gc[DMAX], hc[DMAX * DMAX], f, fc;
    int evals = 1, max_iter = (int)opt[O_MAX_ITER], total_iter = max_iter + (int)opt[O_EXTRA_ITER];
    for (int i = 0; i < d; ++i) x[i] = fmin(fmax(x[i], -1.0), 1.0);
    int ok = der(x, p, &f, g, h, w) == 0 && isfinite(f) && finite_all(g, d) && finite_all(h, d * d);
    if (!ok) { /* restart at zero input */
        memset(x, 0, sizeof(double) * d);
        ++evals;
        ok = der(x, p, &f, g, h, w) == 0 && isfinite(f) && finite_all(g, d) && finite_all(h, d * d);
    }
    *iters = 0;
    *converged = 0;
    if (!ok) {
        *f_out = INFINITY;
        return evals;
    }
    double mu = NAN;
    for (int it = 0; it < total_iter; ++it) {
        double top = free_model(x, g, h, d, gf, hf);
        double floor_ = opt[O_FLOOR] * (1.0 + top);
        double decrement = 0.0, gmax = 0.0;
        if (cholesky(hf, floor_, d, l)) {
            cholesky_solve(l, gf, d, s);
            for (int i = 0; i < d; ++i) decrement += 0.5 * gf[i] * s[i];
        }
        for (int i = 0; i < d; ++i) gmax = fmax(gmax, fabs(gf[i]));
        if (decrement <= opt[O_TOL] * (1.0 + fabs(f)) || gmax <= opt[O_GTOL]) {
            *converged = 1;
            break;
        }
        if (it >= max_iter && decrement <= opt[O_EXTRA_TOL] * (1.0 + fabs(f))) break;
        if (isnan(mu)) mu = opt[O_INITIAL_DAMPING] * top;
        if (!cholesky(hf, floor_ + mu, d, l)) {
            mu *= 4.0;
            continue;
        }
        cholesky_solve(l, gf, d, s);
        double pred = 0.0;
        for (int i = 0; i < d; ++i) cand[i] = fmin(fmax(x[i] - s[i], -1.0), 1.0);
        for (int i = 0; i < d; ++i) {
            double st = cand[i] - x[i], hs = floor_ * st;
            for (int j = 0; j < d; ++j) hs += hf[i * d + j] * (cand[j] - x[j]);
            pred -= st * gf[i] + 0.5 * st * hs;
        }
        ++evals;
        ++*iters;
        int good = der(cand, p, &fc, gc, hc, w) == 0 && isfinite(fc) && finite_all(gc, d) && finite_all(hc, d * d);
        double ratio = (f - fc) / fmax(pred, 1e-300), margin = 1e-11 * (1.0 + fabs(f));
        if (good && ratio > 1e-4 && fc < f - margin) {
            memcpy(x, cand, sizeof(double) * d);
            memcpy(g, gc, sizeof(double) * d);
            memcpy(h, hc, sizeof(double) * d * d);
            f = fc;
            mu *= ratio > 0.75 ? 0.5 : (ratio < 0.25 ? 2.0 : 1.0);
            mu = fmax(mu, 1e-3 * opt[O_INITIAL_DAMPING] * top);
        } else {
            mu *= 4.0;
            if (mu > MU_MAX * (top > 0.0 ? top : 1.0)) {
                *converged = 1; /* no descent left */
                break;
            }
        }
    }
    *f_out = f;
    return evals;
}

/* Solve `rows` rows: x (rows, d) in place, p (rows, n_p); the fields at the solutions into
 * theta, ee, dist, terms (rows, each size); evals (rows,) derivative evaluations. */
int nnmpc_solve(int rows, int d, int n_p, const double* opt, double* x, const double* p, double* f,
                long long* iters, int* converged, long long* evals, double* theta, double* ee, double* dist,
                double* terms, const long long* sizes, casadi_int* iw, double* w) {
    if (d > DMAX) return -1;
    IW = iw;
    for (int r = 0; r < rows; ++r) {
        double* xr = x + (long long)r * d;
        const double* pr = p + (long long)r * n_p;
        evals[r] = solve_row(xr, pr, opt, d, f + r, iters + r, converged + r, w);
        const double* arg[2] = {xr, pr};
        double* res[4] = {theta + r * sizes[0], ee + r * sizes[1], dist + r * sizes[2], terms + r * sizes[3]};
        if (nnmpc_fields(arg, res, iw, w, 0)) return -2;
    }
    return 0;
}
