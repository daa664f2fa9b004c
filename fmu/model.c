/* The BrachiationRobot model: the hooks of the FMI glue and the robot's equations; see
 * model.h. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "integrator.h"
#include "model.h"

static const double PI = 3.14159265358979323846;

/* The continuous states' value references, in the state vector's order. */
static const unsigned int STATE_VRS[NX] = {VR_THETA1, VR_THETA2, VR_THETA3,
                                           VR_OMEGA1, VR_OMEGA2, VR_OMEGA3};

void model_set_defaults(ModelData *d) {
    memset(d, 0, sizeof(*d));
    d->m1 = START_M1;
    d->m2 = START_M2;
    d->m3 = START_M3;
    d->l = START_L;
    d->g = START_G;
    d->fv1 = START_FV1;
    d->fv2 = START_FV2;
    d->fv3 = START_FV3;
    d->tau_max = START_TAU_MAX;
    d->tolerance = START_TOLERANCE;
    d->capture_tolerance = START_CAPTURE_TOLERANCE;
    d->u = START_U;
    /* the paper's start pose: stretched along the line, at rest */
    d->x[0] = START_THETA1;
    d->x[1] = START_THETA2;
    d->x[2] = START_THETA3;
    d->x[3] = START_OMEGA1;
    d->x[4] = START_OMEGA2;
    d->x[5] = START_OMEGA3;
    d->grip = START_GRIP;
    d->support_arm = 1;
}

const char *model_real_name(unsigned int vr) {
    const ModelVariable *v = model_variable(vr);
    return v != NULL && v->type == MODEL_REAL ? v->name : NULL;
}

/* Storage of a settable Real (parameter, input, state), or NULL. */
static double *real_slot(ModelData *d, unsigned int vr) {
    int i;
    switch (vr) {
    case VR_M1: return &d->m1;
    case VR_M2: return &d->m2;
    case VR_M3: return &d->m3;
    case VR_L: return &d->l;
    case VR_G: return &d->g;
    case VR_FV1: return &d->fv1;
    case VR_FV2: return &d->fv2;
    case VR_FV3: return &d->fv3;
    case VR_TAU_MAX: return &d->tau_max;
    case VR_TOLERANCE: return &d->tolerance;
    case VR_CAPTURE_TOLERANCE: return &d->capture_tolerance;
    case VR_U: return &d->u;
    default:
        for (i = 0; i < NX; i++)
            if (vr == STATE_VRS[i]) return &d->x[i];
        return NULL;
    }
}

int model_get_real(const ModelData *d, unsigned int vr, double *value, char *message,
                   size_t size) {
    double dx[NX], position[2];
    double *slot = real_slot((ModelData *)d, vr); /* only read here */
    if (slot != NULL) {
        *value = *slot;
        return 0;
    }
    switch (vr) {
    case VR_DER_THETA1: case VR_DER_THETA2: case VR_DER_THETA3:
    case VR_DER_OMEGA1: case VR_DER_OMEGA2: case VR_DER_OMEGA3:
        if (model_derivatives(d, d->x, dx)) {
            snprintf(message, size, "%s undefined: non-finite state or invalid parameters",
                     model_real_name(vr));
            return 1;
        }
        *value = dx[vr - VR_DER_THETA1];
        return 0;
    case VR_X_EE: case VR_Y_EE:
        model_gripper_world(d, d->x, position, NULL);
        *value = position[vr - VR_X_EE];
        return 0;
    case VR_ENERGY: *value = model_energy_world(d, d->x, NULL); return 0;
    case VR_U_APPLIED: *value = model_applied_torque(d); return 0;
    case VR_X_PIVOT: *value = d->x_pivot; return 0;
    case VR_Y_PIVOT: *value = d->y_pivot; return 0;
    case VR_IMPACT_LOSS: *value = d->impact_loss; return 0;
    default:
        snprintf(message, size, "unknown Real value reference %u", vr);
        return 1;
    }
}

int model_set_real(ModelData *d, unsigned int vr, double value, char *message, size_t size) {
    double *slot = real_slot(d, vr);
    if (slot == NULL) {
        snprintf(message, size, "Real value reference %u cannot be set", vr);
        return 1;
    }
    *slot = value;
    return 0;
}

int model_get_integer(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size) {
    switch (vr) {
    case VR_GRASP_COUNT: *value = d->grasp_count; return 0;
    case VR_SUPPORT_ARM: *value = d->support_arm; return 0;
    default:
        snprintf(message, size, "unknown Integer value reference %u", vr);
        return 1;
    }
}

