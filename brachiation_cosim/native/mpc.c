/* Compiled kernels of the LTV-MPC's per-sample work: the condensed QP of
 * lmpc_core.LinearTimeVaryingMPC.solve, the tuned controller's gripper output map and the
 * grasp-window controller's Gauss-Newton QP (grasp_window_problem.swing_step_qp).
 *
 * As in prediction.c, each exported function computes what a numpy function of the package
 * computes (named in its comment) on C-contiguous float64 arrays; the Python side
 * (brachiation_cosim/native/__init__.py) checks the shapes, allocates the outputs and
 * documents the layouts.
 *
 * bc_condensed_qp does not follow its numpy reference's arithmetic: the reference forms the
 * output gains y_gain (N p x N m) and y_gain' Q y_gain (O(N^3 m^2 p) work), this kernel the
 * backward recursion of the cost-to-go in state space (O(N^2 m n + N n^2 (n + p))), so the
 * two agree to rounding only (tests/test_native.py). It also skips what is zero by
 * structure (gamma's columns beyond causality, zero entries of Q_k and C_k, the centre sums
 * of a symmetric input box, rows with both bounds infinite): the same results for finite
 * data, but a non-finite entry multiplied by such a zero spreads NaN less far than numpy's
 * full products would.
 */
#include <math.h>
#include <stdlib.h>

#include "kernels.h"

#if defined(__GNUC__)
#define ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define ALWAYS_INLINE inline
#endif

/* y[0..len) += a x[0..len), unrolled by two: gcc -O2 pairs the updates into SSE2/NEON
 * operations (see axpy in prediction.c); two suit the short rows here (n = 6: three pairs,
 * no remainder; fewer instructions than four, measured). */
static inline void add_scaled(double *restrict y, double a, const double *restrict x,
                              size_t len) {
    size_t j = 0;
    for (; j + 2 <= len; j += 2) {
        y[j] += a * x[j];
        y[j + 1] += a * x[j + 1];
    }
    if (j < len) y[j] += a * x[j];
}

/* The inputs' box seen by one constraint row: centre and half-widths per input of a stage;
 * centred: all centres are zero (symmetric bounds, the common case). */
typedef struct {
    const double *centre, *half;
    size_t m;
    int centred;
} InputBox;

/* Copy of a row over U = (u_0..u_{N-1}) (nu columns) as a row over V = (v_0..v_{Nu-1}):
 * u_k = v_{min(k, Nu-1)}, so the columns of the blocks Nu-1..N-1 add up in the last block,
 * which starts at column tail. */
static void fold_row(const double *row_u, size_t nu, size_t tail, size_t m, double *row_v) {
    size_t j, t;
    for (j = 0; j < tail + m; j++) row_v[j] = row_u[j];
    for (j = tail + m; j < nu; j += m) {
        for (t = 0; t < m; t++) row_v[tail + t] += row_u[j + t];
    }
}

/* Bounds lo <= row v <= hi of one constraint row (nonzero in its first live columns, blocks
 * of m); a row no v inside the input box can satisfy is lifted (both bounds infinite).
 * Returns 1 if it was lifted. (Loops over blocks and components: an integer division per
 * column cost more than the rest of the kernel, measured.) */
static int set_bounds(const double *row, size_t live, const InputBox *box, double lo,
                      double hi, double *lower, double *upper) {
    double centre = 0.0, spread = 0.0;
    size_t j, t;
    *lower = lo;
    *upper = hi;
    if (lo == -INFINITY && hi == INFINITY) return 0; /* inactive: never lifted */
    for (j = 0; j < live; j += box->m) {
        for (t = 0; t < box->m; t++) spread += fabs(row[j + t]) * box->half[t];
    }
    if (!box->centred) {
        for (j = 0; j < live; j += box->m) {
            for (t = 0; t < box->m; t++) centre += row[j + t] * box->centre[t];
        }
    }
    if (hi < centre - spread || lo > centre + spread) {
        *lower = -INFINITY;
        *upper = INFINITY;
        return 1;
    }
    return 0;
}

/* Scale one bound row (nonzero in its first live columns) and its bounds to unit Euclidean
 * norm; a zero row stays as it is. Returns 1.0 for a nonzero row, 0.0 for a zero one.
 * ProxQP equilibrates the rows of the first QP only (its preconditioner is not recomputed
 * per sample), so rows whose scale differs by orders of magnitude from that QP's (the
 * gripper-height rows, 1e-4..1e-2 m per N m) cost it 25 iterations per sample instead of
 * 2-11 (measured). */
static double normalise_row(double *row, size_t live, double *lower, double *upper) {
    double norm = 0.0, scale;
    size_t j;
    for (j = 0; j < live; j++) norm += row[j] * row[j];
    if (norm == 0.0) return 0.0;
    scale = 1.0 / sqrt(norm);
    for (j = 0; j < live; j++) row[j] *= scale;
    *lower *= scale;
    *upper *= scale;
    return 1.0;
}

