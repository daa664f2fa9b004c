/* Model data of the BrachiationRobot FMU: identifiers, value references, defaults and the
 * instance's plain-data state.
 *
 * The value references here and the ScalarVariables of modelDescription.xml are one contract
 * (tests/test_fmu_build.py checks that they agree). Every value reference is unique across
 * all types, which some importers assume.
 */
#ifndef BRACHIATION_CONFIG_H
#define BRACHIATION_CONFIG_H

#define MODEL_IDENTIFIER BrachiationRobot
#define MODEL_GUID "{8c4e810f-3df3-4a00-8276-176fa3c9f003}"

/* Number of continuous states (theta1..3, omega1..3) and event indicators (see model.h). */
#define NX 6
#define NZ 2

/* ---- value references: Real ---------------------------------------------------------- */
#define VR_M1 0
#define VR_M2 1
#define VR_M3 2
#define VR_L 3
#define VR_G 4
#define VR_FV1 5
#define VR_FV2 6
#define VR_FV3 7
#define VR_TAU_MAX 8
#define VR_TOLERANCE 9
#define VR_CAPTURE_TOLERANCE 10
#define VR_U 11
#define VR_THETA1 12 /* theta1..3 = 12..14, omega1..3 = 15..17 (the state vector order) */
#define VR_THETA2 13
#define VR_THETA3 14
#define VR_OMEGA1 15
#define VR_OMEGA2 16
#define VR_OMEGA3 17
#define VR_DER_THETA1 18 /* der(theta1..3) = 18..20, der(omega1..3) = 21..23 */
#define VR_DER_THETA2 19
#define VR_DER_THETA3 20
#define VR_DER_OMEGA1 21
#define VR_DER_OMEGA2 22
#define VR_DER_OMEGA3 23
#define VR_X_EE 24
#define VR_Y_EE 25
#define VR_ENERGY 26
#define VR_U_APPLIED 27
#define VR_X_PIVOT 28
#define VR_Y_PIVOT 29
#define VR_IMPACT_LOSS 30
#define VR_REAL_COUNT 31 /* Real value references are 0 .. VR_REAL_COUNT-1 */

/* ---- value references: Integer and Boolean --------------------------------------------- */
#define VR_GRASP_COUNT 40
#define VR_SUPPORT_ARM 41
#define VR_GRIP 50

/* ---- defaults (the table; the paper gives no masses, length or friction) -------- */
#define DEFAULT_M1 1.0
#define DEFAULT_M2 2.0
#define DEFAULT_M3 1.0
#define DEFAULT_L 0.5
#define DEFAULT_G 9.81
#define DEFAULT_FV 0.01
#define DEFAULT_TAU_MAX 30.0
/* Relative and absolute local error tolerance of the internal Dormand-Prince 5(4) integrator
 * (co-simulation). 1e-10 keeps the free swing within ~1e-9 rad of a DOP853 reference at 1 s
 * and the energy drift with friction off far below 1e-8 (m1+m2+m3) g l over 10 s, while a
 * 10 ms communication step costs only ~10 internal steps. */
#define DEFAULT_TOLERANCE 1e-10
/* Capture band of the gripper: it closes when it comes up to y = -capture_tolerance. */
#define DEFAULT_CAPTURE_TOLERANCE 1e-3

/* Accepted ranges of the integrator and capture tolerances (documented in modelDescription). */
#define MIN_TOLERANCE 1e-14
#define MAX_TOLERANCE 1e-2

/* Everything that makes up the model's state (plain data: get/set/serialize FMU state copy it
 * byte for byte, which is what makes a restored state continue bit-identically). */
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
