/*
 * The FMI-version-neutral core of the wrapper (see instance.h for the rules).
 * No global or static mutable data: everything lives in the Instance.
 */
#include "instance.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "config.h"

#define CAT_ERROR 1u
#define CAT_DISCARD 2u
#define CAT_INFO 4u
#define CAT_ALL (CAT_ERROR | CAT_DISCARD | CAT_INFO)

/* An FMU state: this header, then the model data. Magic and the hash of the
 * instantiation token refuse states of other FMUs (or other exports of this one). */
#define STATE_MAGIC 0x31534d464c464747ull /* "GGFLFMS1" */

typedef struct {
  unsigned long long magic;
  unsigned long long token;
  unsigned long long data_size;
  unsigned long long reserved;
  Core core;
} StateHeader;

/* What an fmiXFMUState points to: the instance's list link, then the header and
 * the model data. Only header and data are serialised (no pointers leave). */
typedef struct {
  Link link;
  StateHeader header;
} StateBox;

#define BOX_DATA(box) ((unsigned char *)(box) + sizeof(StateBox))

const char *instance_token(void) { return INSTANTIATION_TOKEN; }

static unsigned long long token_hash(void) {
  /* FNV-1a: a cheap, stable fingerprint of the instantiation token. */
  unsigned long long h = 1469598103934665603ull;
  for (const char *p = INSTANTIATION_TOKEN; *p; ++p) {
    h ^= (unsigned char)*p;
    h *= 1099511628211ull;
  }
  return h;
}

static unsigned category_bit(const char *category) {
  if (strcmp(category, LOG_ERROR) == 0) return CAT_ERROR;
  if (strcmp(category, LOG_DISCARD) == 0) return CAT_DISCARD;
  if (strcmp(category, LOG_INFO) == 0) return CAT_INFO;
  return 0;
}

static void emit_checked(Instance *inst, ModelStatus status, const char *category,
                         const char *message) {
  if (!inst || !inst->emit || !inst->callback) return;
  /* After the error that ended the run, nothing more is said (see instance.h). */
  if (inst->failed) return;
  int error = status >= MODEL_ERROR;
  int enabled = inst->logging_on && (inst->categories & category_bit(category));
  /* FMI 2.0.4 §2.1.3: an fmi2Error comes with a logger call whatever loggingOn says,
   * while Discard and other messages are shown "if the FMU was called in debug mode
   * (loggingOn = fmi2True). Otherwise, logger should not show a message". FMI 3.0
   * (fmi3InstantiateCoSimulation): with loggingOn = false the logger is never called. */
  if (!(enabled || (error && inst->problems_always))) return;
  /* The same message again (a master retrying a refused call) is said once. */
  unsigned long long h = 1469598103934665603ull ^ (unsigned long long)status;
  for (const char *p = category; *p; ++p) h = (h ^ (unsigned char)*p) * 1099511628211ull;
  for (const char *p = message; *p; ++p) h = (h ^ (unsigned char)*p) * 1099511628211ull;
  if (h == 0) h = 1;
  if (h == inst->last_message) return;
  inst->last_message = h;
  inst->emit(inst, status, category, message);
}

static void vlogf(Instance *inst, ModelStatus status, const char *category, const char *format,
                  va_list ap) {
  char buf[1024];
  vsnprintf(buf, sizeof buf, format, ap);
  emit_checked(inst, status, category, buf);
}

void instance_logf(Instance *inst, ModelStatus status, const char *category, const char *format,
                   ...) {
  va_list ap;
  va_start(ap, format);
  vlogf(inst, status, category, format, ap);
  va_end(ap);
}

static void model_log_hook(void *instance, ModelStatus status, const char *category,
                           const char *message) {
  emit_checked((Instance *)instance, status, category, message);
}

void model_logf(const ModelLogger *logger, ModelStatus status, const char *category,
                const char *format, ...) {
  if (!logger || !logger->instance) return;
  va_list ap;
  va_start(ap, format);
  vlogf((Instance *)logger->instance, status, category, format, ap);
  va_end(ap);
}