/* The body of bc_condensed_qp (below), inlined into it twice: for n = 6 and any n. */
static ALWAYS_INLINE int condensed_qp(int n, int m, int p, int N, int Nu,
                                      const double *u_min, const double *u_max, int n_states,
                                      const int *state_index, const double *x_min,
                                      const double *x_max, int n_outputs,
                                      const int *output_index, const double *x0,
                                      const double *A, const double *B, const double *c,
                                      const double *C, const double *d, const double *r,
                                      const double *Q, const double *R, const double *u_ref,
                                      const double *y_min, const double *y_max,
                                      double *x_free, double *gamma, double *hessian,
                                      double *gradient, double *constraints, double *lower,
                                      double *upper, double *constant, double *present) {
    const size_t sn = (size_t)n, sm = (size_t)m, sp = (size_t)p;
    const size_t nu = (size_t)N * sm, nv = (size_t)Nu * sm;
    const size_t tail = nv - sm; /* first column of V's last block */
    const size_t gsize = sn * nu; /* one stage of gamma */
    /* scratch: S, S A_k, Q_k C_k, s, A_k' s, e_k, Q_k e_k, S B_i, a row of H over U, a row
     * over U, the input box's centre and half-widths, the block H_ii */
    double *scratch = malloc(sizeof(double) * (2 * sn * sn + sp * sn + 2 * sn + 2 * sp +
                                               sn * sm + 2 * nu + 2 * sm + sm * sm));
    double *S, *SA, *QC, *s, *As, *e, *qe, *SB, *h_row, *row_u, *centre, *half, *h_diag;
    double total = 0.0;
    InputBox box;
    size_t i, j, l, t, idx, row;
    int k, relaxed = 0;
    if (scratch == NULL) return -1;
    S = scratch;
    SA = S + sn * sn;
    QC = SA + sn * sn;
    s = QC + sp * sn;
    As = s + sn;
    e = As + sn;
    qe = e + sp;
    SB = qe + sp;
    h_row = SB + sn * sm;
    row_u = h_row + nu;
    centre = row_u + nu;
    half = centre + sm;
    h_diag = half + sm;

    /* Forward: x_free_{k+1} = A_k x_free_k + c_k; gamma_{k+1} = A_k gamma_k, block k += B_k.
     * gamma_{k+1} column by column, two at a time (the pairs become SSE2 operations): each
     * column of gamma_k is loaded once, not once per row of A_k (half the instructions of
     * row updates, measured; the same sums in the same order). */
    for (i = 0; i < sn; i++) x_free[i] = x0[i];
    for (idx = 0; idx < gsize; idx++) gamma[idx] = 0.0;
    for (k = 0; k < N; k++) {
        const double *A_k = A + (size_t)k * sn * sn, *B_k = B + (size_t)k * sn * sm;
        const double *g_prev = gamma + (size_t)k * gsize, *xf_prev = x_free + (size_t)k * sn;
        double *g_next = gamma + (size_t)(k + 1) * gsize;
        double *xf_next = x_free + (size_t)(k + 1) * sn;
        const size_t filled = (size_t)k * sm, live = filled + sm; /* nonzero columns */
        for (i = 0; i < sn; i++) {
            double sum = 0.0;
            for (l = 0; l < sn; l++) sum += A_k[i * sn + l] * xf_prev[l];
            xf_next[i] = sum + c[(size_t)k * sn + i];
        }
        for (j = 0; j + 2 <= filled; j += 2) {
            for (i = 0; i < sn; i++) {
                double s0 = 0.0, s1 = 0.0;
                for (l = 0; l < sn; l++) {
                    s0 += A_k[i * sn + l] * g_prev[l * nu + j];
                    s1 += A_k[i * sn + l] * g_prev[l * nu + j + 1];
                }
                g_next[i * nu + j] = s0;
                g_next[i * nu + j + 1] = s1;
            }
        }
        for (; j < filled; j++) {
            for (i = 0; i < sn; i++) {
                double sum = 0.0;
                for (l = 0; l < sn; l++) sum += A_k[i * sn + l] * g_prev[l * nu + j];
                g_next[i * nu + j] = sum;
            }
        }
        for (i = 0; i < sn; i++) {
            double *g_row = g_next + i * nu;
            for (j = 0; j < sm; j++) g_row[filled + j] = B_k[i * sm + j];
            for (j = live; j < nu; j++) g_row[j] = 0.0;
        }
    }

    /* Backward, k = N..1: the cost-to-go S = S_k, s = s_k of x_k, then the rows of H and g
     * of the input u_{k-1}, the first to reach x_k (stage k-1 of the stacked data). */
    for (idx = 0; idx < nv * nv; idx++) hessian[idx] = 0.0;
    for (idx = 0; idx < nv; idx++) gradient[idx] = 0.0;
    for (k = N; k >= 1; k--) {
        const size_t stage = (size_t)k - 1;
        const double *C_k = C + stage * sp * sn, *Q_k = Q + stage * sp * sp;
        const double *d_k = d + stage * sp, *r_k = r + stage * sp;
        const double *xf = x_free + (size_t)k * sn, *g_k = gamma + (size_t)k * gsize;
        const double *B_i = B + stage * sn * sm, *R_i = R + stage * sm * sm;
        const double *uref_i = u_ref + stage * sm;
        const double *A_k = A + (size_t)k * sn * sn; /* read for k < N only */
        const size_t live = (size_t)k * sm; /* nonzero columns of gamma_k */
        const size_t v_block = stage * sm < tail ? stage * sm : tail; /* u_{k-1}'s place */

        /* e = C_k x_free_k + d_k - r_k; then qe = Q_k e and QC = Q_k C_k in one pass over
         * Q_k, skipping its zeros (weights are sparse in practice: the tuned controller's are
         * diagonal but for the last stage's). */
        for (i = 0; i < sp; i++) {
            double sum = 0.0;
            for (l = 0; l < sn; l++) sum += C_k[i * sn + l] * xf[l];
            e[i] = (sum + d_k[i]) - r_k[i];
        }
        for (idx = 0; idx < sp * sn; idx++) QC[idx] = 0.0;
        for (i = 0; i < sp; i++) {
            double sum = 0.0;
            for (l = 0; l < sp; l++) {
                const double q = Q_k[i * sp + l];
                if (q != 0.0) {
                    sum += q * e[l];
                    add_scaled(QC + i * sn, q, C_k + l * sn, sn);
                }
            }
            qe[i] = sum;
            total += e[i] * sum;
        }
        /* S A_k and A_k' s from S_{k+1}, s_{k+1} (k < N), before S and s are overwritten */
        if (k < N) {
            for (idx = 0; idx < sn * sn; idx++) SA[idx] = 0.0;
            for (i = 0; i < sn; i++) {
                for (l = 0; l < sn; l++) add_scaled(SA + i * sn, S[i * sn + l], A_k + l * sn, sn);
            }
            for (i = 0; i < sn; i++) As[i] = 0.0;
            for (l = 0; l < sn; l++) add_scaled(As, s[l], A_k + l * sn, sn);
        }
        /* S = sym(C_k' Q_k C_k) (+ A_k' S A_k), s = C_k' Q_k e (+ A_k' s), as row updates
         * (C_k's zeros skipped: away from the grasp the tuned controller's gripper rows
         * vanish). sym: Q_k may be given unsymmetric (its symmetric part weighs, as in
         * numpy's symmetrised y_gain' Q y_gain). Then S's lower triangle, mirrored. */
        for (idx = 0; idx < sn * sn; idx++) S[idx] = 0.0;
        for (i = 0; i < sn; i++) {
            for (l = 0; l < sp; l++) {
                const double c_li = C_k[l * sn + i];
                if (c_li != 0.0) add_scaled(S + i * sn, c_li, QC + l * sn, sn);
            }
        }
        for (i = 0; i < sn; i++) {
            double *restrict S_row = S + i * sn;
            for (j = 0; j < i; j++) S_row[j] = 0.5 * (S_row[j] + S[j * sn + i]);
            if (k < N) {
                for (l = 0; l < sn; l++) add_scaled(S_row, A_k[l * sn + i], SA + l * sn, i + 1);
            }
            for (j = 0; j < i; j++) S[j * sn + i] = S_row[j];
        }
        for (i = 0; i < sn; i++) s[i] = k < N ? As[i] : 0.0;
        for (l = 0; l < sp; l++) add_scaled(s, qe[l], C_k + l * sn, sn);

        /* S B_i; per component a of u_{k-1}: its row of H over U (columns < live), each
         * entry added at its place over V (blocks of repeated inputs add up). */
        for (i = 0; i < sn; i++) {
            for (j = 0; j < sm; j++) {
                double sum = 0.0;
                for (l = 0; l < sn; l++) sum += S[i * sn + l] * B_i[l * sm + j];
                SB[i * sm + j] = sum;
            }
        }
        for (i = 0; i < sm; i++) {
            const size_t row_v = v_block + i;
            double b_s = 0.0, r_u = 0.0;
            for (j = 0; j < live; j++) h_row[j] = 0.0;
            for (l = 0; l < sn; l++) add_scaled(h_row, SB[l * sm + i], g_k + l * nu, live);
            /* the blocks of the earlier inputs: H_ij and its mirror H_ji */
            for (j = 0; j + sm < live; j += sm) {
                const size_t block_v = j < tail ? j : tail;
                for (t = 0; t < sm; t++) {
                    const size_t col_v = block_v + t;
                    const double value = 2.0 * h_row[j + t];
                    hessian[row_v * nv + col_v] += value;
                    hessian[col_v * nv + row_v] += value;
                }
            }
            /* the diagonal block (gamma_k's last live block is B_i), symmetrised below */
            for (t = 0; t < sm; t++) {
                h_diag[i * sm + t] = 2.0 * h_row[live - sm + t] + 2.0 * R_i[i * sm + t];
            }
            for (l = 0; l < sn; l++) b_s += B_i[l * sm + i] * s[l];
            for (t = 0; t < sm; t++) r_u += R_i[i * sm + t] * uref_i[t];
            gradient[row_v] += 2.0 * b_s - 2.0 * r_u;
            total += uref_i[i] * r_u;
        }
        for (i = 0; i < sm; i++) {
            for (t = 0; t < sm; t++) {
                hessian[(v_block + i) * nv + v_block + t] +=
                    0.5 * (h_diag[i * sm + t] + h_diag[t * sm + i]);
            }
        }
    }
    *constant = total;

    /* Rows: the input box, the bounded states of stages 1..N, the bounded outputs of
     * stages 1..N. */
    for (t = 0; t < sm; t++) {
        centre[t] = 0.5 * (u_min[t] + u_max[t]);
        half[t] = 0.5 * (u_max[t] - u_min[t]);
    }
    box.centre = centre;
    box.half = half;
    box.m = sm;
    box.centred = 1;
    for (t = 0; t < sm; t++) box.centred = box.centred && centre[t] == 0.0;
    for (idx = 0; idx < nv * nv; idx++) constraints[idx] = 0.0;
    for (j = 0; j < nv; j++) {
        constraints[j * nv + j] = 1.0;
        present[j] = 1.0;
        lower[j] = u_min[j % sm];
        upper[j] = u_max[j % sm];
    }
    row = nv;
    for (k = 1; k <= N; k++) {
        const double *g_k = gamma + (size_t)k * gsize, *xf = x_free + (size_t)k * sn;
        const size_t live_v = (size_t)k * sm < nv ? (size_t)k * sm : nv; /* nonzero over V */
        for (i = 0; i < (size_t)n_states; i++, row++) {
            const size_t q = (size_t)state_index[i];
            double *out = constraints + row * nv;
            fold_row(g_k + q * nu, nu, tail, sm, out);
            relaxed += set_bounds(out, live_v, &box, x_min[i] - xf[q], x_max[i] - xf[q],
                                  lower + row, upper + row);
            present[row] = normalise_row(out, live_v, lower + row, upper + row);
        }
    }
    for (k = 1; k <= N; k++) {
        const size_t stage = (size_t)k - 1;
        const double *g_k = gamma + (size_t)k * gsize, *xf = x_free + (size_t)k * sn;
        const double *C_k = C + stage * sp * sn, *d_k = d + stage * sp;
        const size_t live_v = (size_t)k * sm < nv ? (size_t)k * sm : nv; /* nonzero over V */
        for (i = 0; i < (size_t)n_outputs; i++, row++) {
            const size_t o = (size_t)output_index[i];
            double *out = constraints + row * nv;
            double y_free = 0.0;
            for (j = 0; j < nu; j++) row_u[j] = 0.0;
            for (l = 0; l < sn; l++) {
                add_scaled(row_u, C_k[o * sn + l], g_k + l * nu, (size_t)k * sm);
                y_free += C_k[o * sn + l] * xf[l];
            }
            y_free += d_k[o];
            fold_row(row_u, nu, tail, sm, out);
            relaxed += set_bounds(out, live_v, &box, y_min[stage * n_outputs + i] - y_free,
                                  y_max[stage * n_outputs + i] - y_free, lower + row,
                                  upper + row);
            present[row] = normalise_row(out, live_v, lower + row, upper + row);
        }
    }
    free(scratch);
    return relaxed;
}

