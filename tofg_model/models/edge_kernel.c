/* The per-edge part of the TOFG graph layer, fused: s_i = sum_{j -> i} relu(layer_norm(a_i + c_j + t_e)),
 * and its backward, in one pass over each receiver's (or sender's) edges. Per edge only the
 * LayerNorm's mean and 1 / std are kept for the backward, never a row. Loaded by edge_kernel.py
 * through ctypes; the Python side owns every buffer.
 *
 * Edges come grouped (CSR): by receiver for the forward and for the gradients of a, w, b and the
 * type table; by sender for the gradient of c. Each output row is summed by one call, in edge order,
 * so results do not depend on how the Python side splits the rows over threads. Per-block partial
 * sums (w, b, type table) are reduced in block order for the same reason.
 *
 * This file includes itself twice, for float (suffix _f32) and double (_f64). */

#ifndef REAL
#include <math.h>
#include <stdint.h>
#include <string.h>

#define REAL float
#define SFX(name) name##_f32
#include "edge_kernel.c"
#undef REAL
#undef SFX
#define REAL double
#define SFX(name) name##_f64
#include "edge_kernel.c"
#undef REAL
#undef SFX

#else

/* Edges go four at a time: four independent LayerNorm reductions keep the vector units busy where one
 * edge's would wait on its own sums. Slots past the group's `count` repeat its first edge and are
 * masked out (keep = 0). */
#define GROUP 4

/* xhat = (z - mean) * rstd of z = a_g + c_g + t_g for the four slots, into z (4 rows of d); the means
 * into m, rstd into r. */
static inline __attribute__((always_inline)) void SFX(normalise4)(int64_t d, const REAL *const *a, const REAL *const *c,
                                                                  const REAL *const *t, double eps, REAL *z, REAL *m,
                                                                  REAL *r) {
    const REAL *a0 = a[0], *a1 = a[1], *a2 = a[2], *a3 = a[3];
    const REAL *c0 = c[0], *c1 = c[1], *c2 = c[2], *c3 = c[3];
    const REAL *t0 = t[0], *t1 = t[1], *t2 = t[2], *t3 = t[3];
    REAL *z0 = z, *z1 = z + d, *z2 = z + 2 * d, *z3 = z + 3 * d;
    REAL m0 = 0, m1 = 0, m2 = 0, m3 = 0;
#pragma omp simd reduction(+ : m0, m1, m2, m3)
    for (int64_t k = 0; k < d; k++) {
        z0[k] = a0[k] + c0[k] + t0[k];
        z1[k] = a1[k] + c1[k] + t1[k];
        z2[k] = a2[k] + c2[k] + t2[k];
        z3[k] = a3[k] + c3[k] + t3[k];
        m0 += z0[k];
        m1 += z1[k];
        m2 += z2[k];
        m3 += z3[k];
    }
    m0 /= (REAL)d;
    m1 /= (REAL)d;
    m2 /= (REAL)d;
    m3 /= (REAL)d;
    REAL v0 = 0, v1 = 0, v2 = 0, v3 = 0;
#pragma omp simd reduction(+ : v0, v1, v2, v3)
    for (int64_t k = 0; k < d; k++) {
        z0[k] -= m0;
        z1[k] -= m1;
        z2[k] -= m2;
        z3[k] -= m3;
        v0 += z0[k] * z0[k];
        v1 += z1[k] * z1[k];
        v2 += z2[k] * z2[k];
        v3 += z3[k] * z3[k];
    }
    REAL r0 = (REAL)(1.0 / sqrt((double)(v0 / (REAL)d) + eps)), r1 = (REAL)(1.0 / sqrt((double)(v1 / (REAL)d) + eps));
    REAL r2 = (REAL)(1.0 / sqrt((double)(v2 / (REAL)d) + eps)), r3 = (REAL)(1.0 / sqrt((double)(v3 / (REAL)d) + eps));
#pragma omp simd
    for (int64_t k = 0; k < d; k++) {
        z0[k] *= r0;
        z1[k] *= r1;
        z2[k] *= r2;
        z3[k] *= r3;
    }
    m[0] = m0, m[1] = m1, m[2] = m2, m[3] = m3;
    r[0] = r0, r[1] = r1, r[2] = r2, r[3] = r3;
}

