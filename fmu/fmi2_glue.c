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
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#include "config.h"
#include "glue_common.h"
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
    /* the FMU states this instance handed out and has not freed yet (glue_common.h) */
    GlueStates states;
} Instance;

static double time_slack(double t) { return GLUE_TIME_SLACK(t); }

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
    char message[MESSAGE_SIZE];
    if (!glue_non_finite_output(name, value, c->data.time, message, sizeof(message))) return 0;
    log_error(c, f, "%s", message);
    return 1;
}

/* The model's warning after a change of its inputs or parameters (once per instance). */
static void check_inputs(Instance *c) {
    char message[MESSAGE_SIZE];
    if (model_input_warning(&c->data, message, sizeof(message))) log_warning(c, message);
}

/* Settable in the current state as far as initialization goes: after the end of
 * initialization only inputs and tunable parameters are (glue_set_rejected). */
static int initialized(const Instance *c) {
    return !(c->state & (ST_INSTANTIATED | ST_INITIALIZATION));
}

/* Log a failed shared-glue call of function f (its message) and return fmi2Error. */
static fmi2Status failed(Instance *c, Function f, const char *message) {
    log_error(c, f, "%s", message);
    return fmi2Error;
}

/* ---- common functions -------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

/* The categories as glue_log_categories switches them (FMI 2.0: with nCategories = 0 the
 * switch applies to all categories). */
fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_SetDebugLogging)) return fmi2Error;
    if (glue_log_categories(loggingOn ? 1 : 0, nCategories, categories, &c->log_events,
                            &c->log_warnings, message, sizeof(message)))
        return failed(c, FN_SetDebugLogging, message);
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
    c->states.allocate = functions->allocateMemory;
    c->states.release = functions->freeMemory;
    c->states.instance_name = c->instance_name;
    model_set_defaults(&c->data);
    return (fmi2Component)c;
}

void fmi2FreeInstance(fmi2Component component) {
    Instance *c = (Instance *)component;
    fmi2CallbackFreeMemory free_memory;
    if (c == NULL) return;
    free_memory = c->functions.freeMemory;
    /* "frees all the allocated memory": FMU states the importer did not free go too */
    glue_free_all_states(&c->states);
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
    if (rejected(c, FN_GetReal)) return fmi2Error;
    if (null_arrays(c, FN_GetReal, nvr, vr, value)) return fmi2Error;
    if (glue_get_reals(&c->data, vr, nvr, value, "Real", message, sizeof(message)))
        return failed(c, FN_GetReal, message);
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_GetInteger)) return fmi2Error;
    if (null_arrays(c, FN_GetInteger, nvr, vr, value)) return fmi2Error;
    if (glue_get_integers(&c->data, vr, nvr, value, "Integer", message, sizeof(message)))
        return failed(c, FN_GetInteger, message);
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
        if (glue_typed_variable(vr[i], MODEL_BOOLEAN) == NULL) {
            log_error(c, FN_GetBoolean, "unknown Boolean value reference %u",
                      (unsigned int)vr[i]);
            return fmi2Error;
        }
        if (model_get_boolean(&c->data, vr[i], &v, message, sizeof(message)))
            return failed(c, FN_GetBoolean, message);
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
    if (rejected(c, FN_SetReal)) return fmi2Error;
    if (null_arrays(c, FN_SetReal, nvr, vr, value)) return fmi2Error;
    if (glue_set_reals(&c->data, vr, nvr, value, "Real", initialized(c), state_name(c->state),
                       message, sizeof(message)))
        return failed(c, FN_SetReal, message);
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
    if (glue_check_set_integers(vr, nvr, "Integer", initialized(c), state_name(c->state),
                                message, sizeof(message)))
        return failed(c, FN_SetInteger, message);
    for (i = 0; i < nvr; i++)
        if (model_set_integer(&c->data, vr[i], value[i], message, sizeof(message)))
            return failed(c, FN_SetInteger, message);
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
    if (glue_check_set_booleans(vr, nvr, "Boolean", initialized(c), state_name(c->state),
                                message, sizeof(message)))
        return failed(c, FN_SetBoolean, message);
    for (i = 0; i < nvr; i++)
        if (model_set_boolean(&c->data, vr[i], value[i] ? 1 : 0, message, sizeof(message)))
            return failed(c, FN_SetBoolean, message);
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
static GlueSavedState *saved_state(Instance *c, Function f, fmi2FMUstate FMUstate) {
    char message[MESSAGE_SIZE];
    GlueSavedState *saved = glue_find_state(&c->states, FMUstate, message, sizeof(message));
    if (saved == NULL) log_error(c, f, "%s", message);
    return saved;
}

