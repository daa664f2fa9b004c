/* The part of the FMI glue that is the same in FMI 2.0 and FMI 3.0: what the variable table
 * says about a value reference, the checks and loops of get/set, the parameters' finite
 * differences and the directional (and adjoint) derivatives, the list of FMU states an
 * instance handed out, their serialized form, and the log categories.
 *
 * Nothing here knows an FMI type or an instance's state machine: fmi2_glue.c and
 * fmi3_glue.c call these functions with plain C types, and each failing function writes a
 * message (at most size bytes) that the caller logs after its FMI function's name. Like the
 * glue, this file knows the model only through model.h's hooks and the generated variable
 * table. */
#ifndef GLUE_COMMON_H
#define GLUE_COMMON_H

#include <stddef.h>

#include "config.h"
#include "model.h"

/* External names carry the model identifier (see model.h), so that the sources of several
 * FMUs can be linked into one binary. */
#define GLUE_CAT_(a, b) a##_##b
#define GLUE_CAT(a, b) GLUE_CAT_(a, b)
#define glue_typed_variable GLUE_CAT(MODEL_IDENTIFIER, glue_typed_variable)
#define glue_real_name GLUE_CAT(MODEL_IDENTIFIER, glue_real_name)
#define glue_settable GLUE_CAT(MODEL_IDENTIFIER, glue_settable)
#define glue_name_list GLUE_CAT(MODEL_IDENTIFIER, glue_name_list)
#define glue_is_integer_output GLUE_CAT(MODEL_IDENTIFIER, glue_is_integer_output)
#define glue_set_rejected GLUE_CAT(MODEL_IDENTIFIER, glue_set_rejected)
#define glue_non_finite_output GLUE_CAT(MODEL_IDENTIFIER, glue_non_finite_output)
#define glue_get_reals GLUE_CAT(MODEL_IDENTIFIER, glue_get_reals)
#define glue_set_reals GLUE_CAT(MODEL_IDENTIFIER, glue_set_reals)
#define glue_get_integers GLUE_CAT(MODEL_IDENTIFIER, glue_get_integers)
#define glue_check_set_integers GLUE_CAT(MODEL_IDENTIFIER, glue_check_set_integers)
#define glue_check_set_booleans GLUE_CAT(MODEL_IDENTIFIER, glue_check_set_booleans)
#define glue_log_categories GLUE_CAT(MODEL_IDENTIFIER, glue_log_categories)
#define glue_find_state GLUE_CAT(MODEL_IDENTIFIER, glue_find_state)
#define glue_store_state GLUE_CAT(MODEL_IDENTIFIER, glue_store_state)
#define glue_free_state GLUE_CAT(MODEL_IDENTIFIER, glue_free_state)
#define glue_free_all_states GLUE_CAT(MODEL_IDENTIFIER, glue_free_all_states)
#define glue_serialize GLUE_CAT(MODEL_IDENTIFIER, glue_serialize)
#define glue_deserialize GLUE_CAT(MODEL_IDENTIFIER, glue_deserialize)
#define glue_seed_knowns GLUE_CAT(MODEL_IDENTIFIER, glue_seed_knowns)
#define glue_directional GLUE_CAT(MODEL_IDENTIFIER, glue_directional)
#define glue_adjoint GLUE_CAT(MODEL_IDENTIFIER, glue_adjoint)
#define glue_output_derivatives GLUE_CAT(MODEL_IDENTIFIER, glue_output_derivatives)

/* A communication point or stop time within this of the FMU's time counts as equal: importers
 * accumulate time their own way (fmpy: a float sum compared with math.isclose's relative 1e-9;
 * libcosim: integer nanoseconds). */
#define GLUE_TIME_SLACK(t) (1e-9 * fmax(1.0, fabs(t)))

/* ---- the variable table ------------------------------------------------------------------ */

/* The variable of value reference vr if it has the given type, else NULL. */
const ModelVariable *glue_typed_variable(unsigned int vr, ModelVariableType type);

/* Name of the Real variable vr, or NULL. */
const char *glue_real_name(unsigned int vr);

/* fmiSet* may write it: a parameter, an input, or a variable with initial="exact". */
int glue_settable(const ModelVariable *v);

/* The names of the variables that pass `keep`, as "a", "a and b" or "a, b and c" (for
 * messages that list them); returns how many there are. */
int glue_name_list(int (*keep)(const ModelVariable *), char *text, size_t size);

int glue_is_integer_output(const ModelVariable *v);

/* The common checks of a set: the variable exists with this type (type_name in the message),
 * is settable, and is settable now (initialized: after the end of initialization, in the
 * state called state_name). */
int glue_set_rejected(unsigned int vr, ModelVariableType type, const char *type_name,
                      int initialized, const char *state_name, char *message, size_t size);

