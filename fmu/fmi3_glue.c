/* FMI 3.0 glue: instances, the state machine, get/set, Model Exchange and Co-Simulation entry
 * points, FMU state get/set/serialize, directional and adjoint derivatives and logging.
 *
 * The FMI 3.0 counterpart of fmi2_glue.c, over the same model hooks (model.h) and the same
 * generated variable table (model_variables.h); what is the same in both versions (the
 * variable table's rules, the get/set loops, the FMU-state list and its serialized form,
 * the partial derivatives, the log categories) is in glue_common.c. This file knows nothing
 * about the robot, and there is no global mutable state.
 *
 * FMI 3.0 adds to the model of FMI 2.0 the independent variable (MODEL_TIME_VR, the FMU's
 * time) and the event indicators as variables (MODEL_EVENT_INDICATOR_VR0 + i), which the glue
 * serves from ModelData's time and the model_get_event_indicators hook. In Co-Simulation the
 * grasp is a state event the importer may handle (eventModeUsed and earlyReturnAllowed: the
 * step returns at the located event, before the grasp, and fmi3UpdateDiscreteStates applies
 * it) or see (earlyReturnAllowed alone: the step returns right after the grasp); otherwise it
 * is handled inside the step as in FMI 2.0 (fmu/README.md says why).
 *
 * Errors: every rejected call returns fmi3Error and logs one message (category
 * logStatusError) naming the function and the culprit. Argument errors leave the instance as
 * it was; a failure of the model inside fmi3DoStep puts the instance into the error state. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#include "config.h"
#include "glue_common.h"
#include "model.h"

/* States of the FMI 3.0 state machine that this FMU can be in, as bit masks. (No structural
 * parameters and no clocks: Configuration, Reconfiguration, Clock Activation and Intermediate
 * Update Mode never happen.) */
enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INITIALIZATION = 1 << 1,
    ST_EVENT = 1 << 2,           /* ME, and CS with eventModeUsed */
    ST_CONTINUOUS_TIME = 1 << 3, /* ME */
    ST_STEP = 1 << 4,            /* CS */
    ST_TERMINATED = 1 << 5,
    ST_ERROR = 1 << 6
};
#define ST_ANY 0x7F
#define ST_NONE 0 /* a function this FMU never allows (nothing to do in any state) */
#define ST_INITIALIZED (ST_EVENT | ST_CONTINUOUS_TIME | ST_STEP)
#define ST_READABLE (ST_INITIALIZATION | ST_INITIALIZED | ST_TERMINATED | ST_ERROR)
#define ST_SETTABLE (ST_ANY & ~(ST_TERMINATED | ST_ERROR))

/* The interface a function belongs to. */
enum { FOR_ALL, FOR_ME, FOR_CS, FOR_SE };
enum { INTERFACE_ME, INTERFACE_CS };

/* Every FMI 3.0 function with an instance: its name (without the fmi3 prefix), the interface
 * and the states it is allowed in (the FMI 3.0 state machine; the deliberate leniencies are
 * in fmu/README.md). Each entry gives an identifier FN_<name>, and the logged name
 * "fmi3<name>" comes from here alone. The instantiate functions have no state to check. */