/* xhat as normalise4 gives it, from the forward's stored means m and rstd r: no reductions. */
static inline __attribute__((always_inline)) void SFX(renormalise4)(int64_t d, const REAL *const *a,
                                                                    const REAL *const *c, const REAL *const *t,
                                                                    const REAL *m, const REAL *r, REAL *z) {
    const REAL *a0 = a[0], *a1 = a[1], *a2 = a[2], *a3 = a[3];
    const REAL *c0 = c[0], *c1 = c[1], *c2 = c[2], *c3 = c[3];
    const REAL *t0 = t[0], *t1 = t[1], *t2 = t[2], *t3 = t[3];
    const REAL m0 = m[0], m1 = m[1], m2 = m[2], m3 = m[3], r0 = r[0], r1 = r[1], r2 = r[2], r3 = r[3];
    REAL *z0 = z, *z1 = z + d, *z2 = z + 2 * d, *z3 = z + 3 * d;
#pragma omp simd
    for (int64_t k = 0; k < d; k++) {
        z0[k] = (a0[k] + c0[k] + t0[k] - m0) * r0;
        z1[k] = (a1[k] + c1[k] + t1[k] - m1) * r1;
        z2[k] = (a2[k] + c2[k] + t2[k] - m2) * r2;
        z3[k] = (a3[k] + c3[k] + t3[k] - m3) * r3;
    }
}

/* dL/dz of the four slots into y (4 rows of d), given xhat in z, rstd in r, dL/ds of each slot's
 * receiver in g, and keep; adds dL/dw and dL/db to gw and gb when they are given. */
static inline __attribute__((always_inline)) void SFX(edge_grad4)(int64_t d, const REAL *z, const REAL *r,
                                                                  const REAL *const *g, const REAL *keep,
                                                                  const REAL *w, const REAL *b, REAL *y, REAL *gw,
                                                                  REAL *gb) {
    const REAL *z0 = z, *z1 = z + d, *z2 = z + 2 * d, *z3 = z + 3 * d;
    const REAL *g0 = g[0], *g1 = g[1], *g2 = g[2], *g3 = g[3];
    const REAL k0 = keep[0], k1 = keep[1], k2 = keep[2], k3 = keep[3];
    REAL *y0 = y, *y1 = y + d, *y2 = y + 2 * d, *y3 = y + 3 * d;
    REAL p0 = 0, p1 = 0, p2 = 0, p3 = 0, q0 = 0, q1 = 0, q2 = 0, q3 = 0;
#pragma omp simd reduction(+ : p0, p1, p2, p3, q0, q1, q2, q3)
    for (int64_t k = 0; k < d; k++) {
        /* the ReLU passes the gradient where its input was > 0, as torch's does */
        /* (selects of constants, then plain loads: a select of loads would not vectorise) */
        REAL u0 = (z0[k] * w[k] + b[k] > 0 ? k0 : 0) * g0[k], u1 = (z1[k] * w[k] + b[k] > 0 ? k1 : 0) * g1[k];
        REAL u2 = (z2[k] * w[k] + b[k] > 0 ? k2 : 0) * g2[k], u3 = (z3[k] * w[k] + b[k] > 0 ? k3 : 0) * g3[k];
        if (gw) {
            gw[k] += u0 * z0[k] + u1 * z1[k] + u2 * z2[k] + u3 * z3[k];
            gb[k] += u0 + u1 + u2 + u3;
        }
        y0[k] = u0 * w[k];
        y1[k] = u1 * w[k];
        y2[k] = u2 * w[k];
        y3[k] = u3 * w[k];
        p0 += y0[k];
        p1 += y1[k];
        p2 += y2[k];
        p3 += y3[k];
        q0 += y0[k] * z0[k];
        q1 += y1[k] * z1[k];
        q2 += y2[k] * z2[k];
        q3 += y3[k] * z3[k];
    }
    p0 /= (REAL)d, p1 /= (REAL)d, p2 /= (REAL)d, p3 /= (REAL)d;
    q0 /= (REAL)d, q1 /= (REAL)d, q2 /= (REAL)d, q3 /= (REAL)d;
    const REAL r0 = r[0], r1 = r[1], r2 = r[2], r3 = r[3];
#pragma omp simd
    for (int64_t k = 0; k < d; k++) {
        y0[k] = r0 * (y0[k] - p0 - z0[k] * q0);
        y1[k] = r1 * (y1[k] - p1 - z1[k] * q1);
        y2[k] = r2 * (y2[k] - p2 - z2[k] * q2);
        y3[k] = r3 * (y3[k] - p3 - z3[k] * q3);
    }
}

