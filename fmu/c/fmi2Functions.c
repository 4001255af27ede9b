/* FMI 2.0 co-simulation shim of ShovelDrive: call-sequence checks, get/set by value reference,
 * doStep as an integer number of fixed internal steps. The standard headers (fmi2Functions.h,
 * fmi2FunctionTypes.h, fmi2TypesPlatform.h) are supplied by the importer. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include "fmi2Functions.h"
#include "model.h"

/* states of the FMI 2.0 co-simulation state machine, as bits for the call-sequence masks */
#define S_INSTANTIATED (1 << 0)
#define S_INIT         (1 << 1)
#define S_STEP         (1 << 2)
#define S_TERMINATED   (1 << 3)
#define S_ERROR        (1 << 4)
#define S_ANY_LIVE     (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)

typedef struct {
    ModelData m;
    fmi2CallbackFunctions cb;
} Instance;

static void log_message(ModelData *m, fmi2Status status, const char *category, const char *fmt, va_list ap) {
    Instance *in = (Instance *)m;
    if (!in->cb.logger) return;
    if (status < fmi2Error && !m->logging_on) return;  /* errors are always reported */
    char buf[1024], esc[2048];
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* The message is passed as the format string with no arguments, '%' doubled: a printf-style
     * importer prints it verbatim, and importers that cannot format varargs still get the text. */
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; ++i) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = 0;
    in->cb.logger(in->cb.componentEnvironment, m->instance_name ? m->instance_name : "?", status, category, esc);
}

static void model_log(ModelData *m, int is_error, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    log_message(m, is_error ? fmi2Error : fmi2OK, is_error ? "logStatusError" : "logEvents", fmt, ap);
    va_end(ap);
}

static void log_error(ModelData *m, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    log_message(m, fmi2Error, "logStatusError", fmt, ap);
    va_end(ap);
}

