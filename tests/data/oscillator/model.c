/* The oscillator's hooks: der(x) = v, der(v) = -k x - c v + F, energy = (v^2 + k x^2) / 2;
 * event indicator x (a step event nowhere); the CS step is classic RK4 with 1 ms steps. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model.h"

void model_set_defaults(ModelData *d) {
    memset(d, 0, sizeof(*d));
    d->k = START_K;
    d->c = START_C;
    d->F = START_F;
    d->x[0] = START_X;
    d->x[1] = START_V;
}

static void rhs(const ModelData *d, const double x[NX], double dx[NX]) {
    dx[0] = x[1];
    dx[1] = -d->k * x[0] - d->c * x[1] + d->F;
}

static double *slot(ModelData *d, unsigned int vr) {
    switch (vr) {
    case VR_K: return &d->k;
    case VR_C: return &d->c;
    case VR_F: return &d->F;
    case VR_X: return &d->x[0];
    case VR_V: return &d->x[1];
    default: return NULL;
    }
}

int model_get_real(const ModelData *d, unsigned int vr, double *value, char *message,
                   size_t size) {
    double dx[NX];
    const double *s = slot((ModelData *)d, vr);
    rhs(d, d->x, dx);
    if (s != NULL) *value = *s;
    else if (vr == VR_DER_X) *value = dx[0];
    else if (vr == VR_DER_V) *value = dx[1];
    else if (vr == VR_ENERGY) *value = 0.5 * (d->x[1] * d->x[1] + d->k * d->x[0] * d->x[0]);
    else {
        snprintf(message, size, "no Real %u", vr);
        return 1;
    }
    return 0;
}

int model_set_real(ModelData *d, unsigned int vr, double value, char *message, size_t size) {
    double *s = slot(d, vr);
    if (s == NULL) {
        snprintf(message, size, "no settable Real %u", vr);
        return 1;
    }
    *s = value;
    return 0;
}

int model_get_integer(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size) {
    if (vr != VR_STEPS) {
        snprintf(message, size, "no Integer %u", vr);
        return 1;
    }
    *value = d->steps;
    return 0;
}

int model_set_integer(ModelData *d, unsigned int vr, int value, char *message, size_t size) {
    (void)d;
    (void)value;
    snprintf(message, size, "no settable Integer %u", vr);
    return 1;
}

int model_get_boolean(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size) {
    (void)d;
    (void)value;
    snprintf(message, size, "no Boolean %u", vr);
    return 1;
}

int model_set_boolean(ModelData *d, unsigned int vr, int value, char *message, size_t size) {
    (void)d;
    (void)value;
    snprintf(message, size, "no Boolean %u", vr);
    return 1;
}

int model_check_real(unsigned int vr, double value, char *message, size_t size) {
    if (!isfinite(value) || ((vr == VR_K || vr == VR_C) && value < 0.0)) {
        snprintf(message, size, "bad value %g for %u", value, vr);
        return 1;
    }
    return 0;
}

int model_check_data(const ModelData *d, char *message, size_t size) {
    return model_check_real(VR_K, d->k, message, size) ||
           model_check_real(VR_C, d->c, message, size);
}

int model_exit_initialization(ModelData *d, char *message, size_t size) {
    return model_check_data(d, message, size);
}

int model_input_warning(ModelData *d, char *message, size_t size) {
    (void)d;
    (void)message;
    (void)size;
    return 0;
}

void model_restore(ModelData *d, const ModelData *saved) { *d = *saved; }

void model_get_continuous_states(const ModelData *d, double x[NX]) {
    memcpy(x, d->x, sizeof(d->x));
}

int model_set_continuous_states(ModelData *d, const double x[NX], char *message, size_t size) {
    (void)message;
    (void)size;
    memcpy(d->x, x, sizeof(d->x));
    return 0;
}

void model_get_nominals(const ModelData *d, double nominals[NX]) {
    (void)d;
    nominals[0] = nominals[1] = 1.0;
}

int model_get_derivatives(const ModelData *d, double dx[NX]) {
    rhs(d, d->x, dx);
    return 0;
}

void model_get_event_indicators(const ModelData *d, double z[NZ]) { z[0] = d->x[0]; }

int model_event_update(ModelData *d, int *states_changed, char *event, size_t event_size,
                       char *message, size_t size) {
    (void)d;
    (void)event_size;
    (void)message;
    (void)size;
    *states_changed = 0;
    event[0] = '\0';
    return 0;
}

int model_step_event(const ModelData *d) {
    (void)d;
    return 0;
}

int model_do_step(ModelData *d, double t_end, char *event, size_t event_size, char *message,
                  size_t size) {
    (void)event_size;
    (void)message;
    (void)size;
    event[0] = '\0';
    while (d->time < t_end) {
        const double h = fmin(1e-3, t_end - d->time);
        double k1[NX], k2[NX], k3[NX], k4[NX], y[NX];
        int i;
        rhs(d, d->x, k1);
        for (i = 0; i < NX; i++) y[i] = d->x[i] + 0.5 * h * k1[i];
        rhs(d, y, k2);
        for (i = 0; i < NX; i++) y[i] = d->x[i] + 0.5 * h * k2[i];
        rhs(d, y, k3);
        for (i = 0; i < NX; i++) y[i] = d->x[i] + h * k3[i];
        rhs(d, y, k4);
        for (i = 0; i < NX; i++) d->x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        d->time = h < 1e-3 ? t_end : d->time + h;
    }
    d->steps += 1;
    return 0;
}

int model_known_column(unsigned int vr) {
    return vr == VR_X ? 0 : vr == VR_V ? 1 : vr == VR_F ? 2 : -1;
}

int model_linearize(const ModelData *d, ModelLinearization *lin, char *message, size_t size) {
    (void)message;
    (void)size;
    memset(lin, 0, sizeof(*lin));
    lin->rows[0][0] = 1.0;                        /* x */
    lin->rows[1][1] = 1.0;                        /* v */
    lin->rows[2][1] = 1.0;                        /* der(x) */
    lin->rows[3][0] = -d->k;                      /* der(v) */
    lin->rows[3][1] = -d->c;
    lin->rows[3][2] = 1.0;
    lin->rows[4][0] = d->k * d->x[0];             /* energy */
    lin->rows[4][1] = d->x[1];
    return 0;
}

const double *model_directional_row(const ModelLinearization *lin, unsigned int vr) {
    return vr >= VR_X && vr <= VR_ENERGY ? lin->rows[vr - VR_X] : NULL;
}

int model_output_rates(const ModelData *d, ModelRates *rates, char *message, size_t size) {
    (void)message;
    (void)size;
    rhs(d, d->x, rates->dx);
    return 0;
}

double model_output_derivative(const ModelData *d, const ModelRates *rates, unsigned int vr) {
    if (vr == VR_X) return rates->dx[0];
    if (vr == VR_V) return rates->dx[1];
    if (vr == VR_ENERGY) return d->k * d->x[0] * rates->dx[0] + d->x[1] * rates->dx[1];
    return 0.0;
}

int model_do_step_to_event(ModelData *d, double t_end, int stop, int *stopped, char *event,
                           size_t event_size, char *message, size_t size) {
    (void)stop;
    *stopped = 0;
    return model_do_step(d, t_end, event, event_size, message, size);
}
