/* Compiled kernels of the tuned controller's, the swing planner's, the grasp-window
 * controller's and the joint estimator's hot loops.
 *
 * Each exported function computes what a numpy function of the package computes (named in
 * its comment), on C-contiguous float64 arrays, for one batch per call: the numpy versions
 * spend their time in call overhead on arrays of a few elements, not in arithmetic. The
 * Python side (brachiation_cosim/native/__init__.py) checks the shapes, allocates the
 * outputs and documents the layouts; nothing here allocates.
 *
 * The model is the generated one (robot_equations.h, from brachiation_cosim/equations.py):
 * D(theta), the bias torques H + G + F_v omega and their partial derivatives. Only the
 * linear algebra of brachiation_cosim/model.py is written here (solving D theta_dd = P u -
 * bias, the chain rule of the Jacobians). The 3x3 solves use the cofactors of the symmetric
 * D, as model.joint_accelerations does for one state (so a rollout reproduces rk4_step's
 * arithmetic): no pivoting decisions and no early exit (a NaN propagates, as in numpy), and
 * D is symmetric positive definite with a condition number below 1e3 over the joint range,
 * so the results agree with numpy's LU (np.linalg.solve) to a few ulp.
 *
 * fmu/model.c solves the same system for the plant, differently on purpose: by Cholesky,
 * with the torque saturated at tau_max (d/du zero there) and non-finite results reported as
 * errors. This is the controller's model (model.py: no saturation, cofactors), so the
 * planner's rollouts here repeat rk4_step's arithmetic (bit for bit without feedback,
 * measured). One C routine shared with the FMU would change the kernels' results by
 * rounding; with bent-gait grasps within 0.007 m/s of the 0.1 m/s limit that would need
 * every measured table re-run, so it is left for later.
 *
 * Evaluation order follows the numpy expressions term by term (e.g. (I + T f_x) + T^2/2 f_x
 * f_x), so the results agree with numpy's to rounding; matrix products cannot agree bit for
 * bit (numpy's BLAS sums in its own order).
 */
#include <math.h>
#include <stddef.h>

#include "kernels.h"

#define NX 6

/* Cofactors of the symmetric 3x3 D (row-major, upper triangle read) and its determinant:
 * D^-1 = cof / det. The same formulas as model.joint_accelerations (one state). */
typedef struct {
    double c00, c01, c02, c11, c12, c22, det;
} Cofactors;

static Cofactors cofactors(const double D[9]) {
    const double a = D[0], b = D[1], c = D[2], e = D[4], f = D[5], i = D[8];
    Cofactors k;
    k.c00 = e * i - f * f;
    k.c01 = c * f - b * i;
    k.c02 = b * f - c * e;
    k.c11 = a * i - c * c;
    k.c12 = b * c - a * f;
    k.c22 = a * e - b * b;
    k.det = a * k.c00 + b * k.c01 + c * k.c02;
    return k;
}

/* y = D^-1 r (y may alias r). */
static void cofactor_solve(const Cofactors *k, const double r[3], double y[3]) {
    const double r0 = r[0], r1 = r[1], r2 = r[2];
    y[0] = (k->c00 * r0 + k->c01 * r1 + k->c02 * r2) / k->det;
    y[1] = (k->c01 * r0 + k->c11 * r1 + k->c12 * r2) / k->det;
    y[2] = (k->c02 * r0 + k->c12 * r1 + k->c22 * r2) / k->det;
}

/* f(x, u) = [omega, theta_dd] with D theta_dd = P u - bias, P = (0, 1, 0)
 * (model.state_derivative for one state, the path rk4_step takes in a rollout). */
static void state_derivative(const BrachiationParameters *p, const double x[NX], double u,
                             double dx[NX]) {
    double mass[9], bias[3], rhs[3];
    Cofactors k;
    brachiation_mass_matrix(p, x, mass);
    brachiation_bias_forces(p, x, x + 3, bias);
    rhs[0] = -bias[0];
    rhs[1] = -bias[1] + u;
    rhs[2] = -bias[2];
    k = cofactors(mass);
    cofactor_solve(&k, rhs, dx + 3);
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
}

/* model.linearize at one point: f (6), f_x (6x6 row-major) and f_u (6). With
 * theta_dd = D^-1 (P u - b):
 *   d theta_dd / d theta_k = -D^-1 (db/dtheta_k + dD/dtheta_k theta_dd),
 *   d theta_dd / d omega   = -D^-1 db/domega,      d theta_dd / du = D^-1 P.
 * u is not saturated here (the numpy model does not saturate; the FMU does). */
static void linearize_point(const BrachiationParameters *p, const double x[NX], double u,
                            double f[NX], double f_x[NX * NX], double f_u[NX]) {
    double mass[9], bias[3], dmass[27], db_dtheta[9], db_domega[9], acc[3];
    double col[3];
    Cofactors k;
    int i, j, m;

    brachiation_mass_matrix(p, x, mass);
    brachiation_bias_forces(p, x, x + 3, bias);
    brachiation_mass_matrix_partials(p, x, dmass);
    brachiation_bias_partials(p, x, x + 3, db_dtheta, db_domega);
    k = cofactors(mass);
    acc[0] = -bias[0];
    acc[1] = -bias[1] + u;
    acc[2] = -bias[2];
    cofactor_solve(&k, acc, acc);

    for (i = 0; i < 3; i++) {
        for (j = 0; j < NX; j++) f_x[i * NX + j] = (j == 3 + i) ? 1.0 : 0.0;
        f[i] = x[3 + i];
        f[3 + i] = acc[i];
        f_u[i] = 0.0;
    }
    for (m = 0; m < 3; m++) {
        /* column m of d(rhs)/d(theta): -db/dtheta_m - dD/dtheta_m acc */
        for (i = 0; i < 3; i++) {
            double dD_acc = 0.0;
            for (j = 0; j < 3; j++) dD_acc += dmass[m * 9 + i * 3 + j] * acc[j];
            col[i] = -db_dtheta[i * 3 + m] - dD_acc;
        }
        cofactor_solve(&k, col, col);
        for (i = 0; i < 3; i++) f_x[(3 + i) * NX + m] = col[i];
        /* column m of d(rhs)/d(omega): -db/domega_m */
        for (i = 0; i < 3; i++) col[i] = -db_domega[i * 3 + m];
        cofactor_solve(&k, col, col);
        for (i = 0; i < 3; i++) f_x[(3 + i) * NX + 3 + m] = col[i];
    }
    col[0] = 0.0;
    col[1] = 1.0;
    col[2] = 0.0;
    cofactor_solve(&k, col, col);
    for (i = 0; i < 3; i++) f_u[3 + i] = col[i];
}

