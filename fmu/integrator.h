/* Dormand-Prince 5(4) embedded Runge-Kutta pair with dense output (Hairer, Norsett and
 * Wanner, Solving ODEs I, section II.5; the coefficients of DOPRI5).
 *
 * Only the single step, its error estimate and the continuous extension live here; the step
 * size control loop and the event handling are in model.c, which knows the model's events. */
#ifndef BRACHIATION_INTEGRATOR_H
#define BRACHIATION_INTEGRATOR_H

#define DOPRI_MAX_N 6

/* External names carry the model identifier (see model.h). */
#define dopri5_step        BrachiationRobot_dopri5_step
#define dopri5_dense       BrachiationRobot_dopri5_dense
#define dopri5_step_factor BrachiationRobot_dopri5_step_factor

/* Right-hand side dy/dt = f(t, y); returns 0 on success, nonzero if f is undefined there. */
typedef int (*OdeRhs)(void *context, double t, const double *y, double *dydt);

/* One step of size h from (t, y) with k1 = f(t, y) given (first same as last).
 * Writes the 5th-order solution ynew, k7 = f(t + h, ynew) (the next step's k1) and the
 * dense-output coefficients dense[r * DOPRI_MAX_N + i], r = 0..4 (for dopri5_dense), and
 * returns in *error_norm the RMS norm of the local error estimate scaled by
 * atol + rtol max(|y|, |ynew|) (a step is acceptable when <= 1). Returns 0, or the nonzero
 * code of a failing f evaluation. */
int dopri5_step(OdeRhs rhs, void *context, int n, double t, const double *y, const double *k1,
                double h, double rtol, double atol, double *ynew, double *k7,
                double *dense, double *error_norm);

/* The continuous extension (4th order) at t + s h, 0 <= s <= 1, of the last step. */
void dopri5_dense(int n, const double *dense, double s, double *y);

/* Step size factor from an error norm (safety 0.9, exponent 1/5, limited to [0.2, 5]). */
double dopri5_step_factor(double error_norm);

#endif
