/* FMI 2.0 glue: instances, the state machine, get/set, Model Exchange and Co-Simulation entry
 * points, FMU state get/set/serialize and logging.
 *
 * Written in the spirit of the Modelica Association's Reference FMUs (their generic
 * fmi2Functions.c over a model.c): this file knows nothing about the robot. It knows the
 * model through the hooks declared in model.h (variable access, events, the step, partial
 * derivatives) and the generated variable table of model_variables.h (each value
 * reference's name, type, causality, variability and initial), so the same file serves any
 * model that provides them. There is no global mutable state: everything an instance needs
 * is in its Instance struct.
 *
 * Errors: every rejected call returns fmi2Error and logs one message (category
 * logStatusError) naming the function and the culprit. Argument errors (a bad value, a bad
 * value reference, a call in the wrong state) leave the instance as it was, so the importer
 * may go on; a failure of the model inside fmi2DoStep puts the instance into the error state.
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
#define ST_SETTABLE (ST_ANY & ~(ST_TERMINATED | ST_ERROR))
/* The CS status inquiries: after initialization, in the error state too (for a look after a
 * failed step). */
#define ST_STATUS (ST_INITIALIZED | ST_TERMINATED | ST_ERROR)

/* The interface a function belongs to. */
enum { FOR_BOTH, FOR_ME, FOR_CS };

/* Every FMI function with an instance: its name (without the fmi2 prefix), the interface and
 * the states it is allowed in (the FMI 2.0 tables, as the Reference FMUs encode them; the
 * deliberate leniencies are in fmu/README.md). Each entry gives an identifier FN_<name>, and
 * the logged name "fmi2<name>" comes from here alone. fmi2Instantiate and fmi2FreeInstance
 * have no state to check (0); the states of fmi2Instantiate are unused. */
#define FMI2_FUNCTIONS(X)                                                 \
    X(SetDebugLogging, FOR_BOTH, ST_ANY)                                  \
    X(Instantiate, FOR_BOTH, 0)                                           \
    X(SetupExperiment, FOR_BOTH, ST_INSTANTIATED)                         \
    X(EnterInitializationMode, FOR_BOTH, ST_INSTANTIATED)                 \
    X(ExitInitializationMode, FOR_BOTH, ST_INITIALIZATION)                \
    X(Terminate, FOR_BOTH, ST_INITIALIZED)                                \
    X(Reset, FOR_BOTH, ST_ANY)                                            \
    X(GetReal, FOR_BOTH, ST_READABLE)                                     \
    X(GetInteger, FOR_BOTH, ST_READABLE)                                  \
    X(GetBoolean, FOR_BOTH, ST_READABLE)                                  \
    X(GetString, FOR_BOTH, ST_READABLE)                                   \
    X(SetReal, FOR_BOTH, ST_SETTABLE)                                     \
    X(SetInteger, FOR_BOTH, ST_SETTABLE)                                  \
    X(SetBoolean, FOR_BOTH, ST_SETTABLE)                                  \
    X(SetString, FOR_BOTH, ST_SETTABLE)                                   \
    X(GetFMUstate, FOR_BOTH, ST_ANY)                                      \
    X(SetFMUstate, FOR_BOTH, ST_ANY)                                      \
    X(FreeFMUstate, FOR_BOTH, ST_ANY)                                     \
    X(SerializedFMUstateSize, FOR_BOTH, ST_ANY)                           \
    X(SerializeFMUstate, FOR_BOTH, ST_ANY)                                \
    X(DeSerializeFMUstate, FOR_BOTH, ST_ANY)                              \
    X(GetDirectionalDerivative, FOR_BOTH, ST_READABLE)                    \
    X(EnterEventMode, FOR_ME, ST_EVENT | ST_CONTINUOUS_TIME)              \
    X(NewDiscreteStates, FOR_ME, ST_EVENT)                                \
    X(EnterContinuousTimeMode, FOR_ME, ST_EVENT)                          \
    X(CompletedIntegratorStep, FOR_ME, ST_CONTINUOUS_TIME)                \
    X(SetTime, FOR_ME, ST_EVENT | ST_CONTINUOUS_TIME)                     \
    X(SetContinuousStates, FOR_ME, ST_CONTINUOUS_TIME)                    \
    X(GetDerivatives, FOR_ME, ST_READABLE)                                \
    X(GetEventIndicators, FOR_ME, ST_READABLE)                            \
    X(GetContinuousStates, FOR_ME, ST_READABLE)                           \
    X(GetNominalsOfContinuousStates, FOR_ME, ST_ANY)                      \
    X(SetRealInputDerivatives, FOR_CS, ST_ANY)                            \
    X(GetRealOutputDerivatives, FOR_CS, ST_INITIALIZED | ST_TERMINATED | ST_ERROR) \
    X(DoStep, FOR_CS, ST_STEP_COMPLETE)                                   \
    X(CancelStep, FOR_CS, ST_ANY)                                         \
    X(GetStatus, FOR_CS, ST_STATUS)                                       \
    X(GetRealStatus, FOR_CS, ST_STATUS)                                   \
    X(GetIntegerStatus, FOR_CS, ST_STATUS)                                \
    X(GetBooleanStatus, FOR_CS, ST_STATUS)                                \
    X(GetStringStatus, FOR_CS, ST_STATUS)

