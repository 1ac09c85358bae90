/* The composited (pixel, Gaussian) pair list of one image, in plain C.
 *
 * The compiled twin of `composite.build_pair_list` (representations/splat/composite.py holds the
 * conventions and the pure-torch path; `compiled.py` builds this file with the system's C compiler and
 * calls it through ctypes). Inputs are the per-row spans of `_row_spans`: rows in Gaussian-major depth
 * order, each with the depth rank of its Gaussian, its first pixel, its pixel count and the coefficients
 * of sigma(lx) = (qa lx + qb) lx + qc plus the opacity. The Gaussians are composited front to back in
 * one pass, with the per-pixel state (transmittance, stopped, pair count: small enough to stay in cache)
 * updated pair by pair, so no sort is needed. Sigma, exp, alpha and weights are computed in the pair
 * type `real` (float or double) operation for operation as in the torch path, with the 1/255, 0.99 and
 * 1e-4 constants of 3DGS; the transmittance is a running product in double (gsplat's rule; the torch
 * path sums logs, so the two agree to rounding). Every output array is allocated by the caller with
 * `capacity` entries (the candidate count, an upper bound of the P pairs written); the function returns
 * P, or -1 when its scratch memory cannot be allocated.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define ALPHA_MAX 0.99
#define ALPHA_MIN (1.0 / 255.0)
#define TRANSMITTANCE_MIN 1e-4

/* built once per pair type: -DPAIRS_REAL=float -DPAIRS_NAME=openhype_pairs_f32 -DPAIRS_EXP=expf, and double */
typedef PAIRS_REAL real;

int64_t PAIRS_NAME(int64_t n_rows, const int32_t *row_rank, const int64_t *row_pix0, const int64_t *row_count,
                   const real *row_coef, int64_t n_pixels, int64_t n_gauss, int64_t capacity,
                   int64_t *crow, int32_t *rank, int32_t *pix, real *alpha, real *transmittance, real *weight,
                   int64_t *t_crow, int32_t *t_rank, int32_t *t_pix, real *t_weight, real *t_grad_vis,
                   int64_t *t_to_pm, real *final_transmittance) {
    const real alpha_min = (real)ALPHA_MIN, alpha_max = (real)ALPHA_MAX;
    /* per pixel: transmittance so far (double; negated once the pixel has stopped) and pairs so far;
       per pair, Gaussian-major: alpha, transmittance before it and its rank inside its pixel */
    double *state_t = malloc(sizeof(double) * (size_t)(n_pixels ? n_pixels : 1));
    int64_t *n_in = calloc((size_t)n_pixels + 1, sizeof(int64_t));
    int64_t *slot = malloc(sizeof(int64_t) * (size_t)(capacity ? capacity : 1));
    real *g_alpha = malloc(sizeof(real) * (size_t)(capacity ? capacity : 1));
    real *g_trans = malloc(sizeof(real) * (size_t)(capacity ? capacity : 1));
    if (!state_t || !n_in || !slot || !g_alpha || !g_trans) {
        free(state_t); free(n_in); free(slot); free(g_alpha); free(g_trans);
        return -1;
    }
    for (int64_t p = 0; p < n_pixels; ++p) state_t[p] = 1.0;
    /* Gaussians front to back (rows are Gaussian-major in depth order, pixels ascending inside a row):
       the included pairs come out Gaussian-major, by rank then pixel. */
    int64_t n_pairs = 0;
    memset(t_crow, 0, sizeof(int64_t) * ((size_t)n_gauss + 1));
    for (int64_t r = 0; r < n_rows; ++r) {
        const real qa = row_coef[4 * r], qb = row_coef[4 * r + 1], qc = row_coef[4 * r + 2];
        const real opacity = row_coef[4 * r + 3];
        const int64_t pix0 = row_pix0[r];
        const int32_t g = row_rank[r];
        for (int64_t lx = 0; lx < row_count[r]; ++lx) {
            const int64_t p = pix0 + lx;
            const double t = state_t[p];
            if (t < 0.0) continue;
            const real x = (real)lx;
            const real sigma = (qa * x + qb) * x + qc;
            if (!(sigma >= 0)) continue;
            const real vis = PAIRS_EXP(-sigma);
            const real raw = opacity * vis;
            if (!(raw >= alpha_min)) continue;
            const real a = raw < alpha_max ? raw : alpha_max;
            const double t_after = t * (1.0 - (double)a);
            if (!(t_after > TRANSMITTANCE_MIN)) { state_t[p] = -t; continue; }
            const real t_real = (real)t;
            t_rank[n_pairs] = g;
            t_pix[n_pairs] = (int32_t)p;
            g_alpha[n_pairs] = a;
            t_weight[n_pairs] = a * t_real;
            t_grad_vis[n_pairs] = raw <= alpha_max ? vis : (real)0;
            g_trans[n_pairs] = t_real;
            slot[n_pairs] = n_in[p]++;
            t_crow[g + 1] += 1;
            state_t[p] = t_after;
            ++n_pairs;
        }
    }
    for (int64_t g = 0; g < n_gauss; ++g) t_crow[g + 1] += t_crow[g];
    crow[0] = 0;
    for (int64_t p = 0; p < n_pixels; ++p) {
        crow[p + 1] = crow[p] + n_in[p];
        /* a stopped pixel keeps the transmittance before the pair that stopped it */
        final_transmittance[p] = (real)fabs(state_t[p]);
    }
    for (int64_t q = 0; q < n_pairs; ++q) {
        const int64_t at = crow[t_pix[q]] + slot[q];
        t_to_pm[q] = at;
        rank[at] = t_rank[q];
        pix[at] = t_pix[q];
        alpha[at] = g_alpha[q];
        transmittance[at] = g_trans[q];
        weight[at] = t_weight[q];
    }
    free(state_t); free(n_in); free(slot); free(g_alpha); free(g_trans);
    return n_pairs;
}