static const char *mode_name(unsigned long long mode) {
  switch (mode) {
    case MODE_INSTANTIATED: return "Instantiated";
    case MODE_INIT: return "Initialization Mode";
    case MODE_STEP: return "Step Mode";
    case MODE_TERMINATED: return "Terminated";
    case MODE_ERROR: return "the Error state";
    default: return "an unknown mode";
  }
}

static void *zalloc(Instance *inst, size_t size) {
  /* calloc(n, 0) may return NULL; every block here has at least one byte. */
  return inst->alloc(1, size ? size : 1);
}

Instance *instance_new(const char *name, void *(*alloc)(size_t, size_t), void (*release)(void *),
                       EmitFn emit, void *env, Callback callback, int logging_on,
                       int problems_always) {
  Instance *inst = (Instance *)alloc(1, sizeof(Instance));
  if (!inst) return NULL;
  inst->alloc = alloc;
  inst->release = release;
  inst->emit = emit;
  inst->env = env;
  inst->callback = callback;
  inst->logging_on = logging_on;
  inst->problems_always = problems_always;
  inst->categories = CAT_ALL;
  size_t len = strlen(name);
  inst->name = (char *)zalloc(inst, len + 1);
  inst->data = zalloc(inst, model_data_size());
  inst->work = zalloc(inst, model_work_size());
  if (!inst->name || !inst->data || !inst->work) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: out of memory", MODEL_IDENTIFIER);
    instance_free(inst);
    return NULL;
  }
  memcpy(inst->name, name, len + 1);
  inst->states.prev = inst->states.next = &inst->states;
  inst->logger.instance = inst;
  inst->logger.log = model_log_hook;
  model_setup(inst->data);
  inst->core.mode = MODE_INSTANTIATED;
  return inst;
}

static void box_free(Instance *inst, StateBox *box) {
  box->link.prev->next = box->link.next;
  box->link.next->prev = box->link.prev;
  inst->release(box);
}

void instance_free(Instance *inst) {
  if (!inst) return;
  void (*release)(void *) = inst->release;
  /* FMI: freeing an instance frees all it allocated, FMU states included. */
  if (inst->states.next)
    while (inst->states.next != &inst->states) box_free(inst, (StateBox *)inst->states.next);
  if (inst->name) release(inst->name);
  if (inst->data) release(inst->data);
  if (inst->work) release(inst->work);
  release(inst);
}

int instance_allowed(Instance *inst, const char *function, unsigned modes) {
  if (inst->core.mode & modes) return 1;
  if (inst->failed) return 0; /* refused without a word: the error was reported once */
  instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: not allowed in %s", function,
                mode_name(inst->core.mode));
  return 0;
}

ModelStatus instance_set_debug_logging(Instance *inst, int logging_on, size_t n,
                                       const char *const categories[]) {
  if (n > 0 && !categories) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "setDebugLogging: categories is NULL but nCategories = %zu", n);
    return MODEL_ERROR;
  }
  unsigned bits = 0;
  for (size_t i = 0; i < n; ++i) {
    unsigned b = categories[i] ? category_bit(categories[i]) : 0;
    if (!b) {
      instance_logf(inst, MODEL_ERROR, LOG_ERROR, "setDebugLogging: unknown log category '%s'",
                    categories[i] ? categories[i] : "(NULL)");
      return MODEL_ERROR;
    }
    bits |= b;
  }
  if (n == 0) {
    inst->logging_on = logging_on;
    inst->categories = CAT_ALL;
  } else if (logging_on) {
    /* Logging on for the listed categories: exactly those are selected. */
    inst->logging_on = 1;
    inst->categories = bits;
  } else {
    inst->categories &= ~bits;
  }
  return MODEL_OK;
}

