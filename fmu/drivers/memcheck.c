/* Memory-check driver for the BrachiationRobot FMU, compiled together with the FMU sources
 * and run under valgrind by tests/test_fmu_valgrind.py:
 *   - CYCLES full CS life cycles (instantiate, set up, initialize, step through a grasp,
 *     save/serialize/restore the FMU state, terminate, free) and ME cycles (derivatives,
 *     event indicators, directional derivatives, an event iteration),
 *   - every bad-input case, each of which must return fmi2Error (exit status 1 otherwise).
 * Usage: memcheck [cycles]   (default 1000). Prints a summary line; exit 0 on success. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "config.h"
#include "checks.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    (void)message;
    if (status >= fmi2Error) logged_errors++;
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static fmi2Component instantiate(fmi2Type type) {
    return fmi2Instantiate("memcheck", type, MODEL_GUID, "file:///tmp", &CALLBACKS, fmi2False,
                           fmi2False);
}

static fmi2Component initialized(fmi2Type type) {
    fmi2Component c = instantiate(type);
    if (c == NULL) {
        fprintf(stderr, "instantiate failed\n");
        exit(1);
    }
    CHECK_OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK_OK(fmi2EnterInitializationMode(c));
    CHECK_OK(fmi2ExitInitializationMode(c));
    return c;
}

/* Start pose with the free gripper 5 cm below the line, rising: grasps after ~0.1 s. */
static void set_rising_start(fmi2Component c) {
    const fmi2ValueReference vr[6] = {VR_THETA1, VR_THETA2, VR_THETA3,
                                      VR_OMEGA1, VR_OMEGA2, VR_OMEGA3};
    const double x[6] = {-1.5707963267948966, 0.3, 2.6905658417935308, 0.0, 0.0, 4.0};
    const fmi2ValueReference grip = VR_GRIP;
    const fmi2Boolean on = fmi2True;
    CHECK_OK(fmi2SetReal(c, vr, 6, x));
    CHECK_OK(fmi2SetBoolean(c, &grip, 1, &on));
}

static void cs_cycle(int with_grasp) {
    const fmi2ValueReference outputs[5] = {VR_THETA1, VR_X_EE, VR_ENERGY, VR_U_APPLIED,
                                           VR_X_PIVOT};
    const fmi2ValueReference u = VR_U, count = VR_GRASP_COUNT;
    double values[5], torque = 1.0, t = 0.0;
    fmi2Integer grasps = 0;
    fmi2FMUstate state = NULL, restored = NULL;
    fmi2Byte *buffer;
    size_t size = 0;
    int k;
    fmi2Component c = instantiate(fmi2CoSimulation);
    if (c == NULL) {
        fprintf(stderr, "instantiate failed\n");
        exit(1);
    }
    CHECK_OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK_OK(fmi2EnterInitializationMode(c));
    if (with_grasp) set_rising_start(c);
    CHECK_OK(fmi2ExitInitializationMode(c));
    CHECK_OK(fmi2GetFMUstate(c, &state));
    for (k = 0; k < (with_grasp ? 15 : 3); k++) {
        CHECK_OK(fmi2SetReal(c, &u, 1, &torque));
        CHECK_OK(fmi2DoStep(c, t, 0.01, fmi2True));
        t += 0.01;
        CHECK_OK(fmi2GetReal(c, outputs, 5, values));
    }
    CHECK_OK(fmi2GetInteger(c, &count, 1, &grasps));
    if (with_grasp && grasps != 1) {
        fprintf(stderr, "expected a grasp, got %d\n", (int)grasps);
        failures++;
    }
    CHECK_OK(fmi2SerializedFMUstateSize(c, state, &size));
    buffer = (fmi2Byte *)malloc(size);
    CHECK_OK(fmi2SerializeFMUstate(c, state, buffer, size));
    CHECK_OK(fmi2DeSerializeFMUstate(c, buffer, size, &restored));
    CHECK_OK(fmi2SetFMUstate(c, restored));
    CHECK_OK(fmi2GetFMUstate(c, &state)); /* re-use of an existing state */
    free(buffer);
    CHECK_OK(fmi2FreeFMUstate(c, &state));
    CHECK_OK(fmi2FreeFMUstate(c, &restored));
    CHECK_OK(fmi2Terminate(c));
    fmi2FreeInstance(c);
}