int model_set_integer(ModelData *d, unsigned int vr, int value, char *message, size_t size) {
    (void)d;
    (void)value;
    snprintf(message, size, "Integer value reference %u cannot be set", vr);
    return 1; /* grasp_count and support_arm are outputs */
}

int model_get_boolean(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size) {
    if (vr != VR_GRIP) {
        snprintf(message, size, "unknown Boolean value reference %u", vr);
        return 1;
    }
    *value = d->grip;
    return 0;
}

int model_set_boolean(ModelData *d, unsigned int vr, int value, char *message, size_t size) {
    if (vr != VR_GRIP) {
        snprintf(message, size, "unknown Boolean value reference %u", vr);
        return 1;
    }
    d->grip = value ? 1 : 0;
    return 0;
}

int model_check_real(unsigned int vr, double value, char *message, size_t size) {
    const char *name = model_real_name(vr);
    if (name == NULL) {
        snprintf(message, size, "unknown Real value reference %u", vr);
        return 1;
    }
    if (!isfinite(value)) {
        snprintf(message, size, "%s must be finite, got %g", name, value);
        return 1;
    }
    switch (vr) {
    case VR_M1: case VR_M2: case VR_M3: case VR_L:
        if (!(value > 0.0)) {
            snprintf(message, size, "%s must be positive, got %g", name, value);
            return 1;
        }
        break;
    case VR_G: case VR_FV1: case VR_FV2: case VR_FV3: case VR_TAU_MAX:
        if (value < 0.0) {
            snprintf(message, size, "%s must be non-negative, got %g", name, value);
            return 1;
        }
        break;
    case VR_TOLERANCE:
        if (!(value >= MIN_TOLERANCE && value <= MAX_TOLERANCE)) {
            snprintf(message, size, "tolerance must be within [%g, %g], got %g", MIN_TOLERANCE,
                     MAX_TOLERANCE, value);
            return 1;
        }
        break;
    case VR_CAPTURE_TOLERANCE:
        if (!(value > 0.0)) {
            snprintf(message, size, "capture_tolerance must be positive, got %g", value);
            return 1;
        }
        break;
    default:
        break;
    }
    return 0;
}

/* Check every Real of the variable table with the given causality (or, for `exact`, every
 * Real output with initial="exact": the states) on its own. */
static int check_reals(const ModelData *d, ModelCausality causality, int exact, char *message,
                       size_t size) {
    int i;
    for (i = 0; i < MODEL_VARIABLE_COUNT; i++) {
        const ModelVariable *v = &model_variables[i];
        double value;
        if (v->type != MODEL_REAL || v->causality != causality) continue;
        if (exact && v->initial != INITIAL_EXACT) continue;
        if (model_get_real(d, v->vr, &value, message, size) ||
            model_check_real(v->vr, value, message, size))
            return 1;
    }
    return 0;
}

int model_check_parameters(const ModelData *d, char *message, size_t size) {
    if (check_reals(d, CAUSALITY_PARAMETER, 0, message, size)) return 1;
    /* The capture band must be small against the arm, or "on the line" means little. */
    if (!(d->capture_tolerance < d->l)) {
        snprintf(message, size, "capture_tolerance (%g m) must be smaller than l (%g m)",
                 d->capture_tolerance, d->l);
        return 1;
    }
    return check_reals(d, CAUSALITY_OUTPUT, 1, message, size);
}

int model_check_data(const ModelData *d, char *message, size_t size) {
    if (check_reals(d, CAUSALITY_PARAMETER, 0, message, size) ||
        check_reals(d, CAUSALITY_INPUT, 0, message, size) ||
        check_reals(d, CAUSALITY_OUTPUT, 1, message, size))
        return 1;
    if (!(isfinite(d->time) && isfinite(d->x_pivot) && isfinite(d->y_pivot) &&
          isfinite(d->impact_loss) && isfinite(d->h_next) && d->h_next >= 0.0)) {
        snprintf(message, size, "non-finite time, pivot, impact loss or step size");
        return 1;
    }
    if (d->grasp_count < 0 || (d->support_arm != 1 && d->support_arm != 3) ||
        (d->grip != 0 && d->grip != 1) || (d->armed != 0 && d->armed != 1) ||
        (d->saturation_warned != 0 && d->saturation_warned != 1)) {
        snprintf(message, size, "inconsistent discrete state (grasp_count %d, support_arm %d)",
                 d->grasp_count, d->support_arm);
        return 1;
    }
    return 0;
}

