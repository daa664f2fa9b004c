/* Timing driver: the cost of one fmi2DoStep in C alone (no importer overhead), compiled with
 * the FMU sources by benchmarks/bench_fmu.py.
 * Usage: timing [repeats] [steps] [step_size]   (defaults 21, 300, 0.01)
 * Each repeat runs `steps` CS steps of `step_size` s from the paper's start pose with a slowly
 * varying torque (the loop a controller would run: set u, doStep, get outputs) and prints the
 * mean time per step of that repeat in ns, one line per repeat; the caller takes the median. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fmi2Functions.h"

#include "config.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    if (status >= fmi2Warning) fprintf(stderr, "%s\n", message);
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    const int repeats = argc > 1 ? atoi(argv[1]) : 21;
    const int steps = argc > 2 ? atoi(argv[2]) : 300;
    const double h = argc > 3 ? atof(argv[3]) : 0.01;
    const fmi2ValueReference u_vr = VR_U;
    const fmi2ValueReference out_vr[8] = {VR_THETA1, VR_THETA2, VR_THETA3, VR_OMEGA1,
                                          VR_OMEGA2, VR_OMEGA3, VR_X_EE,   VR_Y_EE};
    double outputs[8], checksum = 0.0;
    int r, k;
    if (repeats < 1 || steps < 1 || !(h > 0.0)) {
        fprintf(stderr, "usage: timing [repeats >= 1] [steps >= 1] [step_size > 0]\n");
        return 2;
    }
    for (r = 0; r < repeats; r++) {
        double start, elapsed, t = 0.0;
        fmi2Component c = fmi2Instantiate("timing", fmi2CoSimulation, MODEL_GUID, "", &CALLBACKS,
                                          fmi2False, fmi2False);
        if (c == NULL) return 1;
        fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
        fmi2EnterInitializationMode(c);
        fmi2ExitInitializationMode(c);
        start = now_ns();
        for (k = 0; k < steps; k++) {
            const double u = 5.0 * ((k / 50) % 2 ? 1.0 : -1.0);
            fmi2SetReal(c, &u_vr, 1, &u);
            if (fmi2DoStep(c, t, h, fmi2True) != fmi2OK) return 1;
            t = (k + 1) * h;
            fmi2GetReal(c, out_vr, 8, outputs);
        }
        elapsed = now_ns() - start;
        checksum += outputs[0]; /* keeps the work observable */
        fmi2FreeInstance(c);
        printf("%.1f\n", elapsed / steps);
    }
    fprintf(stderr, "checksum %.6f\n", checksum);
    return 0;
}