static void me_cycle(void) {
    const fmi2ValueReference unknowns[3] = {VR_DER_OMEGA1, VR_X_EE, VR_ENERGY};
    const fmi2ValueReference knowns[2] = {VR_THETA1, VR_U};
    const double seed[2] = {1.0, 0.5};
    double x[NX] = {-1.3, 0.4, 2.5, 0.7, -1.2, 2.5}, dx[NX], z[NZ], nominal[NX], dd[3];
    fmi2Boolean enter_event = fmi2False, terminate = fmi2False;
    fmi2EventInfo info;
    fmi2Component c = initialized(fmi2ModelExchange);
    CHECK_OK(fmi2NewDiscreteStates(c, &info));
    CHECK_OK(fmi2EnterContinuousTimeMode(c));
    CHECK_OK(fmi2SetTime(c, 0.1));
    CHECK_OK(fmi2SetContinuousStates(c, x, NX));
    CHECK_OK(fmi2GetDerivatives(c, dx, NX));
    CHECK_OK(fmi2GetEventIndicators(c, z, NZ));
    CHECK_OK(fmi2GetNominalsOfContinuousStates(c, nominal, NX));
    CHECK_OK(fmi2GetDirectionalDerivative(c, unknowns, 3, knowns, 2, seed, dd));
    CHECK_OK(fmi2CompletedIntegratorStep(c, fmi2True, &enter_event, &terminate));
    CHECK_OK(fmi2EnterEventMode(c));
    CHECK_OK(fmi2NewDiscreteStates(c, &info));
    CHECK_OK(fmi2GetContinuousStates(c, x, NX));
    CHECK_OK(fmi2Terminate(c));
    fmi2FreeInstance(c);
}

/* Every function with a NULL instance: fmi2Error (there is nobody to log to), never a crash. */
static void null_component_calls(void) {
    const fmi2ValueReference vr = VR_M1;
    double value = 0.0, x[NX] = {0};
    fmi2Integer integer = 0;
    fmi2Boolean boolean = 0, b2 = 0;
    fmi2String string = NULL;
    fmi2Status status;
    fmi2FMUstate state = NULL;
    fmi2EventInfo info;
    fmi2Byte byte = 0;
    size_t size = 0;
    const fmi2Status results[] = {
        fmi2SetDebugLogging(NULL, fmi2True, 0, NULL),
        fmi2SetupExperiment(NULL, fmi2False, 0.0, 0.0, fmi2False, 0.0),
        fmi2EnterInitializationMode(NULL), fmi2ExitInitializationMode(NULL),
        fmi2Terminate(NULL), fmi2Reset(NULL),
        fmi2GetReal(NULL, &vr, 1, &value), fmi2GetInteger(NULL, &vr, 1, &integer),
        fmi2GetBoolean(NULL, &vr, 1, &boolean), fmi2GetString(NULL, &vr, 1, &string),
        fmi2SetReal(NULL, &vr, 1, &value), fmi2SetInteger(NULL, &vr, 1, &integer),
        fmi2SetBoolean(NULL, &vr, 1, &boolean), fmi2SetString(NULL, &vr, 1, &string),
        fmi2GetFMUstate(NULL, &state), fmi2SetFMUstate(NULL, state),
        fmi2FreeFMUstate(NULL, &state), fmi2SerializedFMUstateSize(NULL, state, &size),
        fmi2SerializeFMUstate(NULL, state, &byte, 1),
        fmi2DeSerializeFMUstate(NULL, &byte, 1, &state),
        fmi2GetDirectionalDerivative(NULL, &vr, 1, &vr, 1, &value, &value),
        fmi2EnterEventMode(NULL), fmi2NewDiscreteStates(NULL, &info),
        fmi2EnterContinuousTimeMode(NULL),
        fmi2CompletedIntegratorStep(NULL, fmi2True, &boolean, &b2), fmi2SetTime(NULL, 0.0),
        fmi2SetContinuousStates(NULL, x, NX), fmi2GetDerivatives(NULL, x, NX),
        fmi2GetEventIndicators(NULL, x, NZ), fmi2GetContinuousStates(NULL, x, NX),
        fmi2GetNominalsOfContinuousStates(NULL, x, NX),
        fmi2SetRealInputDerivatives(NULL, &vr, 1, &integer, &value),
        fmi2GetRealOutputDerivatives(NULL, &vr, 1, &integer, &value),
        fmi2DoStep(NULL, 0.0, 0.01, fmi2True), fmi2CancelStep(NULL),
        fmi2GetStatus(NULL, fmi2DoStepStatus, &status),
        fmi2GetRealStatus(NULL, fmi2LastSuccessfulTime, &value),
        fmi2GetIntegerStatus(NULL, fmi2DoStepStatus, &integer),
        fmi2GetBooleanStatus(NULL, fmi2Terminated, &boolean),
        fmi2GetStringStatus(NULL, fmi2PendingStatus, &string)};
    size_t i;
    for (i = 0; i < sizeof(results) / sizeof(results[0]); i++) {
        if (results[i] != fmi2Error) {
            fprintf(stderr, "NULL instance call %lu returned %d\n", (unsigned long)i,
                    (int)results[i]);
            failures++;
        }
    }
    fmi2FreeInstance(NULL);
}