int model_exit_initialization(ModelData *d, char *message, size_t size) {
    if (model_check_parameters(d, message, size)) return 1;
    /* a gripper that starts below the capture band is armed at once */
    model_update_arming(d, 0.0);
    d->h_next = 0.0;
    return 0;
}

int model_input_warning(ModelData *d, char *message, size_t size) {
    if (d->saturation_warned || !(fabs(d->u) > d->tau_max)) return 0;
    snprintf(message, size, "u = %g N.m exceeds tau_max = %g N.m and is saturated (u_applied); "
             "logged once per instance", d->u, d->tau_max);
    d->saturation_warned = 1;
    return 1;
}

void model_restore(ModelData *d, const ModelData *saved) {
    /* "logged once per instance": the warning flag belongs to the instance, not the state */
    const int warned = d->saturation_warned;
    memcpy(d, saved, sizeof(ModelData));
    d->saturation_warned = warned;
}

void model_get_continuous_states(const ModelData *d, double x[NX]) {
    memcpy(x, d->x, sizeof(d->x));
}

int model_set_continuous_states(ModelData *d, const double x[NX], char *message, size_t size) {
    int i;
    for (i = 0; i < NX; i++) {
        if (!isfinite(x[i])) {
            snprintf(message, size, "%s must be finite, got %g", model_real_name(STATE_VRS[i]),
                     x[i]);
            return 1;
        }
    }
    memcpy(d->x, x, sizeof(d->x));
    return 0;
}

void model_get_nominals(const ModelData *d, double nominals[NX]) {
    int i;
    (void)d;
    for (i = 0; i < NX; i++) nominals[i] = 1.0; /* angles ~1 rad, rates ~1 rad/s */
}

int model_get_derivatives(const ModelData *d, double dx[NX]) {
    return model_derivatives(d, d->x, dx);
}

void model_get_event_indicators(const ModelData *d, double z[NZ]) {
    model_event_indicators(d, d->x, z);
}

int model_event_update(ModelData *d, int *states_changed, char *event, size_t event_size,
                       char *message, size_t size) {
    double z[NZ];
    *states_changed = 0;
    event[0] = '\0';
    /* the same logic as in model_advance (CS), with the importer's event location: the
     * indicators are zero there only to the solver's accuracy, hence ME_EVENT_EPSILON */
    model_update_arming(d, ME_EVENT_EPSILON);
    model_event_indicators(d, d->x, z);
    if (d->armed && z[0] >= -ME_EVENT_EPSILON) {
        if (d->grip) {
            double loss;
            if (model_grasp(d, &loss)) {
                snprintf(message, size, "grasp impact system singular at t = %g s", d->time);
                return 1;
            }
            *states_changed = 1;
            snprintf(event, event_size,
                     "grasp %d at t = %.12g s: pivot at x = %g m, impact loss %g J",
                     d->grasp_count, d->time, d->x_pivot, loss);
        } else {
            d->armed = 0;
        }
    }
    return 0;
}

int model_step_event(const ModelData *d) {
    double z[NZ];
    /* a step event if the solver stepped over a change of the capture logic unnoticed */
    model_event_indicators(d, d->x, z);
    return (!d->armed && z[1] < 0.0) || (d->armed && z[0] >= 0.0);
}

int model_do_step(ModelData *d, double t_end, char *event, size_t event_size, char *message,
                  size_t size) {
    int grasps = 0, stopped = 0;
    event[0] = '\0';
    if (model_advance(d, t_end, 0, &grasps, &stopped, message, size)) return 1;
    if (grasps > 0)
        snprintf(event, event_size, "grasp %d in the step ending at t = %.12g s: pivot at "
                 "x = %g m, total impact loss %g J", d->grasp_count, d->time, d->x_pivot,
                 d->impact_loss);
    return 0;
}

int model_do_step_to_event(ModelData *d, double t_end, int stop, int *stopped, char *event,
                           size_t event_size, char *message, size_t size) {
    int grasps = 0;
    event[0] = '\0';
    *stopped = 0;
    if (model_advance(d, t_end, stop, &grasps, stopped, message, size)) return 1;
    if (grasps > 0)
        snprintf(event, event_size, "grasp %d at t = %.12g s: pivot at x = %g m, total impact "
                 "loss %g J", d->grasp_count, d->time, d->x_pivot, d->impact_loss);
    return 0;
}

