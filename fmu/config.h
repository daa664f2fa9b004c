/* Model data of the BrachiationRobot FMU: the model's dimensions and the instance's
 * plain-data state.
 *
 * Identifier, GUID, value references (an enum), start values and ranges come from the
 * generated model_variables.h (single source: brachiation_cosim/fmu_variables.py, which also
 * gives modelDescription.xml). Every value reference is unique across all types, which some
 * importers assume.
 */
#ifndef BRACHIATION_CONFIG_H
#define BRACHIATION_CONFIG_H

#include "model_variables.h"

/* Number of continuous states (theta1..3, omega1..3) and event indicators (see model.h). */
#define NX 6
#define NZ 2

/* modelDescription.xml's numberOfEventIndicators is NZ (a compile-time check: the array
 * size is negative otherwise). */
typedef char model_event_indicators_match_the_model_description
    [NZ == MODEL_NUMBER_OF_EVENT_INDICATORS ? 1 : -1];

/* First 8 bytes of a serialized FMU state (format version in the last byte). */
#define MODEL_STATE_MAGIC {'B', 'R', 'A', 'C', 'H', 'S', 'T', '2'}

/* Everything that makes up the model's state (plain data: get/set/serialize FMU state copy it
 * byte for byte, which is what makes a restored state continue bit-identically). The FMI glue
 * reads and writes `time` (the FMU's time, s) and nothing else; all the other members are the
 * model's (model.c). */
typedef struct {
    /* parameters as set by the user, in the physical numbering at t = 0 */
    double m1, m2, m3, l, g, fv1, fv2, fv3, tau_max, tolerance, capture_tolerance;
    /* inputs */
    double u;  /* N.m, as set (saturated when used) */
    int grip;  /* Boolean input */
    /* continuous state in the current support frame and time */
    double time;
    double x[NX];
    /* discrete state */
    double x_pivot, y_pivot; /* world position of the holding gripper, m */
    int grasp_count;
    int support_arm;         /* 1 or 3: physical arm (numbering at t = 0) holding the line */
    double impact_loss;      /* J, cumulative */
    int armed;               /* capture armed: gripper has been 2 capture_tolerance below */
    /* integrator memory: proposed next internal step, s (0: not yet chosen) */
    double h_next;
    /* the saturation warning has been logged */
    int saturation_warned;
} ModelData;

#endif