/* out = f_x m for a state Jacobian f_x = [[0, I], [J_theta, J_omega]] (6x6 row-major) and a
 * 6x6 row-major m (out must not alias m). Rows 0..2 of the product are rows 3..5 of m (the
 * value numpy's full product gives, for finite m), which halves the work; rows 3..5 are
 * updated a row of m at a time, m ascending (the dot products' order), in a form gcc -O2
 * vectorises. */
static void fx_times_matrix(const double f_x[NX * NX], const double *restrict m,
                            double *restrict out) {
    int i, j, l;
    for (i = 0; i < 3; i++)
        for (j = 0; j < NX; j++) out[i * NX + j] = m[(3 + i) * NX + j];
    for (i = 3; i < NX; i++) {
        double *restrict row = out + i * NX;
        for (j = 0; j < NX; j++) row[j] = f_x[i * NX] * m[j];
        for (l = 1; l < NX; l++)
            for (j = 0; j < NX; j++) row[j] += f_x[i * NX + l] * m[l * NX + j];
    }
}

/* out = f_x v for a state Jacobian f_x as above (out must not alias v). */
static void fx_times_vector(const double f_x[NX * NX], const double v[NX], double out[NX]) {
    int i, l;
    for (i = 0; i < 3; i++) out[i] = v[3 + i];
    for (i = 3; i < NX; i++) {
        double s = 0.0;
        for (l = 0; l < NX; l++) s += f_x[i * NX + l] * v[l];
        out[i] = s;
    }
}

/* out = a v for a general 6x6 row-major matrix (out must not alias v). */
static void matvec6(const double a[NX * NX], const double v[NX], double out[NX]) {
    int i, l;
    for (i = 0; i < NX; i++) {
        double s = 0.0;
        for (l = 0; l < NX; l++) s += a[i * NX + l] * v[l];
        out[i] = s;
    }
}

/* TunedController.compute, "Successive linearisation along the shifted previous prediction":
 * per stage k, with (f, f_x, f_u) = linearize(x_bar_k, u_bar_k) and half = T^2/2,
 *   a_k = I + T f_x + half f_x f_x,   b_k = T f_u + half f_x f_u,
 *   c_k = (x_bar_k + T f + half f_x f) - a_k x_bar_k - b_k u_bar_k.
 * x_bar: (6, N) row-major (stage k is column k); u_bar: (N,); a: (N, 6, 6); b: (N, 6, 1);
 * c: (N, 6). */
BC_EXPORT void bc_prediction_model(const double physical[8], int count, const double *x_bar,
                                   const double *u_bar, double T, double *a, double *b,
                                   double *c) {
    BrachiationParameters p;
    const double half = 0.5 * T * T;
    int k, i, j;
    set_parameters(physical, &p);
    for (k = 0; k < count; k++) {
        double x[NX], f[NX], f_x[NX * NX], f_u[NX], fxfx[NX * NX], fxfu[NX], fxf[NX], ax[NX];
        double *a_k = a + (size_t)k * NX * NX, *b_k = b + (size_t)k * NX, *c_k = c + (size_t)k * NX;
        const double u = u_bar[k];
        for (i = 0; i < NX; i++) x[i] = x_bar[(size_t)i * count + k];
        linearize_point(&p, x, u, f, f_x, f_u);
        fx_times_matrix(f_x, f_x, fxfx);
        fx_times_vector(f_x, f_u, fxfu);
        fx_times_vector(f_x, f, fxf);
        for (i = 0; i < NX; i++) {
            for (j = 0; j < NX; j++)
                a_k[i * NX + j] =
                    ((i == j ? 1.0 : 0.0) + T * f_x[i * NX + j]) + half * fxfx[i * NX + j];
            b_k[i] = T * f_u[i] + half * fxfu[i];
        }
        matvec6(a_k, x, ax);
        for (i = 0; i < NX; i++) {
            const double x_next = (x[i] + T * f[i]) + half * fxf[i];
            c_k[i] = (x_next - ax[i]) - b_k[i] * u;
        }
    }
}

/* discrete_model.rk4_step_with_jacobians: one classical RK4 step of every column and its exact
 * Jacobians (chain rule through the four stages). x: (6, n); u: (n,); x_next: (6, n);
 * a: (n, 6, 6) = d x_next / d x; b: (n, 6, 1) = d x_next / d u. */
