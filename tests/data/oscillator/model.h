/* The hooks of the FMI glue for the oscillator (the same declarations as fmu/model.h). */
#ifndef OSCILLATOR_MODEL_H
#define OSCILLATOR_MODEL_H

#include <stddef.h>

#include "config.h"

void model_set_defaults(ModelData *d);
int model_get_real(const ModelData *d, unsigned int vr, double *value, char *message,
                   size_t size);
int model_set_real(ModelData *d, unsigned int vr, double value, char *message, size_t size);
int model_get_integer(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size);
int model_set_integer(ModelData *d, unsigned int vr, int value, char *message, size_t size);
int model_get_boolean(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size);
int model_set_boolean(ModelData *d, unsigned int vr, int value, char *message, size_t size);
int model_check_real(unsigned int vr, double value, char *message, size_t size);
int model_check_data(const ModelData *d, char *message, size_t size);
int model_exit_initialization(ModelData *d, char *message, size_t size);
int model_input_warning(ModelData *d, char *message, size_t size);
void model_restore(ModelData *d, const ModelData *saved);
void model_get_continuous_states(const ModelData *d, double x[NX]);
int model_set_continuous_states(ModelData *d, const double x[NX], char *message, size_t size);
void model_get_nominals(const ModelData *d, double nominals[NX]);
int model_get_derivatives(const ModelData *d, double dx[NX]);
void model_get_event_indicators(const ModelData *d, double z[NZ]);
int model_event_update(ModelData *d, int *states_changed, char *event, size_t event_size,
                       char *message, size_t size);
int model_step_event(const ModelData *d);
int model_do_step(ModelData *d, double t_end, char *event, size_t event_size, char *message,
                  size_t size);
/* FMI 3.0's step with the importer's event handling: the oscillator has no events, so it is
 * model_do_step and never stops early. */
#define MODEL_STOP_BEFORE_EVENT 1
#define MODEL_STOP_AFTER_EVENT 2
int model_do_step_to_event(ModelData *d, double t_end, int stop, int *stopped, char *event,
                           size_t event_size, char *message, size_t size);

/* knowns: x, v, F; unknowns: x, v, der(x), der(v), energy (value references 3..7) */
#define MODEL_KNOWN_COUNT 3
typedef struct {
    double rows[5][MODEL_KNOWN_COUNT];
} ModelLinearization;
int model_known_column(unsigned int vr);
int model_linearize(const ModelData *d, ModelLinearization *lin, char *message, size_t size);
const double *model_directional_row(const ModelLinearization *lin, unsigned int vr);

typedef struct {
    double dx[NX];
} ModelRates;
int model_output_rates(const ModelData *d, ModelRates *rates, char *message, size_t size);
double model_output_derivative(const ModelData *d, const ModelRates *rates, unsigned int vr);

#endif