#define FUNCTION_ID(name, interface, states) FN_##name,
typedef enum { FMI2_FUNCTIONS(FUNCTION_ID) FUNCTION_COUNT } Function;
#undef FUNCTION_ID

typedef struct {
    const char *name;
    int interface;
    int allowed_states;
} FunctionInfo;

#define FUNCTION_INFO(name, interface, states) {"fmi2" #name, interface, states},
static const FunctionInfo FUNCTIONS[FUNCTION_COUNT] = {FMI2_FUNCTIONS(FUNCTION_INFO)};
#undef FUNCTION_INFO

#define MESSAGE_SIZE 512

/* The model identifier as a string, for messages. */
#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)
#define MODEL_NAME STRINGIFY(MODEL_IDENTIFIER)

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
static const char SERIAL_MAGIC[8] = MODEL_STATE_MAGIC;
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

/* An error of the FMI function f: "fmi2<name>: <text>". Errors are always logged: the message
 * is the only explanation an importer gets of an fmi2Error. */
static void log_error(const Instance *c, Function f, const char *format, ...) {
    char text[MESSAGE_SIZE];
    va_list args;
    if (c == NULL || c->functions.logger == NULL) return;
    va_start(args, format);
    vsnprintf(text, sizeof(text), format, args);
    va_end(args);
    log_message(c, fmi2Error, "logStatusError", "%s: %s", FUNCTIONS[f].name, text);
}

/* Warnings and events follow fmi2Instantiate's loggingOn / fmi2SetDebugLogging. */
static void log_warning(const Instance *c, const char *text) {
    if (c->log_warnings) log_message(c, fmi2Warning, "logStatusWarning", "%s", text);
}

static void log_event(const Instance *c, const char *text) {
    if (c->log_events && text[0] != '\0') log_message(c, fmi2OK, "logEvents", "%s", text);
}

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

/* Common entry check of FUNCTIONS[f]: a valid instance of the function's interface, in one
 * of its allowed states. */
static int rejected(Instance *c, Function f) {
    const FunctionInfo *info = &FUNCTIONS[f];
    if (c == NULL) return 1; /* nothing to log to */
    if ((info->interface == FOR_ME && c->type != fmi2ModelExchange) ||
        (info->interface == FOR_CS && c->type != fmi2CoSimulation)) {
        log_error(c, f, "only for %s instances",
                  info->interface == FOR_ME ? "Model Exchange" : "Co-Simulation");
        return 1;
    }
    if (!(c->state & info->allowed_states)) {
        log_error(c, f, "not allowed in state '%s'", state_name(c->state));
        return 1;
    }
    return 0;
}

static int null_arrays(Instance *c, Function f, size_t n, const void *vr, const void *value) {
    if (n > 0 && (vr == NULL || value == NULL)) {
        log_error(c, f, "NULL value reference or value array");
        return 1;
    }
    return 0;
}

/* No output is a silent NaN or inf: a finite state can still overflow the model (e.g. the
 * energy of finite but huge rates), and such a value is refused with a message
 * naming it, as an undefined derivative is. */
static int non_finite_output(Instance *c, Function f, const char *name, double value) {
    if (isfinite(value)) return 0;
    log_error(c, f, "%s is not finite (%g) at t = %g s: the state or parameters overflow "
              "the model", name ? name : "output", value, c->data.time);
    return 1;
}

/* The model's warning after a change of its inputs or parameters (once per instance). */
static void check_inputs(Instance *c) {
    char message[MESSAGE_SIZE];
    if (model_input_warning(&c->data, message, sizeof(message))) log_warning(c, message);
}

/* ---- the variable table ------------------------------------------------------------------ */

/* The variable of value reference vr if it has the given type, else NULL. */
static const ModelVariable *typed_variable(fmi2ValueReference vr, ModelVariableType type) {
    const ModelVariable *v = model_variable(vr);
    return v != NULL && v->type == type ? v : NULL;
}

static const char *real_name(fmi2ValueReference vr) {
    const ModelVariable *v = typed_variable(vr, MODEL_REAL);
    return v != NULL ? v->name : NULL;
}

/* fmi2Set* may write it: a parameter, an input, or a variable with initial="exact". */
static int settable(const ModelVariable *v) {
    return v->causality == CAUSALITY_PARAMETER || v->causality == CAUSALITY_INPUT ||
           v->initial == INITIAL_EXACT;
}

/* ...and after the end of initialization too: an input or a tunable parameter. */
static int settable_when_initialized(const ModelVariable *v) {
    return v->causality == CAUSALITY_INPUT ||
           (v->causality == CAUSALITY_PARAMETER && v->variability == VARIABILITY_TUNABLE);
}