/* lmpc_core.condensed_qp: the QP 0.5 v'Hv + g'v + constant, l <= C v <= u of the LTV-MPC,
 * for N stages, n states, m inputs, p outputs and the control horizon Nu (inputs u_k for
 * k >= Nu repeat u_{Nu-1}; the nv = Nu m variables are V = (v_0..v_{Nu-1})).
 *
 * Prediction (forward): x_k = x_free_k + gamma_k U (U = (u_0..u_{N-1}), nu = N m columns;
 * gamma_k vanishes beyond its first k m columns).
 * Cost (backward, k = N..1): with e_k = C_k x_free_k + d_k - r_k (the free output error),
 *   S_N = W_N, S_k = W_k + A_k' S_{k+1} A_k,   W_k = sym(C_k' Q_k C_k),
 *   s_N = w_N, s_k = w_k + A_k' s_{k+1},        w_k = C_k' Q_k e_k,
 * S_k and s_k being the cost-to-go of x_k (x_k's terms of the outputs k..N), so that, over U,
 *   H_ij = 2 B_i' S_{i+1} gamma_{i+1}[:, block j] (i > j; H_ji = H_ij'),
 *   H_ii = sym(2 B_i' S_{i+1} B_i + 2 R_i),  g_i = 2 B_i' s_{i+1} - 2 R_i u_ref_i,
 *   constant = sum_k e_k' Q_k e_k + sum_i u_ref_i' R_i u_ref_i,
 * and H, g over V add up the blocks of the repeated inputs (H_V = M' H M, g_V = M' g).
 * Rows (over V): the identity (input bounds u_min..u_max per stage), the bounded states of
 * stages k = 1..N (x_min - x_free_k <= gamma_k[q] U <= x_max - x_free_k), then the bounded
 * outputs of stages 1..N (y_min_k - y_free_k <= C_k[o] gamma_k U <= y_max_k - y_free_k,
 * y_free_k = C_k x_free_k + d_k); a row no input inside the box can satisfy is lifted; the
 * state and output rows are scaled to unit norm with their bounds (normalise_row), and
 * present (one per row) is 1 for a nonzero row, 0 for a zero one.
 *
 * Shapes: u_min, u_max (m); state_index, x_min, x_max (n_states); output_index
 * (n_outputs) (the fixed structure); x0 (n); A (N, n, n); B (N, n, m); c (N, n);
 * C (N, p, n); d, r (N, p); Q (N, p, p); R (N, m, m); u_ref (N, m); y_min, y_max
 * (N, n_outputs) (the sample's data); x_free (N + 1, n); gamma (N + 1, n, nu);
 * hessian (nv, nv); gradient (nv); constraints (nv + N (n_states + n_outputs), nv) and
 * lower, upper, present (its rows); constant (1) (written).
 * Returns the number of lifted rows, or -1 if the scratch could not be allocated. */
