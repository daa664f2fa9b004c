/* The BrachiationRobot model behind the FMI glue: the hooks fmi2_glue.c calls (variable
 * access, initialization, events, the co-simulation step, partial derivatives), and the
 * robot's equations they are built from: state derivatives, analytic Jacobians, world-frame
 * outputs, the capture events, the grasp impact and the co-simulation integration driver.
 *
 * The equations themselves come from the generated robot_equations.c (the single source is
 * brachiation_cosim/equations.py); this file only adds the 3x3 solve, the chain rule, the
 * world frame and the hybrid (grasp) logic. The variables (value references, names, start
 * values) come from the generated model_variables.h (brachiation_cosim/fmu_variables.py). */
#ifndef BRACHIATION_MODEL_H
#define BRACHIATION_MODEL_H

#include <stddef.h>

#include "config.h"
#include "robot_equations.h"

/* The external names of this file carry the model identifier, so that the sources of several
 * FMUs can be compiled into one binary (a source-code FMU linked statically, with the fmi2
 * functions prefixed by FMI2_FUNCTION_PREFIX) without clashing names. */
#define model_set_defaults             BrachiationRobot_model_set_defaults
#define model_real_name                BrachiationRobot_model_real_name
#define model_get_real                 BrachiationRobot_model_get_real
#define model_set_real                 BrachiationRobot_model_set_real
#define model_get_integer              BrachiationRobot_model_get_integer
#define model_set_integer              BrachiationRobot_model_set_integer
#define model_get_boolean              BrachiationRobot_model_get_boolean
#define model_set_boolean              BrachiationRobot_model_set_boolean
#define model_check_real               BrachiationRobot_model_check_real
#define model_check_parameters         BrachiationRobot_model_check_parameters
#define model_check_data               BrachiationRobot_model_check_data
#define model_exit_initialization      BrachiationRobot_model_exit_initialization
#define model_input_warning            BrachiationRobot_model_input_warning
#define model_restore                  BrachiationRobot_model_restore
#define model_get_continuous_states    BrachiationRobot_model_get_continuous_states
#define model_set_continuous_states    BrachiationRobot_model_set_continuous_states
#define model_get_nominals             BrachiationRobot_model_get_nominals
#define model_get_derivatives          BrachiationRobot_model_get_derivatives
#define model_get_event_indicators     BrachiationRobot_model_get_event_indicators
#define model_event_update             BrachiationRobot_model_event_update
#define model_step_event               BrachiationRobot_model_step_event
#define model_do_step                  BrachiationRobot_model_do_step
#define model_do_step_to_event         BrachiationRobot_model_do_step_to_event
#define model_known_column             BrachiationRobot_model_known_column
#define model_linearize                BrachiationRobot_model_linearize
#define model_directional_row          BrachiationRobot_model_directional_row
#define model_output_rates             BrachiationRobot_model_output_rates
#define model_output_derivative        BrachiationRobot_model_output_derivative
#define model_physical_parameters      BrachiationRobot_model_physical_parameters
#define model_applied_torque           BrachiationRobot_model_applied_torque
#define model_derivatives              BrachiationRobot_model_derivatives
#define model_jacobian                 BrachiationRobot_model_jacobian
#define model_gripper_world            BrachiationRobot_model_gripper_world
#define model_energy_world             BrachiationRobot_model_energy_world
#define model_event_indicators         BrachiationRobot_model_event_indicators
#define model_update_arming            BrachiationRobot_model_update_arming
#define model_grasp                    BrachiationRobot_model_grasp
#define model_advance                  BrachiationRobot_model_advance

/* Tolerance of the ME event conditions, m: at an event located by the importer's solver the
 * indicator is zero only to the solver's root-finding accuracy (~1e-12 m for CVode). */
#define ME_EVENT_EPSILON 1e-9

/* Longest internal integration step, s: keeps any crossing of the capture height between two
 * step ends (where it is checked) even at loose tolerances. */
#define MAX_INTERNAL_STEP 0.01

/* Internal steps a doStep may take beyond the span / MAX_INTERNAL_STEP that a long step needs
 * anyway (a stiff or broken setup fails instead of hanging; a long doStep is no failure). */
