/* A second model behind the unchanged FMI glue (tests/test_fmu_glue_second_model.py): a
 * damped oscillator, der(x) = v, der(v) = -k x - c v + F. */
#ifndef OSCILLATOR_CONFIG_H
#define OSCILLATOR_CONFIG_H

#include "model_variables.h"

#define NX 2
#define NZ 1
#define MODEL_STATE_MAGIC {'O', 'S', 'C', 'I', 'L', 'S', 'T', '1'}

typedef struct {
    double k, c, F;
    double time;
    double x[NX];
    int steps;
} ModelData;

#endif