BC_EXPORT int bc_condensed_qp(int n, int m, int p, int N, int Nu, const double *u_min,
                              const double *u_max, int n_states, const int *state_index,
                              const double *x_min, const double *x_max, int n_outputs,
                              const int *output_index, const double *x0, const double *A,
                              const double *B, const double *c, const double *C,
                              const double *d, const double *r, const double *Q,
                              const double *R, const double *u_ref, const double *y_min,
                              const double *y_max, double *x_free, double *gamma,
                              double *hessian, double *gradient, double *constraints,
                              double *lower, double *upper, double *constant,
                              double *present) {
    /* The robot's n = 6 states as a constant: gcc unrolls the short loops over the states
     * (a fifth fewer instructions, a third less time, measured). */
    if (n == 6) {
        return condensed_qp(6, m, p, N, Nu, u_min, u_max, n_states, state_index, x_min, x_max,
                            n_outputs, output_index, x0, A, B, c, C, d, r, Q, R, u_ref, y_min,
                            y_max, x_free, gamma, hessian, gradient, constraints, lower, upper,
                            constant, present);
    }
    return condensed_qp(n, m, p, N, Nu, u_min, u_max, n_states, state_index, x_min, x_max,
                        n_outputs, output_index, x0, A, B, c, C, d, r, Q, R, u_ref, y_min,
                        y_max, x_free, gamma, hessian, gradient, constraints, lower, upper,
                        constant, present);
}

