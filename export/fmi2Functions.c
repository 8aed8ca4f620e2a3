/*
 * FMI 2.0 co-simulation API over the version-neutral instance core
 * (instance.c) and the model interface (model.h). Generic: nothing here knows
 * which model it wraps. Written for gflqr-cas in the shape of Reference-FMUs.
 *
 * Only co-simulation is provided (fmi2Instantiate refuses model exchange).
 * Memory comes from the importer's allocateMemory/freeMemory callbacks.
 */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "config.h"
#include "instance.h"
#include "model.h"

#define INST(c) ((Instance *)(c))

/* Every function: a NULL instance cannot log, so it is a plain error. */
#define CHECK_INSTANCE(c) \
  do {                    \
    if (!(c)) return fmi2Error; \
  } while (0)

static void emit2(Instance *inst, ModelStatus status, const char *category, const char *message) {
  fmi2CallbackLogger logger = (fmi2CallbackLogger)inst->callback;
  /* The FMI 2 logger takes a printf format: double every '%' so the text is literal. */
  char buf[2048];
  size_t j = 0;
  for (size_t i = 0; message[i] && j + 2 < sizeof buf; ++i) {
    if (message[i] == '%') buf[j++] = '%';
    buf[j++] = message[i];
  }
  buf[j] = '\0';
  logger((fmi2ComponentEnvironment)inst->env, inst->name, (fmi2Status)status, category, buf);
}

static void early_error(const fmi2CallbackFunctions *f, fmi2String name, const char *message) {
  if (f && f->logger)
    f->logger(f->componentEnvironment, name ? name : "?", fmi2Error, LOG_ERROR, message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_set_debug_logging(INST(c), loggingOn != fmi2False, nCategories,
                                                (const char *const *)categories);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
  (void)fmuResourceLocation;
  (void)visible;
  if (!functions || !functions->allocateMemory || !functions->freeMemory) {
    early_error(functions, instanceName, "fmi2Instantiate: allocateMemory and freeMemory are required");
    return NULL;
  }
  if (!instanceName || !instanceName[0]) {
    early_error(functions, instanceName, "fmi2Instantiate: instanceName must not be empty");
    return NULL;
  }
  if (fmuType != fmi2CoSimulation) {
    early_error(functions, instanceName, "fmi2Instantiate: " MODEL_IDENTIFIER " supports co-simulation only");
    return NULL;
  }
  if (!fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
    early_error(functions, instanceName,
                "fmi2Instantiate: the GUID does not match this binary (" INSTANTIATION_TOKEN ")");
    return NULL;
  }
  Instance *inst = instance_new(instanceName, functions->allocateMemory, functions->freeMemory, emit2,
                                functions->componentEnvironment, (Callback)functions->logger,
                                loggingOn != fmi2False, 1);
  if (!inst) early_error(functions, instanceName, "fmi2Instantiate: out of memory");
  return (fmi2Component)inst;
}

void fmi2FreeInstance(fmi2Component c) { instance_free(INST(c)); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
  CHECK_INSTANCE(c);
  (void)toleranceDefined;
  (void)tolerance;
  Instance *inst = INST(c);
  if (!instance_allowed(inst, "fmi2SetupExperiment", MODE_INSTANTIATED)) return fmi2Error;
  if (stopTimeDefined && !(stopTime >= startTime)) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "fmi2SetupExperiment: stopTime %g is before startTime %g",
                  stopTime, startTime);
    return fmi2Error;
  }
  inst->core.time = startTime;
  inst->core.start_time = startTime;
  return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
  CHECK_INSTANCE(c);
  Instance *inst = INST(c);
  return (fmi2Status)instance_enter_initialization(inst, "fmi2EnterInitializationMode",
                                                   inst->core.start_time, 0, 0.0);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_exit_initialization(INST(c), "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_terminate(INST(c), "fmi2Terminate");
}

fmi2Status fmi2Reset(fmi2Component c) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_reset(INST(c), "fmi2Reset");
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_get_float64(INST(c), "fmi2GetReal", vr, nvr, value, nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_set_float64(INST(c), "fmi2SetReal", vr, nvr, value, nvr);
}