/* The names of the variables that pass `keep`, as "a", "a and b" or "a, b and c" (for
 * messages that list them); returns how many there are. */
static int name_list(int (*keep)(const ModelVariable *), char *text, size_t size) {
    int i, n = 0, total = 0;
    size_t used = 0;
    for (i = 0; i < MODEL_VARIABLE_COUNT; i++) total += keep(&model_variables[i]) ? 1 : 0;
    text[0] = '\0';
    for (i = 0; i < MODEL_VARIABLE_COUNT && used < size; i++) {
        if (!keep(&model_variables[i])) continue;
        n++;
        used += (size_t)snprintf(text + used, size - used, "%s%s",
                                 n == 1 ? "" : (n == total ? " and " : ", "),
                                 model_variables[i].name);
    }
    return total;
}

static int is_integer_output(const ModelVariable *v) {
    return v->type == MODEL_INTEGER && !settable(v);
}

static int is_analytic_input(const ModelVariable *v) {
    return v->causality == CAUSALITY_INPUT && model_known_column(v->vr) >= 0;
}

/* The common checks of fmi2Set*: the variable exists with this type, is settable, and is
 * settable in the current state. */
static int set_rejected(Instance *c, Function f, fmi2ValueReference vr, ModelVariableType type,
                        const char *type_name) {
    const ModelVariable *v = typed_variable(vr, type);
    if (v == NULL) {
        log_error(c, f, "unknown %s value reference %u", type_name, (unsigned int)vr);
        return 1;
    }
    if (!settable(v)) {
        log_error(c, f, "%s is an output (calculated) and cannot be set", v->name);
        return 1;
    }
    if (!settable_when_initialized(v) && !(c->state & (ST_INSTANTIATED | ST_INITIALIZATION))) {
        log_error(c, f, "%s can only be set before the end of initialization (state '%s')",
                  v->name, state_name(c->state));
        return 1;
    }
    return 0;
}

/* ---- common functions -------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

/* FMI 2.0: "If loggingOn = fmi2True, debug logging is enabled for the log categories specified
 * in categories, otherwise it is disabled"; with nCategories = 0 the switch applies to all
 * categories. Enabling a list enables exactly those (only messages of the listed categories
 * are output); disabling a list disables those and leaves the others as they were.
 * logStatusError is accepted but errors are always logged (see log_error). */
fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[]) {
    Instance *c = (Instance *)component;
    const int on = loggingOn ? 1 : 0;
    int events = 0, warnings = 0;
    size_t i;
    if (rejected(c, FN_SetDebugLogging)) return fmi2Error;
    if (nCategories > 0 && categories == NULL) {
        log_error(c, FN_SetDebugLogging, "NULL categories");
        return fmi2Error;
    }
    for (i = 0; i < nCategories; i++) {
        if (categories[i] == NULL ||
            (strcmp(categories[i], "logEvents") != 0 &&
             strcmp(categories[i], "logStatusWarning") != 0 &&
             strcmp(categories[i], "logStatusError") != 0)) {
            log_error(c, FN_SetDebugLogging, "unknown log category '%s' (known: logEvents, "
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
        log_error(&probe, FN_Instantiate, "allocateMemory and freeMemory callbacks are required "
                  "(canNotUseMemoryManagementFunctions=false)");
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_error(&probe, FN_Instantiate, "missing instance name");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_error(&probe, FN_Instantiate, "GUID '%s' does not match %s",
                  fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        log_error(&probe, FN_Instantiate, "unknown fmuType %d", (int)fmuType);
        return NULL;
    }
    c = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (c == NULL) {
        log_error(&probe, FN_Instantiate, "out of memory");
        return NULL;
    }
    memset(c, 0, sizeof(*c));
    c->instance_name = (char *)functions->allocateMemory(strlen(instanceName) + 1, 1);
    if (c->instance_name == NULL) {
        functions->freeMemory(c);
        log_error(&probe, FN_Instantiate, "out of memory");
        return NULL;
    }
    strcpy(c->instance_name, instanceName);
    c->functions = *functions;
    c->type = fmuType;
    c->log_events = loggingOn ? 1 : 0;
    c->log_warnings = 1; /* warnings are worth a word even without debug logging */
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
    /* The model's accuracy is its own parameter alone, so that results do not depend on what
     * an importer passes here (fmpy passes its own default). */
    (void)toleranceDefined;
    (void)tolerance;
    if (rejected(c, FN_SetupExperiment)) return fmi2Error;
    if (!isfinite(startTime)) {
        log_error(c, FN_SetupExperiment, "startTime must be finite, got %g", startTime);
        return fmi2Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        log_error(c, FN_SetupExperiment, "stopTime (%g) must be finite and not before "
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
    if (rejected(c, FN_EnterInitializationMode)) return fmi2Error;
    c->state = ST_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_ExitInitializationMode)) return fmi2Error;
    if (model_exit_initialization(&c->data, message, sizeof(message))) {
        log_error(c, FN_ExitInitializationMode, "%s", message);
        return fmi2Error;
    }
    check_inputs(c);
    c->state = c->type == fmi2ModelExchange ? ST_EVENT : ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_Terminate)) return fmi2Error;
    c->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_Reset)) return fmi2Error;
    model_set_defaults(&c->data);
    c->stop_time_defined = 0;
    c->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ---- get/set ----------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_GetReal)) return fmi2Error;
    if (null_arrays(c, FN_GetReal, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (real_name(vr[i]) == NULL) {
            log_error(c, FN_GetReal, "unknown Real value reference %u", (unsigned int)vr[i]);
            return fmi2Error;
        }
        if (model_get_real(&c->data, vr[i], &value[i], message, sizeof(message))) {
            log_error(c, FN_GetReal, "%s", message);
            return fmi2Error;
        }
        if (non_finite_output(c, FN_GetReal, real_name(vr[i]), value[i])) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_GetInteger)) return fmi2Error;
    if (null_arrays(c, FN_GetInteger, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int v;
        if (typed_variable(vr[i], MODEL_INTEGER) == NULL) {
            log_error(c, FN_GetInteger, "unknown Integer value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
        if (model_get_integer(&c->data, vr[i], &v, message, sizeof(message))) {
            log_error(c, FN_GetInteger, "%s", message);
            return fmi2Error;
        }
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_GetBoolean)) return fmi2Error;
    if (null_arrays(c, FN_GetBoolean, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int v;
        if (typed_variable(vr[i], MODEL_BOOLEAN) == NULL) {
            log_error(c, FN_GetBoolean, "unknown Boolean value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
        if (model_get_boolean(&c->data, vr[i], &v, message, sizeof(message))) {
            log_error(c, FN_GetBoolean, "%s", message);
            return fmi2Error;
        }
        value[i] = v ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_GetString)) return fmi2Error;
    if (null_arrays(c, FN_GetString, nvr, vr, value)) return fmi2Error;
    if (nvr > 0) {
        log_error(c, FN_GetString, "the model has no String variables (value reference %u)",
                  (unsigned int)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_SetReal)) return fmi2Error;
    if (null_arrays(c, FN_SetReal, nvr, vr, value)) return fmi2Error;
    /* check everything first, so that a rejected call changes nothing */
    for (i = 0; i < nvr; i++) {
        if (set_rejected(c, FN_SetReal, vr[i], MODEL_REAL, "Real")) return fmi2Error;
        if (model_check_real(vr[i], value[i], message, sizeof(message))) {
            log_error(c, FN_SetReal, "%s", message);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; i++) {
        if (model_set_real(&c->data, vr[i], value[i], message, sizeof(message))) {
            log_error(c, FN_SetReal, "%s", message); /* a table the model disagrees with */
            return fmi2Error;
        }
    }
    check_inputs(c);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_SetInteger)) return fmi2Error;
    if (null_arrays(c, FN_SetInteger, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = typed_variable(vr[i], MODEL_INTEGER);
        if (v == NULL || !settable(v)) {
            char outputs[MESSAGE_SIZE / 2];
            const int n = name_list(is_integer_output, outputs, sizeof(outputs));
            log_error(c, FN_SetInteger, "value reference %u is not settable (%s %s)",
                      (unsigned int)vr[i], n > 0 ? outputs : "no Integer variable",
                      n > 1 ? "are outputs" : (n == 1 ? "is an output" : "is settable"));
            return fmi2Error;
        }
        if (set_rejected(c, FN_SetInteger, vr[i], MODEL_INTEGER, "Integer")) return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (model_set_integer(&c->data, vr[i], value[i], message, sizeof(message))) {
            log_error(c, FN_SetInteger, "%s", message);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    size_t i;
    /* Boolean inputs are accepted in every mode (also ME continuous-time mode): a model reads
     * them at events and step ends, so a change between them is simply seen there. */
    if (rejected(c, FN_SetBoolean)) return fmi2Error;
    if (null_arrays(c, FN_SetBoolean, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (set_rejected(c, FN_SetBoolean, vr[i], MODEL_BOOLEAN, "Boolean")) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (model_set_boolean(&c->data, vr[i], value[i] ? 1 : 0, message, sizeof(message))) {
            log_error(c, FN_SetBoolean, "%s", message);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_SetString)) return fmi2Error;
    if (null_arrays(c, FN_SetString, nvr, vr, value)) return fmi2Error;
    if (nvr > 0) {
        log_error(c, FN_SetString, "the model has no String variables (value reference %u)",
                  (unsigned int)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

/* ---- FMU state --------------------------------------------------------------------------- */

/* One of the instance's FMU states, or NULL (with a logged error) for a pointer that is not. */
static SavedState *saved_state(Instance *c, Function f, fmi2FMUstate FMUstate) {
    SavedState *saved;
    if (FMUstate == NULL) {
        log_error(c, f, "NULL FMUstate");
        return NULL;
    }
    for (saved = c->states; saved != NULL; saved = saved->next)
        if ((fmi2FMUstate)saved == FMUstate) return saved;
    log_error(c, f, "not an FMU state of " MODEL_NAME " instance '%s' (one already freed, "
              "another instance's, or no state at all)", c->instance_name);
    return NULL;
}

static SavedState *new_saved_state(Instance *c, Function f) {
    SavedState *saved = (SavedState *)c->functions.allocateMemory(1, sizeof(SavedState));
    if (saved == NULL) {
        log_error(c, f, "out of memory");
        return NULL;
    }
    saved->next = c->states;
    c->states = saved;
    return saved;
}

/* Copy data into *FMUstate: overwrite the importer's state of ours if it hands one back,
 * otherwise allocate a new one (fmi2GetFMUstate and fmi2DeSerializeFMUstate alike). */
static fmi2Status store_state(Instance *c, Function f, fmi2FMUstate *FMUstate,
                              const ModelData *data) {
    SavedState *saved = *FMUstate != NULL ? saved_state(c, f, *FMUstate)
                                          : new_saved_state(c, f);
    if (saved == NULL) return fmi2Error;
    memcpy(&saved->data, data, sizeof(ModelData));
    *FMUstate = (fmi2FMUstate)saved;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_GetFMUstate)) return fmi2Error;
    if (FMUstate == NULL) {
        log_error(c, FN_GetFMUstate, "NULL FMUstate pointer");
        return fmi2Error;
    }
    return store_state(c, FN_GetFMUstate, FMUstate, &c->data);
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    Instance *c = (Instance *)component;
    const SavedState *saved;
    if (rejected(c, FN_SetFMUstate)) return fmi2Error;
    saved = saved_state(c, FN_SetFMUstate, FMUstate);
    if (saved == NULL) return fmi2Error;
    model_restore(&c->data, &saved->data);
    /* restoring a state saved before a failure is the way out of the error state */
    if (c->state == ST_ERROR || c->state == ST_STEP_FAILED)
        c->state = c->type == fmi2ModelExchange ? ST_EVENT : ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    SavedState *saved, **link;
    if (rejected(c, FN_FreeFMUstate)) return fmi2Error;
    if (FMUstate == NULL) {
        log_error(c, FN_FreeFMUstate, "NULL FMUstate pointer");
        return fmi2Error;
    }
    if (*FMUstate == NULL) return fmi2OK; /* nothing to free */
    saved = saved_state(c, FN_FreeFMUstate, *FMUstate);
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
    if (rejected(c, FN_SerializedFMUstateSize)) return fmi2Error;
    if (saved_state(c, FN_SerializedFMUstateSize, FMUstate) == NULL) return fmi2Error;
    if (size == NULL) {
        log_error(c, FN_SerializedFMUstateSize, "NULL size");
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
    if (rejected(c, FN_SerializeFMUstate)) return fmi2Error;
    saved = saved_state(c, FN_SerializeFMUstate, FMUstate);
    if (saved == NULL) return fmi2Error;
    if (serializedState == NULL) {
        log_error(c, FN_SerializeFMUstate, "NULL buffer");
        return fmi2Error;
    }
    if (size < SERIAL_SIZE) {
        log_error(c, FN_SerializeFMUstate, "buffer of %lu bytes too small (need %lu)",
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
    if (rejected(c, FN_DeSerializeFMUstate)) return fmi2Error;
    if (serializedState == NULL || FMUstate == NULL) {
        log_error(c, FN_DeSerializeFMUstate, "NULL buffer or FMUstate pointer");
        return fmi2Error;
    }
    if (size < SERIAL_HEADER_SIZE ||
        memcmp(serializedState, SERIAL_MAGIC, sizeof(SERIAL_MAGIC)) != 0) {
        log_error(c, FN_DeSerializeFMUstate, "not a serialized " MODEL_NAME " state (%lu bytes)",
                  (unsigned long)size);
        return fmi2Error;
    }
    memcpy(&payload, serializedState + sizeof(SERIAL_MAGIC), sizeof(payload));
    memcpy(&sum, serializedState + sizeof(SERIAL_MAGIC) + sizeof(payload), sizeof(sum));
    if (payload != (uint32_t)sizeof(ModelData) || size != SERIAL_SIZE) {
        log_error(c, FN_DeSerializeFMUstate, "state of %lu bytes with a payload of %lu, "
                  "expected %lu and %lu (another build of the FMU?)", (unsigned long)size,
                  (unsigned long)payload, (unsigned long)SERIAL_SIZE,
                  (unsigned long)sizeof(ModelData));
        return fmi2Error;
    }
    memcpy(&data, serializedState + SERIAL_HEADER_SIZE, sizeof(ModelData));
    if (checksum((const unsigned char *)&data, sizeof(ModelData)) != sum) {
        log_error(c, FN_DeSerializeFMUstate, "checksum mismatch (corrupted state)");
        return fmi2Error;
    }
    if (model_check_data(&data, message, sizeof(message))) { /* defence in depth */
        log_error(c, FN_DeSerializeFMUstate, "invalid state: %s", message);
        return fmi2Error;
    }
    return store_state(c, FN_DeSerializeFMUstate, FMUstate, &data);
}

/* ---- directional derivatives -------------------------------------------------------------- */

/* A Real parameter of the variable table (a known in Initialization Mode), else NULL. */
static const ModelVariable *real_parameter(fmi2ValueReference vr) {
    const ModelVariable *v = typed_variable(vr, MODEL_REAL);
    return v != NULL && v->causality == CAUSALITY_PARAMETER ? v : NULL;
}

/* An unknown: a Real output or a state derivative. */
static int is_unknown(fmi2ValueReference vr) {
    const ModelVariable *v = typed_variable(vr, MODEL_REAL);
    return v != NULL && (v->causality == CAUSALITY_OUTPUT || v->derivative);
}

/* d(unknown)/d(parameter vr), by central differences (one-sided where the parameter's domain,
 * model_check_real, ends below): parameters are knowns only in Initialization Mode (they are
 * fixed), where the InitialUnknowns depend on them. Step 1e-6 max(|p|, 1): truncation ~1e-12
 * and rounding ~1e-10 relative (central), far below anything an initialization solver
 * needs. */
static int parameter_partial(const ModelData *d, fmi2ValueReference vr,
                             fmi2ValueReference unknown, double *partial, char *message,
                             size_t size) {
    ModelData plus = *d, minus = *d;
    double value, step, high, low, up, down;
    if (model_get_real(d, vr, &value, message, size)) return 1;
    step = 1e-6 * fmax(fabs(value), 1.0);
    high = value + step;
    low = model_check_real(vr, value - step, message, size) == 0 ? value - step : value;
    if (model_set_real(&plus, vr, high, message, size) ||
        model_set_real(&minus, vr, low, message, size) ||
        model_get_real(&plus, unknown, &up, message, size) ||
        model_get_real(&minus, unknown, &down, message, size))
        return 1;
    *partial = (up - down) / (high - low);
    return 0;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component,
                                        const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    const Function f = FN_GetDirectionalDerivative;
    Instance *c = (Instance *)component;
    const ModelData *d;
    char message[MESSAGE_SIZE];
    ModelLinearization lin;
    double dknown[MODEL_KNOWN_COUNT];
    /* seeds of the parameters, by position in the variable table */
    double dparameter[MODEL_VARIABLE_COUNT];
    size_t i;
    int k, p, any_parameter = 0;
    if (rejected(c, f)) return fmi2Error;
    d = &c->data;
    if ((nUnknown > 0 && (vUnknown_ref == NULL || dvUnknown == NULL)) ||
        (nKnown > 0 && (vKnown_ref == NULL || dvKnown == NULL))) {
        log_error(c, f, "NULL array");
        return fmi2Error;
    }
    memset(dknown, 0, sizeof(dknown));
    memset(dparameter, 0, sizeof(dparameter));
    for (i = 0; i < nKnown; i++) {
        const int col = model_known_column(vKnown_ref[i]);
        const ModelVariable *parameter = real_parameter(vKnown_ref[i]);
        const char *name = real_name(vKnown_ref[i]);
        if (col < 0 && parameter == NULL) {
            char inputs[MESSAGE_SIZE / 2];
            const int n = name_list(is_analytic_input, inputs, sizeof(inputs));
            log_error(c, f, "%s is not a known (%s%sa state, or a parameter in "
                      "Initialization Mode)", name ? name : "unknown value reference",
                      inputs, n > 0 ? ", " : "");
            return fmi2Error;
        }
        if (col < 0 && c->state != ST_INITIALIZATION) {
            log_error(c, f, "%s is a fixed parameter, a known only in Initialization Mode "
                      "(state '%s')", name, state_name(c->state));
            return fmi2Error;
        }
        if (!isfinite(dvKnown[i])) {
            log_error(c, f, "seed for %s is not finite", name);
            return fmi2Error;
        }
        if (col >= 0) {
            dknown[col] += dvKnown[i];
        } else {
            dparameter[parameter - model_variables] += dvKnown[i];
            any_parameter = 1;
        }
    }
    for (i = 0; i < nUnknown; i++) {
        if (!is_unknown(vUnknown_ref[i])) {
            const char *name = real_name(vUnknown_ref[i]);
            log_error(c, f, "%s is not an unknown (a state, derivative or output)",
                      name ? name : "unknown value reference");
            return fmi2Error;
        }
    }
    if (model_linearize(d, &lin, message, sizeof(message))) {
        log_error(c, f, "%s", message);
        return fmi2Error;
    }
    for (i = 0; i < nUnknown; i++) {
        const double *row = model_directional_row(&lin, vUnknown_ref[i]);
        double sum = 0.0;
        if (row == NULL) {
            log_error(c, f, "no partial derivatives of %s", real_name(vUnknown_ref[i]));
            return fmi2Error;
        }
        for (k = 0; k < MODEL_KNOWN_COUNT; k++) sum += row[k] * dknown[k];
        dvUnknown[i] = sum;
    }
    if (any_parameter) {
        for (p = 0; p < MODEL_VARIABLE_COUNT; p++) {
            if (dparameter[p] == 0.0) continue;
            for (i = 0; i < nUnknown; i++) {
                double partial;
                if (parameter_partial(d, model_variables[p].vr, vUnknown_ref[i], &partial,
                                      message, sizeof(message))) {
                    log_error(c, f, "%s", message);
                    return fmi2Error;
                }
                dvUnknown[i] += partial * dparameter[p];
            }
        }
    }
    for (i = 0; i < nUnknown; i++)
        if (non_finite_output(c, f, real_name(vUnknown_ref[i]), dvUnknown[i])) return fmi2Error;
    return fmi2OK;
}

/* ---- Model Exchange ---------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_EnterEventMode)) return fmi2Error;
    c->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component component, fmi2EventInfo *eventInfo) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE], event[MESSAGE_SIZE];
    int states_changed = 0;
    if (rejected(c, FN_NewDiscreteStates)) return fmi2Error;
    if (eventInfo == NULL) {
        log_error(c, FN_NewDiscreteStates, "NULL eventInfo");
        return fmi2Error;
    }
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    if (model_event_update(&c->data, &states_changed, event, sizeof(event), message,
                           sizeof(message))) {
        log_error(c, FN_NewDiscreteStates, "%s", message);
        return fmi2Error;
    }
    if (states_changed) eventInfo->valuesOfContinuousStatesChanged = fmi2True;
    log_event(c, event);
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_EnterContinuousTimeMode)) return fmi2Error;
    c->state = ST_CONTINUOUS_TIME;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component component,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    Instance *c = (Instance *)component;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (rejected(c, FN_CompletedIntegratorStep)) return fmi2Error;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        log_error(c, FN_CompletedIntegratorStep, "NULL output argument");
        return fmi2Error;
    }
    *enterEventMode = model_step_event(&c->data) ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component component, fmi2Real time) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_SetTime)) return fmi2Error;
    if (!isfinite(time)) {
        log_error(c, FN_SetTime, "time must be finite, got %g", time);
        return fmi2Error;
    }
    c->data.time = time;
    return fmi2OK;
}

static int check_nx(Instance *c, Function f, size_t nx, const void *array) {
    if (nx != NX || array == NULL) {
        log_error(c, f, "expected %d states, got %lu%s", NX, (unsigned long)nx,
                  array == NULL ? " (NULL array)" : "");
        return 1;
    }
    return 0;
}

fmi2Status fmi2SetContinuousStates(fmi2Component component, const fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_SetContinuousStates)) return fmi2Error;
    if (check_nx(c, FN_SetContinuousStates, nx, x)) return fmi2Error;
    if (model_set_continuous_states(&c->data, x, message, sizeof(message))) {
        log_error(c, FN_SetContinuousStates, "%s", message);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component component, fmi2Real derivatives[], size_t nx) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_GetDerivatives)) return fmi2Error;
    if (check_nx(c, FN_GetDerivatives, nx, derivatives)) return fmi2Error;
    if (model_get_derivatives(&c->data, derivatives)) {
        log_error(c, FN_GetDerivatives, "undefined at t = %g s (non-finite state)",
                  c->data.time);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component component, fmi2Real eventIndicators[],
                                  size_t ni) {
    Instance *c = (Instance *)component;
    char name[32];
    int i;
    if (rejected(c, FN_GetEventIndicators)) return fmi2Error;
    if (ni != NZ || eventIndicators == NULL) {
        log_error(c, FN_GetEventIndicators, "expected %d indicators, got %lu", NZ,
                  (unsigned long)ni);
        return fmi2Error;
    }
    model_get_event_indicators(&c->data, eventIndicators);
    for (i = 0; i < NZ; i++) {
        snprintf(name, sizeof(name), "event indicator z%d", i);
        if (non_finite_output(c, FN_GetEventIndicators, name, eventIndicators[i]))
            return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component component, fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_GetContinuousStates)) return fmi2Error;
    if (check_nx(c, FN_GetContinuousStates, nx, x)) return fmi2Error;
    model_get_continuous_states(&c->data, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component component, fmi2Real x_nominal[],
                                             size_t nx) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_GetNominalsOfContinuousStates)) return fmi2Error;
    if (check_nx(c, FN_GetNominalsOfContinuousStates, nx, x_nominal)) return fmi2Error;
    model_get_nominals(&c->data, x_nominal);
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
    if (rejected(c, FN_SetRealInputDerivatives)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    log_error(c, FN_SetRealInputDerivatives, "not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

/* First time derivatives of the Real outputs at the current communication point, with the
 * input held (maxOutputDerivativeOrder=1), as the model gives them. */
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component component, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    const Function f = FN_GetRealOutputDerivatives;
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    ModelRates rates;
    size_t i;
    if (rejected(c, f)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL || order == NULL || value == NULL) {
        log_error(c, f, "NULL array");
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = typed_variable(vr[i], MODEL_REAL);
        if (v == NULL || v->causality != CAUSALITY_OUTPUT) {
            log_error(c, f, "%s is not a Real output",
                      v != NULL ? v->name : "unknown value reference");
            return fmi2Error;
        }
        if (order[i] != 1) {
            log_error(c, f, "order %d of %s not available (maxOutputDerivativeOrder=1)",
                      (int)order[i], v->name);
            return fmi2Error;
        }
    }
    if (model_output_rates(&c->data, &rates, message, sizeof(message))) {
        log_error(c, f, "%s", message);
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        const double v = model_output_derivative(&c->data, &rates, vr[i]);
        if (non_finite_output(c, f, real_name(vr[i]), v)) return fmi2Error;
        value[i] = v;
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE], event[MESSAGE_SIZE];
    double mismatch, t_end;
    ModelData work;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (rejected(c, FN_DoStep)) return fmi2Error;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        log_error(c, FN_DoStep, "communicationStepSize must be positive and finite, got %g",
                  communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(currentCommunicationPoint)) {
        log_error(c, FN_DoStep, "currentCommunicationPoint must be finite, got %g",
                  currentCommunicationPoint);
        return fmi2Error;
    }
    /* accept a communication point within time_slack of the FMU's time */
    mismatch = fabs(currentCommunicationPoint - c->data.time);
    if (mismatch > time_slack(c->data.time)) {
        log_error(c, FN_DoStep, "currentCommunicationPoint %.17g s differs from the FMU's "
                  "time %.17g s", currentCommunicationPoint, c->data.time);
        return fmi2Error;
    }
    t_end = currentCommunicationPoint + communicationStepSize;
    if (c->stop_time_defined && t_end > c->stop_time + time_slack(c->stop_time)) {
        /* FMI 2.0, fmi2SetupExperiment: computing past a defined stopTime is an error */
        log_error(c, FN_DoStep, "the step to %.17g s goes past stopTime %.17g s", t_end,
                  c->stop_time);
        return fmi2Error;
    }
    /* step a copy: a failure leaves the FMU at the last communication point
     * (fmi2LastSuccessfulTime), not half-way through a step */
    work = c->data;
    work.time = currentCommunicationPoint;
    if (model_do_step(&work, t_end, event, sizeof(event), message, sizeof(message))) {
        log_error(c, FN_DoStep, "%s", message);
        c->state = ST_ERROR;
        return fmi2Error;
    }
    c->data = work;
    log_event(c, event);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component component) {
    Instance *c = (Instance *)component;
    if (rejected(c, FN_CancelStep)) return fmi2Error;
    log_error(c, FN_CancelStep, "fmi2DoStep never returns fmi2Pending "
              "(canRunAsynchronuously=false), there is no step to cancel");
    return fmi2Error;
}

/* The status inquiries (CS). Only fmi2LastSuccessfulTime and fmi2Terminated exist for this
 * FMU; any other kind gives fmi2Discard ("not available"), as the Reference FMUs do. */
static int status_call_rejected(Instance *c, Function f, const void *value) {
    if (rejected(c, f)) return 1;
    if (value == NULL) {
        log_error(c, f, "NULL value pointer");
        return 1;
    }
    return 0;
}

static fmi2Status status_not_available(Instance *c, Function f, fmi2StatusKind s) {
    log_error(c, f, "status kind %d not available (fmi2DoStep never returns fmi2Pending or "
              "fmi2Discard)", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component component, const fmi2StatusKind s, fmi2Status *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, FN_GetStatus, value)) return fmi2Error;
    return status_not_available(c, FN_GetStatus, s);
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, FN_GetRealStatus, value)) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return status_not_available(c, FN_GetRealStatus, s);
    *value = c->data.time; /* a failed step leaves the time at its start */
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Integer *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, FN_GetIntegerStatus, value)) return fmi2Error;
    return status_not_available(c, FN_GetIntegerStatus, s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s,
                                fmi2Boolean *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, FN_GetBooleanStatus, value)) return fmi2Error;
    if (s != fmi2Terminated) return status_not_available(c, FN_GetBooleanStatus, s);
    *value = fmi2False; /* the model never asks to end the simulation */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component component, const fmi2StatusKind s,
                               fmi2String *value) {
    Instance *c = (Instance *)component;
    if (status_call_rejected(c, FN_GetStringStatus, value)) return fmi2Error;
    return status_not_available(c, FN_GetStringStatus, s);
}