#define FMI3_FUNCTIONS(X)                                                 \
    X(SetDebugLogging, FOR_ALL, ST_ANY)                                   \
    X(InstantiateModelExchange, FOR_ALL, ST_NONE)                         \
    X(InstantiateCoSimulation, FOR_ALL, ST_NONE)                          \
    X(InstantiateScheduledExecution, FOR_ALL, ST_NONE)                    \
    X(EnterInitializationMode, FOR_ALL, ST_INSTANTIATED)                  \
    X(ExitInitializationMode, FOR_ALL, ST_INITIALIZATION)                 \
    X(EnterEventMode, FOR_ALL, ST_EVENT | ST_CONTINUOUS_TIME | ST_STEP)   \
    X(Terminate, FOR_ALL, ST_INITIALIZED)                                 \
    X(Reset, FOR_ALL, ST_ANY)                                             \
    X(GetFloat32, FOR_ALL, ST_READABLE)                                   \
    X(GetFloat64, FOR_ALL, ST_READABLE)                                   \
    X(GetInt8, FOR_ALL, ST_READABLE)                                      \
    X(GetUInt8, FOR_ALL, ST_READABLE)                                     \
    X(GetInt16, FOR_ALL, ST_READABLE)                                     \
    X(GetUInt16, FOR_ALL, ST_READABLE)                                    \
    X(GetInt32, FOR_ALL, ST_READABLE)                                     \
    X(GetUInt32, FOR_ALL, ST_READABLE)                                    \
    X(GetInt64, FOR_ALL, ST_READABLE)                                     \
    X(GetUInt64, FOR_ALL, ST_READABLE)                                    \
    X(GetBoolean, FOR_ALL, ST_READABLE)                                   \
    X(GetString, FOR_ALL, ST_READABLE)                                    \
    X(GetBinary, FOR_ALL, ST_READABLE)                                    \
    X(GetClock, FOR_ALL, ST_READABLE)                                     \
    X(SetFloat32, FOR_ALL, ST_SETTABLE)                                   \
    X(SetFloat64, FOR_ALL, ST_SETTABLE)                                   \
    X(SetInt8, FOR_ALL, ST_SETTABLE)                                      \
    X(SetUInt8, FOR_ALL, ST_SETTABLE)                                     \
    X(SetInt16, FOR_ALL, ST_SETTABLE)                                     \
    X(SetUInt16, FOR_ALL, ST_SETTABLE)                                    \
    X(SetInt32, FOR_ALL, ST_SETTABLE)                                     \
    X(SetUInt32, FOR_ALL, ST_SETTABLE)                                    \
    X(SetInt64, FOR_ALL, ST_SETTABLE)                                     \
    X(SetUInt64, FOR_ALL, ST_SETTABLE)                                    \
    X(SetBoolean, FOR_ALL, ST_SETTABLE)                                   \
    X(SetString, FOR_ALL, ST_SETTABLE)                                    \
    X(SetBinary, FOR_ALL, ST_SETTABLE)                                    \
    X(SetClock, FOR_ALL, ST_SETTABLE)                                     \
    X(GetNumberOfVariableDependencies, FOR_ALL, ST_ANY)                   \
    X(GetVariableDependencies, FOR_ALL, ST_ANY)                           \
    X(GetFMUState, FOR_ALL, ST_ANY)                                       \
    X(SetFMUState, FOR_ALL, ST_ANY)                                       \
    X(FreeFMUState, FOR_ALL, ST_ANY)                                      \
    X(SerializedFMUStateSize, FOR_ALL, ST_ANY)                            \
    X(SerializeFMUState, FOR_ALL, ST_ANY)                                 \
    X(DeserializeFMUState, FOR_ALL, ST_ANY)                               \
    X(GetDirectionalDerivative, FOR_ALL, ST_READABLE)                     \
    X(GetAdjointDerivative, FOR_ALL, ST_READABLE)                         \
    X(EnterConfigurationMode, FOR_ALL, ST_INSTANTIATED | ST_EVENT | ST_STEP) \
    X(ExitConfigurationMode, FOR_ALL, ST_NONE)                            \
    X(GetIntervalDecimal, FOR_ALL, ST_ANY)                                \
    X(GetIntervalFraction, FOR_ALL, ST_ANY)                               \
    X(GetShiftDecimal, FOR_ALL, ST_ANY)                                   \
    X(GetShiftFraction, FOR_ALL, ST_ANY)                                  \
    X(SetIntervalDecimal, FOR_ALL, ST_ANY)                                \
    X(SetIntervalFraction, FOR_ALL, ST_ANY)                               \
    X(SetShiftDecimal, FOR_ALL, ST_ANY)                                   \
    X(SetShiftFraction, FOR_ALL, ST_ANY)                                  \
    X(EvaluateDiscreteStates, FOR_ALL, ST_EVENT)                          \
    X(UpdateDiscreteStates, FOR_ALL, ST_EVENT)                            \
    X(EnterContinuousTimeMode, FOR_ME, ST_EVENT)                          \
    X(CompletedIntegratorStep, FOR_ME, ST_CONTINUOUS_TIME)                \
    X(SetTime, FOR_ME, ST_EVENT | ST_CONTINUOUS_TIME)                     \
    X(SetContinuousStates, FOR_ME, ST_CONTINUOUS_TIME)                    \
    X(GetContinuousStateDerivatives, FOR_ME, ST_READABLE)                 \
    X(GetEventIndicators, FOR_ME, ST_READABLE)                            \
    X(GetContinuousStates, FOR_ME, ST_READABLE)                           \
    X(GetNominalsOfContinuousStates, FOR_ME, ST_ANY)                      \
    X(GetNumberOfEventIndicators, FOR_ME, ST_ANY)                         \
    X(GetNumberOfContinuousStates, FOR_ME, ST_ANY)                        \
    X(EnterStepMode, FOR_CS, ST_EVENT)                                    \
    X(GetOutputDerivatives, FOR_CS, ST_INITIALIZED | ST_TERMINATED | ST_ERROR) \
    X(DoStep, FOR_CS, ST_STEP)                                            \
    X(ActivateModelPartition, FOR_SE, ST_ANY)

#define FUNCTION_ID(name, interface, states) FN_##name,
typedef enum { FMI3_FUNCTIONS(FUNCTION_ID) FUNCTION_COUNT } Function;
#undef FUNCTION_ID

typedef struct {
    const char *name;
    int interface;
    int allowed_states;
} FunctionInfo;

#define FUNCTION_INFO(name, interface, states) {"fmi3" #name, interface, states},
static const FunctionInfo FUNCTIONS[FUNCTION_COUNT] = {FMI3_FUNCTIONS(FUNCTION_INFO)};
#undef FUNCTION_INFO

#define MESSAGE_SIZE 512

typedef struct {
    ModelData data;
    int type; /* INTERFACE_ME or INTERFACE_CS */
    int state;
    char *instance_name;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback logger;
    int log_events;   /* category logEvents enabled */
    int log_warnings; /* category logStatusWarning enabled */
    /* CS: the importer handles events (Event Mode) / accepts an early return */
    int event_mode_used, early_return_allowed;
    /* fmi3EnterInitializationMode's stop time: fmi3DoStep must not compute past it */
    int stop_time_defined;
    double stop_time;
    /* the FMU states this instance handed out and has not freed yet (glue_common.h) */
    GlueStates states;
} Instance;

/* ---- logging ----------------------------------------------------------------------------- */