/* Serialized states that are corrupted, truncated or from elsewhere; pointers that are not
 * FMU states; a defined stop time; parameters as knowns. */
static void bad_states(void) {
    const fmi2ValueReference unknown = VR_DER_OMEGA1, m1 = VR_M1, u = VR_U;
    const double seed = 1.0;
    double value = 0.0;
    fmi2FMUstate state = NULL, restored = NULL;
    fmi2Byte *buffer, *longer;
    size_t size = 0, i;
    struct { unsigned int tag; double junk[40]; } not_a_state;
    fmi2Status status;
    fmi2Component c = instantiate(fmi2CoSimulation);
    memset(&not_a_state, 0, sizeof(not_a_state));
    CHECK_OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2True, 0.02));
    CHECK_OK(fmi2EnterInitializationMode(c));
    CHECK_OK(fmi2GetDirectionalDerivative(c, &unknown, 1, &m1, 1, &seed, &value));
    CHECK_OK(fmi2ExitInitializationMode(c));
    CHECK_ERROR(fmi2GetDirectionalDerivative(c, &unknown, 1, &m1, 1, &seed, &value));
    CHECK_OK(fmi2GetDirectionalDerivative(c, &unknown, 1, &u, 1, &seed, &value));
    CHECK_OK(fmi2DoStep(c, 0.0, 0.02, fmi2True));
    {
        const fmi2ValueReference outputs[3] = {VR_THETA1, VR_X_EE, VR_ENERGY};
        const fmi2Integer first[3] = {1, 1, 1}, second[3] = {1, 2, 1};
        double derivatives[3];
        CHECK_OK(fmi2GetRealOutputDerivatives(c, outputs, 3, first, derivatives));
        CHECK_ERROR(fmi2GetRealOutputDerivatives(c, outputs, 3, second, derivatives));
        CHECK_ERROR(fmi2GetRealOutputDerivatives(c, &m1, 1, first, derivatives));
        CHECK_ERROR(fmi2GetRealOutputDerivatives(c, outputs, 3, NULL, derivatives));
    }
    CHECK_ERROR(fmi2DoStep(c, 0.02, 0.01, fmi2True)); /* past stopTime */
    CHECK_OK(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &value));
    CHECK_ERROR(fmi2GetRealStatus(c, fmi2LastSuccessfulTime, NULL));
    CHECK_ERROR(fmi2CancelStep(c));
    status = fmi2GetStatus(c, fmi2DoStepStatus, &status);
    if (status != fmi2Discard) {
        fprintf(stderr, "fmi2GetStatus returned %d\n", (int)status);
        failures++;
    }
    CHECK_OK(fmi2GetFMUstate(c, &state));
    CHECK_OK(fmi2SerializedFMUstateSize(c, state, &size));
    buffer = (fmi2Byte *)malloc(size);
    longer = (fmi2Byte *)calloc(size + 8, 1);
    CHECK_OK(fmi2SerializeFMUstate(c, state, buffer, size));
    CHECK_ERROR(fmi2SerializeFMUstate(c, state, buffer, size - 1));
    for (i = 0; i < size; i += 7) { /* one flipped bit anywhere is refused */
        buffer[i] ^= 0x10;
        CHECK_ERROR(fmi2DeSerializeFMUstate(c, buffer, size, &restored));
        buffer[i] ^= 0x10;
    }
    for (i = 0; i < size; i += 13) CHECK_ERROR(fmi2DeSerializeFMUstate(c, buffer, i, &restored));
    memcpy(longer, buffer, size);
    CHECK_ERROR(fmi2DeSerializeFMUstate(c, longer, size + 8, &restored));
    CHECK_OK(fmi2DeSerializeFMUstate(c, buffer, size, &restored));
    CHECK_OK(fmi2SetFMUstate(c, restored));
    CHECK_ERROR(fmi2SetFMUstate(c, (fmi2FMUstate)&not_a_state));
    CHECK_ERROR(fmi2SerializedFMUstateSize(c, (fmi2FMUstate)&not_a_state, &size));
    CHECK_ERROR(fmi2SerializeFMUstate(c, (fmi2FMUstate)&not_a_state, buffer, size));
    CHECK_OK(fmi2FreeFMUstate(c, &restored));
    CHECK_OK(fmi2FreeFMUstate(c, &restored)); /* NULL now: nothing to do */
    CHECK_OK(fmi2FreeFMUstate(c, &state));
    free(buffer);
    free(longer);
    fmi2FreeInstance(c);
}

