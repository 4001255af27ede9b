/* FMI 3.0 co-simulation shim of ShovelDrive: the same model as fmi2Functions.c behind the FMI 3.0
 * API. Value references are unique across types in FMI 3.0: Float64 variables keep their index,
 * Int32 variables are offset by VR3_INT_BASE and Booleans by VR3_BOOL_BASE (shovel_variables.h).
 * The standard headers (fmi3Functions.h, fmi3FunctionTypes.h, fmi3PlatformTypes.h) are supplied
 * by the importer. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "model.h"

#define S_INSTANTIATED (1 << 0)
#define S_INIT         (1 << 1)
#define S_STEP         (1 << 2)
#define S_TERMINATED   (1 << 3)
#define S_ERROR        (1 << 4)
#define S_ANY_LIVE     (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)

typedef struct {
    ModelData m;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Instance;

static void log_message(ModelData *m, fmi3Status status, const char *category, const char *fmt, va_list ap) {
    Instance *in = (Instance *)m;
    if (!in->log) return;
    if (status < fmi3Error && !m->logging_on) return;  /* errors are always reported */
    char buf[1024];
    vsnprintf(buf, sizeof buf, fmt, ap);
    in->log(in->env, status, category, buf);  /* FMI 3.0 messages are plain text */
}

static void model_log(ModelData *m, int is_error, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    log_message(m, is_error ? fmi3Error : fmi3OK, is_error ? "logStatusError" : "logEvents", fmt, ap);
    va_end(ap);
}

static void log_error(ModelData *m, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    log_message(m, fmi3Error, "logStatusError", fmt, ap);
    va_end(ap);
}

static int allowed(fmi3Instance c, const char *fn, int mask) {
    if (!c) return 0;
    ModelData *m = &((Instance *)c)->m;
    if (m->state & mask) return 1;
    log_error(m, "%s: not allowed in the current state (bad call sequence)", fn);
    return 0;
}

static fmi3Status unsupported(fmi3Instance c, const char *fn) {
    if (c) log_error(&((Instance *)c)->m, "%s is not supported by ShovelDrive", fn);
    return fmi3Error;
}