/* FMI 3.0's logger takes the message as it is (no printf format, nothing to escape). */
static void log_message(const Instance *c, fmi3Status status, const char *category,
                        const char *format, ...) {
    char text[MESSAGE_SIZE];
    va_list args;
    if (c == NULL || c->logger == NULL) return;
    va_start(args, format);
    vsnprintf(text, sizeof(text), format, args);
    va_end(args);
    c->logger(c->environment, status, category, text);
}

/* An error of the FMI function f: "fmi3<name>: <text>". Errors are always logged: the message
 * is the only explanation an importer gets of an fmi3Error. */
static void log_error(const Instance *c, Function f, const char *format, ...) {
    char text[MESSAGE_SIZE];
    va_list args;
    if (c == NULL || c->logger == NULL) return;
    va_start(args, format);
    vsnprintf(text, sizeof(text), format, args);
    va_end(args);
    log_message(c, fmi3Error, "logStatusError", "%s: %s", FUNCTIONS[f].name, text);
}

/* Log a failed shared-glue call of function f (its message) and return fmi3Error. */
static fmi3Status failed(Instance *c, Function f, const char *message) {
    log_error(c, f, "%s", message);
    return fmi3Error;
}

static void log_event(const Instance *c, const char *text) {
    if (c->log_events && text[0] != '\0') log_message(c, fmi3OK, "logEvents", "%s", text);
}

static const char *state_name(int state) {
    switch (state) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INITIALIZATION: return "initialization mode";
    case ST_EVENT: return "event mode";
    case ST_CONTINUOUS_TIME: return "continuous-time mode";
    case ST_STEP: return "step mode";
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
    if ((info->interface == FOR_ME && c->type != INTERFACE_ME) ||
        (info->interface == FOR_CS && c->type != INTERFACE_CS) || info->interface == FOR_SE) {
        log_error(c, f, "only for %s instances",
                  info->interface == FOR_ME
                      ? "Model Exchange"
                      : (info->interface == FOR_CS ? "Co-Simulation" : "Scheduled Execution"));
        return 1;
    }
    if (!(c->state & info->allowed_states)) {
        log_error(c, f, "not allowed in state '%s'", state_name(c->state));
        return 1;
    }
    return 0;
}

/* The arrays of a get/set: not NULL when there are values, one value per value reference
 * (every variable of this FMU is a scalar). */
static int bad_arrays(Instance *c, Function f, size_t nvr, const void *vr, const void *values,
                      size_t n_values) {
    if (nvr > 0 && (vr == NULL || values == NULL)) {
        log_error(c, f, "NULL value reference or value array");
        return 1;
    }
    if (n_values != nvr) {
        log_error(c, f, "%lu values for %lu value references (the variables are scalars)",
                  (unsigned long)n_values, (unsigned long)nvr);
        return 1;
    }
    return 0;
}

/* The model's warning after a change of its inputs or parameters (once per instance). */
static void check_inputs(Instance *c) {
    char message[MESSAGE_SIZE];
    if (model_input_warning(&c->data, message, sizeof(message)) && c->log_warnings)
        log_message(c, fmi3Warning, "logStatusWarning", "%s", message);
}

static int initialized(const Instance *c) {
    return !(c->state & (ST_INSTANTIATED | ST_INITIALIZATION));
}

/* The FMI 3.0-only variables: the independent variable and the event indicators. */
static int event_indicator_index(fmi3ValueReference vr) {
    return vr >= MODEL_EVENT_INDICATOR_VR0 && vr < MODEL_EVENT_INDICATOR_VR0 + NZ
               ? (int)(vr - MODEL_EVENT_INDICATOR_VR0)
               : -1;
}

/* ---- common functions -------------------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn,
                               size_t nCategories, const fmi3String categories[]) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_SetDebugLogging)) return fmi3Error;
    if (glue_log_categories(loggingOn ? 1 : 0, nCategories, categories, &c->log_events,
                            &c->log_warnings, message, sizeof(message)))
        return failed(c, FN_SetDebugLogging, message);
    return fmi3OK;
}

static fmi3Instance instantiate(Function f, int type, fmi3String instanceName,
                                fmi3String instantiationToken, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logger) {
    Instance *c;
    Instance probe; /* lets us log through the importer's logger before allocating */
    memset(&probe, 0, sizeof(probe));
    probe.environment = environment;
    probe.logger = logger;
    probe.instance_name = (char *)(instanceName ? instanceName : "?");
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_error(&probe, f, "missing instance name");
        return NULL;
    }
    if (instantiationToken == NULL || strcmp(instantiationToken, MODEL_GUID) != 0) {
        log_error(&probe, f, "instantiationToken '%s' does not match %s",
                  instantiationToken ? instantiationToken : "(null)", MODEL_GUID);
        return NULL;
    }
    c = (Instance *)calloc(1, sizeof(Instance));
    if (c == NULL) {
        log_error(&probe, f, "out of memory");
        return NULL;
    }
    c->instance_name = (char *)calloc(strlen(instanceName) + 1, 1);
    if (c->instance_name == NULL) {
        free(c);
        log_error(&probe, f, "out of memory");
        return NULL;
    }
    strcpy(c->instance_name, instanceName);
    c->environment = environment;
    c->logger = logger;
    c->type = type;
    c->log_events = loggingOn ? 1 : 0;
    c->log_warnings = 1; /* warnings are worth a word even without debug logging */
    c->state = ST_INSTANTIATED;
    c->states.allocate = calloc;
    c->states.release = free;
    c->states.instance_name = c->instance_name;
    model_set_defaults(&c->data);
    return (fmi3Instance)c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName,
                                          fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath; /* the model needs no resources */
    (void)visible;
    return instantiate(FN_InstantiateModelExchange, INTERFACE_ME, instanceName,
                       instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance *c;
    (void)resourcePath;
    (void)visible;
    (void)requiredIntermediateVariables; /* providesIntermediateUpdate=false: never called */
    (void)intermediateUpdate;
    c = (Instance *)instantiate(FN_InstantiateCoSimulation, INTERFACE_CS, instanceName,
                                instantiationToken, loggingOn, instanceEnvironment,
                                logMessage);
    if (c == NULL) return NULL;
    if (nRequiredIntermediateVariables > 0) {
        log_error(c, FN_InstantiateCoSimulation, "%lu required intermediate variables, but "
                  "the FMU provides no intermediate update (providesIntermediateUpdate=false)",
                  (unsigned long)nRequiredIntermediateVariables);
        fmi3FreeInstance(c);
        return NULL;
    }
    c->event_mode_used = eventModeUsed ? 1 : 0;
    c->early_return_allowed = earlyReturnAllowed ? 1 : 0;
    return (fmi3Instance)c;
}