static void bad_inputs(void) {
    const fmi2ValueReference m1 = VR_M1, l = VR_L, fv2 = VR_FV2, tau = VR_TAU_MAX, g = VR_G;
    const fmi2ValueReference theta1 = VR_THETA1, tol = VR_TOLERANCE, u = VR_U, x_ee = VR_X_EE;
    const fmi2ValueReference unknown = 999, grip = VR_GRIP, count = VR_GRASP_COUNT;
    const double zero = 0.0, negative = -1.0, nan_value = NAN, inf_value = INFINITY;
    const fmi2Boolean yes = fmi2True;
    double value, x[NX] = {0}, dx[NX];
    fmi2Integer integer = 0;
    fmi2EventInfo info;
    fmi2FMUstate state = NULL;
    fmi2Byte garbage[16] = {0};
    fmi2Component c, me;

    /* instantiation: wrong GUID, wrong type, missing callbacks, no resource location (fine) */
    {
        const fmi2CallbackFunctions no_memory = {logger, NULL, free, NULL, NULL};
        fmi2Component ok;
        if (fmi2Instantiate("bad", fmi2CoSimulation, "{wrong}", "", &CALLBACKS, 0, 0) != NULL ||
            fmi2Instantiate("bad", (fmi2Type)7, MODEL_GUID, "", &CALLBACKS, 0, 0) != NULL ||
            fmi2Instantiate(NULL, fmi2CoSimulation, MODEL_GUID, "", &CALLBACKS, 0, 0) != NULL ||
            fmi2Instantiate("bad", fmi2CoSimulation, MODEL_GUID, "", NULL, 0, 0) != NULL ||
            fmi2Instantiate("bad", fmi2CoSimulation, MODEL_GUID, "", &no_memory, 0, 0) !=
                NULL) {
            fprintf(stderr, "bad instantiation accepted\n");
            failures++;
        }
        ok = fmi2Instantiate("no_resources", fmi2ModelExchange, MODEL_GUID, NULL, &CALLBACKS,
                             0, 0);
        if (ok == NULL) {
            fprintf(stderr, "instantiation without resource location refused\n");
            failures++;
        }
        fmi2FreeInstance(ok);
    }
    null_component_calls();

    c = instantiate(fmi2CoSimulation);
    /* bad values */
    CHECK_ERROR(fmi2SetReal(c, &m1, 1, &zero));
    CHECK_ERROR(fmi2SetReal(c, &l, 1, &negative));
    CHECK_ERROR(fmi2SetReal(c, &fv2, 1, &negative));
    CHECK_ERROR(fmi2SetReal(c, &tau, 1, &negative));
    CHECK_ERROR(fmi2SetReal(c, &g, 1, &nan_value));
    CHECK_ERROR(fmi2SetReal(c, &theta1, 1, &inf_value));
    CHECK_ERROR(fmi2SetReal(c, &tol, 1, &zero));
    CHECK_ERROR(fmi2SetReal(c, &u, 1, &nan_value));
    CHECK_ERROR(fmi2SetReal(c, &unknown, 1, &zero));
    CHECK_ERROR(fmi2SetReal(c, &x_ee, 1, &zero));
    CHECK_ERROR(fmi2SetReal(c, NULL, 1, &zero));
    /* wrong state */
    CHECK_ERROR(fmi2DoStep(c, 0.0, 0.01, fmi2True));
    CHECK_ERROR(fmi2GetReal(c, &theta1, 1, &value));
    CHECK_ERROR(fmi2ExitInitializationMode(c));
    CHECK_ERROR(fmi2Terminate(c));
    CHECK_OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK_OK(fmi2EnterInitializationMode(c));
    CHECK_ERROR(fmi2EnterInitializationMode(c));
    CHECK_OK(fmi2ExitInitializationMode(c));
    CHECK_ERROR(fmi2SetReal(c, &m1, 1, &negative));
    {
        const double two = 2.0;
        CHECK_ERROR(fmi2SetReal(c, &m1, 1, &two)); /* fixed parameter after init */
    }
    /* bad step sizes and communication points */
    CHECK_ERROR(fmi2DoStep(c, 0.0, 0.0, fmi2True));
    CHECK_ERROR(fmi2DoStep(c, 0.0, -0.01, fmi2True));
    CHECK_ERROR(fmi2DoStep(c, 0.0, NAN, fmi2True));
    CHECK_ERROR(fmi2DoStep(c, 1.0, 0.01, fmi2True));
    /* bad value references and types */
    CHECK_ERROR(fmi2GetReal(c, &unknown, 1, &value));
    CHECK_ERROR(fmi2GetInteger(c, &unknown, 1, &integer));
    CHECK_ERROR(fmi2SetInteger(c, &count, 1, &integer));
    CHECK_ERROR(fmi2GetBoolean(c, &unknown, 1, &integer));
    CHECK_ERROR(fmi2SetBoolean(c, &unknown, 1, &yes));
    CHECK_ERROR(fmi2GetDirectionalDerivative(c, &x_ee, 1, &m1, 1, &zero, &value));
    CHECK_ERROR(fmi2GetDirectionalDerivative(c, &m1, 1, &u, 1, &zero, &value));
    /* ME functions on a CS instance */
    CHECK_ERROR(fmi2GetDerivatives(c, dx, NX));
    CHECK_ERROR(fmi2SetContinuousStates(c, x, NX));
    CHECK_ERROR(fmi2NewDiscreteStates(c, &info));
    /* FMU state */
    CHECK_ERROR(fmi2DeSerializeFMUstate(c, garbage, sizeof(garbage), &state));
    CHECK_ERROR(fmi2SetFMUstate(c, NULL));
    CHECK_ERROR(fmi2SetRealInputDerivatives(c, &u, 1, &integer, &zero));
    CHECK_OK(fmi2SetBoolean(c, &grip, 1, &yes));
    CHECK_OK(fmi2DoStep(c, 0.0, 0.01, fmi2True)); /* still usable */
    CHECK_OK(fmi2Terminate(c));
    CHECK_ERROR(fmi2DoStep(c, 0.01, 0.01, fmi2True));
    fmi2FreeInstance(c);

    me = initialized(fmi2ModelExchange);
    CHECK_ERROR(fmi2DoStep(me, 0.0, 0.01, fmi2True));
    CHECK_ERROR(fmi2SetContinuousStates(me, x, NX)); /* event mode */
    CHECK_OK(fmi2EnterContinuousTimeMode(me));
    x[2] = NAN;
    CHECK_ERROR(fmi2SetContinuousStates(me, x, NX));
    CHECK_ERROR(fmi2SetContinuousStates(me, x, NX - 1));
    CHECK_ERROR(fmi2SetTime(me, NAN));
    CHECK_ERROR(fmi2GetEventIndicators(me, x, NZ + 1));
    CHECK_ERROR(fmi2NewDiscreteStates(me, &info)); /* continuous-time mode */
    fmi2FreeInstance(me);
}

int main(int argc, char **argv) {
    const int cycles = argc > 1 ? atoi(argv[1]) : 1000;
    int i;
    for (i = 0; i < cycles; i++) {
        cs_cycle(i % 10 == 0); /* every tenth cycle swings up to a grasp */
        if (i % 5 == 0) me_cycle();
    }
    bad_inputs();
    bad_states();
    printf("memcheck: %d cycles, %d errors logged, %d failures\n", cycles, logged_errors,
           failures);
    return failures == 0 ? 0 : 1;
}