BC_EXPORT void bc_rk4_step_with_jacobians(const double physical[8], int count, const double *x,
                                          const double *u, double h, double *x_next, double *a,
                                          double *b) {
    static const double coeffs[4] = {0.0, 0.5, 0.5, 1.0};
    static const double weights[4] = {1.0, 2.0, 2.0, 1.0};
    BrachiationParameters p;
    const double sixth = h / 6.0;
    int col, s, i, j;
    set_parameters(physical, &p);
    for (col = 0; col < count; col++) {
        double x0[NX], point[NX], dpoint_dx[NX * NX], dpoint_du[NX];
        double f[NX], f_x[NX * NX], f_u[NX];
        /* the last stage's derivative and sensitivities, and the weighted sums */
        /* (set by the first stage before any use; zeroed so that gcc -O3 can see it) */
        double stage[NX] = {0.0}, dstage_dx[NX * NX] = {0.0}, dstage_du[NX] = {0.0};
        double sum[NX], sum_dx[NX * NX], sum_du[NX];
        double *a_c = a + (size_t)col * NX * NX, *b_c = b + (size_t)col * NX;
        for (i = 0; i < NX; i++) {
            x0[i] = x[(size_t)i * count + col];
            sum[i] = 0.0;
            sum_du[i] = 0.0;
        }
        for (i = 0; i < NX * NX; i++) sum_dx[i] = 0.0;
        for (s = 0; s < 4; s++) {
            const double step = coeffs[s] * h;
            if (s == 0) {
                for (i = 0; i < NX; i++) {
                    point[i] = x0[i];
                    for (j = 0; j < NX; j++) dpoint_dx[i * NX + j] = (i == j) ? 1.0 : 0.0;
                    dpoint_du[i] = 0.0;
                }
            } else {
                for (i = 0; i < NX; i++) {
                    point[i] = x0[i] + step * stage[i];
                    for (j = 0; j < NX; j++)
                        dpoint_dx[i * NX + j] =
                            ((i == j) ? 1.0 : 0.0) + step * dstage_dx[i * NX + j];
                    dpoint_du[i] = step * dstage_du[i];
                }
            }
            linearize_point(&p, point, u[col], f, f_x, f_u);
            for (i = 0; i < NX; i++) stage[i] = f[i];
            fx_times_matrix(f_x, dpoint_dx, dstage_dx);
            fx_times_vector(f_x, dpoint_du, dstage_du);
            for (i = 0; i < NX; i++) dstage_du[i] += f_u[i];
            /* the weighted sums, from 0 and in stage order like Python's sum() */
            for (i = 0; i < NX; i++) {
                sum[i] += weights[s] * stage[i];
                sum_du[i] += weights[s] * dstage_du[i];
            }
            for (i = 0; i < NX * NX; i++) sum_dx[i] += weights[s] * dstage_dx[i];
        }
        for (i = 0; i < NX; i++) {
            x_next[(size_t)i * count + col] = x0[i] + sixth * sum[i];
            for (j = 0; j < NX; j++)
                a_c[i * NX + j] = ((i == j) ? 1.0 : 0.0) + sixth * sum_dx[i * NX + j];
            b_c[i] = sixth * sum_du[i];
        }
    }
}

/* discrete_model.rk4_step for one state, torque held. */
static void rk4_step(const BrachiationParameters *p, const double x[NX], double u, double h,
                     double out[NX]) {
    double k1[NX], k2[NX], k3[NX], k4[NX], y[NX];
    const double half_h = 0.5 * h, sixth = h / 6.0;
    int i;
    state_derivative(p, x, u, k1);
    for (i = 0; i < NX; i++) y[i] = x[i] + half_h * k1[i];
    state_derivative(p, y, u, k2);
    for (i = 0; i < NX; i++) y[i] = x[i] + half_h * k2[i];
    state_derivative(p, y, u, k3);
    for (i = 0; i < NX; i++) y[i] = x[i] + h * k3[i];
    state_derivative(p, y, u, k4);
    for (i = 0; i < NX; i++)
        out[i] = x[i] + sixth * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);
}

/* discrete_model.rk4_step_per_parameters: one RK4 step of the state x under the torque u for
 * each of `count` parameter sets (the joint estimator's parameter sensitivities by
 * differences). physical: (count, 8), one set per row; x_next: (6, count). */
BC_EXPORT void bc_rk4_step_per_parameters(int count, const double *physical, const double x[NX],
                                          double u, double h, double *x_next) {
    BrachiationParameters p;
    double out[NX];
    int col, i;
    for (col = 0; col < count; col++) {
        set_parameters(physical + (size_t)col * 8, &p);
        rk4_step(&p, x, u, h, out);
        for (i = 0; i < NX; i++) x_next[(size_t)i * count + col] = out[i];
    }
}

/* discrete_model.rollout_with_feedback (plan_swing's rollouts): from `start`, per sample k,
 *   u_k = clip(torques_k + gains_k (x_k - nominal_k), -limit, limit),  x_{k+1} = RK4(x_k, u_k).
 * nominal: (6, n + 1) (columns 0..n-1 read); torques: (n,); gains: (n, 1, 6);
 * states: (6, n + 1); applied: (n,). limit = +inf and zero gains: open loop. */
BC_EXPORT void bc_rollout_with_feedback(const double physical[8], int count,
                                        const double start[NX], const double *nominal,
                                        const double *torques, const double *gains, double h,
                                        double limit, double *states, double *applied) {
    BrachiationParameters p;
    const size_t stride = (size_t)count + 1;
    double x[NX], next[NX];
    int k, i;
    set_parameters(physical, &p);
    for (i = 0; i < NX; i++) {
        x[i] = start[i];
        states[i * stride] = x[i];
    }
    for (k = 0; k < count; k++) {
        double feedback = 0.0, v;
        for (i = 0; i < NX; i++)
            feedback += gains[(size_t)k * NX + i] * (x[i] - nominal[i * stride + k]);
        v = torques[k] + feedback;
        /* Python's min(max(v, -limit), limit): keeps a NaN (fmin/fmax would drop it) */
        if (-limit > v) v = -limit;
        if (limit < v) v = limit;
        applied[k] = v;
        rk4_step(&p, x, v, h, next);
        for (i = 0; i < NX; i++) {
            x[i] = next[i];
            states[i * stride + k + 1] = x[i];
        }
    }
}