/* Not declared in modelDescription.xml (no clocks, no model partitions). */
fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    Instance probe;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    memset(&probe, 0, sizeof(probe));
    probe.environment = instanceEnvironment;
    probe.logger = logMessage;
    probe.instance_name = (char *)(instanceName ? instanceName : "?");
    log_error(&probe, FN_InstantiateScheduledExecution, "the FMU has no Scheduled Execution "
              "interface (Model Exchange and Co-Simulation only)");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (c == NULL) return;
    /* FMU states the importer did not free go too */
    glue_free_all_states(&c->states);
    free(c->instance_name);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *c = (Instance *)instance;
    /* The model's accuracy is its own parameter alone, so that results do not depend on what
     * an importer passes here. */
    (void)toleranceDefined;
    (void)tolerance;
    if (rejected(c, FN_EnterInitializationMode)) return fmi3Error;
    if (!isfinite(startTime)) {
        log_error(c, FN_EnterInitializationMode, "startTime must be finite, got %g", startTime);
        return fmi3Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        log_error(c, FN_EnterInitializationMode, "stopTime (%g) must be finite and not before "
                  "startTime (%g)", stopTime, startTime);
        return fmi3Error;
    }
    c->data.time = startTime;
    c->stop_time_defined = stopTimeDefined ? 1 : 0;
    c->stop_time = stopTime;
    c->state = ST_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_ExitInitializationMode)) return fmi3Error;
    if (model_exit_initialization(&c->data, message, sizeof(message)))
        return failed(c, FN_ExitInitializationMode, message);
    check_inputs(c);
    /* ME, and CS with eventModeUsed, go on in Event Mode; other CS instances in Step Mode */
    c->state = c->type == INTERFACE_ME || c->event_mode_used ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_EnterEventMode)) return fmi3Error;
    if (c->type == INTERFACE_CS && !c->event_mode_used) {
        log_error(c, FN_EnterEventMode, "the instance was created with eventModeUsed=false");
        return fmi3Error;
    }
    c->state = ST_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_Terminate)) return fmi3Error;
    c->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_Reset)) return fmi3Error;
    model_set_defaults(&c->data);
    c->stop_time_defined = 0;
    c->state = ST_INSTANTIATED;
    return fmi3OK;
}