/* Copy data into *FMUstate: overwrite the importer's state of ours if it hands one back,
 * otherwise allocate a new one (fmi2GetFMUstate and fmi2DeSerializeFMUstate alike). */
static fmi2Status store_state(Instance *c, Function f, fmi2FMUstate *FMUstate,
                              const ModelData *data) {
    char message[MESSAGE_SIZE];
    if (glue_store_state(&c->states, FMUstate, data, message, sizeof(message)))
        return failed(c, f, message);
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
    const GlueSavedState *saved;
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
    GlueSavedState *saved;
    if (rejected(c, FN_FreeFMUstate)) return fmi2Error;
    if (FMUstate == NULL) {
        log_error(c, FN_FreeFMUstate, "NULL FMUstate pointer");
        return fmi2Error;
    }
    if (*FMUstate == NULL) return fmi2OK; /* nothing to free */
    saved = saved_state(c, FN_FreeFMUstate, *FMUstate);
    if (saved == NULL) return fmi2Error;
    glue_free_state(&c->states, saved);
    *FMUstate = NULL;
    return fmi2OK;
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
    *size = GLUE_SERIAL_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    const GlueSavedState *saved;
    if (rejected(c, FN_SerializeFMUstate)) return fmi2Error;
    saved = saved_state(c, FN_SerializeFMUstate, FMUstate);
    if (saved == NULL) return fmi2Error;
    if (glue_serialize(&saved->data, (unsigned char *)serializedState, size, message,
                       sizeof(message)))
        return failed(c, FN_SerializeFMUstate, message);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    ModelData data;
    if (rejected(c, FN_DeSerializeFMUstate)) return fmi2Error;
    if (serializedState == NULL || FMUstate == NULL) {
        log_error(c, FN_DeSerializeFMUstate, "NULL buffer or FMUstate pointer");
        return fmi2Error;
    }
    if (glue_deserialize((const unsigned char *)serializedState, size, &data, message,
                         sizeof(message)))
        return failed(c, FN_DeSerializeFMUstate, message);
    return store_state(c, FN_DeSerializeFMUstate, FMUstate, &data);
}

/* ---- directional derivatives -------------------------------------------------------------- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component component,
                                        const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    const Function f = FN_GetDirectionalDerivative;
    Instance *c = (Instance *)component;
    char message[MESSAGE_SIZE];
    if (rejected(c, f)) return fmi2Error;
    if ((nUnknown > 0 && (vUnknown_ref == NULL || dvUnknown == NULL)) ||
        (nKnown > 0 && (vKnown_ref == NULL || dvKnown == NULL))) {
        log_error(c, f, "NULL array");
        return fmi2Error;
    }
    if (glue_directional(&c->data, c->state == ST_INITIALIZATION, state_name(c->state),
                         vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown,
                         message, sizeof(message)))
        return failed(c, f, message);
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
    if (rejected(c, f)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL || order == NULL || value == NULL) {
        log_error(c, f, "NULL array");
        return fmi2Error;
    }
    if (glue_output_derivatives(&c->data, vr, nvr, order, value, message, sizeof(message)))
        return failed(c, f, message);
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
