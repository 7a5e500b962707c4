/* FMI 3.0 Co-Simulation entry points: type translation onto instance.c, nothing else. */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "instance.h"

typedef struct {
    Instance core; /* first member: an Instance* is also a Wrapper* */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
} Wrapper;

#define INST ((Instance *)instance)
#define REFUSE(name) return (fmi3Status)instance_unsupported(INST, #name)

/* FMI 3's logMessage takes the message as plain text (no format): it goes as it is. */
static void forward_log(void *env, const char *name, Status level, const char *category, const char *msg) {
    (void)name;
    const Wrapper *w = env;
    if (w->log_message) w->log_message(w->env, (fmi3Status)level, category, msg);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean on, size_t n, const fmi3String cats[]) {
    return (fmi3Status)instance_set_debug_logging(INST, on, n, cats);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging_on,
                                         fmi3Boolean event_mode_used, fmi3Boolean early_return,
                                         const fmi3ValueReference required[], size_t n_required,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback intermediate) {
    (void)resources; (void)visible; (void)early_return; (void)required;
    (void)n_required; (void)intermediate;
    if (!token || strcmp(token, MODEL_GUID) != 0 || event_mode_used) {
        if (log) log(env, fmi3Error, "logStatusError",
                     "instantiation token mismatch or event mode requested (not supported)");
        return NULL;
    }
    Wrapper *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    w->env = env;
    w->log_message = log;
    if (!instance_init(&w->core, name, logging_on, forward_log, w)) { free(w); return NULL; }
    return w;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res,
                                          fmi3Boolean visible, fmi3Boolean logging_on,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)name; (void)token; (void)res; (void)visible; (void)logging_on;
    if (log) log(env, fmi3Error, "logStatusError", "Model Exchange is not supported");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String res,
                                               fmi3Boolean visible, fmi3Boolean logging_on,
                                               fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock_update,
                                               fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)res; (void)visible; (void)logging_on; (void)clock_update;
    (void)lock; (void)unlock;
    if (log) log(env, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    instance_release(INST);
    free(instance);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean tol_defined,
                                       fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stop_defined, fmi3Float64 stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    return (fmi3Status)instance_enter_init(INST, start);
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { return (fmi3Status)instance_exit_init(INST); }
fmi3Status fmi3Terminate(fmi3Instance instance) { INST->mode = MODE_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance instance) { instance_reset(INST); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                          fmi3Float64 v[], size_t nv) {
    if (nv != n) REFUSE(fmi3GetFloat64 with arrays);
    return (fmi3Status)instance_get_real(INST, vr, n, v);
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                          const fmi3Float64 v[], size_t nv) {
    if (nv != n) REFUSE(fmi3SetFloat64 with arrays);
    return (fmi3Status)instance_set_real(INST, vr, n, v);
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                          fmi3Boolean v[], size_t nv) {
    int tmp[8];
    if (nv != n || n > 8) REFUSE(fmi3GetBoolean with arrays);
    const Status st = instance_get_bool(INST, vr, n, tmp);
    for (size_t i = 0; i < n; i++) v[i] = tmp[i] != 0;
    return (fmi3Status)st;
}

/* Types this FMU has no variables of: any non-empty request is an error. */
#define NO_GET(name, T)                                                                       \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, T v[],     \
                    size_t nv) {                                                               \
        (void)vr; (void)v; (void)nv;                                                           \
        if (n) REFUSE(name);                                                                   \
        return fmi3OK;                                                                         \
    }
#define NO_SET(name, T)                                                                       \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,           \
                    const T v[], size_t nv) {                                                  \
        (void)vr; (void)v; (void)nv;                                                           \
        if (n) REFUSE(name);                                                                   \
        return fmi3OK;                                                                         \
    }
NO_GET(fmi3GetFloat32, fmi3Float32) NO_GET(fmi3GetInt8, fmi3Int8) NO_GET(fmi3GetUInt8, fmi3UInt8)
NO_GET(fmi3GetInt16, fmi3Int16) NO_GET(fmi3GetUInt16, fmi3UInt16) NO_GET(fmi3GetInt32, fmi3Int32)
NO_GET(fmi3GetUInt32, fmi3UInt32) NO_GET(fmi3GetInt64, fmi3Int64) NO_GET(fmi3GetUInt64, fmi3UInt64)
NO_GET(fmi3GetString, fmi3String)
NO_SET(fmi3SetFloat32, fmi3Float32) NO_SET(fmi3SetInt8, fmi3Int8) NO_SET(fmi3SetUInt8, fmi3UInt8)
NO_SET(fmi3SetInt16, fmi3Int16) NO_SET(fmi3SetUInt16, fmi3UInt16) NO_SET(fmi3SetInt32, fmi3Int32)
NO_SET(fmi3SetUInt32, fmi3UInt32) NO_SET(fmi3SetInt64, fmi3Int64) NO_SET(fmi3SetUInt64, fmi3UInt64)
NO_SET(fmi3SetString, fmi3String) NO_SET(fmi3SetBoolean, fmi3Boolean)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                         size_t sizes[], fmi3Binary v[], size_t nv) {
    (void)vr; (void)n; (void)sizes; (void)v; (void)nv; REFUSE(fmi3GetBinary);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                         const size_t sizes[], const fmi3Binary v[], size_t nv) {
    (void)vr; (void)n; (void)sizes; (void)v; (void)nv; REFUSE(fmi3SetBinary);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    (void)vr; (void)n; (void)v; REFUSE(fmi3GetClock);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]) {
    (void)vr; (void)n; (void)v; REFUSE(fmi3SetClock);
}

