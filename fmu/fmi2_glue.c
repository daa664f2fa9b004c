/* FMI 2.0 glue of the BrachiationRobot FMU: instances, the state machine, get/set, Model
 * Exchange and Co-Simulation entry points, FMU state get/set/serialize and logging.
 *
 * Written in the spirit of the Modelica Association's Reference FMUs: the model's equations
 * live in model.c, this file knows nothing about the robot beyond the value references.
 * There is no global mutable state: everything an instance needs is in its Instance struct.
 *
 * Errors: every rejected call returns fmi2Error and logs one message (category
 * logStatusError) naming the function and the culprit. Argument errors (a bad value, a bad
 * value reference, a call in the wrong state) leave the instance as it was, so the importer
 * may go on; an integration failure in fmi2DoStep puts the instance into the error state.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "config.h"
#include "model.h"

/* States of the FMI 2.0 state machine, as bit masks for the "allowed in" checks. */
enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INITIALIZATION = 1 << 1,
    ST_EVENT = 1 << 2,          /* ME */
    ST_CONTINUOUS_TIME = 1 << 3, /* ME */
    ST_STEP_COMPLETE = 1 << 4,  /* CS */
    ST_STEP_FAILED = 1 << 5,    /* CS */
    ST_TERMINATED = 1 << 6,
    ST_ERROR = 1 << 7
};
#define ST_ANY 0xFF
#define ST_INITIALIZED (ST_EVENT | ST_CONTINUOUS_TIME | ST_STEP_COMPLETE | ST_STEP_FAILED)
#define ST_READABLE (ST_INITIALIZATION | ST_INITIALIZED | ST_TERMINATED | ST_ERROR)

#define MESSAGE_SIZE 512

typedef struct SavedState SavedState;

typedef struct {
    ModelData data;
    fmi2Type type;
    int state;
    char *instance_name;
    fmi2CallbackFunctions functions;
    int log_events;   /* category logEvents enabled */
    int log_warnings; /* category logStatusWarning enabled */
    /* fmi2SetupExperiment's stop time: fmi2DoStep must not compute past it */
    int stop_time_defined;
    double stop_time;
    /* the FMU states this instance handed out and has not freed yet (see SavedState) */
    SavedState *states;
} Instance;

/* An FMU state handed to the importer: the model data, linked into the list of the instance's
 * live states. A pointer is only ever used after it was found in that list, so a pointer
 * that is not one of the instance's states (another instance's, one already freed, stack or
 * heap memory of the importer) is refused without being dereferenced: a stale pointer is no
 * use after free. */
struct SavedState {
    SavedState *next;
    ModelData data;
};

/* Serialized FMU state: a magic tag (format version in its last byte), the payload size and an
 * FNV-1a checksum of the payload (both uint32, native byte order), then the ModelData bytes.
 * The payload is this build's memory layout: a state moves between instances and processes of
 * the same binary, not between platforms. */
static const char SERIAL_MAGIC[8] = {'B', 'R', 'A', 'C', 'H', 'S', 'T', '2'};
#define SERIAL_HEADER_SIZE (sizeof(SERIAL_MAGIC) + 2 * sizeof(uint32_t))
#define SERIAL_SIZE (SERIAL_HEADER_SIZE + sizeof(ModelData))

/* A communication point or stop time within this of the FMU's time counts as equal: importers
 * accumulate time their own way (fmpy: a float sum compared with math.isclose's relative 1e-9;
 * libcosim: integer nanoseconds). */
static double time_slack(double t) { return 1e-9 * fmax(1.0, fabs(t)); }

/* ---- logging ----------------------------------------------------------------------------- */

static void log_message(const Instance *c, fmi2Status status, const char *category,
                        const char *format, ...) {
    char raw[MESSAGE_SIZE], escaped[2 * MESSAGE_SIZE];
    va_list args;
    size_t i, j = 0;
    if (c == NULL || c->functions.logger == NULL) return;
    va_start(args, format);
    vsnprintf(raw, sizeof(raw), format, args);
    va_end(args);
    /* the logger takes a printf format: escape '%' so the text arrives as written */
    for (i = 0; raw[i] != '\0' && j + 2 < sizeof(escaped); i++) {
        if (raw[i] == '%') escaped[j++] = '%';
        escaped[j++] = raw[i];
    }
    escaped[j] = '\0';
    c->functions.logger(c->functions.componentEnvironment, c->instance_name, status, category,
                        escaped);
}

/* Errors are always logged: the message is the only explanation an importer gets of an
 * fmi2Error. Warnings and events follow fmi2Instantiate's loggingOn / fmi2SetDebugLogging. */
#define LOG_ERROR(c, ...) log_message((c), fmi2Error, "logStatusError", __VA_ARGS__)
#define LOG_WARNING(c, ...)                                                                   \
    do {                                                                                      \
        if ((c)->log_warnings) log_message((c), fmi2Warning, "logStatusWarning", __VA_ARGS__); \
    } while (0)

static const char *state_name(int state) {
    switch (state) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INITIALIZATION: return "initialization mode";
    case ST_EVENT: return "event mode";
    case ST_CONTINUOUS_TIME: return "continuous-time mode";
    case ST_STEP_COMPLETE: return "step complete";
    case ST_STEP_FAILED: return "step failed";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "unknown";
    }
}

/* Common entry check: a valid instance in an allowed state (and of the required type). */
static int not_allowed(Instance *c, const char *function, int allowed_states) {
    if (c == NULL) return 1; /* nothing to log to */
    if (!(c->state & allowed_states)) {
        LOG_ERROR(c, "%s: not allowed in state '%s'", function, state_name(c->state));
        return 1;
    }
    return 0;
}