/* grasp_window_problem.rollout_with_jacobians: the RK4 rollout from start under the torques (held
 * over each step) and the Jacobians of its steps, in one pass: states (6, n + 1); a (n, 6, 6)
 * = d x_{k+1} / d x_k; b (n, 6, 1) = d x_{k+1} / d u_k. The steps are those of
 * bc_rk4_step_with_jacobians, whose states are bc_rollout_with_feedback's (no feedback, no
 * bound) bit for bit: the same stage points and sums, so the rollout costs nothing extra. */
BC_EXPORT void bc_rollout_with_jacobians(const double physical[8], int count,
                                         const double start[NX], const double *torques,
                                         double h, double *states, double *a, double *b) {
    const size_t stride = (size_t)count + 1;
    double x[NX], next[NX];
    int k, i;
    for (i = 0; i < NX; i++) {
        x[i] = start[i];
        states[i * stride] = x[i];
    }
    for (k = 0; k < count; k++) {
        bc_rk4_step_with_jacobians(physical, 1, x, torques + k, h, next,
                                   a + (size_t)k * NX * NX, b + (size_t)k * NX);
        for (i = 0; i < NX; i++) {
            x[i] = next[i];
            states[i * stride + k + 1] = x[i];
        }
    }
}

/* y[0..len) += a x[0..len). Unrolled by four so that gcc -O2 (whose cost model vectorises no
 * loop that needs a remainder) turns the pairs into SSE2/NEON operations (basic-block SLP):
 * half the instructions of the plain loop. Each y[j] gets the same single update. */
static inline void axpy(double *restrict y, double a, const double *restrict x, size_t len) {
    size_t j = 0;
    for (; j + 4 <= len; j += 4) {
        y[j] += a * x[j];
        y[j + 1] += a * x[j + 1];
        y[j + 2] += a * x[j + 2];
        y[j + 3] += a * x[j + 3];
    }
    for (; j < len; j++) y[j] += a * x[j];
}

/* discrete_model.lqr_recursion: the backward Riccati recursion of a single-input
 * time-varying LQR, from P_count = p_end, per sample k = count-1..0:
 *   s = r + b' P b,  K_k = -(P b)' a / s,  a_cl = a + b K_k,
 *   P_k = sym(q + K_k' r K_k + a_cl' P a_cl),  sym(M) = (M + M') / 2.
 * a: (count, 6, 6); b: (count, 6, 1); q, p_end: (6, 6); gains: (count, 1, 6);
 * costs: (count + 1, 6, 6), P_0..P_count. */
BC_EXPORT void bc_lqr_recursion(int count, const double *a, const double *b, const double q[NX * NX],
                                double r, const double p_end[NX * NX], double *gains,
                                double *costs) {
    int k, i, j, l;
    double *p = costs + (size_t)count * NX * NX;
    for (i = 0; i < NX * NX; i++) p[i] = p_end[i];
    for (k = count - 1; k >= 0; k--) {
        const double *a_k = a + (size_t)k * NX * NX, *b_k = b + (size_t)k * NX;
        double *gain = gains + (size_t)k * NX, *next = p;
        double pb[NX], a_cl[NX * NX], left[NX * NX], s = 0.0;
        p = costs + (size_t)k * NX * NX;
        matvec6(next, b_k, pb);
        for (i = 0; i < NX; i++) s += b_k[i] * pb[i];
        s = r + s;
        for (j = 0; j < NX; j++) {
            double v = 0.0;
            for (i = 0; i < NX; i++) v += pb[i] * a_k[i * NX + j];
            gain[j] = -(v / s);
        }
        for (i = 0; i < NX; i++)
            for (j = 0; j < NX; j++) a_cl[i * NX + j] = a_k[i * NX + j] + b_k[i] * gain[j];
        /* left = a_cl' P, then a_cl' P a_cl, in numpy's left-to-right order */
        for (i = 0; i < NX; i++)
            for (j = 0; j < NX; j++) {
                double v = 0.0;
                for (l = 0; l < NX; l++) v += a_cl[l * NX + i] * next[l * NX + j];
                left[i * NX + j] = v;
            }
        for (i = 0; i < NX; i++)
            for (j = 0; j < NX; j++) {
                double v = 0.0;
                for (l = 0; l < NX; l++) v += left[i * NX + l] * a_cl[l * NX + j];
                p[i * NX + j] = (q[i * NX + j] + (gain[i] * r) * gain[j]) + v;
            }
        for (i = 0; i < NX; i++)
            for (j = i; j < NX; j++) {
                const double v = 0.5 * (p[i * NX + j] + p[j * NX + i]);
                p[i * NX + j] = v;
                p[j * NX + i] = v;
            }
    }
}

/* The closed-loop sensitivities of swing_planner.plan_swing: with u_k = U_k + dv_k +
 * K_k (x_k - xbar_k) linearised, dx_k = S_k dv and du_k = (K_k S_k + e_k) dv, from S_0 = 0:
 *   du_k = K_k S_k + e_k,  S_{k+1} = a_k S_k + b_k du_k.
 * a: (count, 6, 6); b: (count, 6, 1); gains: (count, 1, 6); sens: (count + 1, 6, count);
 * du: (count, count). Column j of S_k is zero for j >= k (causality), so only j < k is
 * summed; the numpy code's products with those zeros add exact zeros. */
BC_EXPORT void bc_closed_loop_sensitivities(int count, const double *a, const double *b,
                                            const double *gains, double *sens, double *du) {
    const size_t n = (size_t)count;
    size_t k, i, j, l;
    for (i = 0; i < NX * n; i++) sens[i] = 0.0;
    for (k = 0; k < n; k++) {
        const double *a_k = a + k * NX * NX, *b_k = b + k * NX, *gain = gains + k * NX;
        const double *s_k = sens + k * NX * n;
        double *s_next = sens + (k + 1) * NX * n, *du_k = du + k * n;
        /* rows of n contiguous doubles, summed over l with axpy: vectorised along j */
        for (j = 0; j < n; j++) du_k[j] = 0.0;
        for (l = 0; l < NX; l++) axpy(du_k, gain[l], s_k + l * n, k);
        du_k[k] += 1.0;
        for (i = 0; i < NX; i++) {
            double *row = s_next + i * n;
            for (j = 0; j < n; j++) row[j] = 0.0;
            for (l = 0; l < NX; l++) axpy(row, a_k[i * NX + l], s_k + l * n, k);
            axpy(row, b_k[i], du_k, k + 1);
        }
    }
}