/* No output is a silent NaN or inf: nonzero (and the message) if value is not finite. */
int glue_non_finite_output(const char *name, double value, double time, char *message,
                           size_t size);

/* ---- get/set ----------------------------------------------------------------------------- */

/* Get n Reals (every one a Real of the table, computed by the model, finite). */
int glue_get_reals(const ModelData *d, const unsigned int vr[], size_t n, double value[],
                   const char *type_name, char *message, size_t size);

/* Set n Reals: everything is checked first, so that a rejected call changes nothing. */
int glue_set_reals(ModelData *d, const unsigned int vr[], size_t n, const double value[],
                   const char *type_name, int initialized, const char *state_name,
                   char *message, size_t size);

/* Get n Integers (as int). */
int glue_get_integers(const ModelData *d, const unsigned int vr[], size_t n, int value[],
                      const char *type_name, char *message, size_t size);

/* The checks of an Integer or Boolean set (the caller stores the values by the hooks). */
int glue_check_set_integers(const unsigned int vr[], size_t n, const char *type_name,
                            int initialized, const char *state_name, char *message,
                            size_t size);
int glue_check_set_booleans(const unsigned int vr[], size_t n, const char *type_name,
                            int initialized, const char *state_name, char *message,
                            size_t size);

/* ---- logging ----------------------------------------------------------------------------- */

/* The categories of a set-debug-logging call: *events and *warnings become what the
 * instance's flags are after it (they hold the current flags on entry). */
int glue_log_categories(int on, size_t n, const char *const categories[], int *events,
                        int *warnings, char *message, size_t size);

/* ---- FMU states -------------------------------------------------------------------------- */

/* An FMU state handed to the importer: the model data, linked into the list of the
 * instance's live states. A pointer is only ever used after it was found in that list, so a
 * pointer that is not one of the instance's states (another instance's, one already freed,
 * stack or heap memory of the importer) is refused without being dereferenced. */
typedef struct GlueSavedState GlueSavedState;
struct GlueSavedState {
    GlueSavedState *next;
    ModelData data;
};

typedef struct {
    GlueSavedState *head;
    void *(*allocate)(size_t count, size_t size); /* calloc's signature */
    void (*release)(void *memory);
    const char *instance_name; /* for messages */
} GlueStates;

/* The instance's state `pointer`, or NULL (with a message) for one that is not. */
GlueSavedState *glue_find_state(const GlueStates *states, const void *pointer, char *message,
                                size_t size);

/* Copy data into *pointer: the importer's state of ours if it hands one back (*pointer not
 * NULL), else a new one. */
int glue_store_state(GlueStates *states, void **pointer, const ModelData *data, char *message,
                     size_t size);

/* Unlink and free a state found by glue_find_state. */
void glue_free_state(GlueStates *states, GlueSavedState *saved);

/* Free every state (when the instance goes). */
void glue_free_all_states(GlueStates *states);

/* Serialized FMU state: a magic tag (format version in its last byte), the payload size and
 * an FNV-1a checksum of the payload (both uint32, native byte order), then the ModelData
 * bytes. The payload is this build's memory layout: a state moves between instances and
 * processes of the same binary, not between platforms. */
#define GLUE_SERIAL_HEADER_SIZE (8 + 2 * 4)
#define GLUE_SERIAL_SIZE (GLUE_SERIAL_HEADER_SIZE + sizeof(ModelData))

/* Write a state's bytes into buffer (of size bytes). */
int glue_serialize(const ModelData *data, unsigned char *buffer, size_t size, char *message,
                   size_t message_size);

/* Read and check bytes (magic, size, checksum, content) into *data. */
int glue_deserialize(const unsigned char *bytes, size_t size, ModelData *data, char *message,
                     size_t message_size);

/* ---- partial derivatives ----------------------------------------------------------------- */

/* Directional derivatives dvUnknown = J dvKnown of the unknowns (Real outputs and state
 * derivatives) with respect to the knowns (u and the states, and the parameters in
 * Initialization Mode, `initialization`), at the current state. */
int glue_directional(const ModelData *d, int initialization, const char *state_name,
                     const unsigned int unknowns[], size_t n_unknown,
                     const unsigned int knowns[], size_t n_known, const double seed[],
                     double sensitivity[], char *message, size_t size);

/* Adjoint derivatives sensitivity = J^T seed: seed has one entry per unknown, sensitivity
 * one per known (the same J as glue_directional). */
int glue_adjoint(const ModelData *d, int initialization, const char *state_name,
                 const unsigned int unknowns[], size_t n_unknown, const unsigned int knowns[],
                 size_t n_known, const double seed[], double sensitivity[], char *message,
                 size_t size);

/* First time derivatives of Real outputs (order 1 only, the input held). */
int glue_output_derivatives(const ModelData *d, const unsigned int vr[], size_t n,
                            const int order[], double value[], char *message, size_t size);

#endif