#define GET_MODES (MODE_INIT | MODE_STEP | MODE_TERMINATED | MODE_ERROR)
#define SET_MODES (MODE_INSTANTIATED | MODE_INIT | MODE_STEP)

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2GetInteger", vr, nvr, GET_MODES);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2GetBoolean", vr, nvr, GET_MODES);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2GetString", vr, nvr, GET_MODES);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2SetInteger", vr, nvr, SET_MODES);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2SetBoolean", vr, nvr, SET_MODES);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
  CHECK_INSTANCE(c);
  (void)value;
  return (fmi2Status)instance_no_variables(INST(c), "fmi2SetString", vr, nvr, SET_MODES);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_get_state(INST(c), "fmi2GetFMUstate", (void **)FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_set_state(INST(c), "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_free_state(INST(c), "fmi2FreeFMUstate", (void **)FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
  CHECK_INSTANCE(c);
  if (!size) {
    instance_logf(INST(c), MODEL_ERROR, LOG_ERROR, "fmi2SerializedFMUstateSize: size is NULL");
    return fmi2Error;
  }
  (void)FMUstate;
  *size = instance_state_size();
  return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_serialize(INST(c), "fmi2SerializeFMUstate", FMUstate,
                                        (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_deserialize(INST(c), "fmi2DeSerializeFMUstate",
                                          (const unsigned char *)serializedState, size,
                                          (void **)FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
  CHECK_INSTANCE(c);
  (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
  return (fmi2Status)instance_unsupported(INST(c), "fmi2GetDirectionalDerivative",
                                          "providesDirectionalDerivative is false");
}

/* ---- co-simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
  CHECK_INSTANCE(c);
  (void)vr; (void)nvr; (void)order; (void)value;
  return (fmi2Status)instance_unsupported(INST(c), "fmi2SetRealInputDerivatives",
                                          "canInterpolateInputs is false: inputs are sampled");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
  CHECK_INSTANCE(c);
  (void)vr; (void)nvr; (void)order; (void)value;
  return (fmi2Status)instance_unsupported(INST(c), "fmi2GetRealOutputDerivatives",
                                          "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
  CHECK_INSTANCE(c);
  (void)noSetFMUStatePriorToCurrentPoint;
  return (fmi2Status)instance_do_step(INST(c), "fmi2DoStep", currentCommunicationPoint,
                                      communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
  CHECK_INSTANCE(c);
  return (fmi2Status)instance_unsupported(INST(c), "fmi2CancelStep", "steps are synchronous");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
  CHECK_INSTANCE(c);
  (void)s;
  (void)value;
  instance_logf(INST(c), MODEL_DISCARD, LOG_DISCARD,
                "fmi2GetStatus: no status of this kind (steps are synchronous, never pending)");
  return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
  CHECK_INSTANCE(c);
  Instance *inst = INST(c);
  if (s != fmi2LastSuccessfulTime || !value) {
    instance_logf(inst, MODEL_DISCARD, LOG_DISCARD,
                  "fmi2GetRealStatus: only fmi2LastSuccessfulTime is available");
    return fmi2Discard;
  }
  /* A discarded step does not advance time, so time is the last successful one. */
  *value = inst->core.time;
  return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
  CHECK_INSTANCE(c);
  (void)s;
  (void)value;
  instance_logf(INST(c), MODEL_DISCARD, LOG_DISCARD, "fmi2GetIntegerStatus: no integer status");
  return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
  CHECK_INSTANCE(c);
  Instance *inst = INST(c);
  if (s != fmi2Terminated || !value) {
    instance_logf(inst, MODEL_DISCARD, LOG_DISCARD, "fmi2GetBooleanStatus: only fmi2Terminated is available");
    return fmi2Discard;
  }
  /* True after a discarded step or the error that ended the run: a master that asks
   * after Discard (fmusim does) ends instead of retrying (FMI 2.0.4 §4.2.3). */
  *value = instance_end_requested(inst) ? fmi2True : fmi2False;
  return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
  CHECK_INSTANCE(c);
  (void)s;
  (void)value;
  instance_logf(INST(c), MODEL_DISCARD, LOG_DISCARD,
                "fmi2GetStringStatus: no string status (steps are never pending)");
  return fmi2Discard;
}
