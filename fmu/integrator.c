/* Dormand-Prince 5(4) step with error estimate and dense output; see integrator.h. */
#include <math.h>

#include "integrator.h"

/* Butcher tableau of DOPRI5 (c2..c6; c7 = 1 and the 7th stage is FSAL). */
static const double C2 = 1.0 / 5.0, C3 = 3.0 / 10.0, C4 = 4.0 / 5.0, C5 = 8.0 / 9.0;
static const double A21 = 1.0 / 5.0;
static const double A31 = 3.0 / 40.0, A32 = 9.0 / 40.0;
static const double A41 = 44.0 / 45.0, A42 = -56.0 / 15.0, A43 = 32.0 / 9.0;
static const double A51 = 19372.0 / 6561.0, A52 = -25360.0 / 2187.0, A53 = 64448.0 / 6561.0,
                    A54 = -212.0 / 729.0;
static const double A61 = 9017.0 / 3168.0, A62 = -355.0 / 33.0, A63 = 46732.0 / 5247.0,
                    A64 = 49.0 / 176.0, A65 = -5103.0 / 18656.0;
static const double A71 = 35.0 / 384.0, A73 = 500.0 / 1113.0, A74 = 125.0 / 192.0,
                    A75 = -2187.0 / 6784.0, A76 = 11.0 / 84.0;
/* Difference of the 5th- and 4th-order weights: the local error estimate. */
static const double E1 = 71.0 / 57600.0, E3 = -71.0 / 16695.0, E4 = 71.0 / 1920.0,
                    E5 = -17253.0 / 339200.0, E6 = 22.0 / 525.0, E7 = -1.0 / 40.0;
/* Shampine's dense output coefficients (as in Hairer's dopri5.f). */
static const double D1 = -12715105075.0 / 11282082432.0, D3 = 87487479700.0 / 32700410799.0,
                    D4 = -10690763975.0 / 1880347072.0, D5 = 701980252875.0 / 199316789632.0,
                    D6 = -1453857185.0 / 822651844.0, D7 = 69997945.0 / 29380423.0;

int dopri5_step(OdeRhs rhs, void *context, int n, double t, const double *y, const double *k1,
                double h, double rtol, double atol, double *ynew, double *k7,
                double *dense, double *error_norm) {
    double k2[DOPRI_MAX_N], k3[DOPRI_MAX_N], k4[DOPRI_MAX_N], k5[DOPRI_MAX_N], k6[DOPRI_MAX_N];
    double stage[DOPRI_MAX_N] = {0.0};
    double sum = 0.0;
    int i, status;

    for (i = 0; i < n; i++) stage[i] = y[i] + h * A21 * k1[i];
    if ((status = rhs(context, t + C2 * h, stage, k2)) != 0) return status;
    for (i = 0; i < n; i++) stage[i] = y[i] + h * (A31 * k1[i] + A32 * k2[i]);
    if ((status = rhs(context, t + C3 * h, stage, k3)) != 0) return status;
    for (i = 0; i < n; i++) stage[i] = y[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]);
    if ((status = rhs(context, t + C4 * h, stage, k4)) != 0) return status;
    for (i = 0; i < n; i++)
        stage[i] = y[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]);
    if ((status = rhs(context, t + C5 * h, stage, k5)) != 0) return status;
    for (i = 0; i < n; i++)
        stage[i] = y[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] +
                               A65 * k5[i]);
    if ((status = rhs(context, t + h, stage, k6)) != 0) return status;
    for (i = 0; i < n; i++)
        ynew[i] = y[i] + h * (A71 * k1[i] + A73 * k3[i] + A74 * k4[i] + A75 * k5[i] +
                              A76 * k6[i]);
    if ((status = rhs(context, t + h, ynew, k7)) != 0) return status;

    for (i = 0; i < n; i++) {
        const double err = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] +
                                E6 * k6[i] + E7 * k7[i]);
        const double scale = atol + rtol * fmax(fabs(y[i]), fabs(ynew[i]));
        sum += (err / scale) * (err / scale);
        dense[i] = y[i];
        dense[DOPRI_MAX_N + i] = ynew[i] - y[i];
        dense[2 * DOPRI_MAX_N + i] = h * k1[i] - dense[DOPRI_MAX_N + i];
        dense[3 * DOPRI_MAX_N + i] =
            dense[DOPRI_MAX_N + i] - h * k7[i] - dense[2 * DOPRI_MAX_N + i];
        dense[4 * DOPRI_MAX_N + i] = h * (D1 * k1[i] + D3 * k3[i] + D4 * k4[i] +
                                          D5 * k5[i] + D6 * k6[i] + D7 * k7[i]);
    }
    *error_norm = sqrt(sum / n);
    /* A non-finite stage shows up as a NaN/Inf norm: report it as "reject the step". */
    if (!isfinite(*error_norm)) *error_norm = INFINITY;
    return 0;
}

void dopri5_dense(int n, const double *dense, double s, double *y) {
    const double s1 = 1.0 - s;
    int i;
    for (i = 0; i < n; i++) {
        const double r0 = dense[i], r1 = dense[DOPRI_MAX_N + i], r2 = dense[2 * DOPRI_MAX_N + i];
        const double r3 = dense[3 * DOPRI_MAX_N + i], r4 = dense[4 * DOPRI_MAX_N + i];
        y[i] = r0 + s * (r1 + s1 * (r2 + s * (r3 + s1 * r4)));
    }
}

double dopri5_step_factor(double error_norm) {
    double factor;
    if (!(error_norm > 0.0)) return 5.0; /* exact step (or zero error): grow at the limit */
    if (!isfinite(error_norm)) return 0.2;
    factor = 0.9 * pow(error_norm, -0.2);
    return fmin(5.0, fmax(0.2, factor));
}
