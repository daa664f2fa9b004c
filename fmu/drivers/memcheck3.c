/* Memory-check driver of the FMI 3.0 build, compiled with fmi3_glue.c and the shared sources
 * and run under valgrind by tests/test_fmu_valgrind.py:
 *   - CYCLES life cycles: CS with the grasp inside the step, CS in Event Mode (the step stops
 *     at the grasp, fmi3UpdateDiscreteStates applies it), each with FMU states saved,
 *     serialized, restored and freed, and ME cycles (derivatives, event indicators,
 *     directional and adjoint derivatives, an event update);
 *   - a few bad inputs, each of which must return fmi3Error and log one message, and calls
 *     with a NULL instance.
 * Usage: memcheck3 [cycles]   (default 1000). Prints a summary line; exit 0 on success. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#include "config.h"
#include "checks.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message) {
    (void)env;
    (void)category;
    (void)message;
    if (status >= fmi3Error) logged_errors++;
}

static const fmi3ValueReference STATE_VRS[6] = {VR_THETA1, VR_THETA2, VR_THETA3,
                                                VR_OMEGA1, VR_OMEGA2, VR_OMEGA3};

/* Instantiated, the free gripper 5 cm below the line and rising (grasps after ~0.1 s),
 * initialized. */
static fmi3Instance rising(int cs, int event_mode) {
    const double x[6] = {-1.5707963267948966, 0.3, 2.6905658417935308, 0.0, 0.0, 4.0};
    const fmi3ValueReference grip = VR_GRIP;
    const fmi3Boolean on = fmi3True;
    fmi3Instance c =
        cs ? fmi3InstantiateCoSimulation("memcheck3", MODEL_GUID, NULL, fmi3False, fmi3False,
                                         event_mode ? fmi3True : fmi3False,
                                         event_mode ? fmi3True : fmi3False, NULL, 0, NULL,
                                         logger, NULL)
           : fmi3InstantiateModelExchange("memcheck3", MODEL_GUID, NULL, fmi3False, fmi3False,
                                          NULL, logger);
    if (c == NULL) {
        fprintf(stderr, "instantiate failed\n");
        exit(1);
    }
    CHECK_OK(fmi3SetFloat64(c, STATE_VRS, 6, x, 6));
    CHECK_OK(fmi3SetBoolean(c, &grip, 1, &on, 1));
    CHECK_OK(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    CHECK_OK(fmi3ExitInitializationMode(c));
    return c;
}

/* Save, serialize, restore and free FMU states (one left for fmi3FreeInstance). */
static void states(fmi3Instance c) {
    fmi3FMUState state = NULL, copy = NULL, leftover = NULL;
    size_t size = 0;
    fmi3Byte *bytes;
    CHECK_OK(fmi3GetFMUState(c, &state));
    CHECK_OK(fmi3GetFMUState(c, &leftover));
    CHECK_OK(fmi3SerializedFMUStateSize(c, state, &size));
    bytes = (fmi3Byte *)malloc(size);
    CHECK_OK(fmi3SerializeFMUState(c, state, bytes, size));
    CHECK_OK(fmi3DeserializeFMUState(c, bytes, size, &copy));
    bytes[size / 2] ^= 0x01;
    CHECK_ERROR(fmi3DeserializeFMUState(c, bytes, size, &copy)); /* checksum */
    CHECK_ERROR(fmi3DeserializeFMUState(c, bytes, size - 1, &copy));
    free(bytes);
    CHECK_OK(fmi3SetFMUState(c, copy));
    CHECK_OK(fmi3FreeFMUState(c, &copy));
    CHECK_ERROR(fmi3SetFMUState(c, copy)); /* NULL after the free */
    CHECK_OK(fmi3FreeFMUState(c, &state));
    (void)leftover;
}

static void cs_cycle(int event_mode) {
    fmi3Instance c = rising(1, event_mode);
    const fmi3ValueReference count = VR_GRASP_COUNT;
    fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
    fmi3Boolean need, stop, nominals, values, defined;
    fmi3Float64 last = 0.0, next = 0.0, t = 0.0;
    fmi3Int32 grasps = 0;
    int k;
    if (event_mode) CHECK_OK(fmi3EnterStepMode(c));
    for (k = 0; k < 30; k++) {
        const double t_end = 0.01 * (k + 1);
        CHECK_OK(fmi3DoStep(c, t, t_end - t, fmi3False, &event, &terminate, &early, &last));
        t = last;
        if (event) {
            CHECK_OK(fmi3EnterEventMode(c));
            CHECK_OK(fmi3UpdateDiscreteStates(c, &need, &stop, &nominals, &values, &defined,
                                              &next));
            CHECK_OK(fmi3EnterStepMode(c));
            CHECK_OK(fmi3DoStep(c, t, t_end - t, fmi3False, &event, &terminate, &early, &last));
            t = last;
        }
        if (k == 5) states(c);
    }
    CHECK_OK(fmi3GetInt32(c, &count, 1, &grasps, 1));
    if (grasps != 1) {
        fprintf(stderr, "cs_cycle(%d): %d grasps\n", event_mode, (int)grasps);
        failures++;
    }
    CHECK_OK(fmi3Terminate(c));
    fmi3FreeInstance(c);
}

static void me_cycle(void) {
    fmi3Instance c = rising(0, 0);
    const fmi3ValueReference unknowns[3] = {VR_DER_OMEGA1, VR_ENERGY, VR_Y_EE};
    const fmi3ValueReference knowns[2] = {VR_U, VR_THETA1};
    const double seed2[2] = {1.0, 0.5}, seed3[3] = {1.0, -1.0, 2.0};
    double dx[NX], z[NZ], x[NX], sensitivity[3];
    fmi3Boolean need, stop, nominals, values, defined, enter, terminate;
    fmi3Float64 next;
    CHECK_OK(fmi3UpdateDiscreteStates(c, &need, &stop, &nominals, &values, &defined, &next));
    CHECK_OK(fmi3EnterContinuousTimeMode(c));
    CHECK_OK(fmi3SetTime(c, 0.01));
    CHECK_OK(fmi3GetContinuousStates(c, x, NX));
    CHECK_OK(fmi3SetContinuousStates(c, x, NX));
    CHECK_OK(fmi3GetContinuousStateDerivatives(c, dx, NX));
    CHECK_OK(fmi3GetEventIndicators(c, z, NZ));
    CHECK_OK(fmi3GetDirectionalDerivative(c, unknowns, 3, knowns, 2, seed2, 2, sensitivity, 3));
    CHECK_OK(fmi3GetAdjointDerivative(c, unknowns, 3, knowns, 2, seed3, 3, sensitivity, 2));
    CHECK_OK(fmi3CompletedIntegratorStep(c, fmi3True, &enter, &terminate));
    CHECK_OK(fmi3EnterEventMode(c));
    CHECK_OK(fmi3UpdateDiscreteStates(c, &need, &stop, &nominals, &values, &defined, &next));
    states(c);
    CHECK_OK(fmi3Terminate(c));
    CHECK_OK(fmi3Reset(c));
    fmi3FreeInstance(c);
}

static void bad_inputs(void) {
    fmi3Instance c = rising(1, 0);
    const fmi3ValueReference m1 = VR_M1, bad = 999, u = VR_U;
    const double zero = 0.0, nan = strtod("nan", NULL);
    double value = 0.0;
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    fmi3Byte junk[64];
    fmi3FMUState state = NULL;
    memset(junk, 0, sizeof(junk));
    CHECK_ERROR(fmi3SetFloat64(c, &m1, 1, &zero, 1)); /* after initialization */
    CHECK_ERROR(fmi3SetFloat64(c, &u, 1, &nan, 1));
    CHECK_ERROR(fmi3GetFloat64(c, &bad, 1, &value, 1));
    CHECK_ERROR(fmi3GetFloat64(c, &u, 1, &value, 2));
    CHECK_ERROR(fmi3DoStep(c, 0.0, -1.0, fmi3True, &event, &terminate, &early, &last));
    CHECK_ERROR(fmi3DoStep(c, 0.0, 0.01, fmi3True, NULL, &terminate, &early, &last));
    CHECK_ERROR(fmi3SetFMUState(c, (fmi3FMUState)junk));
    CHECK_ERROR(fmi3DeserializeFMUState(c, junk, sizeof(junk), &state));
    CHECK_ERROR(fmi3EnterContinuousTimeMode(c));
    CHECK_ERROR(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    fmi3FreeInstance(c);
    if (fmi3InstantiateModelExchange("memcheck3", "{wrong}", NULL, fmi3False, fmi3False, NULL,
                                     logger) != NULL) {
        fprintf(stderr, "a wrong instantiationToken was accepted\n");
        failures++;
    }
    /* a NULL instance: an error, nothing touched */
    if (fmi3DoStep(NULL, 0.0, 0.01, fmi3True, &event, &terminate, &early, &last) != fmi3Error ||
        fmi3GetFloat64(NULL, &u, 1, &value, 1) != fmi3Error || fmi3Reset(NULL) != fmi3Error) {
        fprintf(stderr, "a NULL instance was accepted\n");
        failures++;
    }
    fmi3FreeInstance(NULL);
}

int main(int argc, char **argv) {
    const int cycles = argc > 1 ? atoi(argv[1]) : 1000;
    int i;
    for (i = 0; i < cycles; i++) {
        cs_cycle(i % 2);
        if (i % 10 == 0) me_cycle();
    }
    bad_inputs();
    printf("memcheck3: %d cycles, %d failures\n", cycles, failures);
    return failures == 0 ? 0 : 1;
}
