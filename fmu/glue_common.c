/* The part of the FMI glue shared by FMI 2.0 and FMI 3.0; see glue_common.h. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "glue_common.h"

/* Room for a list of names in a message, and for the model's reason within one. */
#define NAMES_SIZE 256
#define REASON_SIZE 512

/* ---- the variable table ------------------------------------------------------------------ */

const ModelVariable *glue_typed_variable(unsigned int vr, ModelVariableType type) {
    const ModelVariable *v = model_variable(vr);
    return v != NULL && v->type == type ? v : NULL;
}

const char *glue_real_name(unsigned int vr) {
    const ModelVariable *v = glue_typed_variable(vr, MODEL_REAL);
    return v != NULL ? v->name : NULL;
}

int glue_settable(const ModelVariable *v) {
    return v->causality == CAUSALITY_PARAMETER || v->causality == CAUSALITY_INPUT ||
           v->initial == INITIAL_EXACT;
}

/* ...and after the end of initialization too: an input or a tunable parameter. */
static int settable_when_initialized(const ModelVariable *v) {
    return v->causality == CAUSALITY_INPUT ||
           (v->causality == CAUSALITY_PARAMETER && v->variability == VARIABILITY_TUNABLE);
}

int glue_name_list(int (*keep)(const ModelVariable *), char *text, size_t size) {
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

int glue_is_integer_output(const ModelVariable *v) {
    return v->type == MODEL_INTEGER && !glue_settable(v);
}

static int is_analytic_input(const ModelVariable *v) {
    return v->causality == CAUSALITY_INPUT && model_known_column(v->vr) >= 0;
}

/* A Real parameter of the variable table (a known in Initialization Mode), else NULL. */
static const ModelVariable *real_parameter(unsigned int vr) {
    const ModelVariable *v = glue_typed_variable(vr, MODEL_REAL);
    return v != NULL && v->causality == CAUSALITY_PARAMETER ? v : NULL;
}

/* An unknown: a Real output or a state derivative. */
static int is_unknown(unsigned int vr) {
    const ModelVariable *v = glue_typed_variable(vr, MODEL_REAL);
    return v != NULL && (v->causality == CAUSALITY_OUTPUT || v->derivative);
}

int glue_set_rejected(unsigned int vr, ModelVariableType type, const char *type_name,
                      int initialized, const char *state_name, char *message, size_t size) {
    const ModelVariable *v = glue_typed_variable(vr, type);
    if (v == NULL) {
        snprintf(message, size, "unknown %s value reference %u", type_name, vr);
        return 1;
    }
    if (!glue_settable(v)) {
        snprintf(message, size, "%s is an output (calculated) and cannot be set", v->name);
        return 1;
    }
    if (!settable_when_initialized(v) && initialized) {
        snprintf(message, size,
                 "%s can only be set before the end of initialization (state '%s')", v->name,
                 state_name);
        return 1;
    }
    return 0;
}

int glue_non_finite_output(const char *name, double value, double time, char *message,
                           size_t size) {
    if (isfinite(value)) return 0;
    snprintf(message, size, "%s is not finite (%g) at t = %g s: the state or parameters "
             "overflow the model", name ? name : "output", value, time);
    return 1;
}

/* ---- get/set ----------------------------------------------------------------------------- */

int glue_get_reals(const ModelData *d, const unsigned int vr[], size_t n, double value[],
                   const char *type_name, char *message, size_t size) {
    size_t i;
    for (i = 0; i < n; i++) {
        const char *name = glue_real_name(vr[i]);
        if (name == NULL) {
            snprintf(message, size, "unknown %s value reference %u", type_name, vr[i]);
            return 1;
        }
        if (model_get_real(d, vr[i], &value[i], message, size)) return 1;
        if (glue_non_finite_output(name, value[i], d->time, message, size)) return 1;
    }
    return 0;
}

int glue_set_reals(ModelData *d, const unsigned int vr[], size_t n, const double value[],
                   const char *type_name, int initialized, const char *state_name,
                   char *message, size_t size) {
    size_t i;
    /* check everything first, so that a rejected call changes nothing */
    for (i = 0; i < n; i++) {
        if (glue_set_rejected(vr[i], MODEL_REAL, type_name, initialized, state_name, message,
                              size) ||
            model_check_real(vr[i], value[i], message, size))
            return 1;
    }
    for (i = 0; i < n; i++) /* fails only for a table the model disagrees with */
        if (model_set_real(d, vr[i], value[i], message, size)) return 1;
    return 0;
}

int glue_get_integers(const ModelData *d, const unsigned int vr[], size_t n, int value[],
                      const char *type_name, char *message, size_t size) {
    size_t i;
    for (i = 0; i < n; i++) {
        if (glue_typed_variable(vr[i], MODEL_INTEGER) == NULL) {
            snprintf(message, size, "unknown %s value reference %u", type_name, vr[i]);
            return 1;
        }
        if (model_get_integer(d, vr[i], &value[i], message, size)) return 1;
    }
    return 0;
}

int glue_check_set_integers(const unsigned int vr[], size_t n, const char *type_name,
                            int initialized, const char *state_name, char *message,
                            size_t size) {
    size_t i;
    for (i = 0; i < n; i++) {
        const ModelVariable *v = glue_typed_variable(vr[i], MODEL_INTEGER);
        if (v == NULL || !glue_settable(v)) {
            char outputs[NAMES_SIZE];
            const int count = glue_name_list(glue_is_integer_output, outputs, sizeof(outputs));
            snprintf(message, size, "value reference %u is not settable (%s %s)", vr[i],
                     count > 0 ? outputs : "no Integer variable",
                     count > 1 ? "are outputs" : (count == 1 ? "is an output" : "is settable"));
            return 1;
        }
        if (glue_set_rejected(vr[i], MODEL_INTEGER, type_name, initialized, state_name,
                              message, size))
            return 1;
    }
    return 0;
}

int glue_check_set_booleans(const unsigned int vr[], size_t n, const char *type_name,
                            int initialized, const char *state_name, char *message,
                            size_t size) {
    size_t i;
    for (i = 0; i < n; i++)
        if (glue_set_rejected(vr[i], MODEL_BOOLEAN, type_name, initialized, state_name,
                              message, size))
            return 1;
    return 0;
}

/* ---- logging ----------------------------------------------------------------------------- */

/* "If loggingOn = true, debug logging is enabled for the log categories specified in
 * categories, otherwise it is disabled"; with no categories the switch applies to all of
 * them. Enabling a list enables exactly those; disabling a list disables those and leaves the
 * others as they were. logStatusError is accepted but errors are always logged. */
int glue_log_categories(int on, size_t n, const char *const categories[], int *events,
                        int *warnings, char *message, size_t size) {
    int listed_events = 0, listed_warnings = 0;
    size_t i;
    if (n > 0 && categories == NULL) {
        snprintf(message, size, "NULL categories");
        return 1;
    }
    for (i = 0; i < n; i++) {
        if (categories[i] == NULL ||
            (strcmp(categories[i], "logEvents") != 0 &&
             strcmp(categories[i], "logStatusWarning") != 0 &&
             strcmp(categories[i], "logStatusError") != 0)) {
            snprintf(message, size, "unknown log category '%s' (known: logEvents, "
                     "logStatusWarning, logStatusError)",
                     categories[i] ? categories[i] : "(null)");
            return 1;
        }
        if (strcmp(categories[i], "logEvents") == 0) listed_events = 1;
        if (strcmp(categories[i], "logStatusWarning") == 0) listed_warnings = 1;
    }
    if (n == 0) {
        *events = on;
        *warnings = on;
    } else if (on) {
        *events = listed_events;
        *warnings = listed_warnings;
    } else {
        if (listed_events) *events = 0;
        if (listed_warnings) *warnings = 0;
    }
    return 0;
}

/* ---- FMU states -------------------------------------------------------------------------- */

#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)
#define MODEL_NAME STRINGIFY(MODEL_IDENTIFIER)

GlueSavedState *glue_find_state(const GlueStates *states, const void *pointer, char *message,
                                size_t size) {
    GlueSavedState *saved;
    if (pointer == NULL) {
        snprintf(message, size, "NULL FMUstate");
        return NULL;
    }
    for (saved = states->head; saved != NULL; saved = saved->next)
        if ((const void *)saved == pointer) return saved;
    snprintf(message, size, "not an FMU state of " MODEL_NAME " instance '%s' (one already "
             "freed, another instance's, or no state at all)", states->instance_name);
    return NULL;
}

int glue_store_state(GlueStates *states, void **pointer, const ModelData *data, char *message,
                     size_t size) {
    GlueSavedState *saved;
    if (*pointer != NULL) {
        saved = glue_find_state(states, *pointer, message, size);
        if (saved == NULL) return 1;
    } else {
        saved = (GlueSavedState *)states->allocate(1, sizeof(GlueSavedState));
        if (saved == NULL) {
            snprintf(message, size, "out of memory");
            return 1;
        }
        saved->next = states->head;
        states->head = saved;
    }
    memcpy(&saved->data, data, sizeof(ModelData));
    *pointer = saved;
    return 0;
}

void glue_free_state(GlueStates *states, GlueSavedState *saved) {
    GlueSavedState **link;
    for (link = &states->head; *link != saved; link = &(*link)->next) {
    }
    *link = saved->next;
    states->release(saved);
}

void glue_free_all_states(GlueStates *states) {
    while (states->head != NULL) {
        GlueSavedState *next = states->head->next;
        states->release(states->head);
        states->head = next;
    }
}

static const char SERIAL_MAGIC[8] = MODEL_STATE_MAGIC;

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

int glue_serialize(const ModelData *data, unsigned char *buffer, size_t size, char *message,
                   size_t message_size) {
    const uint32_t payload = (uint32_t)sizeof(ModelData);
    uint32_t sum;
    if (buffer == NULL) {
        snprintf(message, message_size, "NULL buffer");
        return 1;
    }
    if (size < GLUE_SERIAL_SIZE) {
        snprintf(message, message_size, "buffer of %lu bytes too small (need %lu)",
                 (unsigned long)size, (unsigned long)GLUE_SERIAL_SIZE);
        return 1;
    }
    sum = checksum((const unsigned char *)data, sizeof(ModelData));
    memcpy(buffer, SERIAL_MAGIC, sizeof(SERIAL_MAGIC));
    memcpy(buffer + sizeof(SERIAL_MAGIC), &payload, sizeof(payload));
    memcpy(buffer + sizeof(SERIAL_MAGIC) + sizeof(payload), &sum, sizeof(sum));
    memcpy(buffer + GLUE_SERIAL_HEADER_SIZE, data, sizeof(ModelData));
    return 0;
}

int glue_deserialize(const unsigned char *bytes, size_t size, ModelData *data, char *message,
                     size_t message_size) {
    char reason[REASON_SIZE];
    uint32_t payload, sum;
    if (size < GLUE_SERIAL_HEADER_SIZE || memcmp(bytes, SERIAL_MAGIC, sizeof(SERIAL_MAGIC)) != 0) {
        snprintf(message, message_size, "not a serialized " MODEL_NAME " state (%lu bytes)",
                 (unsigned long)size);
        return 1;
    }
    memcpy(&payload, bytes + sizeof(SERIAL_MAGIC), sizeof(payload));
    memcpy(&sum, bytes + sizeof(SERIAL_MAGIC) + sizeof(payload), sizeof(sum));
    if (payload != (uint32_t)sizeof(ModelData) || size != GLUE_SERIAL_SIZE) {
        snprintf(message, message_size, "state of %lu bytes with a payload of %lu, expected %lu "
                 "and %lu (another build of the FMU?)", (unsigned long)size,
                 (unsigned long)payload, (unsigned long)GLUE_SERIAL_SIZE,
                 (unsigned long)sizeof(ModelData));
        return 1;
    }
    memcpy(data, bytes + GLUE_SERIAL_HEADER_SIZE, sizeof(ModelData));
    if (checksum((const unsigned char *)data, sizeof(ModelData)) != sum) {
        snprintf(message, message_size, "checksum mismatch (corrupted state)");
        return 1;
    }
    if (model_check_data(data, reason, sizeof(reason))) { /* defence in depth */
        snprintf(message, message_size, "invalid state: %s", reason);
        return 1;
    }
    return 0;
}

/* ---- partial derivatives ----------------------------------------------------------------- */

/* d(unknown)/d(parameter vr), by central differences (one-sided where the parameter's domain,
 * model_check_real, ends below): parameters are knowns only in Initialization Mode (they are
 * fixed), where the InitialUnknowns depend on them. Step 1e-6 max(|p|, 1): truncation ~1e-12
 * and rounding ~1e-10 relative (central), far below anything an initialization solver
 * needs. */
static int parameter_partial(const ModelData *d, unsigned int vr, unsigned int unknown,
                             double *partial, char *message, size_t size) {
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

/* Check one known: its analytic column (>= 0), or -1 for a parameter (Initialization Mode). */
static int known_column(unsigned int vr, int initialization, const char *state_name, int *col,
                        char *message, size_t size) {
    const char *name = glue_real_name(vr);
    *col = model_known_column(vr);
    if (*col < 0 && real_parameter(vr) == NULL) {
        char inputs[NAMES_SIZE];
        const int n = glue_name_list(is_analytic_input, inputs, sizeof(inputs));
        snprintf(message, size, "%s is not a known (%s%sa state, or a parameter in "
                 "Initialization Mode)", name ? name : "unknown value reference", inputs,
                 n > 0 ? ", " : "");
        return 1;
    }
    if (*col < 0 && !initialization) {
        snprintf(message, size, "%s is a fixed parameter, a known only in Initialization Mode "
                 "(state '%s')", name, state_name);
        return 1;
    }
    return 0;
}

static int check_unknowns(const unsigned int unknowns[], size_t n, char *message, size_t size) {
    size_t i;
    for (i = 0; i < n; i++) {
        if (!is_unknown(unknowns[i])) {
            const char *name = glue_real_name(unknowns[i]);
            snprintf(message, size, "%s is not an unknown (a state, derivative or output)",
                     name ? name : "unknown value reference");
            return 1;
        }
    }
    return 0;
}

/* The rows of the unknowns (NULL-checked) at the current state. */
static int linearize(const ModelData *d, const unsigned int unknowns[], size_t n,
                     ModelLinearization *lin, char *message, size_t size) {
    size_t i;
    if (model_linearize(d, lin, message, size)) return 1;
    for (i = 0; i < n; i++) {
        if (model_directional_row(lin, unknowns[i]) == NULL) {
            snprintf(message, size, "no partial derivatives of %s", glue_real_name(unknowns[i]));
            return 1;
        }
    }
    return 0;
}

int glue_directional(const ModelData *d, int initialization, const char *state_name,
                     const unsigned int unknowns[], size_t n_unknown,
                     const unsigned int knowns[], size_t n_known, const double seed[],
                     double sensitivity[], char *message, size_t size) {
    ModelLinearization lin;
    double dknown[MODEL_KNOWN_COUNT];
    /* seeds of the parameters, by position in the variable table */
    double dparameter[MODEL_VARIABLE_COUNT];
    size_t i;
    int k, p, col, any_parameter = 0;
    memset(dknown, 0, sizeof(dknown));
    memset(dparameter, 0, sizeof(dparameter));
    for (i = 0; i < n_known; i++) {
        if (known_column(knowns[i], initialization, state_name, &col, message, size)) return 1;
        if (!isfinite(seed[i])) {
            snprintf(message, size, "seed for %s is not finite", glue_real_name(knowns[i]));
            return 1;
        }
        if (col >= 0) {
            dknown[col] += seed[i];
        } else {
            dparameter[real_parameter(knowns[i]) - model_variables] += seed[i];
            any_parameter = 1;
        }
    }
    if (check_unknowns(unknowns, n_unknown, message, size) ||
        linearize(d, unknowns, n_unknown, &lin, message, size))
        return 1;
    for (i = 0; i < n_unknown; i++) {
        const double *row = model_directional_row(&lin, unknowns[i]);
        double sum = 0.0;
        for (k = 0; k < MODEL_KNOWN_COUNT; k++) sum += row[k] * dknown[k];
        sensitivity[i] = sum;
    }
    if (any_parameter) {
        for (p = 0; p < MODEL_VARIABLE_COUNT; p++) {
            if (dparameter[p] == 0.0) continue;
            for (i = 0; i < n_unknown; i++) {
                double partial;
                if (parameter_partial(d, model_variables[p].vr, unknowns[i], &partial, message,
                                      size))
                    return 1;
                sensitivity[i] += partial * dparameter[p];
            }
        }
    }
    for (i = 0; i < n_unknown; i++)
        if (glue_non_finite_output(glue_real_name(unknowns[i]), sensitivity[i], d->time,
                                   message, size))
            return 1;
    return 0;
}

int glue_adjoint(const ModelData *d, int initialization, const char *state_name,
                 const unsigned int unknowns[], size_t n_unknown, const unsigned int knowns[],
                 size_t n_known, const double seed[], double sensitivity[], char *message,
                 size_t size) {
    ModelLinearization lin;
    size_t i, j;
    int col;
    for (j = 0; j < n_known; j++)
        if (known_column(knowns[j], initialization, state_name, &col, message, size)) return 1;
    if (check_unknowns(unknowns, n_unknown, message, size)) return 1;
    for (i = 0; i < n_unknown; i++) {
        if (!isfinite(seed[i])) {
            snprintf(message, size, "seed for %s is not finite", glue_real_name(unknowns[i]));
            return 1;
        }
    }
    if (linearize(d, unknowns, n_unknown, &lin, message, size)) return 1;
    for (j = 0; j < n_known; j++) {
        double sum = 0.0;
        col = model_known_column(knowns[j]);
        for (i = 0; i < n_unknown; i++) {
            double partial;
            if (seed[i] == 0.0) continue;
            if (col >= 0) {
                partial = model_directional_row(&lin, unknowns[i])[col];
            } else if (parameter_partial(d, knowns[j], unknowns[i], &partial, message, size)) {
                return 1;
            }
            sum += seed[i] * partial;
        }
        if (glue_non_finite_output(glue_real_name(knowns[j]), sum, d->time, message, size))
            return 1;
        sensitivity[j] = sum;
    }
    return 0;
}

int glue_output_derivatives(const ModelData *d, const unsigned int vr[], size_t n,
                            const int order[], double value[], char *message, size_t size) {
    ModelRates rates;
    size_t i;
    for (i = 0; i < n; i++) {
        const ModelVariable *v = glue_typed_variable(vr[i], MODEL_REAL);
        if (v == NULL || v->causality != CAUSALITY_OUTPUT) {
            snprintf(message, size, "%s is not a Real output",
                     v != NULL ? v->name : "unknown value reference");
            return 1;
        }
        if (order[i] != 1) {
            snprintf(message, size, "order %d of %s not available (maxOutputDerivativeOrder=1)",
                     order[i], v->name);
            return 1;
        }
    }
    if (model_output_rates(d, &rates, message, size)) return 1;
    for (i = 0; i < n; i++) {
        const double v = model_output_derivative(d, &rates, vr[i]);
        if (glue_non_finite_output(glue_real_name(vr[i]), v, d->time, message, size)) return 1;
        value[i] = v;
    }
    return 0;
}