/* lmpc_core.condensed_solution: a solution v (nv) of the QP of bc_condensed_qp in the
 * MPC's terms: quadratic (1) = 0.5 v' hessian v + gradient' v; the inputs u (N, m),
 * u_k = v_min(k, Nu-1); the predicted states x (N + 1, n) = x_free + gamma u (gamma_k's
 * first k m columns: causality); the outputs y (N, p), y_k = C_k x_k + d_k (k = 1..N,
 * C (N, p, n), d (N, p): the sample's output map). */
BC_EXPORT void bc_condensed_solution(int n, int m, int p, int N, int Nu, const double *x_free,
                                     const double *gamma, const double *hessian,
                                     const double *gradient, double *quadratic, const double *C,
                                     const double *d, const double *v, double *u, double *x,
                                     double *y) {
    const size_t sn = (size_t)n, sm = (size_t)m, sp = (size_t)p;
    const size_t nu = (size_t)N * sm, nv = (size_t)Nu * sm;
    double total = 0.0;
    size_t i, j, k;
    for (k = 0; k < (size_t)N; k++) {
        const size_t block = k < (size_t)Nu ? k : (size_t)Nu - 1;
        for (j = 0; j < sm; j++) u[k * sm + j] = v[block * sm + j];
    }
    for (k = 0; k <= (size_t)N; k++) {
        for (i = 0; i < sn; i++) {
            const double *g_row = gamma + (k * sn + i) * nu;
            double sum = 0.0;
            for (j = 0; j < k * sm; j++) sum += g_row[j] * u[j];
            x[k * sn + i] = x_free[k * sn + i] + sum;
        }
    }
    for (k = 0; k < (size_t)N; k++) {
        for (i = 0; i < sp; i++) {
            const double *C_row = C + (k * sp + i) * sn;
            double sum = 0.0;
            for (j = 0; j < sn; j++) sum += C_row[j] * x[(k + 1) * sn + j];
            y[k * sp + i] = sum + d[k * sp + i];
        }
    }
    for (i = 0; i < nv; i++) {
        double h_v = 0.0;
        for (j = 0; j < nv; j++) h_v += hessian[i * nv + j] * v[j];
        total += v[i] * (0.5 * h_v + gradient[i]);
    }
    *quadratic = total;
}

/* One point of discrete_model.gripper_output_map (below): rows (4 x 6) and offsets (4) at the
 * state x. */