#define MAX_INTERNAL_STEPS_PER_DO_STEP 1000000L

/* ==== The hooks of the FMI glue ==========================================================
 * fmi2_glue.c calls only these (and the generated variable table, model_variables.h); it
 * checks a value reference's type, causality and variability in the table before it calls a
 * get/set hook. Functions that can fail return nonzero and write a message (at most size
 * bytes) that the glue logs after the FMI function's name. */

/* The start values (modelDescription.xml's) and the initial discrete state. */
void model_set_defaults(ModelData *d);

/* Name of a Real variable (NULL for an unknown value reference). */
const char *model_real_name(unsigned int vr);

/* Variable access. get: the current value (a calculated output is computed); set: store a
 * value the glue has checked (settable in the table, model_check_real). */
int model_get_real(const ModelData *d, unsigned int vr, double *value, char *message,
                   size_t size);
int model_set_real(ModelData *d, unsigned int vr, double value, char *message, size_t size);
int model_get_integer(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size);
int model_set_integer(ModelData *d, unsigned int vr, int value, char *message, size_t size);
int model_get_boolean(const ModelData *d, unsigned int vr, int *value, char *message,
                      size_t size);
int model_set_boolean(ModelData *d, unsigned int vr, int value, char *message, size_t size);

/* Check one Real value before it is stored. */
int model_check_real(unsigned int vr, double value, char *message, size_t size);

/* Check a whole ModelData (a de-serialized FMU state) value by value: every parameter and
 * state valid on its own, the discrete state consistent. */
int model_check_data(const ModelData *d, char *message, size_t size);

/* fmi2ExitInitializationMode: check the parameters as a whole, prepare the discrete state. */
int model_exit_initialization(ModelData *d, char *message, size_t size);

/* After a set of Reals or the end of initialization: nonzero (and the warning's text) the
 * first time the inputs call for a warning in this instance (torque saturation). */
int model_input_warning(ModelData *d, char *message, size_t size);

/* fmi2SetFMUstate: take the saved data, keeping what belongs to the instance rather than to
 * the state (whether the saturation warning was logged). */
void model_restore(ModelData *d, const ModelData *saved);

/* Model Exchange: the NX continuous states, their nominal values and derivatives, and the NZ
 * event indicators. */
void model_get_continuous_states(const ModelData *d, double x[NX]);
int model_set_continuous_states(ModelData *d, const double x[NX], char *message, size_t size);
void model_get_nominals(const ModelData *d, double nominals[NX]);
int model_get_derivatives(const ModelData *d, double dx[NX]);
void model_get_event_indicators(const ModelData *d, double z[NZ]);

/* fmi2NewDiscreteStates: arm or grasp at an event the importer located. *states_changed is
 * set if the continuous states jumped; event (event_size bytes) receives a line for the
 * logEvents category, or stays empty. */
int model_event_update(ModelData *d, int *states_changed, char *event, size_t event_size,
                       char *message, size_t size);

/* fmi2CompletedIntegratorStep: nonzero if the solver stepped over an event unnoticed. */
int model_step_event(const ModelData *d);

/* fmi2DoStep: integrate d from d->time to t_end with the inputs held (event as above). */
int model_do_step(ModelData *d, double t_end, char *event, size_t event_size, char *message,
                  size_t size);

/* fmi3DoStep when the importer handles events (FMI 3.0 Co-Simulation): as model_do_step,
 * but the step ends at the first grasp inside it. stop = MODEL_STOP_BEFORE_EVENT leaves the
 * state at the located event, the grasp not applied (Event Mode: the importer's
 * fmi3UpdateDiscreteStates applies it through model_event_update); MODEL_STOP_AFTER_EVENT
 * applies it and ends there (early return). *stopped is set if the step ended at an event
 * (d->time is then its time, which may be t_end). */
#define MODEL_STOP_BEFORE_EVENT 1
#define MODEL_STOP_AFTER_EVENT 2
int model_do_step_to_event(ModelData *d, double t_end, int stop, int *stopped, char *event,
                           size_t event_size, char *message, size_t size);