static int wrong_type(Instance *c, const char *function, fmi2Type type) {
    if (c == NULL) return 1;
    if (c->type != type) {
        LOG_ERROR(c, "%s: only for %s instances", function,
                  type == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation");
        return 1;
    }
    return 0;
}

static int null_arrays(Instance *c, const char *function, size_t n, const void *vr,
                       const void *value) {
    if (n > 0 && (vr == NULL || value == NULL)) {
        LOG_ERROR(c, "%s: NULL value reference or value array", function);
        return 1;
    }
    return 0;
}

/* No output is a silent NaN or inf: a finite state can still overflow the model (e.g. the
 * kinetic energy of |omega| ~ 1e154 rad/s), and such a value is refused with a message
 * naming it, as an undefined derivative is. */
static int non_finite_output(Instance *c, const char *function, const char *name,
                             double value) {
    if (isfinite(value)) return 0;
    LOG_ERROR(c, "%s: %s is not finite (%g) at t = %g s: the state or parameters overflow "
              "the model", function, name ? name : "output", value, c->data.time);
    return 1;
}

/* Log the saturation warning once per instance. */
static void check_saturation(Instance *c) {
    if (!c->data.saturation_warned && fabs(c->data.u) > c->data.tau_max) {
        LOG_WARNING(c, "u = %g N.m exceeds tau_max = %g N.m and is saturated (u_applied); "
                    "logged once per instance", c->data.u, c->data.tau_max);
        c->data.saturation_warned = 1;
    }
}

/* ---- common functions -------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

/* FMI 2.0: "If loggingOn = fmi2True, debug logging is enabled for the log categories specified
 * in categories, otherwise it is disabled"; with nCategories = 0 the switch applies to all
 * categories. Enabling a list enables exactly those (only messages of the listed categories
 * are output); disabling a list disables those and leaves the others as they were.
 * logStatusError is accepted but errors are always logged (see LOG_ERROR). */
fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[]) {
    Instance *c = (Instance *)component;
    const int on = loggingOn ? 1 : 0;
    int events = 0, warnings = 0;
    size_t i;
    if (not_allowed(c, "fmi2SetDebugLogging", ST_ANY)) return fmi2Error;
    if (nCategories > 0 && categories == NULL) {
        LOG_ERROR(c, "fmi2SetDebugLogging: NULL categories");
        return fmi2Error;
    }
    for (i = 0; i < nCategories; i++) {
        if (categories[i] == NULL ||
            (strcmp(categories[i], "logEvents") != 0 &&
             strcmp(categories[i], "logStatusWarning") != 0 &&
             strcmp(categories[i], "logStatusError") != 0)) {
            LOG_ERROR(c, "fmi2SetDebugLogging: unknown log category '%s' (known: logEvents, "
                      "logStatusWarning, logStatusError)",
                      categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
        if (strcmp(categories[i], "logEvents") == 0) events = 1;
        if (strcmp(categories[i], "logStatusWarning") == 0) warnings = 1;
    }
    if (nCategories == 0) {
        c->log_events = on;
        c->log_warnings = on;
    } else if (on) {
        c->log_events = events;
        c->log_warnings = warnings;
    } else {
        if (events) c->log_events = 0;
        if (warnings) c->log_warnings = 0;
    }
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Instance *c;
    Instance probe; /* lets us log through the importer's logger before allocating */
    (void)fmuResourceLocation; /* the model needs no resources */
    (void)visible;
    if (functions == NULL) return NULL; /* no logger to say why */
    memset(&probe, 0, sizeof(probe));
    probe.functions = *functions;
    probe.instance_name = (char *)(instanceName ? instanceName : "?");
    if (functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        LOG_ERROR(&probe, "fmi2Instantiate: allocateMemory and freeMemory callbacks are required "
                  "(canNotUseMemoryManagementFunctions=false)");
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        LOG_ERROR(&probe, "fmi2Instantiate: missing instance name");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        LOG_ERROR(&probe, "fmi2Instantiate: GUID '%s' does not match %s",
                  fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        LOG_ERROR(&probe, "fmi2Instantiate: unknown fmuType %d", (int)fmuType);
        return NULL;
    }
    c = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (c == NULL) {
        LOG_ERROR(&probe, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(c, 0, sizeof(*c));
    c->instance_name = (char *)functions->allocateMemory(strlen(instanceName) + 1, 1);
    if (c->instance_name == NULL) {
        functions->freeMemory(c);
        LOG_ERROR(&probe, "fmi2Instantiate: out of memory");
        return NULL;
    }
    strcpy(c->instance_name, instanceName);
    c->functions = *functions;
    c->type = fmuType;
    c->log_events = loggingOn ? 1 : 0;
    c->log_warnings = 1; /* saturation is worth a word even without debug logging */
    c->state = ST_INSTANTIATED;
    model_set_defaults(&c->data);
    return (fmi2Component)c;
}

void fmi2FreeInstance(fmi2Component component) {
    Instance *c = (Instance *)component;
    fmi2CallbackFreeMemory free_memory;
    if (c == NULL) return;
    free_memory = c->functions.freeMemory;
    /* "frees all the allocated memory": FMU states the importer did not free go too */
    while (c->states != NULL) {
        SavedState *next = c->states->next;
        free_memory(c->states);
        c->states = next;
    }
    free_memory(c->instance_name);
    free_memory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = (Instance *)component;
    /* The internal integrator's accuracy is the parameter `tolerance` alone, so that results
     * do not depend on what an importer passes here (fmpy passes its own default). */
    (void)toleranceDefined;
    (void)tolerance;
    if (not_allowed(c, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    if (!isfinite(startTime)) {
        LOG_ERROR(c, "fmi2SetupExperiment: startTime must be finite, got %g", startTime);
        return fmi2Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        LOG_ERROR(c, "fmi2SetupExperiment: stopTime (%g) must be finite and not before "
                  "startTime (%g)", stopTime, startTime);
        return fmi2Error;
    }
    c->data.time = startTime;
    c->stop_time_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    c->state = ST_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (not_allowed(c, "fmi2ExitInitializationMode", ST_INITIALIZATION)) return fmi2Error;
    if (model_check_parameters(&c->data, message, sizeof(message))) {
        LOG_ERROR(c, "fmi2ExitInitializationMode: %s", message);
        return fmi2Error;
    }
    /* a gripper that starts below the capture band is armed at once */
    model_update_arming(&c->data, 0.0);
    c->data.h_next = 0.0;
    check_saturation(c);
    c->state = c->type == fmi2ModelExchange ? ST_EVENT : ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2Terminate", ST_INITIALIZED)) return fmi2Error;
    c->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2Reset", ST_ANY)) return fmi2Error;
    model_set_defaults(&c->data);
    c->stop_time_defined = 0;
    c->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ---- get/set ----------------------------------------------------------------------------- */

/* Value of a Real variable; nonzero (and a message) if it cannot be computed. */
static int get_real(const ModelData *d, fmi2ValueReference vr, fmi2Real *value, char *message,
                    size_t size) {
    double dx[NX], position[2];
    switch (vr) {
    case VR_M1: *value = d->m1; return 0;
    case VR_M2: *value = d->m2; return 0;
    case VR_M3: *value = d->m3; return 0;
    case VR_L: *value = d->l; return 0;
    case VR_G: *value = d->g; return 0;
    case VR_FV1: *value = d->fv1; return 0;
    case VR_FV2: *value = d->fv2; return 0;
    case VR_FV3: *value = d->fv3; return 0;
    case VR_TAU_MAX: *value = d->tau_max; return 0;
    case VR_TOLERANCE: *value = d->tolerance; return 0;
    case VR_CAPTURE_TOLERANCE: *value = d->capture_tolerance; return 0;
    case VR_U: *value = d->u; return 0;
    case VR_THETA1: case VR_THETA2: case VR_THETA3:
    case VR_OMEGA1: case VR_OMEGA2: case VR_OMEGA3:
        *value = d->x[vr - VR_THETA1];
        return 0;
    case VR_DER_THETA1: case VR_DER_THETA2: case VR_DER_THETA3:
    case VR_DER_OMEGA1: case VR_DER_OMEGA2: case VR_DER_OMEGA3:
        if (model_derivatives(d, d->x, dx)) {
            snprintf(message, size, "%s undefined: non-finite state or invalid parameters",
                     model_real_name(vr));
            return 1;
        }
        *value = dx[vr - VR_DER_THETA1];
        return 0;
    case VR_X_EE: case VR_Y_EE:
        model_gripper_world(d, d->x, position, NULL);
        *value = position[vr - VR_X_EE];
        return 0;
    case VR_ENERGY: *value = model_energy_world(d, d->x, NULL); return 0;
    case VR_U_APPLIED: *value = model_applied_torque(d); return 0;
    case VR_X_PIVOT: *value = d->x_pivot; return 0;
    case VR_Y_PIVOT: *value = d->y_pivot; return 0;
    case VR_IMPACT_LOSS: *value = d->impact_loss; return 0;
    default:
        snprintf(message, size, "unknown Real value reference %u", (unsigned int)vr);
        return 1;
    }
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (not_allowed(c, "fmi2GetReal", ST_READABLE)) return fmi2Error;
    if (null_arrays(c, "fmi2GetReal", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (get_real(&c->data, vr[i], &value[i], message, sizeof(message))) {
            LOG_ERROR(c, "fmi2GetReal: %s", message);
            return fmi2Error;
        }
        if (non_finite_output(c, "fmi2GetReal", model_real_name(vr[i]), value[i]))
            return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    Instance *c = (Instance *)component;
    size_t i;
    if (not_allowed(c, "fmi2GetInteger", ST_READABLE)) return fmi2Error;
    if (null_arrays(c, "fmi2GetInteger", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_GRASP_COUNT) {
            value[i] = c->data.grasp_count;
        } else if (vr[i] == VR_SUPPORT_ARM) {
            value[i] = c->data.support_arm;
        } else {
            LOG_ERROR(c, "fmi2GetInteger: unknown Integer value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    Instance *c = (Instance *)component;
    size_t i;
    if (not_allowed(c, "fmi2GetBoolean", ST_READABLE)) return fmi2Error;
    if (null_arrays(c, "fmi2GetBoolean", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_GRIP) {
            LOG_ERROR(c, "fmi2GetBoolean: unknown Boolean value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
        value[i] = c->data.grip ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2GetString", ST_READABLE)) return fmi2Error;
    if (null_arrays(c, "fmi2GetString", nvr, vr, value)) return fmi2Error;
    if (nvr > 0) {
        LOG_ERROR(c, "fmi2GetString: the model has no String variables (value reference %u)",
                  (unsigned int)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

static double *real_slot(ModelData *d, fmi2ValueReference vr) {
    switch (vr) {
    case VR_M1: return &d->m1;
    case VR_M2: return &d->m2;
    case VR_M3: return &d->m3;
    case VR_L: return &d->l;
    case VR_G: return &d->g;
    case VR_FV1: return &d->fv1;
    case VR_FV2: return &d->fv2;
    case VR_FV3: return &d->fv3;
    case VR_TAU_MAX: return &d->tau_max;
    case VR_TOLERANCE: return &d->tolerance;
    case VR_CAPTURE_TOLERANCE: return &d->capture_tolerance;
    case VR_U: return &d->u;
    default:
        if (vr >= VR_THETA1 && vr <= VR_OMEGA3) return &d->x[vr - VR_THETA1];
        return NULL;
    }
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (not_allowed(c, "fmi2SetReal", ST_ANY & ~(ST_TERMINATED | ST_ERROR))) return fmi2Error;
    if (null_arrays(c, "fmi2SetReal", nvr, vr, value)) return fmi2Error;
    /* check everything first, so that a rejected call changes nothing */
    for (i = 0; i < nvr; i++) {
        const char *name = model_real_name(vr[i]);
        double *slot = real_slot(&c->data, vr[i]);
        if (name == NULL) {
            LOG_ERROR(c, "fmi2SetReal: unknown Real value reference %u", (unsigned int)vr[i]);
            return fmi2Error;
        }
        if (slot == NULL) {
            LOG_ERROR(c, "fmi2SetReal: %s is an output (calculated) and cannot be set", name);
            return fmi2Error;
        }
        if (vr[i] != VR_U && !(c->state & (ST_INSTANTIATED | ST_INITIALIZATION))) {
            LOG_ERROR(c, "fmi2SetReal: %s can only be set before the end of initialization "
                      "(state '%s')", name, state_name(c->state));
            return fmi2Error;
        }
        if (model_check_real(vr[i], value[i], message, sizeof(message))) {
            LOG_ERROR(c, "fmi2SetReal: %s", message);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; i++) *real_slot(&c->data, vr[i]) = value[i];
    check_saturation(c);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2SetInteger", ST_ANY & ~(ST_TERMINATED | ST_ERROR))) return fmi2Error;
    if (null_arrays(c, "fmi2SetInteger", nvr, vr, value)) return fmi2Error;
    if (nvr > 0) {
        LOG_ERROR(c, "fmi2SetInteger: value reference %u is not settable (grasp_count and "
                  "support_arm are outputs)", (unsigned int)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    Instance *c = (Instance *)component;
    size_t i;
    /* grip is accepted in every mode (also ME continuous-time mode): the capture logic only
     * reads it at events and step ends, so a change between them is simply seen there. */
    if (not_allowed(c, "fmi2SetBoolean", ST_ANY & ~(ST_TERMINATED | ST_ERROR))) return fmi2Error;
    if (null_arrays(c, "fmi2SetBoolean", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_GRIP) {
            LOG_ERROR(c, "fmi2SetBoolean: unknown Boolean value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; i++) c->data.grip = value[i] ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2SetString", ST_ANY & ~(ST_TERMINATED | ST_ERROR))) return fmi2Error;
    if (null_arrays(c, "fmi2SetString", nvr, vr, value)) return fmi2Error;
    if (nvr > 0) {
        LOG_ERROR(c, "fmi2SetString: the model has no String variables (value reference %u)",
                  (unsigned int)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

/* ---- FMU state --------------------------------------------------------------------------- */

/* One of the instance's FMU states, or NULL (with a logged error) for a pointer that is not. */
static SavedState *saved_state(Instance *c, const char *function, fmi2FMUstate FMUstate) {
    SavedState *saved;
    if (FMUstate == NULL) {
        LOG_ERROR(c, "%s: NULL FMUstate", function);
        return NULL;
    }
    for (saved = c->states; saved != NULL; saved = saved->next)
        if ((fmi2FMUstate)saved == FMUstate) return saved;
    LOG_ERROR(c, "%s: not an FMU state of BrachiationRobot instance '%s' (one already freed, "
              "another instance's, or no state at all)", function, c->instance_name);
    return NULL;
}

static SavedState *new_saved_state(Instance *c, const char *function) {
    SavedState *saved = (SavedState *)c->functions.allocateMemory(1, sizeof(SavedState));
    if (saved == NULL) {
        LOG_ERROR(c, "%s: out of memory", function);
        return NULL;
    }
    saved->next = c->states;
    c->states = saved;
    return saved;
}

/* Copy data into *FMUstate: overwrite the importer's state of ours if it hands one back,
 * otherwise allocate a new one (fmi2GetFMUstate and fmi2DeSerializeFMUstate alike). */
static fmi2Status store_state(Instance *c, const char *function, fmi2FMUstate *FMUstate,
                              const ModelData *data) {
    SavedState *saved = *FMUstate != NULL ? saved_state(c, function, *FMUstate)
                                          : new_saved_state(c, function);
    if (saved == NULL) return fmi2Error;
    memcpy(&saved->data, data, sizeof(ModelData));
    *FMUstate = (fmi2FMUstate)saved;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2GetFMUstate", ST_ANY)) return fmi2Error;
    if (FMUstate == NULL) {
        LOG_ERROR(c, "fmi2GetFMUstate: NULL FMUstate pointer");
        return fmi2Error;
    }
    return store_state(c, "fmi2GetFMUstate", FMUstate, &c->data);
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    Instance *c = (Instance *)component;
    const SavedState *saved;
    int warned;
    if (not_allowed(c, "fmi2SetFMUstate", ST_ANY)) return fmi2Error;
    saved = saved_state(c, "fmi2SetFMUstate", FMUstate);
    if (saved == NULL) return fmi2Error;
    /* "logged once per instance": the warning flag belongs to the instance, not the state */
    warned = c->data.saturation_warned;
    memcpy(&c->data, &saved->data, sizeof(ModelData));
    c->data.saturation_warned = warned;
    /* restoring a state saved before a failure is the way out of the error state */
    if (c->state == ST_ERROR || c->state == ST_STEP_FAILED)
        c->state = c->type == fmi2ModelExchange ? ST_EVENT : ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    SavedState *saved, **link;
    if (not_allowed(c, "fmi2FreeFMUstate", ST_ANY)) return fmi2Error;
    if (FMUstate == NULL) {
        LOG_ERROR(c, "fmi2FreeFMUstate: NULL FMUstate pointer");
        return fmi2Error;
    }
    if (*FMUstate == NULL) return fmi2OK; /* nothing to free */
    saved = saved_state(c, "fmi2FreeFMUstate", *FMUstate);
    if (saved == NULL) return fmi2Error;
    for (link = &c->states; *link != saved; link = &(*link)->next) {
    }
    *link = saved->next;
    c->functions.freeMemory(saved);
    *FMUstate = NULL;
    return fmi2OK;
}

/* FNV-1a, 32 bit: detects a corrupted or truncated byte array before it is trusted. */
static uint32_t checksum(const unsigned char *bytes, size_t n) {
    uint32_t hash = 2166136261u;
    size_t i;
    for (i = 0; i < n; i++) {
        hash ^= bytes[i];
        hash *= 16777619u;
    }
    return hash;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate,
                                      size_t *size) {
    Instance *c = (Instance *)component;
    if (not_allowed(c, "fmi2SerializedFMUstateSize", ST_ANY)) return fmi2Error;
    if (saved_state(c, "fmi2SerializedFMUstateSize", FMUstate) == NULL) return fmi2Error;
    if (size == NULL) {
        LOG_ERROR(c, "fmi2SerializedFMUstateSize: NULL size");
        return fmi2Error;
    }
    *size = SERIAL_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    Instance *c = (Instance *)component;
    const SavedState *saved;
    const uint32_t payload = (uint32_t)sizeof(ModelData);
    uint32_t sum;
    if (not_allowed(c, "fmi2SerializeFMUstate", ST_ANY)) return fmi2Error;
    saved = saved_state(c, "fmi2SerializeFMUstate", FMUstate);
    if (saved == NULL) return fmi2Error;
    if (serializedState == NULL) {
        LOG_ERROR(c, "fmi2SerializeFMUstate: NULL buffer");
        return fmi2Error;
    }
    if (size < SERIAL_SIZE) {
        LOG_ERROR(c, "fmi2SerializeFMUstate: buffer of %lu bytes too small (need %lu)",
                  (unsigned long)size, (unsigned long)SERIAL_SIZE);
        return fmi2Error;
    }
    sum = checksum((const unsigned char *)&saved->data, sizeof(ModelData));
    memcpy(serializedState, SERIAL_MAGIC, sizeof(SERIAL_MAGIC));
    memcpy(serializedState + sizeof(SERIAL_MAGIC), &payload, sizeof(payload));
    memcpy(serializedState + sizeof(SERIAL_MAGIC) + sizeof(payload), &sum, sizeof(sum));
    memcpy(serializedState + SERIAL_HEADER_SIZE, &saved->data, sizeof(ModelData));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    uint32_t payload, sum;
    ModelData data;
    if (not_allowed(c, "fmi2DeSerializeFMUstate", ST_ANY)) return fmi2Error;
    if (serializedState == NULL || FMUstate == NULL) {
        LOG_ERROR(c, "fmi2DeSerializeFMUstate: NULL buffer or FMUstate pointer");
        return fmi2Error;
    }
    if (size < SERIAL_HEADER_SIZE ||
        memcmp(serializedState, SERIAL_MAGIC, sizeof(SERIAL_MAGIC)) != 0) {
        LOG_ERROR(c, "fmi2DeSerializeFMUstate: not a serialized BrachiationRobot state "
                  "(%lu bytes)", (unsigned long)size);
        return fmi2Error;
    }
    memcpy(&payload, serializedState + sizeof(SERIAL_MAGIC), sizeof(payload));
    memcpy(&sum, serializedState + sizeof(SERIAL_MAGIC) + sizeof(payload), sizeof(sum));
    if (payload != (uint32_t)sizeof(ModelData) || size != SERIAL_SIZE) {
        LOG_ERROR(c, "fmi2DeSerializeFMUstate: state of %lu bytes with a payload of %lu, "
                  "expected %lu and %lu (another build of the FMU?)", (unsigned long)size,
                  (unsigned long)payload, (unsigned long)SERIAL_SIZE,
                  (unsigned long)sizeof(ModelData));
        return fmi2Error;
    }
    memcpy(&data, serializedState + SERIAL_HEADER_SIZE, sizeof(ModelData));
    if (checksum((const unsigned char *)&data, sizeof(ModelData)) != sum) {
        LOG_ERROR(c, "fmi2DeSerializeFMUstate: checksum mismatch (corrupted state)");
        return fmi2Error;
    }
    if (model_check_data(&data, message, sizeof(message))) { /* defence in depth */
        LOG_ERROR(c, "fmi2DeSerializeFMUstate: invalid state: %s", message);
        return fmi2Error;
    }
    return store_state(c, "fmi2DeSerializeFMUstate", FMUstate, &data);
}

/* ---- directional derivatives -------------------------------------------------------------- */

/* Knowns with analytic partial derivatives: u and the six states; column index below (or -1). */
static int known_column(fmi2ValueReference vr) {
    if (vr == VR_U) return 6;
    if (vr >= VR_THETA1 && vr <= VR_OMEGA3) return (int)(vr - VR_THETA1);
    return -1;
}

static int is_parameter(fmi2ValueReference vr) { return vr <= VR_CAPTURE_TOLERANCE; }

/* d(unknown)/d(parameter vr), by central differences (one-sided where the parameter's domain
 * ends): parameters are knowns only in Initialization Mode (they are fixed), where the
 * InitialUnknowns depend on them. Step 1e-6 max(|p|, 1): truncation ~1e-12 and rounding
 * ~1e-10 relative (central), far below anything an initialization solver needs. */
static int parameter_partial(const ModelData *d, fmi2ValueReference vr,
                             fmi2ValueReference unknown, double *partial, char *message,
                             size_t size) {
    ModelData plus = *d, minus = *d;
    double *const slots_plus[] = {&plus.m1, &plus.m2, &plus.m3, &plus.l, &plus.g, &plus.fv1,
                                  &plus.fv2, &plus.fv3, &plus.tau_max, &plus.tolerance,
                                  &plus.capture_tolerance};
    double *const slots_minus[] = {&minus.m1, &minus.m2, &minus.m3, &minus.l, &minus.g,
                                   &minus.fv1, &minus.fv2, &minus.fv3, &minus.tau_max,
                                   &minus.tolerance, &minus.capture_tolerance};
    double *const slot_plus = slots_plus[vr], *const slot_minus = slots_minus[vr];
    const double value = *slot_plus, step = 1e-6 * fmax(fabs(value), 1.0);
    /* stay in the domain: masses and l positive, the others non-negative */
    const int positive = vr == VR_M1 || vr == VR_M2 || vr == VR_M3 || vr == VR_L;
    const int central = positive ? value - step > 0.0 : value - step >= 0.0;
    double up, down;
    *slot_plus = value + step;
    *slot_minus = central ? value - step : value;
    if (get_real(&plus, unknown, &up, message, size) ||
        get_real(&minus, unknown, &down, message, size))
        return 1;
    *partial = (up - down) / (*slot_plus - *slot_minus);
    return 0;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component,
                                        const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    Instance *c = (Instance *)component;
    const ModelData *d;
    char message[MESSAGE_SIZE];
    /* Jacobian rows for the unknowns VR_THETA1 .. VR_IMPACT_LOSS, columns (theta, omega, u) */
    double jac[VR_IMPACT_LOSS - VR_THETA1 + 1][7];
    double f_x[NX * NX], f_u[NX], gripper[2], gripper_jac[6], energy_grad[NX];
    double dknown[7] = {0, 0, 0, 0, 0, 0, 0};
    double dparameter[VR_CAPTURE_TOLERANCE + 1];
    size_t i;
    int r, k, any_parameter = 0;
    if (not_allowed(c, "fmi2GetDirectionalDerivative", ST_READABLE)) return fmi2Error;
    d = &c->data;
    if ((nUnknown > 0 && (vUnknown_ref == NULL || dvUnknown == NULL)) ||
        (nKnown > 0 && (vKnown_ref == NULL || dvKnown == NULL))) {
        LOG_ERROR(c, "fmi2GetDirectionalDerivative: NULL array");
        return fmi2Error;
    }
    memset(dparameter, 0, sizeof(dparameter));
    for (i = 0; i < nKnown; i++) {
        const int col = known_column(vKnown_ref[i]);
        const char *name = model_real_name(vKnown_ref[i]);
        if (col < 0 && !is_parameter(vKnown_ref[i])) {
            LOG_ERROR(c, "fmi2GetDirectionalDerivative: %s is not a known (u, a state, or a "
                      "parameter in Initialization Mode)",
                      name ? name : "unknown value reference");
            return fmi2Error;
        }
        if (col < 0 && c->state != ST_INITIALIZATION) {
            LOG_ERROR(c, "fmi2GetDirectionalDerivative: %s is a fixed parameter, a known only "
                      "in Initialization Mode (state '%s')", name, state_name(c->state));
            return fmi2Error;
        }
        if (!isfinite(dvKnown[i])) {
            LOG_ERROR(c, "fmi2GetDirectionalDerivative: seed for %s is not finite", name);
            return fmi2Error;
        }
        if (col >= 0) {
            dknown[col] += dvKnown[i];
        } else {
            dparameter[vKnown_ref[i]] += dvKnown[i];
            any_parameter = 1;
        }
    }
    for (i = 0; i < nUnknown; i++) {
        if (vUnknown_ref[i] < VR_THETA1 || vUnknown_ref[i] > VR_IMPACT_LOSS) {
            const char *name = model_real_name(vUnknown_ref[i]);
            LOG_ERROR(c, "fmi2GetDirectionalDerivative: %s is not an unknown (a state, "
                      "derivative or output)", name ? name : "unknown value reference");
            return fmi2Error;
        }
    }
    if (model_jacobian(d, d->x, f_x, f_u)) {
        LOG_ERROR(c, "fmi2GetDirectionalDerivative: Jacobian undefined (non-finite state)");
        return fmi2Error;
    }
    model_gripper_world(d, d->x, gripper, gripper_jac);
    (void)model_energy_world(d, d->x, energy_grad);
    memset(jac, 0, sizeof(jac));
    for (r = 0; r < NX; r++) {
        jac[r][r] = 1.0; /* the states themselves */
        for (k = 0; k < NX; k++) jac[VR_DER_THETA1 - VR_THETA1 + r][k] = f_x[r * NX + k];
        jac[VR_DER_THETA1 - VR_THETA1 + r][6] = f_u[r];
    }
    for (k = 0; k < 3; k++) {
        jac[VR_X_EE - VR_THETA1][k] = gripper_jac[k];
        jac[VR_Y_EE - VR_THETA1][k] = gripper_jac[3 + k];
    }
    for (k = 0; k < NX; k++) jac[VR_ENERGY - VR_THETA1][k] = energy_grad[k];
    jac[VR_U_APPLIED - VR_THETA1][6] = fabs(d->u) < d->tau_max ? 1.0 : 0.0;
    /* x_pivot, y_pivot, impact_loss_J are discrete: zero rows */
    for (i = 0; i < nUnknown; i++) {
        const double *row = jac[vUnknown_ref[i] - VR_THETA1];
        double sum = 0.0;
        for (k = 0; k < 7; k++) sum += row[k] * dknown[k];
        dvUnknown[i] = sum;
    }
    if (any_parameter) {
        fmi2ValueReference vr;
        for (vr = 0; vr <= VR_CAPTURE_TOLERANCE; vr++) {
            if (dparameter[vr] == 0.0) continue;
            for (i = 0; i < nUnknown; i++) {
                double partial;
                if (parameter_partial(d, vr, vUnknown_ref[i], &partial, message,
                                      sizeof(message))) {
                    LOG_ERROR(c, "fmi2GetDirectionalDerivative: %s", message);
                    return fmi2Error;
                }
                dvUnknown[i] += partial * dparameter[vr];
            }
        }
    }
    for (i = 0; i < nUnknown; i++)
        if (non_finite_output(c, "fmi2GetDirectionalDerivative",
                              model_real_name(vUnknown_ref[i]), dvUnknown[i]))
            return fmi2Error;
    return fmi2OK;
}

/* ---- Model Exchange ---------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2EnterEventMode", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2EnterEventMode", ST_EVENT | ST_CONTINUOUS_TIME)) return fmi2Error;
    c->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component component, fmi2EventInfo *eventInfo) {
    Instance *c = (Instance *)component;
    double z[NZ];
    if (wrong_type(c, "fmi2NewDiscreteStates", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2NewDiscreteStates", ST_EVENT)) return fmi2Error;
    if (eventInfo == NULL) {
        LOG_ERROR(c, "fmi2NewDiscreteStates: NULL eventInfo");
        return fmi2Error;
    }
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    /* the same logic as in model_advance (CS), with the importer's event location: the
     * indicators are zero there only to the solver's accuracy, hence ME_EVENT_EPSILON */
    model_update_arming(&c->data, ME_EVENT_EPSILON);
    model_event_indicators(&c->data, c->data.x, z);
    if (c->data.armed && z[0] >= -ME_EVENT_EPSILON) {
        if (c->data.grip) {
            double loss;
            if (model_grasp(&c->data, &loss)) {
                LOG_ERROR(c, "fmi2NewDiscreteStates: grasp impact system singular at t = %g s",
                          c->data.time);
                return fmi2Error;
            }
            eventInfo->valuesOfContinuousStatesChanged = fmi2True;
            if (c->log_events)
                log_message(c, fmi2OK, "logEvents",
                            "grasp %d at t = %.12g s: pivot at x = %g m, impact loss %g J",
                            c->data.grasp_count, c->data.time, c->data.x_pivot, loss);
        } else {
            c->data.armed = 0;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2EnterContinuousTimeMode", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2EnterContinuousTimeMode", ST_EVENT)) return fmi2Error;
    c->state = ST_CONTINUOUS_TIME;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component component,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    Instance *c = (Instance *)component;
    double z[NZ];
    (void)noSetFMUStatePriorToCurrentPoint;
    if (wrong_type(c, "fmi2CompletedIntegratorStep", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2CompletedIntegratorStep", ST_CONTINUOUS_TIME)) return fmi2Error;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        LOG_ERROR(c, "fmi2CompletedIntegratorStep: NULL output argument");
        return fmi2Error;
    }
    /* a step event if the solver stepped over a change of the capture logic unnoticed */
    model_event_indicators(&c->data, c->data.x, z);
    *enterEventMode = ((!c->data.armed && z[1] < 0.0) || (c->data.armed && z[0] >= 0.0))
                          ? fmi2True
                          : fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component component, fmi2Real time) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2SetTime", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2SetTime", ST_EVENT | ST_CONTINUOUS_TIME)) return fmi2Error;
    if (!isfinite(time)) {
        LOG_ERROR(c, "fmi2SetTime: time must be finite, got %g", time);
        return fmi2Error;
    }
    c->data.time = time;
    return fmi2OK;
}

static int check_nx(Instance *c, const char *function, size_t nx, const void *array) {
    if (nx != NX || array == NULL) {
        LOG_ERROR(c, "%s: expected %d states, got %lu%s", function, NX, (unsigned long)nx,
                  array == NULL ? " (NULL array)" : "");
        return 1;
    }
    return 0;
}

fmi2Status fmi2SetContinuousStates(fmi2Component component, const fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)component;
    size_t i;
    if (wrong_type(c, "fmi2SetContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2SetContinuousStates", ST_CONTINUOUS_TIME)) return fmi2Error;
    if (check_nx(c, "fmi2SetContinuousStates", nx, x)) return fmi2Error;
    for (i = 0; i < NX; i++) {
        if (!isfinite(x[i])) {
            LOG_ERROR(c, "fmi2SetContinuousStates: %s must be finite, got %g",
                      model_real_name(VR_THETA1 + (unsigned int)i), x[i]);
            return fmi2Error;
        }
    }
    memcpy(c->data.x, x, sizeof(c->data.x));
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component component, fmi2Real derivatives[], size_t nx) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2GetDerivatives", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2GetDerivatives", ST_READABLE)) return fmi2Error;
    if (check_nx(c, "fmi2GetDerivatives", nx, derivatives)) return fmi2Error;
    if (model_derivatives(&c->data, c->data.x, derivatives)) {
        LOG_ERROR(c, "fmi2GetDerivatives: undefined at t = %g s (non-finite state)",
                  c->data.time);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component component, fmi2Real eventIndicators[],
                                  size_t ni) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2GetEventIndicators", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2GetEventIndicators", ST_READABLE)) return fmi2Error;
    if (ni != NZ || eventIndicators == NULL) {
        LOG_ERROR(c, "fmi2GetEventIndicators: expected %d indicators, got %lu", NZ,
                  (unsigned long)ni);
        return fmi2Error;
    }
    model_event_indicators(&c->data, c->data.x, eventIndicators);
    if (non_finite_output(c, "fmi2GetEventIndicators", "event indicator z0", eventIndicators[0]) ||
        non_finite_output(c, "fmi2GetEventIndicators", "event indicator z1", eventIndicators[1]))
        return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component component, fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2GetContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2GetContinuousStates", ST_READABLE)) return fmi2Error;
    if (check_nx(c, "fmi2GetContinuousStates", nx, x)) return fmi2Error;
    memcpy(x, c->data.x, sizeof(c->data.x));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component component, fmi2Real x_nominal[],
                                             size_t nx) {
    Instance *c = (Instance *)component;
    size_t i;
    if (wrong_type(c, "fmi2GetNominalsOfContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (not_allowed(c, "fmi2GetNominalsOfContinuousStates", ST_ANY)) return fmi2Error;
    if (check_nx(c, "fmi2GetNominalsOfContinuousStates", nx, x_nominal)) return fmi2Error;
    for (i = 0; i < NX; i++) x_nominal[i] = 1.0; /* angles ~1 rad, rates ~1 rad/s */
    return fmi2OK;
}

/* ---- Co-Simulation ----------------------------------------------------------------------- */

/* Not declared (canInterpolateInputs=false): a clean fmi2Error. An empty call asks for nothing
 * and succeeds. */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    Instance *c = (Instance *)component;
    (void)vr;
    (void)order;
    (void)value;
    if (wrong_type(c, "fmi2SetRealInputDerivatives", fmi2CoSimulation)) return fmi2Error;
    if (not_allowed(c, "fmi2SetRealInputDerivatives", ST_ANY)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    LOG_ERROR(c, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

/* First time derivatives of the Real outputs at the current communication point, with the
 * input held (maxOutputDerivativeOrder=1): the states' from the model, the gripper's J(theta)
 * omega, the energy's the power grad E . f (= u omega2 - friction losses), zero for u_applied
 * (the input is held) and for the discrete outputs. */
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    Instance *c = (Instance *)component;
    const ModelData *d;
    double dx[NX], position[2], jacobian[6], gradient[NX];
    size_t i;
    int k;
    if (wrong_type(c, "fmi2GetRealOutputDerivatives", fmi2CoSimulation)) return fmi2Error;
    if (not_allowed(c, "fmi2GetRealOutputDerivatives", ST_INITIALIZED | ST_TERMINATED | ST_ERROR))
        return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL || order == NULL || value == NULL) {
        LOG_ERROR(c, "fmi2GetRealOutputDerivatives: NULL array");
        return fmi2Error;
    }
    d = &c->data;
    for (i = 0; i < nvr; i++) {
        const char *name = model_real_name(vr[i]);
        const int output = (vr[i] >= VR_THETA1 && vr[i] <= VR_OMEGA3) ||
                           (vr[i] >= VR_X_EE && vr[i] <= VR_IMPACT_LOSS);
        if (!output) {
            LOG_ERROR(c, "fmi2GetRealOutputDerivatives: %s is not a Real output",
                      name ? name : "unknown value reference");
            return fmi2Error;
        }
        if (order[i] != 1) {
            LOG_ERROR(c, "fmi2GetRealOutputDerivatives: order %d of %s not available "
                      "(maxOutputDerivativeOrder=1)", (int)order[i], name);
            return fmi2Error;
        }
    }
    if (model_derivatives(d, d->x, dx)) {
        LOG_ERROR(c, "fmi2GetRealOutputDerivatives: undefined (non-finite state)");
        return fmi2Error;
    }
    model_gripper_world(d, d->x, position, jacobian);
    (void)model_energy_world(d, d->x, gradient);
    for (i = 0; i < nvr; i++) {
        const fmi2ValueReference r = vr[i];
        double v = 0.0;
        if (r >= VR_THETA1 && r <= VR_OMEGA3) {
            v = dx[r - VR_THETA1];
        } else if (r == VR_X_EE || r == VR_Y_EE) {
            const double *row = jacobian + 3 * (r - VR_X_EE);
            for (k = 0; k < 3; k++) v += row[k] * d->x[3 + k];
        } else if (r == VR_ENERGY) {
            for (k = 0; k < NX; k++) v += gradient[k] * dx[k];
        }
        if (non_finite_output(c, "fmi2GetRealOutputDerivatives", model_real_name(r), v))
            return fmi2Error;
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    int grasps = 0;
    double mismatch, t_end;
    ModelData work;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (wrong_type(c, "fmi2DoStep", fmi2CoSimulation)) return fmi2Error;
    if (not_allowed(c, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        LOG_ERROR(c, "fmi2DoStep: communicationStepSize must be positive and finite, got %g",
                  communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(currentCommunicationPoint)) {
        LOG_ERROR(c, "fmi2DoStep: currentCommunicationPoint must be finite, got %g",
                  currentCommunicationPoint);
        return fmi2Error;
    }
    /* accept a communication point within time_slack of the FMU's time */
    mismatch = fabs(currentCommunicationPoint - c->data.time);
    if (mismatch > time_slack(c->data.time)) {
        LOG_ERROR(c, "fmi2DoStep: currentCommunicationPoint %.17g s differs from the FMU's "
                  "time %.17g s", currentCommunicationPoint, c->data.time);
        return fmi2Error;
    }
    t_end = currentCommunicationPoint + communicationStepSize;
    if (c->stop_time_defined && t_end > c->stop_time + time_slack(c->stop_time)) {
        /* FMI 2.0, fmi2SetupExperiment: computing past a defined stopTime is an error */
        LOG_ERROR(c, "fmi2DoStep: the step to %.17g s goes past stopTime %.17g s", t_end,
                  c->stop_time);
        return fmi2Error;
    }
    /* integrate a copy: a failure leaves the FMU at the last communication point
     * (fmi2LastSuccessfulTime), not half-way through a step */
    work = c->data;
    work.time = currentCommunicationPoint;
    if (model_advance(&work, t_end, &grasps, message, sizeof(message))) {
        LOG_ERROR(c, "fmi2DoStep: %s", message);
        c->state = ST_ERROR;
        return fmi2Error;
    }
    c->data = work;
    if (grasps > 0 && c->log_events)
        log_message(c, fmi2OK, "logEvents", "grasp %d in the step ending at t = %.12g s: "
                    "pivot at x = %g m, total impact loss %g J", c->data.grasp_count,
                    c->data.time, c->data.x_pivot, c->data.impact_loss);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (wrong_type(c, "fmi2CancelStep", fmi2CoSimulation)) return fmi2Error;
    if (not_allowed(c, "fmi2CancelStep", ST_ANY)) return fmi2Error;
    LOG_ERROR(c, "fmi2CancelStep: fmi2DoStep never returns fmi2Pending "
              "(canRunAsynchronuously=false), there is no step to cancel");
    return fmi2Error;
}

/* The status inquiries (CS). Only fmi2LastSuccessfulTime and fmi2Terminated exist for this
 * FMU; any other kind gives fmi2Discard ("not available"), as the Reference FMUs do. They are
 * allowed after initialization, in the error state too (for a look after a failed step). */
#define ST_STATUS (ST_INITIALIZED | ST_TERMINATED | ST_ERROR)

static int status_call_rejected(Instance *c, const char *function, const void *value) {
    if (wrong_type(c, function, fmi2CoSimulation)) return 1;
    if (not_allowed(c, function, ST_STATUS)) return 1;
    if (value == NULL) {
        LOG_ERROR(c, "%s: NULL value pointer", function);
        return 1;
    }
    return 0;
}

static fmi2Status status_not_available(Instance *c, const char *function, fmi2StatusKind s) {
    LOG_ERROR(c, "%s: status kind %d not available (fmi2DoStep never returns fmi2Pending or "
              "fmi2Discard)", function, (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, "fmi2GetStatus", value)) return fmi2Error;
    return status_not_available(c, "fmi2GetStatus", s);
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, "fmi2GetRealStatus", value)) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return status_not_available(c, "fmi2GetRealStatus", s);
    *value = c->data.time; /* a failed step leaves the time at its start */
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Integer *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, "fmi2GetIntegerStatus", value)) return fmi2Error;
    return status_not_available(c, "fmi2GetIntegerStatus", s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Boolean *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, "fmi2GetBooleanStatus", value)) return fmi2Error;
    if (s != fmi2Terminated) return status_not_available(c, "fmi2GetBooleanStatus", s);
    *value = fmi2False; /* the model never asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s,
                               fmi2String *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, "fmi2GetStringStatus", value)) return fmi2Error;
    return status_not_available(c, "fmi2GetStringStatus", s);
}