int model_known_column(unsigned int vr) {
    int i;
    if (vr == VR_U) return 6;
    for (i = 0; i < NX; i++)
        if (vr == STATE_VRS[i]) return i;
    return -1;
}

int model_linearize(const ModelData *d, ModelLinearization *lin, char *message, size_t size) {
    /* rows: the unknowns VR_THETA1 .. VR_IMPACT_LOSS; columns: (theta, omega, u) */
    double (*jac)[MODEL_KNOWN_COUNT] = lin->rows;
    double f_x[NX * NX], f_u[NX], gripper[2], gripper_jac[6], energy_grad[NX];
    int r, k;
    if (model_jacobian(d, d->x, f_x, f_u)) {
        snprintf(message, size, "Jacobian undefined (non-finite state)");
        return 1;
    }
    model_gripper_world(d, d->x, gripper, gripper_jac);
    (void)model_energy_world(d, d->x, energy_grad);
    memset(lin, 0, sizeof(*lin));
    for (r = 0; r < NX; r++) {
        jac[r][r] = 1.0; /* the states themselves */
        for (k = 0; k < NX; k++) jac[VR_DER_THETA1 - VR_THETA1 + r][k] = f_x[r * NX + k];
        jac[VR_DER_THETA1 - VR_THETA1 + r][6] = f_u[r];
    }
    for (k = 0; k < 3; k++) {
        jac[VR_X_EE - VR_THETA1][k] = gripper_jac[k];
        jac[VR_Y_EE - VR_THETA1][k] = gripper_jac[3 + k];
    }
    for (k = 0; k < NX; k++) jac[VR_ENERGY - VR_THETA1][k] = energy_grad[k];
    jac[VR_U_APPLIED - VR_THETA1][6] = fabs(d->u) < d->tau_max ? 1.0 : 0.0;
    /* x_pivot, y_pivot, impact_loss_J are discrete: zero rows */
    return 0;
}

const double *model_directional_row(const ModelLinearization *lin, unsigned int vr) {
    if (vr < MODEL_UNKNOWN_FIRST || vr >= MODEL_UNKNOWN_FIRST + MODEL_UNKNOWN_COUNT) return NULL;
    return lin->rows[vr - MODEL_UNKNOWN_FIRST];
}

int model_output_rates(const ModelData *d, ModelRates *rates, char *message, size_t size) {
    double position[2];
    if (model_derivatives(d, d->x, rates->dx)) {
        snprintf(message, size, "undefined (non-finite state)");
        return 1;
    }
    model_gripper_world(d, d->x, position, rates->jacobian);
    (void)model_energy_world(d, d->x, rates->gradient);
    return 0;
}

double model_output_derivative(const ModelData *d, const ModelRates *rates, unsigned int vr) {
    /* the states' from the model, the gripper's J(theta) omega, the energy's the power
     * grad E . f (= u omega2 - friction losses), zero for u_applied (the input is held) and
     * for the discrete outputs */
    double v = 0.0;
    int i, k;
    for (i = 0; i < NX; i++)
        if (vr == STATE_VRS[i]) return rates->dx[i];
    if (vr == VR_X_EE || vr == VR_Y_EE) {
        const double *row = rates->jacobian + 3 * (vr - VR_X_EE);
        for (k = 0; k < 3; k++) v += row[k] * d->x[3 + k];
    } else if (vr == VR_ENERGY) {
        for (k = 0; k < NX; k++) v += rates->gradient[k] * rates->dx[k];
    }
    return v;
}

void model_physical_parameters(const ModelData *d, BrachiationParameters *p) {
    /* After each grasp the physical arms swap roles: the holding arm is always "arm 1" of the
     * equations. Friction stays with the joint role (pivot joint, body joint, free joint). */
    const int swapped = d->support_arm == 3;
    p->m1 = swapped ? d->m3 : d->m1;
    p->m2 = d->m2;
    p->m3 = swapped ? d->m1 : d->m3;
    p->l = d->l;
    p->g = d->g;
    p->fv1 = d->fv1;
    p->fv2 = d->fv2;
    p->fv3 = d->fv3;
}

double model_applied_torque(const ModelData *d) {
    return fmax(-d->tau_max, fmin(d->tau_max, d->u));
}

/* Solve D X = B for a symmetric positive definite 3x3 D (row-major) by Cholesky, for ncols
 * right-hand sides stored one after the other (B[c*3 + i]). Returns nonzero if D is not
 * positive definite (only possible with invalid parameters). */