/* FMU state: a heap copy of the evolving part of the instance (instance.c). */
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    return (fmi3Status)instance_get_state(INST, state);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    return (fmi3Status)instance_set_state(INST, state);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    (void)instance;
    instance_free_state(state);
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    (void)instance; (void)state;
    *size = sizeof(Snapshot);
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    return (fmi3Status)instance_serialize(INST, state, bytes, size);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size,
                                   fmi3FMUState *state) {
    return (fmi3Status)instance_deserialize(INST, bytes, size, state);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior,
                      fmi3Boolean *event_needed, fmi3Boolean *terminate, fmi3Boolean *early,
                      fmi3Float64 *last_time) {
    (void)no_prior;
    const Status st = instance_do_step(INST, t, h);
    *event_needed = fmi3False;
    *terminate = st == ST_ERROR;
    *early = fmi3False;
    *last_time = INST->real[VR_TIME];
    return (fmi3Status)st;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n; REFUSE(fmi3GetNumberOfVariableDependencies);
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dep, size_t a[],
                                       fmi3ValueReference b[], size_t c[], fmi3DependencyKind d[],
                                       size_t n) {
    (void)dep; (void)a; (void)b; (void)c; (void)d; (void)n; REFUSE(fmi3GetVariableDependencies);
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu,
                                        const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[],
                                        size_t ns, fmi3Float64 out[], size_t no) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)out; (void)no;
    REFUSE(fmi3GetDirectionalDerivative);
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu,
                                    const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[],
                                    size_t ns, fmi3Float64 out[], size_t no) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)out; (void)no;
    REFUSE(fmi3GetAdjointDerivative);
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                    const fmi3Int32 orders[], fmi3Float64 v[], size_t nv) {
    (void)vr; (void)n; (void)orders; (void)v; (void)nv; REFUSE(fmi3GetOutputDerivatives);
}

/* Modes and interfaces this FMU does not offer; fmpy binds every symbol, so they exist. */
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { REFUSE(fmi3EnterEventMode); }
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { REFUSE(fmi3EnterConfigurationMode); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { REFUSE(fmi3ExitConfigurationMode); }
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { REFUSE(fmi3EnterStepMode); }
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { REFUSE(fmi3EnterContinuousTimeMode); }
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { REFUSE(fmi3EvaluateDiscreteStates); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                  fmi3Float64 i[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)i; (void)q; REFUSE(fmi3GetIntervalDecimal);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                   fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)c; (void)r; (void)q; REFUSE(fmi3GetIntervalFraction);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; REFUSE(fmi3GetShiftDecimal);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                fmi3UInt64 c[], fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; REFUSE(fmi3GetShiftFraction);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                  const fmi3Float64 i[]) {
    (void)vr; (void)n; (void)i; REFUSE(fmi3SetIntervalDecimal);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                   const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; REFUSE(fmi3SetIntervalFraction);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                               const fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; REFUSE(fmi3SetShiftDecimal);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n,
                                const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; REFUSE(fmi3SetShiftFraction);
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *a, fmi3Boolean *b,
                                    fmi3Boolean *c, fmi3Boolean *d, fmi3Boolean *e, fmi3Float64 *f) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; REFUSE(fmi3UpdateDiscreteStates);
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *c) {
    (void)a; (void)b; (void)c; REFUSE(fmi3CompletedIntegratorStep);
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 t) { (void)t; REFUSE(fmi3SetTime); }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t n) {
    (void)x; (void)n; REFUSE(fmi3SetContinuousStates);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 d[], size_t n) {
    (void)d; (void)n; REFUSE(fmi3GetContinuousStateDerivatives);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 e[], size_t n) {
    (void)e; (void)n; REFUSE(fmi3GetEventIndicators);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; REFUSE(fmi3GetContinuousStates);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; REFUSE(fmi3GetNominalsOfContinuousStates);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    (void)n; REFUSE(fmi3GetNumberOfEventIndicators);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    (void)n; REFUSE(fmi3GetNumberOfContinuousStates);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference c, fmi3Float64 t) {
    (void)c; (void)t; REFUSE(fmi3ActivateModelPartition);
}
