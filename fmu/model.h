/* The robot's equations for the FMU: state derivatives, analytic Jacobians, outputs, the
 * capture events and the grasp impact, and the co-simulation integration driver.
 *
 * The equations themselves come from the generated robot_equations.c (the single source is
 * brachiation_cosim/equations.py); this file only adds the 3x3 solve, the chain rule, the
 * world frame and the hybrid (grasp) logic. */
#ifndef BRACHIATION_MODEL_H
#define BRACHIATION_MODEL_H

#include <stddef.h>

#include "config.h"
#include "robot_equations.h"

/* The external names of this file carry the model identifier, so that the sources of several
 * FMUs can be compiled into one binary (a source-code FMU linked statically, with the fmi2
 * functions prefixed by FMI2_FUNCTION_PREFIX) without clashing names. */
#define model_set_defaults        BrachiationRobot_model_set_defaults
#define model_real_name           BrachiationRobot_model_real_name
#define model_check_real          BrachiationRobot_model_check_real
#define model_check_parameters    BrachiationRobot_model_check_parameters
#define model_check_data          BrachiationRobot_model_check_data
#define model_physical_parameters BrachiationRobot_model_physical_parameters
#define model_applied_torque      BrachiationRobot_model_applied_torque
#define model_derivatives         BrachiationRobot_model_derivatives
#define model_jacobian            BrachiationRobot_model_jacobian
#define model_gripper_world       BrachiationRobot_model_gripper_world
#define model_energy_world        BrachiationRobot_model_energy_world
#define model_event_indicators    BrachiationRobot_model_event_indicators
#define model_update_arming       BrachiationRobot_model_update_arming
#define model_grasp               BrachiationRobot_model_grasp
#define model_advance             BrachiationRobot_model_advance

/* Tolerance of the ME event conditions, m: at an event located by the importer's solver the
 * indicator is zero only to the solver's root-finding accuracy (~1e-12 m for CVode). */
#define ME_EVENT_EPSILON 1e-9

/* Longest internal integration step, s: keeps any crossing of the capture height between two
 * step ends (where it is checked) even at loose tolerances. */
#define MAX_INTERNAL_STEP 0.01

/* Internal steps a doStep may take beyond the span / MAX_INTERNAL_STEP that a long step needs
 * anyway (a stiff or broken setup fails instead of hanging; a long doStep is no failure). */
#define MAX_INTERNAL_STEPS_PER_DO_STEP 1000000L

void model_set_defaults(ModelData *d);

/* Name of a Real variable (NULL for an unknown value reference). */
const char *model_real_name(unsigned int vr);

/* Check one value before it is stored: writes a message and returns nonzero if bad. */
int model_check_real(unsigned int vr, double value, char *message, size_t size);

/* Check the parameters as a whole (at the end of initialization). */
int model_check_parameters(const ModelData *d, char *message, size_t size);

/* Check a whole ModelData (a de-serialized FMU state) value by value: every parameter and
 * state valid on its own, the discrete state consistent. Writes a message, nonzero if bad. */
int model_check_data(const ModelData *d, char *message, size_t size);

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
 * grasps inside the step. Returns 0, or nonzero with a message. *grasps counts the grasps. */
int model_advance(ModelData *d, double t_end, int *grasps, char *message, size_t size);

#endif