/* numpy's maximum and minimum: a NaN in either argument is the result (fmax/fmin drop it). */
static inline double nan_max(double a, double b) { return (a != a || a > b) ? a : b; }
static inline double nan_min(double a, double b) { return (a != a || a < b) ? a : b; }

/* Solve a x = b in place: a (n, n) is overwritten by its LU factors (partial pivoting: the
 * largest magnitude, the first of equals, as LAPACK's idamax), b (n, nrhs) by x. Returns 0, or
 * 1 if a pivot is an exact zero (a singular matrix, as np.linalg.solve refuses it). */
static int lu_solve(int n, double *a, int nrhs, double *b) {
    int i, j, l;
    for (l = 0; l < n; l++) {
        int pivot = l;
        for (i = l + 1; i < n; i++)
            if (fabs(a[i * n + l]) > fabs(a[pivot * n + l])) pivot = i;
        if (a[pivot * n + l] == 0.0) return 1;
        if (pivot != l) {
            for (j = 0; j < n; j++) {
                const double t = a[l * n + j];
                a[l * n + j] = a[pivot * n + j];
                a[pivot * n + j] = t;
            }
            for (j = 0; j < nrhs; j++) {
                const double t = b[l * nrhs + j];
                b[l * nrhs + j] = b[pivot * nrhs + j];
                b[pivot * nrhs + j] = t;
            }
        }
        for (i = l + 1; i < n; i++) {
            const double factor = a[i * n + l] / a[l * n + l];
            for (j = l + 1; j < n; j++) a[i * n + j] -= factor * a[l * n + j];
            for (j = 0; j < nrhs; j++) b[i * nrhs + j] -= factor * b[l * nrhs + j];
        }
    }
    for (l = n - 1; l >= 0; l--) {
        for (j = 0; j < nrhs; j++) {
            double s = b[l * nrhs + j];
            for (i = l + 1; i < n; i++) s -= a[l * n + i] * b[i * nrhs + j];
            b[l * nrhs + j] = s / a[l * n + l];
        }
    }
    return 0;
}

#define NE 13 /* the joint estimator's augmented state: 6 joint states, 7 parameters */
#define NP (NE - NX)

/* The joint estimator's prediction of its covariance, cov = (jac P) jac' + process, left to
 * right as numpy. */
static void propagate_covariance(const double jac[NE * NE], const double *covariance,
                                 const double *process, double cov[NE * NE]) {
    double left[NE * NE];
    int i, j, l;
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++) {
            double s = 0.0;
            for (l = 0; l < NE; l++) s += jac[i * NE + l] * covariance[l * NE + j];
            left[i * NE + j] = s;
        }
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++) {
            double s = 0.0;
            for (l = 0; l < NE; l++) s += left[i * NE + l] * jac[j * NE + l];
            cov[i * NE + j] = s + process[i * NE + j];
        }
}

/* The joint estimator's correction by a measurement of the six states
 * (estimation._joint_correct): gain = (solve(cov[:6, :6] + measurement, cov[:6, :]))',
 * mean = predicted + gain (measured - predicted[:6]), the parameters clipped to
 * [lower, upper], cov - gain cov[:6, :], symmetrised. The 6 x 6 solve is LU with partial
 * pivoting (the largest magnitude, the first of equals, as LAPACK's idamax), then the 13
 * right-hand sides cov[:6, :]. Returns 0, or 1 if that matrix is singular. */
static int kalman_correct(const double predicted[NE], const double cov[NE * NE],
                          const double measured[NX], const double measurement[NX * NX],
                          const double lower[NP], const double upper[NP], double *mean_out,
                          double *cov_out) {
    double lu[NX * NX], gain_t[NX * NE], innovation[NX], left[NE * NE];
    int i, j, l;
    for (i = 0; i < NX; i++) innovation[i] = measured[i] - predicted[i];
    for (i = 0; i < NX; i++) {
        for (j = 0; j < NX; j++) lu[i * NX + j] = cov[i * NE + j] + measurement[i * NX + j];
        for (j = 0; j < NE; j++) gain_t[i * NE + j] = cov[i * NE + j];
    }
    if (lu_solve(NX, lu, NE, gain_t)) return 1;
    for (i = 0; i < NE; i++) {
        double s = 0.0;
        for (j = 0; j < NX; j++) s += gain_t[j * NE + i] * innovation[j];
        mean_out[i] = predicted[i] + s;
    }
    for (j = 0; j < NP; j++)
        mean_out[NX + j] = nan_min(nan_max(mean_out[NX + j], lower[j]), upper[j]);
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++) {
            double s = 0.0;
            for (l = 0; l < NX; l++) s += gain_t[l * NE + i] * cov[l * NE + j];
            left[i * NE + j] = cov[i * NE + j] - s;
        }
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++)
            cov_out[i * NE + j] = 0.5 * (left[i * NE + j] + left[j * NE + i]);
    return 0;
}