/* The slots of the group of edges [e, end) (at most GROUP): the row of `rows` each edge names (its
 * sender or receiver, `stride` apart) and its type row (tstride apart: 0 when there is no type table);
 * returns the count. Unused slots repeat the first edge. */
static inline int64_t SFX(slots)(int64_t e, int64_t end, const int64_t *index, const int64_t *type, const REAL *rows,
                                 int64_t stride, const REAL *table, int64_t tstride, const REAL **row,
                                 const REAL **trow, int64_t *edge, REAL *keep) {
    int64_t count = end - e < GROUP ? end - e : GROUP;
    for (int64_t s = 0; s < GROUP; s++) {
        int64_t f = s < count ? e + s : e;
        edge[s] = f;
        row[s] = rows + index[f] * stride;
        trow[s] = table + type[f] * tstride;
        keep[s] = s < count;
    }
    return count;
}

/* Forward for receivers [lo, hi): out_i = sum over i's edges of relu(xhat * w + b). a and c rows are
 * ld apart (the two halves of one (N, 2D) product); the type table's rows tstride apart (0: a
 * single row of zeros). stats (E, 2), when given, gets each edge's LayerNorm mean and rstd, in
 * receiver order, for the backward. scratch: 4 d. */
void SFX(phi_sum_forward)(int64_t d, int64_t lo, int64_t hi, const int64_t *rowptr, const int64_t *src,
                          const int64_t *type, const REAL *a, const REAL *c, int64_t ld, const REAL *table,
                          int64_t tstride, const REAL *w, const REAL *b, double eps, REAL *out, REAL *stats,
                          REAL *scratch) {
    const REAL *ar[GROUP], *cr[GROUP], *tr[GROUP];
    REAL keep[GROUP], m[GROUP], r[GROUP];
    int64_t edge[GROUP];
    REAL *z0 = scratch, *z1 = scratch + d, *z2 = scratch + 2 * d, *z3 = scratch + 3 * d;
    for (int64_t i = lo; i < hi; i++) {
        REAL *o = out + i * d;
        memset(o, 0, (size_t)d * sizeof(REAL));
        for (int s = 0; s < GROUP; s++) ar[s] = a + i * ld;
        for (int64_t e = rowptr[i]; e < rowptr[i + 1]; e += GROUP) {
            int64_t count = SFX(slots)(e, rowptr[i + 1], src, type, c, ld, table, tstride, cr, tr, edge, keep);
            SFX(normalise4)(d, ar, cr, tr, eps, scratch, m, r);
            for (int64_t s = 0; stats && s < count; s++) stats[2 * (e + s)] = m[s], stats[2 * (e + s) + 1] = r[s];
            const REAL k1 = keep[1], k2 = keep[2], k3 = keep[3];
#pragma omp simd
            for (int64_t k = 0; k < d; k++) {
                REAL u0 = z0[k] * w[k] + b[k], u1 = z1[k] * w[k] + b[k];
                REAL u2 = z2[k] * w[k] + b[k], u3 = z3[k] * w[k] + b[k];
                o[k] += (u0 > 0 ? u0 : 0) + k1 * (u1 > 0 ? u1 : 0) + k2 * (u2 > 0 ? u2 : 0) + k3 * (u3 > 0 ? u3 : 0);
            }
        }
    }
}

/* Backward by receiver, for blocks [blo, bhi) of `block` receivers each (n in all, the last block may
 * be short): grad_a_i = sum over i's edges of dL/dz, rows ld apart; per block, the sums of dL/dw and
 * dL/db (partial_w, partial_b: (blocks, d)) and, when partial_t is given, of dL/dz per edge type
 * (partial_t: (blocks, types, d)). stats: the forward's, in receiver order. scratch: 8 d. */
