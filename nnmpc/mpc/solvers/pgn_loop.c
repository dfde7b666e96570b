/* Projected Levenberg–Marquardt on the box [-1, 1]^d, one row at a time, over the generated
 * functions nnmpc_der, nnmpc_fields and nnmpc_segments (nnmpc/mpc/solvers/codegen.py,
 * docs/model.md#codegen).
 *
 * Before each evaluation the capsule-box distances' segment parameters t are computed here from the
 * capsule axes (segment_box_t: the algorithm of nnmpc.geometry.segment_box_sdf, with branches) and
 * passed to the generated functions, which differentiate with t held.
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
int nnmpc_segments(const double** arg, double** res, casadi_int* iw, double* w, int mem);

#define EDGE (1.0 - 1e-12)
#define MU_MAX 1e12
#define DMAX 64

enum { O_MAX_ITER, O_EXTRA_ITER, O_TOL, O_GTOL, O_INITIAL_DAMPING, O_FLOOR, O_EXTRA_TOL, O_COUNT };

static casadi_int* IW; /* integer work of the generated functions (set per call of nnmpc_solve) */

/* The layout of the segment parameters (set per call of nnmpc_solve): steps N_P, capsules C, boxes
 * K, the offsets of the box centres and half extents (K, 3) in p, and scratch for the axes and t. */
static long long N_STEPS, N_CAPS, N_BOXES, OFF_BOX_C, OFF_BOX_H;
static double *ENDS, *HELD;
/* The fields F and the cost's curvature in them: nnmpc_der gives dJ/dF (N_F), J_F (N_F x d,
 * column-major) and the nonzeros of H_F (CCS pattern COLIND, ROW); W is scratch (N_F x d). */
static long long N_F, DIM;
static char* ROW_USED;
static double* WORK;
static const long long *COLIND, *ROW;
static double *GRAD_F, *JAC_F, *CURV_F, *W_F;

static double clip(double x, double lo, double hi) { return fmin(fmax(x, lo), hi); }

/* F'(t)/2 of F(t) = sum relu(|u + t d| - h)^2 (the squared distance of the segment point to the box). */
static double half_slope(const double* u, const double* d, const double* h, double t) {
    double out = 0.0;
    for (int i = 0; i < 3; ++i) {
        double x = u[i] + t * d[i];
        out += (x - clip(x, -h[i], h[i])) * d[i];
    }
    return out;
}

#define HELD_PER_PAIR 14

/* The segment parameter t in [0, 1] of min_t sdf_box(a + t (b - a)) (box centre c, half extents h):
 * the root of F' between its knots when the segment misses the box, else the minimum of the upper
 * envelope of six lines over t = 0, 1 and their 15 crossings (first minimal candidate). held (14):
 * t, then where that minimum is a vertex (the two highest lines at t tie within rounding, with
 * slopes of opposite sign, 0 < t < 1) the flag 1 and the one-hot choices of those two lines, else
 * zeros (nnmpc.geometry's jet: the derivative is then that of the moving vertex). */