static void gripper_map_point(const BrachiationParameters *p, const double x[6], double out[24],
                              double offset[4]) {
    double shoulder[2], position[2], body_tip[2], jac[6], hess[18];
    int i, j, a;
    brachiation_kinematics(p, x, shoulder, position, body_tip, jac);
    brachiation_gripper_position_hessian(p, x, hess);
    for (i = 0; i < 2; i++) {
        double velocity = 0.0, rows_x = 0.0, rates_x = 0.0;
        for (j = 0; j < 3; j++) {
            double sum = 0.0;
            for (a = 0; a < 3; a++) sum += hess[i * 9 + a * 3 + j] * x[3 + a];
            out[i * 6 + j] = jac[i * 3 + j];
            out[i * 6 + 3 + j] = 0.0;
            out[(2 + i) * 6 + j] = sum;
            out[(2 + i) * 6 + 3 + j] = jac[i * 3 + j];
            velocity += jac[i * 3 + j] * x[3 + j];
        }
        for (j = 0; j < 6; j++) {
            rows_x += out[i * 6 + j] * x[j];
            rates_x += out[(2 + i) * 6 + j] * x[j];
        }
        offset[i] = position[i] - rows_x;
        offset[2 + i] = velocity - rates_x;
    }
}

/* discrete_model.gripper_output_map: the free gripper's position and velocity, linearised at each
 * point x_bar = (theta, omega):
 *   rows (4 x 6) = [J, 0; d(J omega)/d(theta), J],  offsets = (p, J omega) - rows x_bar,
 * J = d(gripper position)/d(theta), so that (p, v)(x) ~ rows x + offsets near x_bar.
 * points: (6, count); rows: (count, 4, 6); offsets: (count, 4). */
BC_EXPORT void bc_gripper_output_map(const double physical[8], int count, const double *points,
                                     double *rows, double *offsets) {
    BrachiationParameters p;
    int k, i;
    set_parameters(physical, &p);
    for (k = 0; k < count; k++) {
        double x[6];
        for (i = 0; i < 6; i++) x[i] = points[(size_t)i * count + k];
        gripper_map_point(&p, x, rows + (size_t)k * 24, offsets + (size_t)k * 4);
    }
}

/* numpy's maximum and minimum: a NaN in either argument is the result (fmax/fmin drop it). */
static inline double nan_max(double a, double b) { return (a != a || a > b) ? a : b; }
static inline double nan_min(double a, double b) { return (a != a || a < b) ? a : b; }

/* The input blocking of the swing step: m moves, move c sets the torques starts[c] ..
 * starts[c + 1] - 1 (the last one up to n - 1); starts NULL: no blocking (m = n). */
typedef struct {
    size_t n, m;
    const int *starts;
} Blocking;

/* One least-squares row v (m) with its error e into a block's products:
 *   P += (left v)' (right v),  g += (left v) (right e),
 * the numpy code's (left rows') @ (right rows) and (left rows') @ (right errors). */
static void add_row(double *restrict P, double *restrict g, const double *restrict v,
                    double *restrict scratch, size_t m, double left, double right, double e) {
    size_t a;
    const double re = right * e;
    for (a = 0; a < m; a++) scratch[a] = right * v[a];
    for (a = 0; a < m; a++) {
        const double la = left * v[a];
        add_scaled(P + a * m, la, scratch, m);
        g[a] += la * re;
    }
}

/* hessian += P, gradient += g (a block's products, as numpy adds them), and clear them. */
static void add_block(double *hessian, double *gradient, double *P, double *g, size_t m) {
    size_t a;
    for (a = 0; a < m * m; a++) {
        hessian[a] += P[a];
        P[a] = 0.0;
    }
    for (a = 0; a < m; a++) {
        gradient[a] += g[a];
        g[a] = 0.0;
    }
}

/* The sensitivities of the rollout to the moves, M_k = dx_k/dv = S_k blocks (6 x m each,
 * (count + 1, 6, m)), from M_0 = 0:  M_{k+1} = a_k M_k + b_k e_{c(k)}',  c(k) the move of
 * torque k. Without blocking (c(k) = k) these are bc_closed_loop_sensitivities' S_k with
 * zero gains, term by term; with it, the columns of a block are summed along the recursion
 * instead of after it (the same to rounding, and m instead of n columns of work). Only the
 * first live = c(k - 1) + 1 columns of M_k can be nonzero (causality); returns, in live,
 * that count per stage (count + 1). */
static void move_sensitivities(const Blocking *blk, const double *a, const double *b,
                               double *M, size_t *live) {
    const size_t n = blk->n, m = blk->m, stride = 6 * m;
    size_t k, i, l, c = 0;
    for (i = 0; i < stride; i++) M[i] = 0.0;
    live[0] = 0;
    for (k = 0; k < n; k++) {
        const double *a_k = a + k * 36, *b_k = b + k * 6, *M_k = M + k * stride;
        double *M_next = M + (k + 1) * stride;
        size_t cols;
        if (blk->starts == NULL) {
            c = k;
        } else {
            while (c + 1 < m && (size_t)blk->starts[c + 1] <= k) c++;
        }
        cols = c + 1;
        live[k + 1] = cols;
        for (i = 0; i < 6; i++) {
            double *row = M_next + i * m;
            for (l = 0; l < m; l++) row[l] = 0.0;
            for (l = 0; l < 6; l++) add_scaled(row, a_k[i * 6 + l], M_k + l * m, live[k]);
            row[c] += b_k[i];
        }
    }
}