static int allowed(fmi2Component c, const char *fn, int mask) {
    if (!c) return 0;
    ModelData *m = &((Instance *)c)->m;
    if (m->state & mask) return 1;
    log_error(m, "%s: not allowed in the current state (bad call sequence)", fn);
    return 0;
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
    const char *name = instanceName ? instanceName : "";
    m->instance_name = (char *)functions->allocateMemory(strlen(name) + 1, 1);
    if (m->instance_name) strcpy(m->instance_name, name);
    m->logging_on = loggingOn != 0;
    if (fmuType != fmi2CoSimulation) {
        log_error(m, "fmi2Instantiate: ShovelDrive supports co-simulation only");
        goto fail;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_error(m, "fmi2Instantiate: GUID %s does not match the binary (%s)", fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        goto fail;
    }
    model_reset(m);
    m->state = S_INSTANTIATED;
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
    if (!allowed(c, "fmi2SetDebugLogging", S_ANY_LIVE)) return fmi2Error;
    ((Instance *)c)->m.logging_on = loggingOn != 0;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!allowed(c, "fmi2SetupExperiment", S_INSTANTIATED)) return fmi2Error;
    if (startTime != 0.0) {
        log_error(&((Instance *)c)->m, "fmi2SetupExperiment: startTime must be 0 (got %g)", startTime);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    if (!allowed(c, "fmi2EnterInitializationMode", S_INSTANTIATED)) return fmi2Error;
    ((Instance *)c)->m.state = S_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    if (!allowed(c, "fmi2ExitInitializationMode", S_INIT)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (model_initialize(m, model_log) != 0) {
        log_error(m, "fmi2ExitInitializationMode: invalid parameters, see the messages above");
        m->state = S_ERROR;
        return fmi2Error;
    }
    m->state = S_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    if (!allowed(c, "fmi2Terminate", S_STEP | S_ERROR)) return fmi2Error;
    ((Instance *)c)->m.state = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    if (!allowed(c, "fmi2Reset", S_ANY_LIVE)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    model_reset(m);
    m->state = S_INSTANTIATED;
    return fmi2OK;
}

#define GET_ALLOWED (S_INIT | S_STEP | S_TERMINATED | S_ERROR)

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    if (!allowed(c, "fmi2GetReal", GET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    if (m->state == S_INIT) model_prepare(m);  /* initial values of the calculated outputs */
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_R) { log_error(m, "fmi2GetReal: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        value[k] = m->r[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    if (!allowed(c, "fmi2GetInteger", GET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    if (m->state == S_INIT) model_prepare(m);
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_I) { log_error(m, "fmi2GetInteger: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        value[k] = m->i[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    if (!allowed(c, "fmi2GetBoolean", GET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_B) { log_error(m, "fmi2GetBoolean: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        value[k] = m->b[vr[k]] ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value;
    if (!allowed(c, "fmi2GetString", GET_ALLOWED)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    log_error(&((Instance *)c)->m, "fmi2GetString: ShovelDrive has no String variables");
    return fmi2Error;
}

/* May variable `vr` of causality `causality` be set now? Parameters are fixed: before
 * fmi2ExitInitializationMode only; inputs also while stepping. Outputs never. */
static int settable(ModelData *m, const char *fn, const char *name, unsigned char causality) {
    if (causality == 2) { log_error(m, "%s: %s is an output and cannot be set", fn, name); return 0; }
    if (causality == 0 && !(m->state & (S_INSTANTIATED | S_INIT))) {
        log_error(m, "%s: parameter %s is fixed and can only be set before initialisation ends", fn, name);
        return 0;
    }
    return 1;
}

#define SET_ALLOWED (S_INSTANTIATED | S_INIT | S_STEP)

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    if (!allowed(c, "fmi2SetReal", SET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_R) { log_error(m, "fmi2SetReal: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        if (!settable(m, "fmi2SetReal", R_NAME[vr[k]], R_CAUSALITY[vr[k]])) return fmi2Error;
        m->r[vr[k]] = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    if (!allowed(c, "fmi2SetInteger", SET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_I) { log_error(m, "fmi2SetInteger: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        if (!settable(m, "fmi2SetInteger", I_NAME[vr[k]], I_CAUSALITY[vr[k]])) return fmi2Error;
        m->i[vr[k]] = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    if (!allowed(c, "fmi2SetBoolean", SET_ALLOWED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] >= N_B) { log_error(m, "fmi2SetBoolean: unknown value reference %u", (unsigned)vr[k]); return fmi2Error; }
        if (!settable(m, "fmi2SetBoolean", B_NAME[vr[k]], B_CAUSALITY[vr[k]])) return fmi2Error;
        m->b[vr[k]] = value[k] != fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value;
    if (!allowed(c, "fmi2SetString", SET_ALLOWED)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    log_error(&((Instance *)c)->m, "fmi2SetString: ShovelDrive has no String variables");
    return fmi2Error;
}

static fmi2Status unsupported(fmi2Component c, const char *fn) {
    if (c) log_error(&((Instance *)c)->m, "%s is not supported by ShovelDrive", fn);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return unsupported(c, "fmi2GetFMUstate"); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; return unsupported(c, "fmi2SetFMUstate"); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; return unsupported(c, "fmi2FreeFMUstate"); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s; (void)n; return unsupported(c, "fmi2SerializedFMUstateSize");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n; return unsupported(c, "fmi2SerializeFMUstate");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)s; (void)b; (void)n; return unsupported(c, "fmi2DeSerializeFMUstate");
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(c, "fmi2DoStep", S_STEP)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    double now = (double)m->n_steps * m->dt;
    double tol = 1e-9 * (1.0 + fabs(now));
    if (!(fabs(currentCommunicationPoint - now) <= tol)) {
        log_error(m, "fmi2DoStep: communication point %.12g s does not match the FMU's time %.12g s", currentCommunicationPoint, now);
        return fmi2Error;
    }
    double n = communicationStepSize / m->dt;
    double n_round = floor(n + 0.5);
    if (!(communicationStepSize > 0.0) || n_round < 1.0 || fabs(n - n_round) > 1e-6 || n_round > 1e9) {
        log_error(m, "fmi2DoStep: communication step %.12g s is not a positive multiple of the internal step %.12g s",
                  communicationStepSize, m->dt);
        return fmi2Error;
    }
    m->sticky = 0;
    model_step(m, (int)n_round);
    model_outputs(m, 1);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    if (!allowed(c, "fmi2GetStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    if (s == fmi2DoStepStatus && value) { *value = fmi2OK; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (!allowed(c, "fmi2GetRealStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    ModelData *m = &((Instance *)c)->m;
    if (s == fmi2LastSuccessfulTime && value) { *value = (double)m->n_steps * m->dt; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    if (!allowed(c, "fmi2GetIntegerStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (!allowed(c, "fmi2GetBooleanStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    if (s == fmi2Terminated && value) { *value = fmi2False; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    if (!allowed(c, "fmi2GetStringStatus", S_STEP | S_TERMINATED)) return fmi2Error;
    return fmi2Discard;
}