static double segment_box_t(const double* a, const double* b, const double* c, const double* h, double* held) {
    memset(held, 0, sizeof(double) * HELD_PER_PAIR);
    double u[3], d[3], knots[8], x[3];
    for (int i = 0; i < 3; ++i) {
        u[i] = a[i] - c[i];
        d[i] = b[i] - a[i];
    }
    knots[0] = 0.0;
    knots[1] = 1.0;
    for (int sg = 0; sg < 2; ++sg)
        for (int i = 0; i < 3; ++i) {
            double sign = sg ? -1.0 : 1.0;
            knots[2 + 3 * sg + i] = clip(d[i] != 0.0 ? (sign * h[i] - u[i]) / d[i] : 0.0, 0.0, 1.0);
        }
    double t_lo = 0.0, t_hi = 1.0;
    for (int k = 0; k < 8; ++k) {
        int neg = half_slope(u, d, h, knots[k]) < 0.0;
        t_lo = fmax(t_lo, neg ? knots[k] : 0.0);
        t_hi = fmin(t_hi, neg ? 1.0 : knots[k]);
    }
    double g_lo = half_slope(u, d, h, t_lo), g_hi = half_slope(u, d, h, t_hi), denom = g_hi - g_lo;
    double t_out = t_lo + clip(denom > 0.0 ? -g_lo / denom : 0.0, 0.0, 1.0) * (t_hi - t_lo);
    double gap2 = 0.0;
    for (int i = 0; i < 3; ++i) {
        x[i] = u[i] + t_out * d[i];
        double e = x[i] - clip(x[i], -h[i], h[i]);
        gap2 += e * e;
    }
    double su = fmax(fmax(fabs(u[0]), fabs(u[1])), fabs(u[2]));
    double sd = fmax(fmax(fabs(d[0]), fabs(d[1])), fabs(d[2]));
    double tol = 64.0 * 2.220446049250313e-16 * (su + sd + fmax(fmax(h[0], h[1]), h[2]));
    held[0] = t_out;
    if (!(gap2 <= tol * tol)) return t_out;
    double sl[6], cl[6];
    for (int i = 0; i < 3; ++i) {
        sl[i] = d[i];
        sl[3 + i] = -d[i];
        cl[i] = u[i] - h[i];
        cl[3 + i] = -u[i] - h[i];
    }
    double best_v = INFINITY, best_t = 0.0;
    for (int q = -2; q < 15; ++q) { /* t = 0, t = 1, then the 15 pairs in itertools.combinations order */
        double t;
        if (q < 0) {
            t = q == -2 ? 0.0 : 1.0;
        } else {
            int i = 0, j = 1, r = q;
            while (r >= 5 - i) { r -= 5 - i; ++i; }
            j = i + 1 + r;
            double ds = sl[i] - sl[j];
            t = clip(ds != 0.0 ? (cl[j] - cl[i]) / ds : 0.0, 0.0, 1.0);
        }
        double env = sl[0] * t + cl[0];
        for (int k = 1; k < 6; ++k) env = fmax(env, sl[k] * t + cl[k]);
        if (q == -2 || env < best_v) {
            best_v = env;
            best_t = t;
        }
    }
    if (!(best_v <= 0.0)) return t_out;
    held[0] = best_t;
    int i0 = 0, i1 = -1;
    double v[6];
    for (int k = 0; k < 6; ++k) {
        v[k] = sl[k] * best_t + cl[k];
        if (v[k] > v[i0]) i0 = k;
    }
    for (int k = 0; k < 6; ++k)
        if (k != i0 && (i1 < 0 || v[k] > v[i1])) i1 = k;
    if (v[i0] - v[i1] <= tol && sl[i0] * sl[i1] < 0.0 && best_t > 0.0 && best_t < 1.0) {
        held[1] = 1.0;
        held[2 + i0] = 1.0;
        held[8 + i1] = 1.0;
    }
    return best_t;
}

/* segment_box_t for callers of the library (tests). */
double nnmpc_segment_box_t(const double* a, const double* b, const double* c, const double* h) {
    double held[HELD_PER_PAIR];
    return segment_box_t(a, b, c, h, held);
}

/* The held segment parameters at x into HELD (nothing without boxes). */
static int held(const double* x, const double* p, double* w) {
    if (N_BOXES == 0) return 0;
    const double* arg[2] = {x, p};
    double* res[1] = {ENDS};
    if (nnmpc_segments(arg, res, IW, w, 0)) return 1;
    for (long long jc = 0; jc < N_STEPS * N_CAPS; ++jc)
        for (long long k = 0; k < N_BOXES; ++k)
            segment_box_t(ENDS + 6 * jc, ENDS + 6 * jc + 3, p + OFF_BOX_C + 3 * k, p + OFF_BOX_H + 3 * k,
                          HELD + (jc * N_BOXES + k) * HELD_PER_PAIR);
    return 0;
}

/* J, its gradient g = J_F' dJ/dF and the Gauss-Newton Hessian H = J_F' H_F J_F at x (H_F's entries
 * that are zero at run time are skipped: W = H_F J_F only over them, H over W's nonzero rows). */