/* ---- get/set ----------------------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    double z[NZ];
    size_t i;
    if (rejected(c, FN_GetFloat64)) return fmi3Error;
    if (bad_arrays(c, FN_GetFloat64, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        const fmi3ValueReference vr = valueReferences[i];
        const int k = event_indicator_index(vr);
        if (vr == MODEL_TIME_VR) {
            values[i] = c->data.time;
        } else if (k >= 0) {
            model_get_event_indicators(&c->data, z);
            values[i] = z[k];
            if (glue_non_finite_output("event indicator", z[k], c->data.time, message,
                                       sizeof(message)))
                return failed(c, FN_GetFloat64, message);
        } else if (glue_get_reals(&c->data, &valueReferences[i], 1, &values[i], "Float64",
                                  message, sizeof(message))) {
            return failed(c, FN_GetFloat64, message);
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[],
                          size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_SetFloat64)) return fmi3Error;
    if (bad_arrays(c, FN_SetFloat64, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == MODEL_TIME_VR) {
            log_error(c, FN_SetFloat64, "the independent variable (value reference %u) cannot "
                      "be set: the time comes with fmi3EnterInitializationMode, fmi3SetTime and "
                      "fmi3DoStep", (unsigned int)valueReferences[i]);
            return fmi3Error;
        }
        if (event_indicator_index(valueReferences[i]) >= 0) {
            log_error(c, FN_SetFloat64, "value reference %u is an event indicator "
                      "(calculated) and cannot be set", (unsigned int)valueReferences[i]);
            return fmi3Error;
        }
    }
    if (glue_set_reals(&c->data, valueReferences, nValueReferences, values, "Float64",
                       initialized(c), state_name(c->state), message, sizeof(message)))
        return failed(c, FN_SetFloat64, message);
    check_inputs(c);
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_GetInt32)) return fmi3Error;
    if (bad_arrays(c, FN_GetInt32, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    if (glue_get_integers(&c->data, valueReferences, nValueReferences, (int *)values, "Int32",
                          message, sizeof(message)))
        return failed(c, FN_GetInt32, message);
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_SetInt32)) return fmi3Error;
    if (bad_arrays(c, FN_SetInt32, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    if (glue_check_set_integers(valueReferences, nValueReferences, "Int32", initialized(c),
                                state_name(c->state), message, sizeof(message)))
        return failed(c, FN_SetInt32, message);
    for (i = 0; i < nValueReferences; i++)
        if (model_set_integer(&c->data, valueReferences[i], values[i], message, sizeof(message)))
            return failed(c, FN_SetInt32, message);
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_GetBoolean)) return fmi3Error;
    if (bad_arrays(c, FN_GetBoolean, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        int v;
        if (glue_typed_variable(valueReferences[i], MODEL_BOOLEAN) == NULL) {
            log_error(c, FN_GetBoolean, "unknown Boolean value reference %u",
                      (unsigned int)valueReferences[i]);
            return fmi3Error;
        }
        if (model_get_boolean(&c->data, valueReferences[i], &v, message, sizeof(message)))
            return failed(c, FN_GetBoolean, message);
        values[i] = v ? fmi3True : fmi3False;
    }
    return fmi3OK;
}

/* Boolean inputs are accepted in every mode but terminated and error (also ME continuous-time
 * mode): the model reads them at events and step ends. */
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    size_t i;
    if (rejected(c, FN_SetBoolean)) return fmi3Error;
    if (bad_arrays(c, FN_SetBoolean, nValueReferences, valueReferences, values, nValues))
        return fmi3Error;
    if (glue_check_set_booleans(valueReferences, nValueReferences, "Boolean", initialized(c),
                                state_name(c->state), message, sizeof(message)))
        return failed(c, FN_SetBoolean, message);
    for (i = 0; i < nValueReferences; i++)
        if (model_set_boolean(&c->data, valueReferences[i], values[i] ? 1 : 0, message,
                              sizeof(message)))
            return failed(c, FN_SetBoolean, message);
    return fmi3OK;
}

/* The types the model has no variables of: an empty call asks for nothing and succeeds, any
 * value reference is an error. */
static fmi3Status no_variables(Instance *c, Function f, const char *type_name,
                               const fmi3ValueReference vr[], size_t nvr, const void *values,
                               size_t n_values) {
    if (rejected(c, f)) return fmi3Error;
    if (bad_arrays(c, f, nvr, vr, values, n_values)) return fmi3Error;
    if (nvr > 0) {
        log_error(c, f, "the model has no %s variables (value reference %u)", type_name,
                  (unsigned int)vr[0]);
        return fmi3Error;
    }
    return fmi3OK;
}

#define NO_VARIABLES_OF_TYPE(Name, ValueType)                                               \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference vr[],         \
                             size_t nvr, ValueType values[], size_t nValues) {             \
        return no_variables((Instance *)instance, FN_Get##Name, #Name, vr, nvr, values,     \
                            nValues);                                                       \
    }                                                                                       \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference vr[],         \
                             size_t nvr, const ValueType values[], size_t nValues) {       \
        return no_variables((Instance *)instance, FN_Set##Name, #Name, vr, nvr, values,     \
                            nValues);                                                       \
    }

NO_VARIABLES_OF_TYPE(Float32, fmi3Float32)
NO_VARIABLES_OF_TYPE(Int8, fmi3Int8)
NO_VARIABLES_OF_TYPE(UInt8, fmi3UInt8)
NO_VARIABLES_OF_TYPE(Int16, fmi3Int16)
NO_VARIABLES_OF_TYPE(UInt16, fmi3UInt16)
NO_VARIABLES_OF_TYPE(UInt32, fmi3UInt32)
NO_VARIABLES_OF_TYPE(Int64, fmi3Int64)
NO_VARIABLES_OF_TYPE(UInt64, fmi3UInt64)
NO_VARIABLES_OF_TYPE(String, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
    (void)valueSizes;
    return no_variables((Instance *)instance, FN_GetBinary, "Binary", valueReferences,
                        nValueReferences, values, nValues);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)valueSizes;
    return no_variables((Instance *)instance, FN_SetBinary, "Binary", valueReferences,
                        nValueReferences, values, nValues);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
    return no_variables((Instance *)instance, FN_GetClock, "Clock", valueReferences,
                        nValueReferences, values, nValueReferences);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
    return no_variables((Instance *)instance, FN_SetClock, "Clock", valueReferences,
                        nValueReferences, values, nValueReferences);
}

/* ---- what this FMU does not provide ------------------------------------------------------ */

/* A function for a capability the model description does not declare: fmi3Error with a
 * message (after the common checks). */
static fmi3Status not_provided(Instance *c, Function f, const char *why) {
    if (rejected(c, f)) return fmi3Error;
    log_error(c, f, "%s", why);
    return fmi3Error;
}

