/* FMI 2.0 co-simulation shim of ShovelDrive: the FMI 2.0 API over the shared core (fmi_core.c).
 * The standard headers (fmi2Functions.h, fmi2FunctionTypes.h, fmi2TypesPlatform.h) are
 * supplied by the importer. */
#include <string.h>
#include "fmi2Functions.h"
#include "fmi_core.h"

typedef struct {
    ModelData m;  /* first: an fmi2Component is also a ModelData* */
    fmi2CallbackFunctions cb;
} Instance;

#define M(c) ((ModelData *)(c))

/* The message is passed as the format string with no arguments, '%' doubled: a printf-style
 * importer prints it verbatim, and importers that cannot format varargs still get the text. */
static void emit(ModelData *m, int status, const char *category, const char *text) {
    Instance *in = (Instance *)m;
    if (!in->cb.logger) return;
    char esc[2048];
    size_t j = 0;
    for (size_t i = 0; text[i] && j + 2 < sizeof esc; ++i) {
        if (text[i] == '%') esc[j++] = '%';
        esc[j++] = text[i];
    }
    esc[j] = 0;
    in->cb.logger(in->cb.componentEnvironment, m->instance_name ? m->instance_name : "?", (fmi2Status)status, category, esc);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation; (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    Instance *in = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (!in) return NULL;
    in->cb = *functions;
    ModelData *m = &in->m;
    m->emit = emit;
    const char *name = instanceName ? instanceName : "";
    m->instance_name = (char *)functions->allocateMemory(strlen(name) + 1, 1);
    if (m->instance_name) strcpy(m->instance_name, name);
    if (fmuType != fmi2CoSimulation) {
        core_log_error(m, "fmi2Instantiate: ShovelDrive supports co-simulation only");
        goto fail;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        core_log_error(m, "fmi2Instantiate: GUID %s does not match the binary (%s)", fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        goto fail;
    }
    core_instantiated(m, loggingOn);
    return in;
fail:
    if (m->instance_name) functions->freeMemory(m->instance_name);
    functions->freeMemory(in);
    return NULL;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    Instance *in = (Instance *)c;
    fmi2CallbackFreeMemory f = in->cb.freeMemory;
    if (in->m.instance_name) f(in->m.instance_name);
    f(in);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    (void)nCategories; (void)categories;
    return (fmi2Status)core_set_logging(M(c), "fmi2SetDebugLogging", loggingOn);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!core_allowed(M(c), "fmi2SetupExperiment", S_INSTANTIATED)) return fmi2Error;
    return (fmi2Status)core_start_time(M(c), "fmi2SetupExperiment", startTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return (fmi2Status)core_enter_init(M(c), "fmi2EnterInitializationMode"); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return (fmi2Status)core_exit_init(M(c), "fmi2ExitInitializationMode"); }
fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)core_terminate(M(c), "fmi2Terminate"); }
fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)core_reset(M(c), "fmi2Reset"); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return (fmi2Status)core_get_real(M(c), "fmi2GetReal", vr, nvr, value, ~0u);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return (fmi2Status)core_get_int(M(c), "fmi2GetInteger", vr, nvr, value, 0u);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return (fmi2Status)core_set_real(M(c), "fmi2SetReal", vr, nvr, value);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return (fmi2Status)core_set_int(M(c), "fmi2SetInteger", vr, nvr, value, 0u);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    if (!core_allowed(M(c), "fmi2GetBoolean", GET_ALLOWED)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        int j = core_bool_index(M(c), "fmi2GetBoolean", vr[k], 0u, 0);
        if (j < 0) return fmi2Error;
        value[k] = M(c)->b[j] ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    if (!core_allowed(M(c), "fmi2SetBoolean", SET_ALLOWED)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        int j = core_bool_index(M(c), "fmi2SetBoolean", vr[k], 0u, 1);
        if (j < 0) return fmi2Error;
        M(c)->b[j] = value[k] != fmi2False;
    }
    return fmi2OK;
}

static fmi2Status no_strings(fmi2Component c, const char *fn, int mask, size_t nvr) {
    if (!core_allowed(M(c), fn, mask)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    core_log_error(M(c), "%s: ShovelDrive has no String variables", fn);
    return fmi2Error;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value;
    return no_strings(c, "fmi2GetString", GET_ALLOWED, nvr);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value;
    return no_strings(c, "fmi2SetString", SET_ALLOWED, nvr);
}

#define UNSUPPORTED(name) return (fmi2Status)core_unsupported(M(c), name)
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED("fmi2GetFMUstate"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; UNSUPPORTED("fmi2SetFMUstate"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED("fmi2FreeFMUstate"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; UNSUPPORTED("fmi2SerializedFMUstateSize"); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n; UNSUPPORTED("fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)s; (void)b; (void)n; UNSUPPORTED("fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    UNSUPPORTED("fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    UNSUPPORTED("fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    UNSUPPORTED("fmi2GetRealOutputDerivatives");
}
fmi2Status fmi2CancelStep(fmi2Component c) { UNSUPPORTED("fmi2CancelStep"); }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)core_do_step(M(c), "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    if (!core_allowed(M(c), "fmi2GetStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    if (s == fmi2DoStepStatus && value) { *value = fmi2OK; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (!core_allowed(M(c), "fmi2GetRealStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    if (s == fmi2LastSuccessfulTime && value) { *value = core_time(M(c)); return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    if (!core_allowed(M(c), "fmi2GetIntegerStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!core_allowed(M(c), "fmi2GetBooleanStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    if (s == fmi2Terminated && value) { *value = fmi2False; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    if (!core_allowed(M(c), "fmi2GetStringStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    return fmi2Discard;
}