/* estimation._joint_update: one step of the joint estimator's extended Kalman filter.
 * Predict: x' = RK4(x, u, h) under the estimate (the nominal model's physical with the
 * entries at index replaced by mean[6..12]), the parameters constant; if 0 < held_time < h,
 * the torque `held` acts for the first held_time s (the previous torque still on the motor)
 * and x' = RK4(RK4(x, held, held_time), u, h - held_time), its Jacobian the product of the
 * two steps' (held_time >= h: RK4(x, held, h)). The Jacobian in x exact, in p by forward differences of steps
 * difference_step max(|p_j|, 1e-2) (the first set the estimate itself, so that both ends of
 * a difference round alike); cov = (F P) F' + process. Correct with the measured state:
 * gain = (solve(cov[:6, :6] + measurement, cov[:6, :]))', mean += gain (measured - x'),
 * the parameters clipped to [lower, upper], cov -= gain cov[:6, :], symmetrised.
 * mean (13), covariance (13, 13), process (13, 13), measurement (6, 6); writes mean_out
 * (13) and cov_out (13, 13). The 6 x 6 solve is LU with partial pivoting, as LAPACK's
 * (np.linalg.solve). Returns 0, or 1 if that matrix is singular (an exact zero pivot). */
BC_EXPORT int bc_joint_update(const double physical[8], const int index[NP],
                              double difference_step, const double *mean,
                              const double *covariance, const double measured[NX], double u,
                              double held, double held_time, double h,
                              const double *process, const double *measurement,
                              const double lower[NP], const double upper[NP], double *mean_out,
                              double *cov_out) {
    double x[NX], x_next[NX], a[NX * NX], b[NX], steps[NP], sets[(NP + 1) * 8];
    double ends[NX * (NP + 1)], jac[NE * NE], cov[NE * NE];
    double predicted[NE], estimate[8];
    int i, j, l;
    for (j = 0; j < 8; j++) estimate[j] = physical[j];
    for (j = 0; j < NP; j++) estimate[index[j]] = mean[NX + j];
    for (i = 0; i < NX; i++) x[i] = mean[i];
    int split;
    if (held_time >= h) { /* held over the whole sample */
        u = held;
        held_time = 0.0;
    }
    split = held_time > 0.0;
    if (split) {
        double x_held[NX], a_held[NX * NX], a_rest[NX * NX];
        bc_rk4_step_with_jacobians(estimate, 1, x, &held, held_time, x_held, a_held, b);
        bc_rk4_step_with_jacobians(estimate, 1, x_held, &u, h - held_time, x_next, a_rest, b);
        for (i = 0; i < NX; i++)
            for (j = 0; j < NX; j++) {
                double s = 0.0;
                for (l = 0; l < NX; l++) s += a_rest[i * NX + l] * a_held[l * NX + j];
                a[i * NX + j] = s;
            }
    } else {
        bc_rk4_step_with_jacobians(estimate, 1, x, &u, h, x_next, a, b);
    }
    for (j = 0; j < NP; j++) steps[j] = difference_step * nan_max(fabs(mean[NX + j]), 1e-2);
    for (i = 0; i <= NP; i++)
        for (j = 0; j < 8; j++) sets[i * 8 + j] = estimate[j];
    for (j = 0; j < NP; j++) sets[(1 + j) * 8 + index[j]] += steps[j];
    if (split) {
        BrachiationParameters p;
        double x_held[NX], out[NX];
        for (l = 0; l <= NP; l++) {
            set_parameters(sets + l * 8, &p);
            rk4_step(&p, x, held, held_time, x_held);
            rk4_step(&p, x_held, u, h - held_time, out);
            for (i = 0; i < NX; i++) ends[i * (NP + 1) + l] = out[i];
        }
    } else {
        bc_rk4_step_per_parameters(NP + 1, sets, x, u, h, ends);
    }
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++) jac[i * NE + j] = (i == j) ? 1.0 : 0.0;
    for (i = 0; i < NX; i++) {
        for (j = 0; j < NX; j++) jac[i * NE + j] = a[i * NX + j];
        for (j = 0; j < NP; j++)
            jac[i * NE + NX + j] = (ends[i * (NP + 1) + 1 + j] - ends[i * (NP + 1)]) / steps[j];
    }
    propagate_covariance(jac, covariance, process, cov);
    for (i = 0; i < NE; i++) predicted[i] = i < NX ? x_next[i] : mean[i];
    return kalman_correct(predicted, cov, measured, measurement, lower, upper, mean_out,
                          cov_out);
}

/* math.pi, the double nearest pi (C99's math.h need not define a constant for it). */
static const double PI = 3.141592653589793;

/* numpy's float remainder a % m for m > 0: fmod is exact, then the result takes m's sign. */
static double remainder_of(double a, double m) {
    double r = fmod(a, m);
    if (r != 0.0 && r < 0.0) r += m;
    return r;
}

/* estimation._through_grasp: the state at the end of a sample of h s in which the free
 * gripper was captured capture_time s into it, in the new support frame. RK4 (the states of
 * bc_rk4_step_with_jacobians) under u to the capture; the plastic impact of
 * model.grasp_transition, M (q+ - q-) = J' Lambda with J q+ = 0 in the extended coordinates
 * (pivot_x, pivot_y, theta), as the 7 x 7 system [[M, -J'], [J, 0]] (q+, Lambda) = (M q-, 0);
 * the relabelling (theta1 + theta3 + pi, theta2 - theta3 - pi, -theta3) wrapped around
 * (-pi/2, 0, 0), rates (w1 + w3, w2 - w3, -w3), and m1, m3 swapped; RK4 on for the rest.
 * x, out: (6). Returns 0, or 1 if the impact's system is singular. */