void SFX(phi_sum_backward_receivers)(int64_t d, int64_t n, int64_t block, int64_t blo, int64_t bhi,
                                     const int64_t *rowptr, const int64_t *src, const int64_t *type, const REAL *a,
                                     const REAL *c, int64_t ld, const REAL *table, int64_t tstride, int64_t types,
                                     const REAL *w, const REAL *b, const REAL *stats, const REAL *grad_out,
                                     REAL *grad_a, REAL *partial_w, REAL *partial_b, REAL *partial_t, REAL *scratch) {
    const REAL *ar[GROUP], *cr[GROUP], *tr[GROUP], *gr[GROUP];
    REAL keep[GROUP], m[GROUP], r[GROUP];
    int64_t edge[GROUP];
    REAL *z = scratch, *y = scratch + 4 * d;
    for (int64_t blk = blo; blk < bhi; blk++) {
        REAL *gw = partial_w + blk * d, *gb = partial_b + blk * d;
        REAL *gt = partial_t ? partial_t + blk * types * d : 0;
        memset(gw, 0, (size_t)d * sizeof(REAL));
        memset(gb, 0, (size_t)d * sizeof(REAL));
        if (gt) memset(gt, 0, (size_t)(types * d) * sizeof(REAL));
        int64_t end = (blk + 1) * block < n ? (blk + 1) * block : n;
        for (int64_t i = blk * block; i < end; i++) {
            REAL *ga = grad_a + i * ld;
            memset(ga, 0, (size_t)d * sizeof(REAL));
            for (int s = 0; s < GROUP; s++) ar[s] = a + i * ld, gr[s] = grad_out + i * d;
            for (int64_t e = rowptr[i]; e < rowptr[i + 1]; e += GROUP) {
                int64_t count = SFX(slots)(e, rowptr[i + 1], src, type, c, ld, table, tstride, cr, tr, edge, keep);
                for (int s = 0; s < GROUP; s++) m[s] = stats[2 * edge[s]], r[s] = stats[2 * edge[s] + 1];
                SFX(renormalise4)(d, ar, cr, tr, m, r, z);
                SFX(edge_grad4)(d, z, r, gr, keep, w, b, y, gw, gb);
#pragma omp simd
                for (int64_t k = 0; k < d; k++) ga[k] += y[k] + y[d + k] + y[2 * d + k] + y[3 * d + k];
                for (int64_t s = 0; gt && s < count; s++) {
                    REAL *row = gt + type[edge[s]] * d;
                    const REAL *ys = y + s * d;
#pragma omp simd
                    for (int64_t k = 0; k < d; k++) row[k] += ys[k];
                }
            }
        }
    }
}

/* Backward by sender, for senders [lo, hi): grad_c_j = sum over j's outgoing edges of dL/dz, rows ld
 * apart. rowptr, dst and type are grouped by sender; dst_pos gives each of these edges' place in
 * receiver order, where stats has them. scratch: 8 d. */
void SFX(phi_sum_backward_senders)(int64_t d, int64_t lo, int64_t hi, const int64_t *rowptr, const int64_t *dst,
                                   const int64_t *type, const int64_t *dst_pos, const REAL *a, const REAL *c,
                                   int64_t ld, const REAL *table, int64_t tstride, const REAL *w, const REAL *b,
                                   const REAL *stats, const REAL *grad_out, REAL *grad_c, REAL *scratch) {
    const REAL *ar[GROUP], *cr[GROUP], *tr[GROUP], *gr[GROUP];
    REAL keep[GROUP], m[GROUP], r[GROUP];
    int64_t edge[GROUP];
    REAL *z = scratch, *y = scratch + 4 * d;
    for (int64_t j = lo; j < hi; j++) {
        REAL *gc = grad_c + j * ld;
        memset(gc, 0, (size_t)d * sizeof(REAL));
        for (int s = 0; s < GROUP; s++) cr[s] = c + j * ld;
        for (int64_t e = rowptr[j]; e < rowptr[j + 1]; e += GROUP) {
            SFX(slots)(e, rowptr[j + 1], dst, type, a, ld, table, tstride, ar, tr, edge, keep);
            for (int s = 0; s < GROUP; s++) {
                gr[s] = grad_out + dst[edge[s]] * d;
                m[s] = stats[2 * dst_pos[edge[s]]], r[s] = stats[2 * dst_pos[edge[s]] + 1];
            }
            SFX(renormalise4)(d, ar, cr, tr, m, r, z);
            SFX(edge_grad4)(d, z, r, gr, keep, w, b, y, 0, 0);
#pragma omp simd
            for (int64_t k = 0; k < d; k++) gc[k] += y[k] + y[d + k] + y[2 * d + k] + y[3 * d + k];
        }
    }
}

/* out = sum over the rows of partial (rows, width), in row order. */
void SFX(sum_rows_in_order)(int64_t rows, int64_t width, const REAL *partial, REAL *out) {
    memset(out, 0, (size_t)width * sizeof(REAL));
    for (int64_t r = 0; r < rows; r++) {
#pragma omp simd
        for (int64_t k = 0; k < width; k++) out[k] += partial[r * width + k];
    }
}

#endif