ModelStatus instance_enter_initialization(Instance *inst, const char *function, double start_time,
                                          int stop_defined, double stop_time) {
  if (!instance_allowed(inst, function, MODE_INSTANTIATED)) return MODEL_ERROR;
  if (!isfinite(start_time)) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: startTime %g is not finite", function, start_time);
    return MODEL_ERROR;
  }
  if (stop_defined && !(stop_time >= start_time)) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: stopTime %g is before startTime %g", function,
                  stop_time, start_time);
    return MODEL_ERROR;
  }
  inst->core.time = start_time;
  inst->core.start_time = start_time;
  inst->core.mode = MODE_INIT;
  return MODEL_OK;
}

ModelStatus instance_exit_initialization(Instance *inst, const char *function) {
  if (!instance_allowed(inst, function, MODE_INIT)) return MODEL_ERROR;
  ModelStatus s = model_initialize(inst->data, &inst->logger);
  if (s >= MODEL_DISCARD) return MODEL_ERROR; /* stays in Initialization Mode */
  inst->core.mode = MODE_STEP;
  inst->core.steps = 0;
  return s;
}

ModelStatus instance_terminate(Instance *inst, const char *function) {
  /* Terminating after the error is how masters end: accepted, the instance stays failed. */
  if (!instance_allowed(inst, function, MODE_STEP | MODE_ERROR)) return MODEL_ERROR;
  inst->core.mode = MODE_TERMINATED;
  return MODEL_OK;
}

ModelStatus instance_reset(Instance *inst, const char *function) {
  (void)function;
  memset(inst->data, 0, model_data_size());
  model_setup(inst->data);
  memset(&inst->core, 0, sizeof inst->core);
  inst->core.mode = MODE_INSTANTIATED;
  inst->failed = 0;
  inst->end_requested = 0;
  inst->last_message = 0;
  return MODEL_OK;
}

static int check_arrays(Instance *inst, const char *function, const void *vr, size_t nvr,
                        const void *values, size_t nvalues) {
  if (nvr > 0 && !vr) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: valueReferences is NULL but nValueReferences = %zu",
                  function, nvr);
    return 0;
  }
  if (nvalues > 0 && !values) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: values is NULL but nValues = %zu", function, nvalues);
    return 0;
  }
  if (nvalues != nvr) {
    /* Every variable is a scalar, so there is one value per value reference. */
    instance_logf(inst, MODEL_ERROR, LOG_ERROR,
                  "%s: %zu values for %zu value references (all variables are scalars)", function,
                  nvalues, nvr);
    return 0;
  }
  return 1;
}

ModelStatus instance_get_float64(Instance *inst, const char *function, const unsigned int vr[],
                                 size_t nvr, double values[], size_t nvalues) {
  /* In the Error state values can still be read, for debugging (they are the last good ones). */
  if (!instance_allowed(inst, function, MODE_INIT | MODE_STEP | MODE_TERMINATED | MODE_ERROR))
    return MODEL_ERROR;
  if (!check_arrays(inst, function, vr, nvr, values, nvalues)) return MODEL_ERROR;
  for (size_t i = 0; i < nvr; ++i) {
    const char *name = NULL;
    VarKind kind = model_variable(vr[i], &name);
    if (kind == VAR_UNKNOWN) {
      instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: unknown value reference %u", function, vr[i]);
      return MODEL_ERROR;
    }
    if (kind == VAR_INDEPENDENT) {
      values[i] = inst->core.time;
      continue;
    }
    ModelStatus s = model_get(inst->data, vr[i], &values[i], &inst->logger);
    if (s >= MODEL_DISCARD) return s;
  }
  return MODEL_OK;
}

