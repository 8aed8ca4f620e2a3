/*
 * FMI 3.0 co-simulation API over the version-neutral instance core
 * (instance.c) and the model interface (model.h). Generic: nothing here knows
 * which model it wraps. Written for gflqr-cas in the shape of Reference-FMUs.
 *
 * Co-simulation only, no event mode, no clocks, no intermediate update. Every
 * function of fmi3Functions.h exists (importers look all of them up); the ones
 * this FMU does not provide return fmi3Error with a message saying so.
 * FMI 3 has no memory callbacks: instances use calloc/free.
 */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "config.h"
#include "instance.h"
#include "model.h"

#define INST(c) ((Instance *)(c))

#define CHECK_INSTANCE(c) \
  do {                    \
    if (!(c)) return fmi3Error; \
  } while (0)

#define GET_MODES (MODE_INIT | MODE_STEP | MODE_TERMINATED | MODE_ERROR)
#define SET_MODES (MODE_INSTANTIATED | MODE_INIT | MODE_STEP)

static void emit3(Instance *inst, ModelStatus status, const char *category, const char *message) {
  fmi3LogMessageCallback log = (fmi3LogMessageCallback)inst->callback;
  log((fmi3InstanceEnvironment)inst->env, (fmi3Status)status, category, message);
}

static void early_error(fmi3LogMessageCallback log, fmi3InstanceEnvironment env, fmi3Boolean on,
                        const char *message) {
  if (log && on) log(env, fmi3Error, LOG_ERROR, message);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_set_debug_logging(INST(instance), loggingOn ? 1 : 0, nCategories,
                                                (const char *const *)categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
  (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
  early_error(logMessage, instanceEnvironment, loggingOn,
              "fmi3InstantiateModelExchange: " MODEL_IDENTIFIER " supports co-simulation only");
  return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
  (void)resourcePath; (void)visible; (void)eventModeUsed; (void)earlyReturnAllowed;
  (void)requiredIntermediateVariables; (void)intermediateUpdate;
  if (!instanceName || !instanceName[0]) {
    early_error(logMessage, instanceEnvironment, loggingOn,
                "fmi3InstantiateCoSimulation: instanceName must not be empty");
    return NULL;
  }
  if (!instantiationToken || strcmp(instantiationToken, INSTANTIATION_TOKEN) != 0) {
    early_error(logMessage, instanceEnvironment, loggingOn,
                "fmi3InstantiateCoSimulation: the instantiation token does not match this binary "
                "(" INSTANTIATION_TOKEN ")");
    return NULL;
  }
  if (nRequiredIntermediateVariables > 0) {
    early_error(logMessage, instanceEnvironment, loggingOn,
                "fmi3InstantiateCoSimulation: intermediate update is not provided");
    return NULL;
  }
  return (fmi3Instance)instance_new(instanceName, calloc, free, emit3, instanceEnvironment,
                                    (Callback)logMessage, loggingOn ? 1 : 0, 0);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
  (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
  (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
  early_error(logMessage, instanceEnvironment, loggingOn,
              "fmi3InstantiateScheduledExecution: " MODEL_IDENTIFIER " supports co-simulation only");
  return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { instance_free(INST(instance)); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
  CHECK_INSTANCE(instance);
  (void)toleranceDefined;
  (void)tolerance;
  return (fmi3Status)instance_enter_initialization(INST(instance), "fmi3EnterInitializationMode",
                                                   startTime, stopTimeDefined ? 1 : 0, stopTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_exit_initialization(INST(instance), "fmi3ExitInitializationMode");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3EnterEventMode", "hasEventMode is false");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_terminate(INST(instance), "fmi3Terminate");
}

fmi3Status fmi3Reset(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_reset(INST(instance), "fmi3Reset");
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_get_float64(INST(instance), "fmi3GetFloat64", valueReferences,
                                          nValueReferences, values, nValues);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_set_float64(INST(instance), "fmi3SetFloat64", valueReferences,
                                          nValueReferences, values, nValues);
}

/* Types this FMU has no variables of: an empty request succeeds, anything else is refused. */
#define NO_VARS_GET(NAME, T)                                                                 \
  fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],         \
                  size_t nValueReferences, T values[], size_t nValues) {                     \
    CHECK_INSTANCE(instance);                                                                \
    (void)values; (void)nValues;                                                             \
    return (fmi3Status)instance_no_variables(INST(instance), #NAME, valueReferences,         \
                                             nValueReferences, GET_MODES);                   \
  }
#define NO_VARS_SET(NAME, T)                                                                 \
  fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference valueReferences[],         \
                  size_t nValueReferences, const T values[], size_t nValues) {               \
    CHECK_INSTANCE(instance);                                                                \
    (void)values; (void)nValues;                                                             \
    return (fmi3Status)instance_no_variables(INST(instance), #NAME, valueReferences,         \
                                             nValueReferences, SET_MODES);                   \
  }

NO_VARS_GET(fmi3GetFloat32, fmi3Float32)
NO_VARS_GET(fmi3GetInt8, fmi3Int8)
NO_VARS_GET(fmi3GetUInt8, fmi3UInt8)
NO_VARS_GET(fmi3GetInt16, fmi3Int16)
NO_VARS_GET(fmi3GetUInt16, fmi3UInt16)
NO_VARS_GET(fmi3GetInt32, fmi3Int32)
NO_VARS_GET(fmi3GetUInt32, fmi3UInt32)
NO_VARS_GET(fmi3GetInt64, fmi3Int64)
NO_VARS_GET(fmi3GetUInt64, fmi3UInt64)
NO_VARS_GET(fmi3GetBoolean, fmi3Boolean)
NO_VARS_GET(fmi3GetString, fmi3String)
NO_VARS_SET(fmi3SetFloat32, fmi3Float32)
NO_VARS_SET(fmi3SetInt8, fmi3Int8)
NO_VARS_SET(fmi3SetUInt8, fmi3UInt8)
NO_VARS_SET(fmi3SetInt16, fmi3Int16)
NO_VARS_SET(fmi3SetUInt16, fmi3UInt16)
NO_VARS_SET(fmi3SetInt32, fmi3Int32)
NO_VARS_SET(fmi3SetUInt32, fmi3UInt32)
NO_VARS_SET(fmi3SetInt64, fmi3Int64)
NO_VARS_SET(fmi3SetUInt64, fmi3UInt64)
NO_VARS_SET(fmi3SetBoolean, fmi3Boolean)
NO_VARS_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
  CHECK_INSTANCE(instance);
  (void)valueSizes; (void)values; (void)nValues;
  return (fmi3Status)instance_no_variables(INST(instance), "fmi3GetBinary", valueReferences,
                                           nValueReferences, GET_MODES);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
  CHECK_INSTANCE(instance);
  (void)valueSizes; (void)values; (void)nValues;
  return (fmi3Status)instance_no_variables(INST(instance), "fmi3SetBinary", valueReferences,
                                           nValueReferences, SET_MODES);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
  CHECK_INSTANCE(instance);
  (void)values;
  return (fmi3Status)instance_no_variables(INST(instance), "fmi3GetClock", valueReferences,
                                           nValueReferences, GET_MODES);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
  CHECK_INSTANCE(instance);
  (void)values;
  return (fmi3Status)instance_no_variables(INST(instance), "fmi3SetClock", valueReferences,
                                           nValueReferences, SET_MODES);
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
  CHECK_INSTANCE(instance);
  (void)valueReference; (void)nDependencies;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3GetNumberOfVariableDependencies",
                                          "dependencies are in modelDescription.xml");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
  CHECK_INSTANCE(instance);
  (void)dependent; (void)elementIndicesOfDependent; (void)independents;
  (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3GetVariableDependencies",
                                          "dependencies are in modelDescription.xml");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_get_state(INST(instance), "fmi3GetFMUState", (void **)FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_set_state(INST(instance), "fmi3SetFMUState", FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_free_state(INST(instance), "fmi3FreeFMUState", (void **)FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
  CHECK_INSTANCE(instance);
  (void)FMUState;
  if (!size) {
    instance_logf(INST(instance), MODEL_ERROR, LOG_ERROR, "fmi3SerializedFMUStateSize: size is NULL");
    return fmi3Error;
  }
  *size = instance_state_size();
  return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_serialize(INST(instance), "fmi3SerializeFMUState", FMUState,
                                        (unsigned char *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_deserialize(INST(instance), "fmi3DeserializeFMUState",
                                          (const unsigned char *)serializedState, size,
                                          (void **)FMUState);
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
  CHECK_INSTANCE(instance);
  (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
  (void)sensitivity; (void)nSensitivity;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3GetDirectionalDerivative",
                                          "providesDirectionalDerivatives is false");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
  CHECK_INSTANCE(instance);
  (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
  (void)sensitivity; (void)nSensitivity;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3GetAdjointDerivative",
                                          "providesAdjointDerivatives is false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3EnterConfigurationMode",
                                          "there are no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3ExitConfigurationMode",
                                          "there are no structural parameters");
}

#define NO_CLOCKS(INST_, NAME) \
  (fmi3Status) instance_unsupported(INST(INST_), NAME, "there are no clocks")

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
  return NO_CLOCKS(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
  return NO_CLOCKS(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)shifts;
  return NO_CLOCKS(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  return NO_CLOCKS(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)intervals;
  return NO_CLOCKS(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  return NO_CLOCKS(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)shifts;
  return NO_CLOCKS(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
  return NO_CLOCKS(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3EvaluateDiscreteStates",
                                          "hasEventMode is false");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
  CHECK_INSTANCE(instance);
  (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
  (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3UpdateDiscreteStates",
                                          "hasEventMode is false");
}

/* ---- model exchange: not provided ---- */

#define NO_ME(NAME) (fmi3Status) instance_unsupported(INST(instance), NAME, "co-simulation only")

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return NO_ME("fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
  CHECK_INSTANCE(instance);
  (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
  return NO_ME("fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
  CHECK_INSTANCE(instance);
  (void)time;
  return NO_ME("fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  CHECK_INSTANCE(instance);
  (void)continuousStates; (void)nContinuousStates;
  return NO_ME("fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
  CHECK_INSTANCE(instance);
  (void)derivatives; (void)nContinuousStates;
  return NO_ME("fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
  CHECK_INSTANCE(instance);
  (void)eventIndicators; (void)nEventIndicators;
  return NO_ME("fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  CHECK_INSTANCE(instance);
  (void)continuousStates; (void)nContinuousStates;
  return NO_ME("fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
  CHECK_INSTANCE(instance);
  (void)nominals; (void)nContinuousStates;
  return NO_ME("fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
  CHECK_INSTANCE(instance);
  if (!nEventIndicators) return NO_ME("fmi3GetNumberOfEventIndicators");
  *nEventIndicators = 0;
  return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
  CHECK_INSTANCE(instance);
  if (!nContinuousStates) return NO_ME("fmi3GetNumberOfContinuousStates");
  *nContinuousStates = 0; /* no continuous states are exposed (co-simulation) */
  return fmi3OK;
}

/* ---- co-simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
  CHECK_INSTANCE(instance);
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3EnterStepMode",
                                          "no event mode: the FMU is in Step Mode after initialisation");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
  CHECK_INSTANCE(instance);
  (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3GetOutputDerivatives",
                                          "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
  CHECK_INSTANCE(instance);
  (void)noSetFMUStatePriorToCurrentPoint;
  Instance *inst = INST(instance);
  if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
    instance_logf(inst, MODEL_ERROR, LOG_ERROR, "fmi3DoStep: an output argument is NULL");
    return fmi3Error;
  }
  ModelStatus s = instance_do_step(inst, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
  *eventHandlingNeeded = fmi3False;
  /* After a discarded step or the error that ended the run the FMU asks the importer to
   * end the simulation (FMI 3.0 fmi3DoStep: terminateSimulation) instead of retrying. */
  *terminateSimulation = instance_end_requested(inst) ? fmi3True : fmi3False;
  *earlyReturn = fmi3False;
  *lastSuccessfulTime = inst->core.time;
  return (fmi3Status)s;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
  CHECK_INSTANCE(instance);
  (void)clockReference; (void)activationTime;
  return (fmi3Status)instance_unsupported(INST(instance), "fmi3ActivateModelPartition",
                                          "co-simulation only");
}