static int der(const double* x, const double* p, double* f, double* g, double* h, double* w) {
    if (held(x, p, w)) return 1;
    const double* arg[3] = {x, p, HELD};
    double* res[4] = {f, GRAD_F, JAC_F, CURV_F};
    if (nnmpc_der(arg, res, IW, w, 0)) return 1;
    int d = (int)DIM;
    for (int k = 0; k < d; ++k) {
        double s = 0.0;
        const double* col = JAC_F + N_F * k;
        for (long long r = 0; r < N_F; ++r) s += col[r] * GRAD_F[r];
        g[k] = s;
    }
    memset(W_F, 0, sizeof(double) * N_F * d);
    memset(ROW_USED, 0, sizeof(char) * N_F);
    for (long long c = 0; c < N_F; ++c)
        for (long long nz = COLIND[c]; nz < COLIND[c + 1]; ++nz) {
            double v = CURV_F[nz];
            if (v == 0.0) continue;
            long long r = ROW[nz];
            ROW_USED[r] = 1;
            for (int l = 0; l < d; ++l) W_F[r + N_F * l] += v * JAC_F[c + N_F * l];
        }
    for (int k = 0; k < d; ++k)
        for (int l = 0; l < d; ++l) h[k * d + l] = 0.0;
    for (long long r = 0; r < N_F; ++r) {
        if (!ROW_USED[r]) continue;
        for (int k = 0; k < d; ++k) {
            double a = JAC_F[r + N_F * k];
            if (a == 0.0) continue;
            for (int l = 0; l < d; ++l) h[k * d + l] += a * W_F[r + N_F * l];
        }
    }
    for (int k = 0; k < d; ++k)
        for (int l = 0; l < k; ++l) {
            double m = 0.5 * (h[k * d + l] + h[l * d + k]);
            h[k * d + l] = m;
            h[l * d + k] = m;
        }
    return 0;
}

/* der() for callers of the library (tests): J, g (d,), H (d, d) at x. */
int nnmpc_gauss_newton(const double* x, const double* p, double* f, double* g, double* h) {
    return der(x, p, f, g, h, WORK);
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

/* Set the layout and the scratch buffers (also before nnmpc_gauss_newton): geometry = (N_P, C, K,
 * offsets of the box centres and half extents in p, N_F, nnz of H_F); pattern = H_F's CCS column
 * starts (N_F + 1) then rows (nnz); scratch: dJ/dF (N_F), J_F (N_F d), H_F (nnz), W (N_F d). */
int nnmpc_setup(int d, const long long* geometry, double* ends, double* held_t, const long long* pattern,
                double* scratch, char* row_used, casadi_int* iw, double* w) {
    if (d > DMAX) return -1;
    DIM = d;
    IW = iw;
    WORK = w;
    N_STEPS = geometry[0];
    N_CAPS = geometry[1];
    N_BOXES = geometry[2];
    OFF_BOX_C = geometry[3];
    OFF_BOX_H = geometry[4];
    N_F = geometry[5];
    ENDS = ends;
    HELD = held_t;
    COLIND = pattern;
    ROW = pattern + N_F + 1;
    GRAD_F = scratch;
    JAC_F = GRAD_F + N_F;
    CURV_F = JAC_F + N_F * d;
    W_F = CURV_F + geometry[6];
    ROW_USED = row_used;
    return 0;
}

/* Solve the S starts of each of B problems: x (B*S, d) in place (problem-major), p (B, n_p) one row
 * per problem; f, iters, converged, evals (B*S,); best (B,) each problem's best start (the first
 * within 1e-11 (1 + |min|) of the lowest finite cost, as nnmpc.mpc.solvers.base.first_best; 0 if
 * none is finite) and the fields at it into theta, ee, dist, terms (B, each size). */
int nnmpc_solve(int problems, int starts, int d, int n_p, const double* opt, double* x, const double* p, double* f,
                long long* iters, int* converged, long long* evals, long long* best, double* theta, double* ee,
                double* dist, double* terms, const long long* sizes, const long long* geometry, double* ends,
                double* held_t, const long long* pattern, double* scratch, char* row_used, casadi_int* iw,
                double* w) {
    if (nnmpc_setup(d, geometry, ends, held_t, pattern, scratch, row_used, iw, w)) return -1;

    for (int b = 0; b < problems; ++b) {
        const double* pr = p + (long long)b * n_p;
        double low = INFINITY;
        for (int s = 0; s < starts; ++s) {
            long long r = (long long)b * starts + s;
            evals[r] = solve_row(x + r * d, pr, opt, d, f + r, iters + r, converged + r, w);
            if (f[r] < low) low = f[r];
        }
        int pick = 0;
        if (isfinite(low))
            for (int s = 0; s < starts; ++s)
                if (f[(long long)b * starts + s] <= low + 1e-11 * (1.0 + fabs(low))) {
                    pick = s;
                    break;
                }
        best[b] = pick;
        const double* xb = x + ((long long)b * starts + pick) * d;
        if (held(xb, pr, w)) return -2;
        const double* arg[3] = {xb, pr, held_t};
        double* res[4] = {theta + b * sizes[0], ee + b * sizes[1], dist + b * sizes[2], terms + b * sizes[3]};
        if (nnmpc_fields(arg, res, iw, w, 0)) return -2;
    }
    return 0;
}