static fmi3Status no_variables(fmi3Instance c, const char *fn, size_t n) {
    if (!c) return fmi3Error;
    if (n == 0) return fmi3OK;
    log_error(&((Instance *)c)->m, "%s: ShovelDrive has no variables of this type", fn);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    if (!allowed(instance, "fmi3SetDebugLogging", S_ANY_LIVE)) return fmi3Error;
    ((Instance *)instance)->m.logging_on = loggingOn != 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "ShovelDrive supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "ShovelDrive supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (!instantiationToken || strcmp(instantiationToken, MODEL_GUID) != 0) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                                   "fmi3InstantiateCoSimulation: instantiation token does not match the binary");
        return NULL;
    }
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                                   "fmi3InstantiateCoSimulation: ShovelDrive has no event mode");
        return NULL;
    }
    Instance *in = (Instance *)calloc(1, sizeof(Instance));
    if (!in) return NULL;
    in->env = instanceEnvironment;
    in->log = logMessage;
    ModelData *m = &in->m;
    const char *name = instanceName ? instanceName : "";
    m->instance_name = (char *)malloc(strlen(name) + 1);
    if (m->instance_name) strcpy(m->instance_name, name);
    m->logging_on = loggingOn != 0;
    model_reset(m);
    m->state = S_INSTANTIATED;
    return in;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    Instance *in = (Instance *)instance;
    free(in->m.instance_name);
    free(in);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!allowed(instance, "fmi3EnterInitializationMode", S_INSTANTIATED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (startTime != 0.0) {
        log_error(m, "fmi3EnterInitializationMode: startTime must be 0 (got %g)", startTime);
        return fmi3Error;
    }
    m->state = S_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    if (!allowed(instance, "fmi3ExitInitializationMode", S_INIT)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (model_initialize(m, model_log) != 0) {
        log_error(m, "fmi3ExitInitializationMode: invalid parameters, see the messages above");
        m->state = S_ERROR;
        return fmi3Error;
    }
    m->state = S_STEP;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    if (!allowed(instance, "fmi3Terminate", S_STEP | S_ERROR)) return fmi3Error;
    ((Instance *)instance)->m.state = S_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    if (!allowed(instance, "fmi3Reset", S_ANY_LIVE)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    model_reset(m);
    m->state = S_INSTANTIATED;
    return fmi3OK;
}

#define GET_ALLOWED (S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define SET_ALLOWED (S_INSTANTIATED | S_INIT | S_STEP)

static int settable(ModelData *m, const char *fn, const char *name, unsigned char causality) {
    if (causality == 2) { log_error(m, "%s: %s is an output and cannot be set", fn, name); return 0; }
    if (causality == 0 && !(m->state & (S_INSTANTIATED | S_INIT))) {
        log_error(m, "%s: parameter %s is fixed and can only be set before initialisation ends", fn, name);
        return 0;
    }
    return 1;
}

static int args_ok(ModelData *m, const char *fn, const void *vr, size_t nvr, const void *values, size_t nValues) {
    if (nvr != nValues) { log_error(m, "%s: %u values for %u scalar variables", fn, (unsigned)nValues, (unsigned)nvr); return 0; }
    if (nvr > 0 && (!vr || !values)) return 0;
    return 1;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    if (!allowed(instance, "fmi3GetFloat64", GET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    if (m->state == S_INIT) model_prepare(m);
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k];
        if (vr == VR3_TIME) { values[k] = (double)m->n_steps * m->dt; continue; }
        if (vr >= N_R) { log_error(m, "fmi3GetFloat64: unknown value reference %u", (unsigned)vr); return fmi3Error; }
        values[k] = m->r[vr];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    if (!allowed(instance, "fmi3SetFloat64", SET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3SetFloat64", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k];
        if (vr >= N_R) { log_error(m, "fmi3SetFloat64: unknown value reference %u", (unsigned)vr); return fmi3Error; }
        if (!settable(m, "fmi3SetFloat64", R_NAME[vr], R_CAUSALITY[vr])) return fmi3Error;
        m->r[vr] = values[k];
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    if (!allowed(instance, "fmi3GetInt32", GET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3GetInt32", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    if (m->state == S_INIT) model_prepare(m);
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k] - VR3_INT_BASE;
        if (valueReferences[k] < VR3_INT_BASE || vr >= N_I) {
            log_error(m, "fmi3GetInt32: unknown value reference %u", (unsigned)valueReferences[k]);
            return fmi3Error;
        }
        values[k] = m->i[vr];
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    if (!allowed(instance, "fmi3SetInt32", SET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3SetInt32", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k] - VR3_INT_BASE;
        if (valueReferences[k] < VR3_INT_BASE || vr >= N_I) {
            log_error(m, "fmi3SetInt32: unknown value reference %u", (unsigned)valueReferences[k]);
            return fmi3Error;
        }
        if (!settable(m, "fmi3SetInt32", I_NAME[vr], I_CAUSALITY[vr])) return fmi3Error;
        m->i[vr] = values[k];
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    if (!allowed(instance, "fmi3GetBoolean", GET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3GetBoolean", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k] - VR3_BOOL_BASE;
        if (valueReferences[k] < VR3_BOOL_BASE || vr >= N_B) {
            log_error(m, "fmi3GetBoolean: unknown value reference %u", (unsigned)valueReferences[k]);
            return fmi3Error;
        }
        values[k] = m->b[vr] != 0;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues) {
    if (!allowed(instance, "fmi3SetBoolean", SET_ALLOWED)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (!args_ok(m, "fmi3SetBoolean", valueReferences, nValueReferences, values, nValues)) return fmi3Error;
    for (size_t k = 0; k < nValueReferences; ++k) {
        fmi3ValueReference vr = valueReferences[k] - VR3_BOOL_BASE;
        if (valueReferences[k] < VR3_BOOL_BASE || vr >= N_B) {
            log_error(m, "fmi3SetBoolean: unknown value reference %u", (unsigned)valueReferences[k]);
            return fmi3Error;
        }
        if (!settable(m, "fmi3SetBoolean", B_NAME[vr], B_CAUSALITY[vr])) return fmi3Error;
        m->b[vr] = values[k] ? 1 : 0;
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(instance, "fmi3DoStep", S_STEP)) return fmi3Error;
    ModelData *m = &((Instance *)instance)->m;
    if (eventHandlingNeeded) *eventHandlingNeeded = false;
    if (terminateSimulation) *terminateSimulation = false;
    if (earlyReturn) *earlyReturn = false;
    double now = (double)m->n_steps * m->dt;
    if (lastSuccessfulTime) *lastSuccessfulTime = now;
    if (!(fabs(currentCommunicationPoint - now) <= 1e-9 * (1.0 + fabs(now)))) {
        log_error(m, "fmi3DoStep: communication point %.12g s does not match the FMU's time %.12g s", currentCommunicationPoint, now);
        return fmi3Error;
    }
    double n = communicationStepSize / m->dt, n_round = floor(n + 0.5);
    if (!(communicationStepSize > 0.0) || n_round < 1.0 || fabs(n - n_round) > 1e-6 || n_round > 1e9) {
        log_error(m, "fmi3DoStep: communication step %.12g s is not a positive multiple of the internal step %.12g s",
                  communicationStepSize, m->dt);
        return fmi3Error;
    }
    m->sticky = 0;
    model_step(m, (int)n_round);
    model_outputs(m, 1);
    if (lastSuccessfulTime) *lastSuccessfulTime = (double)m->n_steps * m->dt;
    return fmi3OK;
}

/* ---- not offered by ShovelDrive: they log and return fmi3Error ---- */
fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterEventMode");
}
fmi3Status fmi3GetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float32 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetFloat32", nValueReferences);
}
fmi3Status fmi3GetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int8 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt8", nValueReferences);
}
fmi3Status fmi3GetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt8 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt8", nValueReferences);
}
fmi3Status fmi3GetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int16 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt16", nValueReferences);
}
fmi3Status fmi3GetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt16 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt16", nValueReferences);
}
fmi3Status fmi3GetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt32 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt32", nValueReferences);
}
fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Int64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetInt64", nValueReferences);
}
fmi3Status fmi3GetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetUInt64", nValueReferences);
}
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3String values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetString", nValueReferences);
}
fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)valueSizes; (void)values; (void)nValues;
    return no_variables(instance, "fmi3GetBinary", nValueReferences);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Clock values[]) {
    (void)valueReferences; (void)nValueReferences; (void)values;
    return no_variables(instance, "fmi3GetClock", nValueReferences);
}
fmi3Status fmi3SetFloat32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float32 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetFloat32", nValueReferences);
}
fmi3Status fmi3SetInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int8 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt8", nValueReferences);
}
fmi3Status fmi3SetUInt8(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt8 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt8", nValueReferences);
}
fmi3Status fmi3SetInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int16 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt16", nValueReferences);
}
fmi3Status fmi3SetUInt16(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt16 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt16", nValueReferences);
}
fmi3Status fmi3SetUInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt32 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt32", nValueReferences);
}
fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetInt64", nValueReferences);
}
fmi3Status fmi3SetUInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetUInt64", nValueReferences);
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3String values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetString", nValueReferences);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)valueSizes; (void)values; (void)nValues;
    return no_variables(instance, "fmi3SetBinary", nValueReferences);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Clock values[]) {
    (void)valueReferences; (void)nValueReferences; (void)values;
    return no_variables(instance, "fmi3SetClock", nValueReferences);
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t* nDependencies) {
    (void)valueReference; (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    (void)FMUState;
    return unsupported(instance, "fmi3GetFMUState");
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    (void)FMUState;
    return unsupported(instance, "fmi3SetFMUState");
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
    (void)FMUState;
    return unsupported(instance, "fmi3FreeFMUState");
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t* size) {
    (void)FMUState; (void)size;
    return unsupported(instance, "fmi3SerializedFMUStateSize");
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    (void)FMUState; (void)serializedState; (void)size;
    return unsupported(instance, "fmi3SerializeFMUState");
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState* FMUState) {
    (void)serializedState; (void)size; (void)FMUState;
    return unsupported(instance, "fmi3DeserializeFMUState");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterConfigurationMode");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3ExitConfigurationMode");
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return unsupported(instance, "fmi3EvaluateDiscreteStates");
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate, fmi3Boolean* terminateSimulation, fmi3Boolean* nominalsOfContinuousStatesChanged, fmi3Boolean* valuesOfContinuousStatesChanged, fmi3Boolean* nextEventTimeDefined, fmi3Float64* nextEventTime) {
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return unsupported(instance, "fmi3UpdateDiscreteStates");
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode");
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean* enterEventMode, fmi3Boolean* terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep");
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return unsupported(instance, "fmi3SetTime");
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates");
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives");
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates");
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates");
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
    (void)nEventIndicators;
    return unsupported(instance, "fmi3GetNumberOfEventIndicators");
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
    (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNumberOfContinuousStates");
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterStepMode");
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}