ModelStatus instance_set_float64(Instance *inst, const char *function, const unsigned int vr[],
                                 size_t nvr, const double values[], size_t nvalues) {
  if (!instance_allowed(inst, function, MODE_INSTANTIATED | MODE_INIT | MODE_STEP)) return MODEL_ERROR;
  if (!check_arrays(inst, function, vr, nvr, values, nvalues)) return MODEL_ERROR;
  int before_end_of_init = inst->core.mode != MODE_STEP;
  /* Check every reference first, so a refused call sets nothing. */
  for (size_t i = 0; i < nvr; ++i) {
    const char *name = NULL;
    VarKind kind = model_variable(vr[i], &name);
    const char *why = NULL;
    switch (kind) {
      case VAR_UNKNOWN:
        instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: unknown value reference %u", function, vr[i]);
        return MODEL_ERROR;
      case VAR_INDEPENDENT: why = "is the independent variable (time)"; break;
      case VAR_OUTPUT: why = "is an output"; break;
      case VAR_FIXED_PARAMETER:
        if (!before_end_of_init) why = "is a fixed parameter: set it before exitInitializationMode";
        break;
      default: break;
    }
    if (why) {
      instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: %s (value reference %u) %s and cannot be set",
                    function, name ? name : "?", vr[i], why);
      return MODEL_ERROR;
    }
  }
  for (size_t i = 0; i < nvr; ++i) {
    ModelStatus s = model_set(inst->data, vr[i], values[i], &inst->logger);
    if (s >= MODEL_DISCARD) return MODEL_ERROR;
  }
  return MODEL_OK;
}

ModelStatus instance_no_variables(Instance *inst, const char *function, const unsigned int vr[],
                                  size_t nvr, unsigned modes) {
  if (!instance_allowed(inst, function, modes)) return MODEL_ERROR;
  if (nvr == 0) return MODEL_OK;
  if (!vr) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: valueReferences is NULL but nValueReferences = %zu",
                  function, nvr);
    return MODEL_ERROR;
  }
  const char *name = NULL;
  if (model_variable(vr[0], &name) == VAR_UNKNOWN)
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: unknown value reference %u", function, vr[0]);
  else
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: %s (value reference %u) is not of this type",
                  function, name ? name : "?", vr[0]);
  return MODEL_ERROR;
}

ModelStatus instance_unsupported(Instance *inst, const char *function, const char *why) {
  instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: not supported by %s (%s)", function,
                MODEL_IDENTIFIER, why);
  return MODEL_ERROR;
}

ModelStatus instance_do_step(Instance *inst, const char *function, double t, double h) {
  if (!instance_allowed(inst, function, MODE_STEP)) return MODEL_ERROR;
  if (!(h > 0.0) || !isfinite(h)) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: communicationStepSize must be positive and finite, got %g",
                  function, h);
    return MODEL_ERROR;
  }
  /* The importer's clock and ours must agree; a loose tolerance absorbs the
   * different ways of accumulating t (t += h or t = t0 + k h). */
  double now = inst->core.time;
  if (!isfinite(t) || fabs(t - now) > 1e-9 * (1.0 + fabs(now))) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR,
                  "%s: currentCommunicationPoint %.17g is not the instance's time %.17g", function, t, now);
    return MODEL_ERROR;
  }
  ModelStatus s = model_do_step(inst->data, inst->work, t, h, &inst->logger);
  if (s == MODEL_DISCARD) inst->end_requested = 1;
  if (s >= MODEL_ERROR) {
    /* The model logged why, once; from now on the instance answers quietly. */
    inst->core.mode = MODE_ERROR;
    inst->failed = 1;
    inst->end_requested = 1;
  }
  if (s >= MODEL_DISCARD) return s; /* nothing committed: time stays at t */
  inst->core.time = t + h;
  inst->core.steps += 1;
  return s;
}

int instance_end_requested(const Instance *inst) { return inst->failed || inst->end_requested; }

static size_t blob_size(void) { return sizeof(StateHeader) + model_data_size(); }

size_t instance_state_size(void) { return blob_size(); }

static int header_ok(Instance *inst, const char *function, const StateHeader *h) {
  if (h->magic != STATE_MAGIC || h->token != token_hash() || h->data_size != model_data_size()) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: not an FMU state of %s (instantiation token %s)",
                  function, MODEL_IDENTIFIER, INSTANTIATION_TOKEN);
    return 0;
  }
  return 1;
}

