/*
 * The FMI-version-neutral core of the wrapper: one co-simulation instance, its
 * calling sequence, its variables by value reference, communication steps and
 * FMU states. fmi2Functions.c and fmi3Functions.c are thin adapters over it, so
 * both FMI versions enforce exactly the same rules.
 *
 * Rules (the same for FMI 2 and 3):
 *   - Calls in the wrong mode, NULL arrays with a non-zero count, unknown value
 *     references, setting an output or time, setting a fixed parameter after
 *     initialisation, non-positive or non-finite step sizes and a communication
 *     point that is not the instance's time are refused with Error and a logged
 *     message. A refused call changes nothing, so the instance stays usable.
 *   - A non-finite input ends the run: doStep returns Error once, with one
 *     message naming the variable and its value, and the instance enters the
 *     Error state. FMI 2.0.4 §2.1.3 and FMI 3.0 §2.2.3 ("Status Returned by
 *     Functions"): after Error "the simulation cannot be continued with this FMU
 *     instance"; the importer may restore an FMU state (setFMUState), reset or free
 *     the instance. Discard would be wrong here: it says the step could not be
 *     taken *as asked* and invites a retry (fmusim retries from
 *     fmi2LastSuccessfulTime, forever, on the same NaN). In the Error state every
 *     other call is refused with Error and without a message (no log flood);
 *     getters still answer (values for debugging) and terminate is accepted.
 *   - A step the model cannot take although its inputs are finite (a failed
 *     control law, a plant state that became non-finite) returns Discard:
 *     nothing is committed, time does not advance, outputs keep their last
 *     values, and the FMU asks to end the simulation (fmi2GetBooleanStatus
 *     (fmi2Terminated) and FMI 3 doStep's terminateSimulation are true), as the
 *     toolkit's own loop ends such a run.
 *   - A message identical to the one logged just before is not logged again: a
 *     master that retries a refused call (libcosim retries a failed step from the
 *     same time) gets the reason once, not once per retry.
 *   - Logging obeys loggingOn and the categories selected by setDebugLogging.
 *     Discard and information messages are only logged when enabled; FMI 2
 *     (§2.1.3: for fmi2Error "function logger was called") reports errors also
 *     with logging off, FMI 3 never calls the logger with logging off.
 */
#ifndef GFLQR_INSTANCE_H
#define GFLQR_INSTANCE_H

#include <stddef.h>

#include "model.h"

typedef enum {
  MODE_INSTANTIATED = 1u << 0,
  MODE_INIT = 1u << 1,
  MODE_STEP = 1u << 2,
  MODE_TERMINATED = 1u << 3,
  MODE_ERROR = 1u << 4 /* a call returned Error that ends the run (non-finite input) */
} Mode;

#define MODE_ANY (MODE_INSTANTIATED | MODE_INIT | MODE_STEP | MODE_TERMINATED | MODE_ERROR)

/* The part of an instance that an FMU state captures besides the model data.
 * Only 8-byte fields, so the struct has no padding to leak into serialised bytes. */
typedef struct {
  double time;
  double start_time;
  unsigned long long mode;
  unsigned long long steps;
} Core;

typedef struct Instance Instance;

/* FMU states an instance handed out, so that freeing the instance frees them too. */
typedef struct Link {
  struct Link *prev, *next;
} Link;

/* Hands one formatted message to the importer (FMI-version specific). */
typedef void (*EmitFn)(Instance *inst, ModelStatus status, const char *category,
                       const char *message);

/* The importer's logger as a generic function pointer (ISO C converts between
 * function pointer types, not between function and object pointers). */
typedef void (*Callback)(void);

struct Instance {
  Core core;
  char *name;
  void *(*alloc)(size_t count, size_t size); /* zero-filling, like calloc */
  void (*release)(void *ptr);
  EmitFn emit;
  void *env;                /* the importer's environment pointer */
  Callback callback;        /* the importer's logger (type known to the adapter) */
  int logging_on;           /* debug logging switched on */
  int problems_always;      /* FMI 2: errors are reported even with logging off */
  unsigned categories;      /* enabled log categories (bit mask) */
  int failed;               /* the run ended with Error: refuse quietly until reset */
  int end_requested;        /* a step was discarded: the FMU asks to end the simulation */
  unsigned long long last_message; /* fingerprint of the last message logged (0: none) */
  void *data;               /* model_data_size() bytes */
  void *work;               /* model_work_size() bytes */
  ModelLogger logger;
  Link states;              /* live FMU states (circular list, this is its head) */
};

Instance *instance_new(const char *name, void *(*alloc)(size_t, size_t), void (*release)(void *),
                       EmitFn emit, void *env, Callback callback, int logging_on,
                       int problems_always);
void instance_free(Instance *inst);

void instance_logf(Instance *inst, ModelStatus status, const char *category, const char *format,
                   ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* 1 when the instance is in one of `modes`, else logs why `function` is refused and returns 0. */
int instance_allowed(Instance *inst, const char *function, unsigned modes);

ModelStatus instance_set_debug_logging(Instance *inst, int logging_on, size_t n,
                                       const char *const categories[]);
ModelStatus instance_enter_initialization(Instance *inst, const char *function, double start_time,
                                          int stop_defined, double stop_time);
ModelStatus instance_exit_initialization(Instance *inst, const char *function);
ModelStatus instance_terminate(Instance *inst, const char *function);
ModelStatus instance_reset(Instance *inst, const char *function);

ModelStatus instance_get_float64(Instance *inst, const char *function, const unsigned int vr[],
                                 size_t nvr, double values[], size_t nvalues);
ModelStatus instance_set_float64(Instance *inst, const char *function, const unsigned int vr[],
                                 size_t nvr, const double values[], size_t nvalues);
/* Get/set of a type this model has no variables of: only an empty request is fine. */
ModelStatus instance_no_variables(Instance *inst, const char *function, const unsigned int vr[],
                                  size_t nvr, unsigned modes);
ModelStatus instance_unsupported(Instance *inst, const char *function, const char *why);

ModelStatus instance_do_step(Instance *inst, const char *function, double t, double h);

/* 1 when the FMU asks the importer to end the simulation (a discarded step or an error). */
int instance_end_requested(const Instance *inst);

ModelStatus instance_get_state(Instance *inst, const char *function, void **state);
ModelStatus instance_set_state(Instance *inst, const char *function, const void *state);
ModelStatus instance_free_state(Instance *inst, const char *function, void **state);
size_t instance_state_size(void);
ModelStatus instance_serialize(Instance *inst, const char *function, const void *state,
                               unsigned char *bytes, size_t size);
ModelStatus instance_deserialize(Instance *inst, const char *function, const unsigned char *bytes,
                                 size_t size, void **state);

const char *instance_token(void);

#endif /* GFLQR_INSTANCE_H */