static int solve_spd3(const double D[9], double *B, int ncols) {
    double L00, L10, L11, L20, L21, L22, s;
    int c;
    if (!(D[0] > 0.0)) return 1;
    L00 = sqrt(D[0]);
    L10 = D[3] / L00;
    L20 = D[6] / L00;
    s = D[4] - L10 * L10;
    if (!(s > 0.0)) return 1;
    L11 = sqrt(s);
    L21 = (D[7] - L20 * L10) / L11;
    s = D[8] - L20 * L20 - L21 * L21;
    if (!(s > 0.0)) return 1;
    L22 = sqrt(s);
    for (c = 0; c < ncols; c++) {
        double *b = B + 3 * c;
        /* forward: L y = b */
        const double y0 = b[0] / L00;
        const double y1 = (b[1] - L10 * y0) / L11;
        const double y2 = (b[2] - L20 * y0 - L21 * y1) / L22;
        /* backward: L^T x = y */
        b[2] = y2 / L22;
        b[1] = (y1 - L21 * b[2]) / L11;
        b[0] = (y0 - L10 * b[1] - L20 * b[2]) / L00;
    }
    return 0;
}

static int all_finite(const double *v, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

int model_derivatives(const ModelData *d, const double x[NX], double dx[NX]) {
    BrachiationParameters p;
    double mass[9], bias[3];
    model_physical_parameters(d, &p);
    brachiation_mass_matrix(&p, x, mass);
    brachiation_bias_forces(&p, x, x + 3, bias);
    /* D theta_dd = P u - (H + G + F_v omega), P = (0, 1, 0) */
    dx[3] = -bias[0];
    dx[4] = model_applied_torque(d) - bias[1];
    dx[5] = -bias[2];
    if (solve_spd3(mass, dx + 3, 1)) return 1;
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    return all_finite(dx, NX) ? 0 : 1;
}

int model_jacobian(const ModelData *d, const double x[NX], double f_x[NX * NX], double f_u[NX]) {
    BrachiationParameters p;
    double mass[9], bias[3], dmass[27], db_dtheta[9], db_domega[9], acc[3];
    /* columns: d(rhs)/d(theta_k) (3), d(rhs)/d(omega_k) (3), d(rhs)/du (1) */
    double cols[7 * 3];
    const double u_applied = model_applied_torque(d);
    int i, j, k;

    model_physical_parameters(d, &p);
    brachiation_mass_matrix(&p, x, mass);
    brachiation_bias_forces(&p, x, x + 3, bias);
    brachiation_mass_matrix_partials(&p, x, dmass);
    brachiation_bias_partials(&p, x, x + 3, db_dtheta, db_domega);
    acc[0] = -bias[0];
    acc[1] = u_applied - bias[1];
    acc[2] = -bias[2];
    if (solve_spd3(mass, acc, 1)) return 1;
    /* theta_dd = D^-1 (P u - b):
     *   d/dtheta_k = -D^-1 (db/dtheta_k + dD/dtheta_k theta_dd)
     *   d/domega_k = -D^-1 db/domega_k
     *   d/du       =  D^-1 P (zero where u is saturated: u_applied does not move) */
    for (k = 0; k < 3; k++) {
        for (i = 0; i < 3; i++) {
            double dD_acc = 0.0;
            for (j = 0; j < 3; j++) dD_acc += dmass[k * 9 + i * 3 + j] * acc[j];
            cols[k * 3 + i] = -db_dtheta[i * 3 + k] - dD_acc;
            cols[(3 + k) * 3 + i] = -db_domega[i * 3 + k];
        }
    }
    cols[18] = 0.0;
    cols[19] = fabs(d->u) < d->tau_max ? 1.0 : 0.0;
    cols[20] = 0.0;
    if (solve_spd3(mass, cols, 7)) return 1;

    memset(f_x, 0, sizeof(double) * NX * NX);
    for (i = 0; i < 3; i++) {
        f_x[i * NX + 3 + i] = 1.0;
        for (k = 0; k < 6; k++) f_x[(3 + i) * NX + k] = cols[k * 3 + i];
        f_u[i] = 0.0;
        f_u[3 + i] = cols[18 + i];
    }
    return (all_finite(f_x, NX * NX) && all_finite(f_u, NX)) ? 0 : 1;
}

void model_gripper_world(const ModelData *d, const double x[NX], double position[2],
                         double jacobian[6]) {
    BrachiationParameters p;
    double shoulder[2], body_tip[2], jac[6];
    model_physical_parameters(d, &p);
    brachiation_kinematics(&p, x, shoulder, position, body_tip, jac);
    position[0] += d->x_pivot;
    position[1] += d->y_pivot;
    if (jacobian != NULL) memcpy(jacobian, jac, sizeof(jac));
}

double model_energy_world(const ModelData *d, const double x[NX], double gradient[NX]) {
    BrachiationParameters p;
    double energy[2];
    model_physical_parameters(d, &p);
    brachiation_energy(&p, x, x + 3, energy);
    if (gradient != NULL) {
        /* dT/dtheta_k = omega^T dD/dtheta_k omega / 2, dV/dtheta = G(theta) (the bias at
         * omega = 0, where Coriolis and friction vanish), dT/domega = D omega. */
        double mass[9], dmass[27], gravity[3];
        const double zero[3] = {0.0, 0.0, 0.0};
        const double *w = x + 3;
        int i, j, k;
        brachiation_mass_matrix(&p, x, mass);
        brachiation_mass_matrix_partials(&p, x, dmass);
        brachiation_bias_forces(&p, x, zero, gravity);
        for (k = 0; k < 3; k++) {
            double quad = 0.0, dw = 0.0;
            for (i = 0; i < 3; i++) {
                for (j = 0; j < 3; j++) quad += w[i] * dmass[k * 9 + i * 3 + j] * w[j];
                dw += mass[k * 3 + i] * w[i];
            }
            gradient[k] = 0.5 * quad + gravity[k];
            gradient[3 + k] = dw;
        }
    }
    /* the support frame's potential is zero on the pivot's line; shift to world y = 0 */
    return energy[0] + energy[1] + (p.m1 + p.m2 + p.m3) * p.g * d->y_pivot;
}

void model_event_indicators(const ModelData *d, const double x[NX], double z[NZ]) {
    double position[2];
    model_gripper_world(d, x, position, NULL);
    z[0] = position[1] + d->capture_tolerance;
    z[1] = position[1] + 2.0 * d->capture_tolerance;
}

void model_update_arming(ModelData *d, double epsilon) {
    double z[NZ];
    if (d->armed) return;
    model_event_indicators(d, d->x, z);
    if (z[1] < epsilon) d->armed = 1;
}

/* Gaussian elimination with partial pivoting of an n x n system (row-major A, in place). */
static int solve_dense(int n, double *A, double *b) {
    int i, j, k;
    for (k = 0; k < n; k++) {
        int pivot = k;
        double best = fabs(A[k * n + k]);
        for (i = k + 1; i < n; i++)
            if (fabs(A[i * n + k]) > best) {
                best = fabs(A[i * n + k]);
                pivot = i;
            }
        if (!(best > 0.0)) return 1;
        if (pivot != k) {
            double tmp;
            for (j = 0; j < n; j++) {
                tmp = A[k * n + j];
                A[k * n + j] = A[pivot * n + j];
                A[pivot * n + j] = tmp;
            }
            tmp = b[k];
            b[k] = b[pivot];
            b[pivot] = tmp;
        }
        for (i = k + 1; i < n; i++) {
            const double factor = A[i * n + k] / A[k * n + k];
            if (factor == 0.0) continue;
            for (j = k; j < n; j++) A[i * n + j] -= factor * A[k * n + j];
            b[i] -= factor * b[k];
        }
    }
    for (i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (j = i + 1; j < n; j++) s -= A[i * n + j] * b[j];
        b[i] = s / A[i * n + i];
    }
    return 0;
}

static double wrap_angle(double angle, double centre) {
    /* to [centre - pi, centre + pi), as brachiation_cosim.model.grasp_transition does */
    double w = fmod(angle - centre + PI, 2.0 * PI);
    if (w < 0.0) w += 2.0 * PI;
    return w - PI + centre;
}

int model_grasp(ModelData *d, double *energy_loss) {
    /* Impact model (the same as brachiation_cosim.model.grasp_transition): in extended
     * coordinates q = (pivot_x, pivot_y, theta1..3), with the holding gripper free to move, a
     * plastic impulse Lambda at the free gripper gives M (qd+ - qd-) = J^T Lambda and
     * J qd+ = 0 (the new pivot stops); the old pivot carries no impulse (it lets go), so the
     * angular momentum about the new pivot is conserved. KKT system (7x7):
     *   [M  -J^T] [qd+   ]   [M qd-]
     *   [J   0  ] [Lambda] = [0    ]                                                   */
    BrachiationParameters p;
    double m_ext[25], j_ext[10], kkt[49], rhs[7], qd_minus[5], gripper[2];
    double t_before = 0.0, t_after = 0.0, w1, w2, w3;
    const double th1 = d->x[0], th2 = d->x[1], th3 = d->x[2];
    int i, j;

    model_physical_parameters(d, &p);
    brachiation_impact_matrices(&p, d->x, m_ext, j_ext);
    qd_minus[0] = 0.0;
    qd_minus[1] = 0.0;
    qd_minus[2] = d->x[3];
    qd_minus[3] = d->x[4];
    qd_minus[4] = d->x[5];
    memset(kkt, 0, sizeof(kkt));
    for (i = 0; i < 5; i++) {
        rhs[i] = 0.0;
        for (j = 0; j < 5; j++) {
            kkt[i * 7 + j] = m_ext[i * 5 + j];
            rhs[i] += m_ext[i * 5 + j] * qd_minus[j];
        }
        for (j = 0; j < 2; j++) {
            kkt[i * 7 + 5 + j] = -j_ext[j * 5 + i];
            kkt[(5 + j) * 7 + i] = j_ext[j * 5 + i];
        }
    }
    rhs[5] = 0.0;
    rhs[6] = 0.0;
    if (solve_dense(7, kkt, rhs)) return 1;
    for (i = 0; i < 5; i++)
        for (j = 0; j < 5; j++) {
            t_before += 0.5 * qd_minus[i] * m_ext[i * 5 + j] * qd_minus[j];
            t_after += 0.5 * rhs[i] * m_ext[i * 5 + j] * rhs[j];
        }
    *energy_loss = t_before - t_after;

    /* the new pivot is where the gripper is (world frame) */
    model_gripper_world(d, d->x, gripper, NULL);
    d->x_pivot = gripper[0];
    d->y_pivot = gripper[1];

    /* relabel: the old arm 3 holds, its absolute angle reversed; the body's relative angle
     * is measured from the new arm 1; the old arm 1 is the new free arm. The holding arm's
     * angle is wrapped around the hanging pose (-pi/2), so a swing below the line, from
     * about -pi to about 0, never crosses the cut; the relative angles around 0. */
    w1 = rhs[2];
    w2 = rhs[3];
    w3 = rhs[4];
    d->x[0] = wrap_angle(th1 + th3 + PI, -0.5 * PI);
    d->x[1] = wrap_angle(th2 - th3 - PI, 0.0);
    d->x[2] = wrap_angle(-th3, 0.0);
    d->x[3] = w1 + w3;
    d->x[4] = w2 - w3;
    d->x[5] = -w3;

    d->support_arm = d->support_arm == 1 ? 3 : 1;
    d->grasp_count += 1;
    d->impact_loss += *energy_loss;
    d->armed = 0;
    return 0;
}

/* Right-hand side for the integrator: the model with the current input held. */
static int integrator_rhs(void *context, double t, const double *y, double *dydt) {
    (void)t; /* autonomous */
    return model_derivatives((const ModelData *)context, y, dydt);
}

/* Upward crossing of the capture height within the last step: locate s in (0, 1] (fraction
 * of the step) by the Illinois variant of regula falsi on the dense output, returning the
 * right end of the final bracket so that the grasp happens at z >= 0 (never below). */
static double locate_capture(const ModelData *d, double h, const double *dense,
                             double z_left, double z_right) {
    double a = 0.0, b = 1.0, fa = z_left, fb = z_right, y[NX], z[NZ];
    int side = 0, iteration;
    for (iteration = 0; iteration < 100; iteration++) {
        double s, fs;
        /* stop at 1e-14 s: far below the integrator's accuracy of the dense output */
        if ((b - a) * h <= 1e-14 || fb == 0.0) break;
        s = (a * fb - b * fa) / (fb - fa);
        if (!(s > a && s < b)) s = 0.5 * (a + b);
        dopri5_dense(NX, dense, s, y);
        model_event_indicators(d, y, z);
        fs = z[0];
        if (fs >= 0.0) {
            b = s;
            fb = fs;
            if (side == 1) fa *= 0.5;
            side = 1;
        } else {
            a = s;
            fa = fs;
            if (side == -1) fb *= 0.5;
            side = -1;
        }
    }
    return b;
}

int model_advance(ModelData *d, double t_end, int stop, int *grasps, int *stopped,
                  char *message, size_t size) {
    double t = d->time, y[NX], k1[NX], ynew[NX], k7[NX], dense[5 * DOPRI_MAX_N];
    double h = d->h_next, error_norm;
    const double rtol = d->tolerance, atol = d->tolerance;
    long steps = 0;
    const double step_limit =
        (double)MAX_INTERNAL_STEPS_PER_DO_STEP + ceil((t_end - t) / MAX_INTERNAL_STEP);

    *grasps = 0;
    *stopped = 0;
    memcpy(y, d->x, sizeof(y));
    if (integrator_rhs(d, t, y, k1)) {
        snprintf(message, size,
                 "state derivative undefined at t = %g s (non-finite state or singular inertia)",
                 t);
        return 1;
    }
    /* first step: a fraction of the fastest time scale the tolerance allows (refined by the
     * controller within a few steps) */
    if (!(h > 0.0)) h = fmin(1e-3, 0.1 * pow(d->tolerance, 0.2));
    h = fmin(h, MAX_INTERNAL_STEP);

    while (t < t_end) {
        const double remaining = t_end - t;
        double h_try = h;
        int truncated = 0, status;
        /* end exactly on the communication point; avoid leaving a sliver for a tiny step */
        if (h_try >= remaining || t + 1.01 * h_try >= t_end) {
            h_try = remaining;
            truncated = 1;
        }
        status = dopri5_step(integrator_rhs, d, NX, t, y, k1, h_try, rtol, atol, ynew, k7,
                             dense, &error_norm);
        if (status != 0) error_norm = INFINITY;

        if (error_norm <= 1.0) {
            double z_left[NZ], z_right[NZ];
            const double factor = dopri5_step_factor(error_norm);
            model_event_indicators(d, y, z_left);
            model_event_indicators(d, ynew, z_right);
            if (d->armed && z_left[0] < 0.0 && z_right[0] >= 0.0) {
                if (d->grip) {
                    double loss;
                    const double s = locate_capture(d, h_try, dense, z_left[0], z_right[0]);
                    dopri5_dense(NX, dense, s, d->x);
                    d->time = s >= 1.0 ? t + h_try : t + s * h_try;
                    if (truncated && s >= 1.0) d->time = t_end;
                    if (stop == MODEL_STOP_BEFORE_EVENT) {
                        /* the step proposal the continuation below would take */
                        d->h_next = fmin(h_try * factor, MAX_INTERNAL_STEP);
                        *stopped = 1;
                        return 0;
                    }
                    if (model_grasp(d, &loss)) {
                        snprintf(message, size, "grasp impact system singular at t = %g s",
                                 d->time);
                        return 1;
                    }
                    *grasps += 1;
                    if (stop == MODEL_STOP_AFTER_EVENT) {
                        d->h_next = fmin(h_try * factor, MAX_INTERNAL_STEP);
                        *stopped = 1;
                        return 0;
                    }
                    t = d->time;
                    memcpy(y, d->x, sizeof(y));
                    if (integrator_rhs(d, t, y, k1)) {
                        snprintf(message, size, "state derivative undefined after the grasp");
                        return 1;
                    }
                    h = fmin(h_try * factor, MAX_INTERNAL_STEP);
                    continue;
                }
                /* passed the capture height with the gripper open: disarm until it is
                 * 2 capture_tolerance below the line again */
                d->armed = 0;
            }
            t = truncated ? t_end : t + h_try;
            memcpy(y, ynew, sizeof(y));
            memcpy(k1, k7, sizeof(k1));
            if (!d->armed && z_right[1] < 0.0) d->armed = 1;
            /* a step shortened to hit the communication point says little about the step
             * size the dynamics allow: keep the longer proposal */
            h = truncated ? fmax(h, h_try * factor) : h_try * factor;
            h = fmin(h, MAX_INTERNAL_STEP);
        } else {
            h = h_try * dopri5_step_factor(error_norm);
        }
        if (h < 1e-14 * fmax(1.0, fabs(t)) || (double)++steps > step_limit) {
            snprintf(message, size,
                     "integrator failed at t = %g s (step size %g s, %ld steps): the state "
                     "is not finite or the tolerance cannot be met",
                     t, h, steps);
            return 1;
        }
    }
    memcpy(d->x, y, sizeof(y));
    d->time = t_end;
    d->h_next = h;
    return 0;
}