#define NO_PER_ELEMENT_DEPENDENCIES                                                         \
    "not provided (providesPerElementDependencies=false; the dependencies are in "         \
    "modelDescription.xml's ModelStructure)"

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    return not_provided((Instance *)instance, FN_GetNumberOfVariableDependencies,
                        NO_PER_ELEMENT_DEPENDENCIES);
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return not_provided((Instance *)instance, FN_GetVariableDependencies,
                        NO_PER_ELEMENT_DEPENDENCIES);
}

#define NO_STRUCTURAL_PARAMETERS "the model has no structural parameters"
#define NO_CLOCKS "the model has no clocks"

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return not_provided((Instance *)instance, FN_EnterConfigurationMode,
                        NO_STRUCTURAL_PARAMETERS);
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return not_provided((Instance *)instance, FN_ExitConfigurationMode,
                        NO_STRUCTURAL_PARAMETERS);
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences, (void)nValueReferences, (void)intervals, (void)qualifiers;
    return not_provided((Instance *)instance, FN_GetIntervalDecimal, NO_CLOCKS);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    (void)qualifiers;
    return not_provided((Instance *)instance, FN_GetIntervalFraction, NO_CLOCKS);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences, (void)nValueReferences, (void)shifts;
    return not_provided((Instance *)instance, FN_GetShiftDecimal, NO_CLOCKS);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    return not_provided((Instance *)instance, FN_GetShiftFraction, NO_CLOCKS);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences, (void)nValueReferences, (void)intervals;
    return not_provided((Instance *)instance, FN_SetIntervalDecimal, NO_CLOCKS);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    return not_provided((Instance *)instance, FN_SetIntervalFraction, NO_CLOCKS);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences, (void)nValueReferences, (void)shifts;
    return not_provided((Instance *)instance, FN_SetShiftDecimal, NO_CLOCKS);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
    return not_provided((Instance *)instance, FN_SetShiftFraction, NO_CLOCKS);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return not_provided((Instance *)instance, FN_EvaluateDiscreteStates,
                        "not provided (providesEvaluateDiscreteStates=false)");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    return not_provided((Instance *)instance, FN_ActivateModelPartition, NO_CLOCKS);
}

/* ---- FMU state --------------------------------------------------------------------------- */

/* One of the instance's FMU states, or NULL (with a logged error) for a pointer that is not. */
static GlueSavedState *saved_state(Instance *c, Function f, fmi3FMUState FMUState) {
    char message[MESSAGE_SIZE];
    GlueSavedState *saved = glue_find_state(&c->states, FMUState, message, sizeof(message));
    if (saved == NULL) log_error(c, f, "%s", message);
    return saved;
}

static fmi3Status store_state(Instance *c, Function f, fmi3FMUState *FMUState,
                              const ModelData *data) {
    char message[MESSAGE_SIZE];
    if (glue_store_state(&c->states, FMUState, data, message, sizeof(message)))
        return failed(c, f, message);
    return fmi3OK;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_GetFMUState)) return fmi3Error;
    if (FMUState == NULL) {
        log_error(c, FN_GetFMUState, "NULL FMUState pointer");
        return fmi3Error;
    }
    return store_state(c, FN_GetFMUState, FMUState, &c->data);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *c = (Instance *)instance;
    const GlueSavedState *saved;
    if (rejected(c, FN_SetFMUState)) return fmi3Error;
    saved = saved_state(c, FN_SetFMUState, FMUState);
    if (saved == NULL) return fmi3Error;
    model_restore(&c->data, &saved->data);
    /* restoring a state saved before a failure is the way out of the error state */
    if (c->state == ST_ERROR) c->state = c->type == INTERFACE_ME ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *c = (Instance *)instance;
    GlueSavedState *saved;
    if (rejected(c, FN_FreeFMUState)) return fmi3Error;
    if (FMUState == NULL) {
        log_error(c, FN_FreeFMUState, "NULL FMUState pointer");
        return fmi3Error;
    }
    if (*FMUState == NULL) return fmi3OK; /* nothing to free */
    saved = saved_state(c, FN_FreeFMUState, *FMUState);
    if (saved == NULL) return fmi3Error;
    glue_free_state(&c->states, saved);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_SerializedFMUStateSize)) return fmi3Error;
    if (saved_state(c, FN_SerializedFMUStateSize, FMUState) == NULL) return fmi3Error;
    if (size == NULL) {
        log_error(c, FN_SerializedFMUStateSize, "NULL size");
        return fmi3Error;
    }
    *size = GLUE_SERIAL_SIZE;
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    const GlueSavedState *saved;
    if (rejected(c, FN_SerializeFMUState)) return fmi3Error;
    saved = saved_state(c, FN_SerializeFMUState, FMUState);
    if (saved == NULL) return fmi3Error;
    if (glue_serialize(&saved->data, serializedState, size, message, sizeof(message)))
        return failed(c, FN_SerializeFMUState, message);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    ModelData data;
    if (rejected(c, FN_DeserializeFMUState)) return fmi3Error;
    if (serializedState == NULL || FMUState == NULL) {
        log_error(c, FN_DeserializeFMUState, "NULL buffer or FMUState pointer");
        return fmi3Error;
    }
    if (glue_deserialize(serializedState, size, &data, message, sizeof(message)))
        return failed(c, FN_DeserializeFMUState, message);
    return store_state(c, FN_DeserializeFMUState, FMUState, &data);
}