BC_EXPORT int bc_through_grasp(const double physical[8], const double x[NX], double u,
                               double h, double capture_time, double out[NX]) {
    static const double centre[3] = {-0.5 * PI, 0.0, 0.0};
    BrachiationParameters p;
    double before[NX], after[NX], a[NX * NX], b[NX], mass[25], jacobian[10];
    double kkt[49], rhs[7], qdot_minus[5], swapped[8];
    int i, j;
    if (capture_time > 0.0) {
        bc_rk4_step_with_jacobians(physical, 1, x, &u, capture_time, before, a, b);
    } else {
        for (i = 0; i < NX; i++) before[i] = x[i];
    }
    set_parameters(physical, &p);
    brachiation_impact_matrices(&p, before, mass, jacobian);
    qdot_minus[0] = qdot_minus[1] = 0.0;
    for (i = 0; i < 3; i++) qdot_minus[2 + i] = before[3 + i];
    for (i = 0; i < 49; i++) kkt[i] = 0.0;
    for (i = 0; i < 5; i++) {
        double s = 0.0;
        for (j = 0; j < 5; j++) {
            kkt[i * 7 + j] = mass[i * 5 + j];
            s += mass[i * 5 + j] * qdot_minus[j];
        }
        rhs[i] = s;
        for (j = 0; j < 2; j++) {
            kkt[i * 7 + 5 + j] = -jacobian[j * 5 + i];
            kkt[(5 + j) * 7 + i] = jacobian[j * 5 + i];
        }
    }
    rhs[5] = rhs[6] = 0.0;
    if (lu_solve(7, kkt, 1, rhs)) return 1;
    {
        const double th1 = before[0], th2 = before[1], th3 = before[2];
        const double w1 = rhs[2], w2 = rhs[3], w3 = rhs[4];
        const double theta[3] = {th1 + th3 + PI, th2 - th3 - PI, -th3};
        for (i = 0; i < 3; i++)
            after[i] = remainder_of(theta[i] - centre[i] + PI, 2.0 * PI) - PI + centre[i];
        after[3] = w1 + w3;
        after[4] = w2 - w3;
        after[5] = -w3;
    }
    for (i = 0; i < 8; i++) swapped[i] = physical[i];
    swapped[0] = physical[2];
    swapped[2] = physical[0];
    if (h - capture_time > 0.0) {
        bc_rk4_step_with_jacobians(swapped, 1, after, &u, h - capture_time, out, a, b);
    } else {
        for (i = 0; i < NX; i++) out[i] = after[i];
    }
    return 0;
}

/* bc_through_grasp for count cases at once, the torque u and the sample time h shared:
 * physicals (count, 8), x (count, 6), capture_times (count), out (count, 6). Returns 0, or
 * 1 + the index of the first case whose impact's system is singular. */
BC_EXPORT int bc_through_grasp_many(int count, const double *physicals, const double *x,
                                    double u, double h, const double *capture_times,
                                    double *out) {
    int k;
    for (k = 0; k < count; k++)
        if (bc_through_grasp(physicals + (size_t)k * 8, x + (size_t)k * NX, u, h,
                             capture_times[k], out + (size_t)k * NX))
            return 1 + k;
    return 0;
}

/* estimation._parabola_minimum: the minimum within [0, h] of the least-squares parabola
 * through (t_i, y_i), i < count (3 or 4), from the normal equations in the time centred on
 * the points, by Cramer's rule, with Python's evaluation order (sums from 0, v**3 and v**4
 * as pow); the least y's t if it opens downwards. Writes its curvature a. */
static double parabola_minimum(int count, const double *t, const double *y, double h,
                               double *curvature) {
    double centre = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0, y0 = 0.0, y1 = 0.0, y2 = 0.0;
    double d[4], k = (double)count, det, a, b, slope, m;
    int i, least = 0;
    for (i = 0; i < count; i++) centre += t[i];
    centre /= count;
    for (i = 0; i < count; i++) d[i] = t[i] - centre;
    for (i = 0; i < count; i++) s1 += d[i];
    for (i = 0; i < count; i++) s2 += d[i] * d[i];
    for (i = 0; i < count; i++) s3 += pow(d[i], 3.0);
    for (i = 0; i < count; i++) s4 += pow(d[i], 4.0);
    for (i = 0; i < count; i++) y0 += y[i];
    for (i = 0; i < count; i++) y1 += d[i] * y[i];
    for (i = 0; i < count; i++) y2 += d[i] * d[i] * y[i];
    det = s4 * (s2 * k - s1 * s1) - s3 * (s3 * k - s1 * s2) + s2 * (s3 * s1 - s2 * s2);
    a = (y2 * (s2 * k - s1 * s1) - s3 * (y1 * k - s1 * y0) + s2 * (y1 * s1 - s2 * y0)) / det;
    b = (s4 * (y1 * k - s1 * y0) - y2 * (s3 * k - s1 * s2) + s2 * (s3 * y0 - y1 * s2)) / det;
    slope = b - 2.0 * a * centre;
    *curvature = a;
    if (a <= 0.0) {
        for (i = 1; i < count; i++)
            if (y[i] < y[least]) least = i;
        return t[least];
    }
    m = -slope / (2.0 * a);
    m = 0.0 > m ? 0.0 : m;
    return h < m ? h : m;
}

/* x - 2 pi round(x / (2 pi)), numpy's round (half to even: nearbyint in the default mode). */
static double unwrap_angle(double x) { return x - 2.0 * PI * nearbyint(x / (2.0 * PI)); }

/* The joint estimator's misfit of a prediction through the grasp against the measurement:
 * sum (e_i^2) w_i over the six states, the angles' errors taken across the 2 pi cut. */
static double misfit(const double end[NX], const double measured[NX], const double w[NX]) {
    double e[NX], s = 0.0;
    int i;
    for (i = 0; i < NX; i++) e[i] = end[i] - measured[i];
    for (i = 0; i < 3; i++) e[i] = unwrap_angle(e[i]);
    for (i = 0; i < NX; i++) s += (e[i] * e[i]) * w[i];
    return s;
}

