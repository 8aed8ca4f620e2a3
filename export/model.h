/*
 * The model interface of gflqr-cas FMUs: what a model must provide so that the
 * generic FMI wrappers (fmi2Functions.c, fmi3Functions.c) can run it.
 *
 * The shape follows Reference-FMUs (a small model.h under generic FMI function
 * files, each model in its own model.c + config.h), written for this project.
 *
 * Division of labour
 *   wrapper: instances, memory, the FMI calling sequence, time, logging, FMU
 *            states (get/set/serialise), value-reference arrays, status codes.
 *   model:   its variables (by value reference), start values, parameter checks
 *            at the end of initialisation and one communication step.
 *
 * A model keeps all of its state in one block of plain data (no pointers) of
 * model_data_size() bytes, allocated by the wrapper. That makes FMU states a
 * memcpy and serialisation a byte copy, and it means there is no global state:
 * two instances never share anything but read-only constants, so they are
 * independent, also when called from two threads.
 *
 * Every model function gets a ModelLogger so that it can say why it refused
 * something; the wrapper forwards the text to the importer's logger callback.
 */
#ifndef GFLQR_MODEL_H
#define GFLQR_MODEL_H

#include <stddef.h>

/* Same numbering as fmi2Status and fmi3Status (OK, Warning, Discard, Error). */
typedef enum {
  MODEL_OK = 0,
  MODEL_WARNING = 1,
  MODEL_DISCARD = 2,
  MODEL_ERROR = 3
} ModelStatus;

/* What a value reference is; the wrapper enforces when each kind may be set. */
typedef enum {
  VAR_UNKNOWN = 0,       /* not a value reference of this model */
  VAR_INDEPENDENT,       /* time: owned by the wrapper, never set */
  VAR_INPUT,             /* settable before initialisation and between steps */
  VAR_OUTPUT,            /* never settable */
  VAR_FIXED_PARAMETER,   /* settable only before the end of initialisation */
  VAR_TUNABLE_PARAMETER  /* settable also between steps */
} VarKind;

typedef struct {
  void *instance; /* the wrapper's instance, passed back to log */
  void (*log)(void *instance, ModelStatus status, const char *category, const char *message);
} ModelLogger;

/* printf-style logging for model code; implemented by each wrapper. */
void model_logf(const ModelLogger *logger, ModelStatus status, const char *category,
                const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* Log categories every model may use (declared in modelDescription.xml). */
#define LOG_ERROR "logStatusError"
#define LOG_DISCARD "logStatusDiscard"
#define LOG_INFO "logInfo"

/* Sizes: the state block and the scratch memory one step needs (not state). */
size_t model_data_size(void);
size_t model_work_size(void);

/* The kind of a value reference and its name (for messages); VAR_UNKNOWN if none. */
VarKind model_variable(unsigned int vr, const char **name);

/* Start values of every variable: called at instantiation and by reset. */
void model_setup(void *data);

/* Read one Float64/Real variable (not time). */
ModelStatus model_get(const void *data, unsigned int vr, double *value, const ModelLogger *logger);

/* Write one input or parameter; the wrapper has already checked the kind is settable now. */
ModelStatus model_set(void *data, unsigned int vr, double value, const ModelLogger *logger);

/* End of initialisation: check the parameters as a whole, prepare the first step. */
ModelStatus model_initialize(void *data, const ModelLogger *logger);

/*
 * One communication step from t to t + h (h > 0, checked by the wrapper). On
 * MODEL_OK the model has advanced; on MODEL_DISCARD or MODEL_ERROR it must leave
 * data exactly as it was (nothing committed), so the instance stays at t.
 */
ModelStatus model_do_step(void *data, void *work, double t, double h, const ModelLogger *logger);

#endif /* GFLQR_MODEL_H */