/* ---- partial derivatives ----------------------------------------------------------------- */

/* The common checks of fmi3GetDirectionalDerivative and fmi3GetAdjointDerivative: arrays
 * present and of the sizes the function's kind needs. */
static int partials_rejected(Instance *c, Function f, const void *unknowns, size_t nUnknowns,
                             const void *knowns, size_t nKnowns, const void *seed,
                             size_t nSeed, const void *sensitivity, size_t nSensitivity,
                             size_t seed_count, size_t sensitivity_count) {
    if (rejected(c, f)) return 1;
    if ((nUnknowns > 0 && unknowns == NULL) || (nKnowns > 0 && knowns == NULL) ||
        (nSeed > 0 && seed == NULL) || (nSensitivity > 0 && sensitivity == NULL)) {
        log_error(c, f, "NULL array");
        return 1;
    }
    if (nSeed != seed_count || nSensitivity != sensitivity_count) {
        log_error(c, f, "nSeed %lu and nSensitivity %lu, expected %lu and %lu (the variables "
                  "are scalars)", (unsigned long)nSeed, (unsigned long)nSensitivity,
                  (unsigned long)seed_count, (unsigned long)sensitivity_count);
        return 1;
    }
    return 0;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance,
                                        const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    const Function f = FN_GetDirectionalDerivative;
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (partials_rejected(c, f, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity,
                          nSensitivity, nKnowns, nUnknowns))
        return fmi3Error;
    if (glue_directional(&c->data, c->state == ST_INITIALIZATION, state_name(c->state),
                         unknowns, nUnknowns, knowns, nKnowns, seed, sensitivity, message,
                         sizeof(message)))
        return failed(c, f, message);
    return fmi3OK;
}

/* sensitivity = seed^T J: one value per known, the seed one per unknown. */
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    const Function f = FN_GetAdjointDerivative;
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (partials_rejected(c, f, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity,
                          nSensitivity, nUnknowns, nKnowns))
        return fmi3Error;
    if (glue_adjoint(&c->data, c->state == ST_INITIALIZATION, state_name(c->state), unknowns,
                     nUnknowns, knowns, nKnowns, seed, sensitivity, message, sizeof(message)))
        return failed(c, f, message);
    return fmi3OK;
}

/* ---- events (Model Exchange, and Co-Simulation in Event Mode) ----------------------------- */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE], event[MESSAGE_SIZE];
    int states_changed = 0;
    if (rejected(c, FN_UpdateDiscreteStates)) return fmi3Error;
    if (discreteStatesNeedUpdate == NULL || terminateSimulation == NULL ||
        nominalsOfContinuousStatesChanged == NULL || valuesOfContinuousStatesChanged == NULL ||
        nextEventTimeDefined == NULL || nextEventTime == NULL) {
        log_error(c, FN_UpdateDiscreteStates, "NULL output argument");
        return fmi3Error;
    }
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    if (model_event_update(&c->data, &states_changed, event, sizeof(event), message,
                           sizeof(message)))
        return failed(c, FN_UpdateDiscreteStates, message);
    if (states_changed) *valuesOfContinuousStatesChanged = fmi3True;
    log_event(c, event);
    return fmi3OK;
}

/* ---- Model Exchange ---------------------------------------------------------------------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_EnterContinuousTimeMode)) return fmi3Error;
    c->state = ST_CONTINUOUS_TIME;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    Instance *c = (Instance *)instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (rejected(c, FN_CompletedIntegratorStep)) return fmi3Error;
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        log_error(c, FN_CompletedIntegratorStep, "NULL output argument");
        return fmi3Error;
    }
    *enterEventMode = model_step_event(&c->data) ? fmi3True : fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

/* Any finite time: in ME the importer's integrator legitimately evaluates the model past its
 * output points. */
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_SetTime)) return fmi3Error;
    if (!isfinite(time)) {
        log_error(c, FN_SetTime, "time must be finite, got %g", time);
        return fmi3Error;
    }
    c->data.time = time;
    return fmi3OK;
}

/* An array of n entries where the model has `expected` (NX states, NZ indicators). */
static int bad_vector(Instance *c, Function f, const char *what, size_t n, size_t expected,
                      const void *array) {
    if (n != expected || array == NULL) {
        log_error(c, f, "expected %lu %s, got %lu%s", (unsigned long)expected, what,
                  (unsigned long)n, array == NULL ? " (NULL array)" : "");
        return 1;
    }
    return 0;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (rejected(c, FN_SetContinuousStates)) return fmi3Error;
    if (bad_vector(c, FN_SetContinuousStates, "states", nContinuousStates, NX, continuousStates))
        return fmi3Error;
    if (model_set_continuous_states(&c->data, continuousStates, message, sizeof(message)))
        return failed(c, FN_SetContinuousStates, message);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    Instance *c = (Instance *)instance;
    const Function f = FN_GetContinuousStateDerivatives;
    if (rejected(c, f)) return fmi3Error;
    if (bad_vector(c, f, "states", nContinuousStates, NX, derivatives)) return fmi3Error;
    if (model_get_derivatives(&c->data, derivatives)) {
        log_error(c, f, "undefined at t = %g s (non-finite state)", c->data.time);
        return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    int i;
    if (rejected(c, FN_GetEventIndicators)) return fmi3Error;
    if (bad_vector(c, FN_GetEventIndicators, "indicators", nEventIndicators, NZ,
                   eventIndicators))
        return fmi3Error;
    model_get_event_indicators(&c->data, eventIndicators);
    for (i = 0; i < NZ; i++)
        if (glue_non_finite_output("event indicator", eventIndicators[i], c->data.time, message,
                                   sizeof(message)))
            return failed(c, FN_GetEventIndicators, message);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_GetContinuousStates)) return fmi3Error;
    if (bad_vector(c, FN_GetContinuousStates, "states", nContinuousStates, NX, continuousStates))
        return fmi3Error;
    model_get_continuous_states(&c->data, continuousStates);
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_GetNominalsOfContinuousStates)) return fmi3Error;
    if (bad_vector(c, FN_GetNominalsOfContinuousStates, "states", nContinuousStates, NX,
                   nominals))
        return fmi3Error;
    model_get_nominals(&c->data, nominals);
    return fmi3OK;
}