/* estimation._joint_through_grasp: the joint estimator's step through a sample with a grasp.
 * The capture time tau: the least-squares parabola of the misfits of the predictions
 * (bc_through_grasp under the estimate, the nominal model's physical with mean[6..12] at
 * index) at 0, h/3, 2h/3, h, then at tau - h/10, tau, tau + h/10 clipped to [0, h] (their
 * midpoint for the middle one where it meets an end); its variance min(1/curvature, (h/2)^2);
 * the prediction's derivative in tau from the outer two. The Jacobian by forward differences:
 * in the states (steps 1e-7) and in the parameters at impact[0..NI) (steps difference_step
 * max(|p_j|, 1e-2)). The prediction's angles on the measurement's side of each 2 pi cut;
 * cov = (J P) J' + process, + var(tau) d d' on the states; the parameters reordered by
 * swapped (the arms' roles), then kalman_correct with lower, upper (already reordered).
 * Writes mean_out (13) and cov_out (13, 13). Returns 0, or 1 if an impact's system or the
 * correction's matrix is singular. */
#define NI 4
BC_EXPORT int bc_joint_through_grasp(const double physical[8], const int index[NP],
                                     const int impact[NI], const int swapped[NP],
                                     double difference_step, const double *mean,
                                     const double *covariance, const double measured[NX],
                                     double u, double h, const double *process,
                                     const double *measurement, const double lower[NP],
                                     const double upper[NP], double *mean_out,
                                     double *cov_out) {
    double estimate[8], w[NX], grid[4], costs[4], near[3], ends_near[3 * NX], end[NX];
    double tau, curvature, variance, by_tau[NX], delta = 0.1 * h, step;
    double cases[(NX + NI + 1) * 8], starts[(NX + NI + 1) * NX], taus[NX + NI + 1];
    double outs[(NX + NI + 1) * NX], jac[NE * NE], cov[NE * NE];
    double predicted[NE], reordered[NE * NE], moved_mean[NE];
    int i, j, l, order[NE];
    for (j = 0; j < 8; j++) estimate[j] = physical[j];
    for (j = 0; j < NP; j++) estimate[index[j]] = mean[NX + j];
    for (i = 0; i < NX; i++) w[i] = 1.0 / measurement[i * NX + i];
    /* the capture time: four points, then three around the first fit's minimum */
    step = h / 3.0;
    for (i = 0; i < 3; i++) grid[i] = i * step;
    grid[3] = h;
    for (i = 0; i < 4; i++) {
        if (bc_through_grasp(estimate, mean, u, h, grid[i], end)) return 1;
        costs[i] = misfit(end, measured, w);
    }
    tau = parabola_minimum(4, grid, costs, h, &curvature);
    near[0] = tau - delta;
    near[1] = tau;
    near[2] = tau + delta;
    for (i = 0; i < 3; i++) near[i] = near[i] < 0.0 ? 0.0 : (near[i] > h ? h : near[i]);
    if (near[0] == near[1] || near[1] == near[2]) near[1] = 0.5 * (near[0] + near[2]);
    for (i = 0; i < 3; i++) {
        if (bc_through_grasp(estimate, mean, u, h, near[i], ends_near + i * NX)) return 1;
        costs[i] = misfit(ends_near + i * NX, measured, w);
    }
    tau = parabola_minimum(3, near, costs, h, &curvature);
    variance = curvature > 0.0 ? 1.0 / curvature : INFINITY;
    variance = (0.5 * h) * (0.5 * h) < variance ? (0.5 * h) * (0.5 * h) : variance;
    for (i = 0; i < NX; i++)
        by_tau[i] = (ends_near[2 * NX + i] - ends_near[i]) / (near[2] - near[0]);
    /* the centre and the Jacobian's columns: case 0 the centre, then one per column */
    for (l = 0; l <= NX + NI; l++) {
        for (j = 0; j < 8; j++) cases[l * 8 + j] = estimate[j];
        for (i = 0; i < NX; i++) starts[l * NX + i] = mean[i];
        taus[l] = tau;
    }
    for (i = 0; i < NX; i++) starts[(1 + i) * NX + i] += 1e-7;
    for (j = 0; j < NI; j++) {
        const int p = impact[j];
        cases[(1 + NX + j) * 8 + index[p]] =
            mean[NX + p] + difference_step * nan_max(fabs(mean[NX + p]), 1e-2);
    }
    if (bc_through_grasp_many(NX + NI + 1, cases, starts, u, h, taus, outs)) return 1;
    for (i = 0; i < NE; i++)
        for (j = 0; j < NE; j++) jac[i * NE + j] = (i == j) ? 1.0 : 0.0;
    for (i = 0; i < NX; i++) {
        for (j = 0; j < NX; j++) jac[i * NE + j] = (outs[(1 + j) * NX + i] - outs[i]) / 1e-7;
        for (j = 0; j < NI; j++) {
            const int p = impact[j];
            const double dp = difference_step * nan_max(fabs(mean[NX + p]), 1e-2);
            jac[i * NE + NX + p] = (outs[(1 + NX + j) * NX + i] - outs[i]) / dp;
        }
    }
    for (i = 0; i < NX; i++) {
        predicted[i] = outs[i];
        if (i < 3) predicted[i] += 2.0 * PI * nearbyint((measured[i] - outs[i]) / (2.0 * PI));
    }
    for (j = 0; j < NP; j++) predicted[NX + j] = mean[NX + j];
    /* cov = (J P) J' + process, then the capture time's share on the states */
    propagate_covariance(jac, covariance, process, cov);
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) cov[i * NE + j] += variance * (by_tau[i] * by_tau[j]);
    /* the arms' roles swapped: the parameters reordered */
    for (i = 0; i < NE; i++) order[i] = i < NX ? i : NX + swapped[i - NX];
    for (i = 0; i < NE; i++) {
        moved_mean[i] = predicted[order[i]];
        for (j = 0; j < NE; j++) reordered[i * NE + j] = cov[order[i] * NE + order[j]];
    }
    return kalman_correct(moved_mean, reordered, measured, measurement, lower, upper, mean_out,
                          cov_out);
}