/* Directional derivatives: the knowns with analytic partials (u and the six states) are
 * columns 0 .. MODEL_KNOWN_COUNT-1. The glue takes the parameters' columns (Initialization
 * Mode) by finite differences of model_get_real. */
#define MODEL_KNOWN_COUNT 7
/* Rows of the unknowns theta1 .. impact_loss_J (value-reference order). */
#define MODEL_UNKNOWN_FIRST VR_THETA1
#define MODEL_UNKNOWN_COUNT (VR_IMPACT_LOSS - VR_THETA1 + 1)
typedef struct {
    double rows[MODEL_UNKNOWN_COUNT][MODEL_KNOWN_COUNT];
} ModelLinearization;

/* Column of a known with analytic partials, or -1. */
int model_known_column(unsigned int vr);

/* All rows at the current state. */
int model_linearize(const ModelData *d, ModelLinearization *lin, char *message, size_t size);

/* Row of the unknown vr (a state, derivative or Real output), or NULL. */
const double *model_directional_row(const ModelLinearization *lin, unsigned int vr);

/* Output derivatives (CS, order 1): what the first time derivative of each Real output
 * needs at the current state, computed once per call. */
typedef struct {
    double dx[NX];        /* state derivatives */
    double jacobian[6];   /* free gripper's d/dtheta, row-major 2x3 */
    double gradient[NX];  /* energy's d/dx */
} ModelRates;

int model_output_rates(const ModelData *d, ModelRates *rates, char *message, size_t size);

/* d(output vr)/dt with the input held (vr a Real output). */
double model_output_derivative(const ModelData *d, const ModelRates *rates, unsigned int vr);

/* ==== The robot ========================================================================== */

/* Check the parameters as a whole (at the end of initialization). */
int model_check_parameters(const ModelData *d, char *message, size_t size);

/* The generated functions' parameters in the current labelling (m1, m3 swap by support arm). */
void model_physical_parameters(const ModelData *d, BrachiationParameters *p);

/* u saturated to +-tau_max, N.m. */
double model_applied_torque(const ModelData *d);

/* dx/dt = f(x, u_applied); returns nonzero if undefined (non-finite or singular inertia). */
int model_derivatives(const ModelData *d, const double x[NX], double dx[NX]);

/* Analytic Jacobians f_x (row-major 6x6, 1/s) and f_u (6, with the saturation: 0 when
 * saturated). Returns nonzero if undefined. */
int model_jacobian(const ModelData *d, const double x[NX], double f_x[NX * NX], double f_u[NX]);

/* Free gripper position in the world frame, m, and its Jacobian d/dtheta (row-major 2x3). */
void model_gripper_world(const ModelData *d, const double x[NX], double position[2],
                         double jacobian[6]);

/* Kinetic + potential energy in the world frame (potential zero on y = 0), J, and its
 * gradient with respect to (theta, omega) (NULL if not wanted). */
double model_energy_world(const ModelData *d, const double x[NX], double gradient[NX]);

/* Event indicators: z[0] = y_ee + capture_tolerance (capture height, grasp on an upward
 * crossing when armed and grip), z[1] = y_ee + 2 capture_tolerance (arming). */
void model_event_indicators(const ModelData *d, const double x[NX], double z[NZ]);

/* Arm the capture if the gripper is (within epsilon) 2 capture_tolerance below the line. */
void model_update_arming(ModelData *d, double epsilon);

/* The grasp at the current state: impact, relabelling to the new support frame, new pivot.
 * Returns nonzero if the impact system is singular. *energy_loss receives the loss, J. */
int model_grasp(ModelData *d, double *energy_loss);

/* Co-simulation: integrate from d->time to t_end with the input held, locating and applying
 * grasps inside the step. Returns 0, or nonzero with a message. *grasps counts the grasps.
 * stop: 0 (go on to t_end), or MODEL_STOP_BEFORE_EVENT / MODEL_STOP_AFTER_EVENT (end at the
 * first grasp, *stopped set; see model_do_step_to_event). */
int model_advance(ModelData *d, double t_end, int stop, int *grasps, int *stopped,
                  char *message, size_t size);

#endif