static StateBox *box_of(Instance *inst, const char *function, const void *state) {
  if (!state) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: FMU state is NULL", function);
    return NULL;
  }
  StateBox *box = (StateBox *)state;
  return header_ok(inst, function, &box->header) ? box : NULL;
}

static StateBox *box_new(Instance *inst, const char *function) {
  StateBox *box = (StateBox *)zalloc(inst, sizeof(StateBox) + model_data_size());
  if (!box) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: out of memory", function);
    return NULL;
  }
  box->link.next = inst->states.next;
  box->link.prev = &inst->states;
  inst->states.next->prev = &box->link;
  inst->states.next = &box->link;
  return box;
}

ModelStatus instance_get_state(Instance *inst, const char *function, void **state) {
  if (!state) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: FMUState pointer is NULL", function);
    return MODEL_ERROR;
  }
  /* A non-NULL *state is one we returned before: overwrite it in place. */
  StateBox *box = *state ? box_of(inst, function, *state) : box_new(inst, function);
  if (!box) return MODEL_ERROR;
  box->header.magic = STATE_MAGIC;
  box->header.token = token_hash();
  box->header.data_size = model_data_size();
  box->header.reserved = 0;
  box->header.core = inst->core;
  memcpy(BOX_DATA(box), inst->data, model_data_size());
  *state = box;
  return MODEL_OK;
}

ModelStatus instance_set_state(Instance *inst, const char *function, const void *state) {
  StateBox *box = box_of(inst, function, state);
  if (!box) return MODEL_ERROR;
  if (!(box->header.core.mode & MODE_ANY)) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: FMU state has an invalid mode", function);
    return MODEL_ERROR;
  }
  inst->core = box->header.core;
  memcpy(inst->data, BOX_DATA(box), model_data_size());
  /* Restoring a state taken before the error is the standard's way to go on (§2.1.3/§2.2.3). */
  inst->failed = inst->core.mode == MODE_ERROR;
  inst->end_requested = inst->failed;
  return MODEL_OK;
}

ModelStatus instance_free_state(Instance *inst, const char *function, void **state) {
  if (!state) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: FMUState pointer is NULL", function);
    return MODEL_ERROR;
  }
  if (!*state) return MODEL_OK;
  StateBox *box = box_of(inst, function, *state);
  if (!box) return MODEL_ERROR;
  box_free(inst, box);
  *state = NULL;
  return MODEL_OK;
}

ModelStatus instance_serialize(Instance *inst, const char *function, const void *state,
                               unsigned char *bytes, size_t size) {
  StateBox *box = box_of(inst, function, state);
  if (!box) return MODEL_ERROR;
  if (!bytes || size < blob_size()) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: buffer of %zu bytes, %zu needed", function,
                  bytes ? size : 0, blob_size());
    return MODEL_ERROR;
  }
  /* Header and data are plain 8-byte fields and doubles: their bytes are the
   * serialised form (same machine architecture, as FMI requires). */
  memcpy(bytes, &box->header, sizeof(StateHeader));
  memcpy(bytes + sizeof(StateHeader), BOX_DATA(box), model_data_size());
  return MODEL_OK;
}

ModelStatus instance_deserialize(Instance *inst, const char *function, const unsigned char *bytes,
                                 size_t size, void **state) {
  if (!bytes || !state) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: NULL argument", function);
    return MODEL_ERROR;
  }
  if (size != blob_size()) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "%s: %zu bytes, an FMU state of %s has %zu", function,
                  size, MODEL_IDENTIFIER, blob_size());
    return MODEL_ERROR;
  }
  StateHeader h;
  memcpy(&h, bytes, sizeof h); /* bytes may be unaligned */
  if (!header_ok(inst, function, &h)) return MODEL_ERROR;
  StateBox *box = *state ? box_of(inst, function, *state) : box_new(inst, function);
  if (!box) return MODEL_ERROR;
  box->header = h;
  memcpy(BOX_DATA(box), bytes + sizeof(StateHeader), model_data_size());
  *state = box;
  return MODEL_OK;
}
