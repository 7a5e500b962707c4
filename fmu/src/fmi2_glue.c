/* FMI 2.0 Co-Simulation entry points: type translation onto instance.c, nothing else. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "instance.h"

typedef struct {
    Instance core;                 /* first member: an Instance* is also a Wrapper* */
    fmi2CallbackFunctions callbacks;
} Wrapper;

#define INST ((Instance *)c)

/* FMI 2's logger takes a printf format: the message goes as the format itself, every '%'
 * doubled and no further arguments, so a logger that formats it and one that prints it as it
 * comes (a plain importer) both show the text (the latter with the '%'s doubled). */
static void log_text(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                     fmi2String category, const char *msg) {
    char format[1024];
    size_t k = 0;
    for (const char *c = msg; *c && k + 2 < sizeof format; c++) {
        if (*c == '%') format[k++] = '%';
        format[k++] = *c;
    }
    format[k] = '\0';
    cb->logger(cb->componentEnvironment, name, status, category, format);
}

static void forward_log(void *env, const char *name, Status level, const char *category, const char *msg) {
    const Wrapper *w = env;
    if (w->callbacks.logger) log_text(&w->callbacks, name, (fmi2Status)level, category, msg);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    return (fmi2Status)instance_set_debug_logging(INST, on, n, cats);
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *callbacks,
                              fmi2Boolean visible, fmi2Boolean logging_on) {
    (void)resources; (void)visible;
    if (type != fmi2CoSimulation || !guid || strcmp(guid, MODEL_GUID) != 0) {
        if (callbacks && callbacks->logger) {
            char msg[160];
            snprintf(msg, sizeof msg, "only Co-Simulation with GUID %s is supported", MODEL_GUID);
            log_text(callbacks, name, fmi2Error, "logStatusError", msg);
        }
        return NULL;
    }
    Wrapper *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    if (callbacks) w->callbacks = *callbacks;
    if (!instance_init(&w->core, name, logging_on, forward_log, w)) { free(w); return NULL; }
    return w;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    instance_release(INST);
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    INST->real[VR_TIME] = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return (fmi2Status)instance_enter_init(INST, INST->real[VR_TIME]);
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return (fmi2Status)instance_exit_init(INST); }
fmi2Status fmi2Terminate(fmi2Component c) { INST->mode = MODE_TERMINATED; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { instance_reset(INST); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    return (fmi2Status)instance_get_real(INST, vr, n, v);
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    return (fmi2Status)instance_set_real(INST, vr, n, v);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    return (fmi2Status)instance_get_bool(INST, vr, n, v);
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)vr; (void)v; return n ? (fmi2Status)instance_unsupported(INST, "fmi2GetInteger") : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr; (void)v; return n ? (fmi2Status)instance_unsupported(INST, "fmi2GetString") : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)vr; (void)v; return n ? (fmi2Status)instance_unsupported(INST, "fmi2SetInteger") : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v; return n ? (fmi2Status)instance_unsupported(INST, "fmi2SetBoolean") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr; (void)v; return n ? (fmi2Status)instance_unsupported(INST, "fmi2SetString") : fmi2OK;
}

/* FMU state: a heap copy of the evolving part of the instance (instance.c). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    return (fmi2Status)instance_get_state(INST, state);
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    return (fmi2Status)instance_set_state(INST, state);
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    instance_free_state(state);
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state;
    *size = sizeof(Snapshot);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    return (fmi2Status)instance_serialize(INST, state, (unsigned char *)bytes, size);
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    return (fmi2Status)instance_deserialize(INST, (const unsigned char *)bytes, size, state);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dz[], fmi2Real du[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dz; (void)du;
    return (fmi2Status)instance_unsupported(INST, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return (fmi2Status)instance_unsupported(INST, "fmi2SetRealInputDerivatives");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return (fmi2Status)instance_unsupported(INST, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    return (fmi2Status)instance_do_step(INST, t, h);
}
fmi2Status fmi2CancelStep(fmi2Component c) { return (fmi2Status)instance_unsupported(INST, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s; (void)v; return (fmi2Status)instance_unsupported(INST, "fmi2GetStatus");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s == fmi2LastSuccessfulTime) { *v = INST->real[VR_TIME]; return fmi2OK; }
    return (fmi2Status)instance_unsupported(INST, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)s; (void)v; return (fmi2Status)instance_unsupported(INST, "fmi2GetIntegerStatus");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)s; (void)v; return (fmi2Status)instance_unsupported(INST, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)s; (void)v; return (fmi2Status)instance_unsupported(INST, "fmi2GetStringStatus");
}

/* Model Exchange is not offered, but fmpy binds every symbol, so they exist and refuse. */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *e) { (void)e; return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean a, fmi2Boolean *b, fmi2Boolean *d) {
    (void)a; (void)b; (void)d; return (fmi2Status)instance_unsupported(INST, "ME");
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)t; return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    (void)x; (void)n; return (fmi2Status)instance_unsupported(INST, "ME");
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real d[], size_t n) { (void)d; (void)n; return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real e[], size_t n) { (void)e; (void)n; return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) { (void)x; (void)n; return (fmi2Status)instance_unsupported(INST, "ME"); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)x; (void)n; return (fmi2Status)instance_unsupported(INST, "ME");
}
