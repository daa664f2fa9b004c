/* The checks of the memory-check drivers (memcheck.c for FMI 2.0, memcheck3.c for FMI 3.0):
 * a good call must return OK (0 in both versions), a bad input an error (3 or more) and log
 * exactly one more error. The driver's logger counts logged errors in logged_errors. */
#ifndef MEMCHECK_CHECKS_H
#define MEMCHECK_CHECKS_H

#include <stdio.h>

static int logged_errors = 0;
static int failures = 0;

#define STATUS_OK 0    /* fmi2OK, fmi3OK */
#define STATUS_ERROR 3 /* fmi2Error, fmi3Error */

#define CHECK_OK(call)                                                                    \
    do {                                                                                  \
        if ((call) != STATUS_OK) {                                                        \
            fprintf(stderr, "line %d: %s did not return OK\n", __LINE__, #call);          \
            failures++;                                                                   \
        }                                                                                 \
    } while (0)

/* A bad input: must return an error (or worse) and log exactly one more error. */
#define CHECK_ERROR(call)                                                                 \
    do {                                                                                  \
        const int before = logged_errors;                                                 \
        if ((call) < STATUS_ERROR) {                                                      \
            fprintf(stderr, "line %d: %s was accepted\n", __LINE__, #call);               \
            failures++;                                                                   \
        } else if (logged_errors != before + 1) {                                         \
            fprintf(stderr, "line %d: %s logged %d errors\n", __LINE__, #call,            \
                    logged_errors - before);                                              \
            failures++;                                                                   \
        }                                                                                 \
    } while (0)

#endif