/* The number of event indicators or states (*n = value), after the common checks. */
static fmi3Status get_count(Instance *c, Function f, size_t *n, size_t value) {
    if (rejected(c, f)) return fmi3Error;
    if (n == NULL) {
        log_error(c, f, "NULL output argument");
        return fmi3Error;
    }
    *n = value;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    return get_count((Instance *)instance, FN_GetNumberOfEventIndicators, nEventIndicators, NZ);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    return get_count((Instance *)instance, FN_GetNumberOfContinuousStates, nContinuousStates,
                     NX);
}

/* ---- Co-Simulation ----------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (rejected(c, FN_EnterStepMode)) return fmi3Error;
    c->state = ST_STEP;
    return fmi3OK;
}

/* First time derivatives of the Real outputs at the current communication point, with the
 * input held (maxOutputDerivativeOrder=1), as the model gives them. */
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    const Function f = FN_GetOutputDerivatives;
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE];
    if (rejected(c, f)) return fmi3Error;
    if (bad_arrays(c, f, nValueReferences, valueReferences, values, nValues)) return fmi3Error;
    if (nValueReferences > 0 && orders == NULL) {
        log_error(c, f, "NULL orders");
        return fmi3Error;
    }
    if (glue_output_derivatives(&c->data, valueReferences, nValueReferences,
                                (const int *)orders, values, message, sizeof(message)))
        return failed(c, f, message);
    return fmi3OK;
}

/* The step: to the end of the communication step, or (with the importer's consent) to the
 * first grasp in it: eventModeUsed and earlyReturnAllowed stop before the grasp and ask for
 * event handling (fmi3UpdateDiscreteStates applies it); earlyReturnAllowed alone stops right
 * after it; otherwise the grasp is handled inside the step. */
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *c = (Instance *)instance;
    char message[MESSAGE_SIZE], event[MESSAGE_SIZE];
    double t_end;
    int stop, stopped = 0, status;
    ModelData work;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (rejected(c, FN_DoStep)) return fmi3Error;
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL ||
        lastSuccessfulTime == NULL) {
        log_error(c, FN_DoStep, "NULL output argument");
        return fmi3Error;
    }
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = c->data.time;
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        log_error(c, FN_DoStep, "communicationStepSize must be positive and finite, got %g",
                  communicationStepSize);
        return fmi3Error;
    }
    if (!isfinite(currentCommunicationPoint)) {
        log_error(c, FN_DoStep, "currentCommunicationPoint must be finite, got %g",
                  currentCommunicationPoint);
        return fmi3Error;
    }
    if (fabs(currentCommunicationPoint - c->data.time) > GLUE_TIME_SLACK(c->data.time)) {
        log_error(c, FN_DoStep, "currentCommunicationPoint %.17g s differs from the FMU's "
                  "time %.17g s", currentCommunicationPoint, c->data.time);
        return fmi3Error;
    }
    t_end = currentCommunicationPoint + communicationStepSize;
    if (c->stop_time_defined && t_end > c->stop_time + GLUE_TIME_SLACK(c->stop_time)) {
        log_error(c, FN_DoStep, "the step to %.17g s goes past stopTime %.17g s", t_end,
                  c->stop_time);
        return fmi3Error;
    }
    stop = !c->early_return_allowed ? 0
           : c->event_mode_used    ? MODEL_STOP_BEFORE_EVENT
                                   : MODEL_STOP_AFTER_EVENT;
    /* step a copy: a failure leaves the FMU at the last communication point */
    work = c->data;
    work.time = currentCommunicationPoint;
    status = stop == 0 ? model_do_step(&work, t_end, event, sizeof(event), message,
                                       sizeof(message))
                       : model_do_step_to_event(&work, t_end, stop, &stopped, event,
                                                sizeof(event), message, sizeof(message));
    if (status) {
        log_error(c, FN_DoStep, "%s", message);
        c->state = ST_ERROR;
        return fmi3Error;
    }
    c->data = work;
    if (stopped) {
        *earlyReturn = work.time < t_end ? fmi3True : fmi3False;
        *eventHandlingNeeded = stop == MODEL_STOP_BEFORE_EVENT ? fmi3True : fmi3False;
    }
    *lastSuccessfulTime = c->data.time;
    log_event(c, event);
    return fmi3OK;
}