/* out (m) = sum_l coeffs[l] M[l] over the first `live` columns of the (6, m) sensitivity M
 * (the later columns are zero); the rest of out zero. */
static void sensitivity_row(const double coeffs[6], const double *M, size_t m, size_t live,
                            double *out) {
    size_t l, j;
    for (j = 0; j < m; j++) out[j] = 0.0;
    for (l = 0; l < 6; l++) add_scaled(out, coeffs[l], M + l * m, live);
}

/* One-sided rows of the gripper's height above `height` at stages begin..end-1 of a
 * rollout (states (6, stride)), weighted by `scale` (2 weight_height), through the move
 * sensitivities M: added to hessian and gradient as one block (P, g, v, tmp: scratch).
 * Returns the sum of the squared excesses (m^2). */
static double add_height_band(const BrachiationParameters *p, const double *states,
                            size_t stride, const double *M, const size_t *live, size_t m,
                            size_t begin, size_t end, double height, double scale, double *P,
                            double *g, double *v, double *tmp, double *hessian,
                            double *gradient) {
    const size_t m6 = 6 * m;
    size_t k, i;
    double squares = 0.0;
    int any = 0;
    for (k = begin; k < end; k++) {
        const double t1 = states[k], t3 = states[2 * stride + k];
        const double excess = p->l * (sin(t1) + sin(t1 + t3)) - height;
        double x[6], rows[24], offsets[4];
        if (!(excess > 0.0)) continue;
        for (i = 0; i < 6; i++) x[i] = states[i * stride + k];
        gripper_map_point(p, x, rows, offsets);
        sensitivity_row(rows + 6, M + k * m6, m, live[k], v);
        add_row(P, g, v, tmp, m, scale, 1.0, excess);
        squares += excess * excess;
        any = 1;
    }
    if (any) add_block(hessian, gradient, P, g, m);
    return squares;
}

/* grasp_window_problem.swing_step_qp: the QP of one Gauss-Newton step of the grasp-window
 * controller's swing problem, from the rollout states (6, n + 1), its RK4 Jacobians a
 * (n, 6, 6) and b (n, 6, 1) (bc_rollout_with_jacobians) and the torques (n):
 *   - the sensitivities to the moves (move_sensitivities);
 *   - the torque cost: diag(2 (w + damping)) and 2 w u, w = torque_weights (n);
 *   - the box: max(-tau_max - u, -trust), min(tau_max - u, trust);
 *   - the approach segment, stages first..n: the gripper outputs z_k (4) and their rows
 *     J_k M_k, weighted by weights (4) against references (n + 1 - first, 4);
 *   - the guard, stages guard_start..first-1: the gripper's height above guard_height,
 *     one-sided, weighted by weight_height;
 *   - the joint bounds |theta_i| <= joint_bound at stages 1..n, one-sided, weight_height;
 *   - a new attempt's clearance, stages 1..clearance_end-1: the height above
 *     clearance_height, one-sided, weight_height (none if clearance_end <= 1);
 *   - the pull to a planned grasp state at stage grasp_stage (1..n; none if < 1): the
 *     state's error against grasp_target (6), weighted per state by grasp_weights (6);
 * everything over the m moves of the blocking (starts, m; NULL: m = n), the box by the
 * tightest bound of each block. Writes hessian (m, m), gradient (m), lower, upper (m), and
 * into cost (1) the cost at the rollout itself (the damping left out): the sum of the
 * torque weights times u^2, the segment's weighted squared errors, weight_height times the
 * squared excesses of the guard, the joints and the clearance, and the pull's weighted
 * squared errors.
 * Returns 0; -2 (nothing written) unless starts rise strictly from 0 below n; -1 if the
 * scratch could not be allocated. */
BC_EXPORT int bc_swing_step_qp(const double physical[8], int count, const double *states,
                               const double *a, const double *b, const double *torques,
                               const double *torque_weights,
                               double damping, int first, const double *references,
                               const double weights[4], int guard_start, double guard_height,
                               double weight_height, double joint_bound, int moves,
                               const int *starts, double trust_region, double tau_max,
                               int clearance_end, double clearance_height, int grasp_stage,
                               const double *grasp_target, const double *grasp_weights,
                               double *hessian, double *gradient, double *lower,
                               double *upper, double *cost) {
    const size_t n = (size_t)count, m = (size_t)moves, stride = n + 1;
    const size_t m6 = 6 * m;
    const double wh2 = 2.0 * weight_height;
    const Blocking blk = {n, m, starts};
    BrachiationParameters p;
    double *scratch, *M, *P, *g, *v, *tmp;
    double torque_cost = 0.0, output_cost = 0.0, height_squares = 0.0, pull_cost = 0.0;
    size_t *live;
    size_t k, i, j, c;
    if (starts != NULL) {
        if (starts[0] != 0 || (size_t)starts[m - 1] >= n) return -2;
        for (c = 1; c < m; c++)
            if (starts[c] <= starts[c - 1]) return -2;
    }
    scratch = malloc(sizeof(double) * ((n + 1) * m6 + m * m + 3 * m));
    live = malloc(sizeof(size_t) * (n + 1));
    if (scratch == NULL || live == NULL) {
        free(scratch);
        free(live);
        return -1;
    }
    M = scratch;
    P = M + (n + 1) * m6;
    g = P + m * m;
    v = g + m;
    tmp = v + m;
    set_parameters(physical, &p);

    move_sensitivities(&blk, a, b, M, live);

    /* the torque cost and the box, per move */
    for (i = 0; i < m * m; i++) {
        hessian[i] = 0.0;
        P[i] = 0.0;
    }
    for (c = 0; c < m; c++) {
        const size_t begin = starts == NULL ? c : (size_t)starts[c];
        const size_t end = starts == NULL ? c + 1 : (c + 1 < m ? (size_t)starts[c + 1] : n);
        double diagonal = 0.0, linear = 0.0, lo = 0.0, hi = 0.0;
        for (k = begin; k < end; k++) {
            const double lo_k = nan_max(-tau_max - torques[k], -trust_region);
            const double hi_k = nan_min(tau_max - torques[k], trust_region);
            diagonal += 2.0 * (torque_weights[k] + damping);
            linear += 2.0 * torque_weights[k] * torques[k];
            torque_cost += torque_weights[k] * torques[k] * torques[k];
            lo = k == begin ? lo_k : nan_max(lo, lo_k);
            hi = k == begin ? hi_k : nan_min(hi, hi_k);
        }
        hessian[c * m + c] = diagonal;
        gradient[c] = linear;
        lower[c] = lo;
        upper[c] = hi;
        g[c] = 0.0;
    }

    /* the approach segment: every output of every stage */
    for (k = (size_t)first; k <= n; k++) {
        double x[6], rows[24], offsets[4];
        const double *ref = references + (k - (size_t)first) * 4;
        for (i = 0; i < 6; i++) x[i] = states[i * stride + k];
        gripper_map_point(&p, x, rows, offsets);
        for (i = 0; i < 4; i++) {
            double z = 0.0;
            for (j = 0; j < 6; j++) z += rows[i * 6 + j] * x[j];
            z = offsets[i] + z;
            output_cost += weights[i] * (z - ref[i]) * (z - ref[i]);
            sensitivity_row(rows + i * 6, M + k * m6, m, live[k], v);
            add_row(P, g, v, tmp, m, 2.0, weights[i], z - ref[i]);
        }
    }
    add_block(hessian, gradient, P, g, m);

    /* the guard: the heights above the guard height only */
    height_squares += add_height_band(&p, states, stride, M, live, m, (size_t)guard_start,
                                      (size_t)first, guard_height, wh2, P, g, v, tmp, hessian,
                                      gradient);

    /* the joint bounds, one-sided, joint by joint (numpy's nonzero order) */
    {
        int any = 0;
        for (i = 0; i < 3; i++) {
            for (k = 0; k < n; k++) {
                const double theta = states[i * stride + k + 1];
                const double beyond = nan_max(fabs(theta) - joint_bound, 0.0);
                const double sign = theta > 0.0 ? 1.0 : (theta < 0.0 ? -1.0 : 0.0);
                const double *row = M + (k + 1) * m6 + i * m;
                if (!(beyond > 0.0)) continue;
                for (j = 0; j < m; j++) v[j] = sign * row[j];
                add_row(P, g, v, tmp, m, wh2, 1.0, beyond);
                height_squares += beyond * beyond;
                any = 1;
            }
        }
        if (any) add_block(hessian, gradient, P, g, m);
    }

    /* a new attempt's clearance: the heights above the clearance height only */
    if (clearance_end > 1)
        height_squares += add_height_band(
            &p, states, stride, M, live, m, 1,
            (size_t)clearance_end < n + 1 ? (size_t)clearance_end : n + 1, clearance_height,
            wh2, P, g, v, tmp, hessian, gradient);

    /* the pull to the planned grasp state: its rows are those of M at that stage */
    if (grasp_stage >= 1 && (size_t)grasp_stage <= n) {
        const size_t stage = (size_t)grasp_stage;
        for (i = 0; i < 6; i++) {
            const double error = states[i * stride + stage] - grasp_target[i];
            add_row(P, g, M + stage * m6 + i * m, tmp, m, 2.0, grasp_weights[i], error);
            pull_cost += grasp_weights[i] * error * error;
        }
        add_block(hessian, gradient, P, g, m);
    }
    *cost = torque_cost + output_cost + weight_height * height_squares + pull_cost;
    free(live);
    free(scratch);
    return 0;
}
