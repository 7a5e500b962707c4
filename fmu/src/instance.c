#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "instance.h"

/* Everything about the variables comes from the generated fmu_variables.h (the table in
 * cosim/fmu_variables.py): what each value reference is, and its start value. */
static const VariableKind kinds[VR_COUNT] = VARIABLE_KINDS;
static const double starts[VR_COUNT] = VARIABLE_STARTS;
static const unsigned state_outputs[STATE_SIZE] = STATE_OUTPUTS;
static const unsigned state_starts[STATE_SIZE] = STATE_STARTS;
static const char *const log_names[LOG_CATEGORY_COUNT] = LOG_CATEGORY_NAMES;
static const int log_is_debug[LOG_CATEGORY_COUNT] = LOG_CATEGORY_IS_DEBUG;
/* the table's state and model.h's must have the same length */
typedef char state_size_matches[STATE_SIZE == sizeof(((PlantState *)0)->q) / sizeof(double)
                                 ? 1 : -1];

/* doStep's currentCommunicationPoint must be the instance's time t to within
 * TIME_TOLERANCE * max(1 s, |t|): 1 ns up to 1 s, relative 1e-9 beyond (a master that adds its
 * steps in floating point stays far inside; one that skips or repeats a step does not). */
#define TIME_TOLERANCE 1e-9

static VariableKind kind_of(unsigned vr) { return vr < VR_COUNT ? kinds[vr] : VK_NONE; }

static void publish_outputs(Instance *inst) {
    for (int i = 0; i < STATE_SIZE; i++) inst->real[state_outputs[i]] = inst->s.q[i];
}

static void vlog(Instance *inst, LogCategory category, Status level, const char *fmt, va_list ap) {
    if (!inst->log || !inst->log_on[category]) return;
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    inst->log(inst->log_env, inst->name, level, log_names[category], buf);
}

void instance_log(Instance *inst, LogCategory category, Status level, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, category, level, fmt, ap);
    va_end(ap);
}

void instance_error(Instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, LOG_STATUS_ERROR, ST_ERROR, fmt, ap);
    va_end(ap);
}

int instance_init(Instance *inst, const char *name, int logging_on, LogFunction log,
                  void *log_env) {
    memset(inst, 0, sizeof *inst);
    inst->name = strdup(name ? name : "plant");
    if (!inst->name) return 0;
    inst->log = log;
    inst->log_env = log_env;
    for (int i = 0; i < LOG_CATEGORY_COUNT; i++)
        inst->log_on[i] = log_is_debug[i] ? logging_on != 0 : 1;
    instance_reset(inst);
    return 1;
}

Status instance_set_debug_logging(Instance *inst, int on, size_t n, const char *const names[]) {
    int next[LOG_CATEGORY_COUNT];
    memcpy(next, inst->log_on, sizeof next);
    if (n == 0) {
        for (int i = 0; i < LOG_CATEGORY_COUNT; i++)
            if (on || log_is_debug[i]) next[i] = on != 0;
    } else if (!names) {
        instance_error(inst, "setDebugLogging: %zu categories but no list", n);
        return ST_ERROR;
    }
    for (size_t k = 0; k < n; k++) {
        int found = -1;
        for (int i = 0; i < LOG_CATEGORY_COUNT && names[k]; i++)
            if (strcmp(names[k], log_names[i]) == 0) found = i;
        if (found < 0) {
            char known[128] = "";
            for (int i = 0; i < LOG_CATEGORY_COUNT; i++)
                snprintf(known + strlen(known), sizeof known - strlen(known), "%s%s",
                         i ? ", " : "", log_names[i]);
            instance_error(inst, "setDebugLogging: unknown log category \"%s\" (this FMU has %s)",
                           names[k] ? names[k] : "(null)", known);
            return ST_ERROR;
        }
        next[found] = on != 0;
    }
    memcpy(inst->log_on, next, sizeof next);
    return ST_OK;
}

void instance_release(Instance *inst) {
    free(inst->name);
    inst->name = 0;
}

void instance_reset(Instance *inst) {
    memcpy(inst->real, starts, sizeof starts);
    memset(&inst->s, 0, sizeof inst->s);
    inst->mode = MODE_INSTANTIATED;
}

Status instance_enter_init(Instance *inst, double start_time) {
    inst->real[VR_TIME] = start_time;
    inst->mode = MODE_INIT;
    return ST_OK;
}

static void load_params(Params *p, const double *r) {
    p->Mc = r[VR_MC]; p->m1 = r[VR_M1]; p->m2 = r[VR_M2];
    p->L1 = r[VR_L1]; p->L2 = r[VR_L2]; p->l1 = r[VR_LC1]; p->l2 = r[VR_LC2];
    p->J1 = r[VR_J1]; p->J2 = r[VR_J2];
    p->f = r[VR_FRICTION]; p->b1 = r[VR_B1]; p->b2 = r[VR_B2];
    p->g = r[VR_G];
    p->track_limit = r[VR_TRACK_LIMIT];
}

Status instance_exit_init(Instance *inst) {
    load_params(&inst->p, inst->real);
    const char *rule = "";
    const char *bad = model_invalid_parameter(&inst->p, inst->real[VR_SUBSTEP], &rule);
    if (bad) {
        instance_error(inst, "invalid parameter %s: must be %s", bad, rule);
        return ST_ERROR;
    }
    for (int i = 0; i < STATE_SIZE; i++) {
        const double v = inst->real[state_starts[i]];
        if (!isfinite(v)) {
            instance_error(inst, "invalid start value (value reference %u): not finite",
                           state_starts[i]);
            return ST_ERROR;
        }
        inst->s.q[i] = v;
    }
    if (fabs(inst->s.q[0]) > inst->p.track_limit) {
        instance_error(inst, "invalid parameter x0: |x0| beyond track_limit");
        return ST_ERROR;
    }
    inst->s.stop = 0;
    publish_outputs(inst);
    inst->mode = MODE_STEP;
    return ST_OK;
}

Status instance_do_step(Instance *inst, double current_time, double step) {
    if (inst->mode != MODE_STEP) {
        instance_error(inst, "doStep called outside step mode");
        return ST_ERROR;
    }
    const double now = inst->real[VR_TIME];
    if (!(fabs(current_time - now) <= TIME_TOLERANCE * fmax(1.0, fabs(now)))) {
        instance_error(inst, "doStep: currentCommunicationPoint %.17g s is not the FMU's time "
                       "%.17g s", current_time, now);
        return ST_ERROR;
    }
    if (!(step > 0.0) || !isfinite(inst->real[VR_F])) {
        instance_error(inst, "doStep: step must be > 0 and F finite");
        return ST_ERROR;
    }
    /* The sub-step is an upper bound: the step is split into equal parts no longer than it. */
    const double parts = ceil(step / inst->real[VR_SUBSTEP] - 1e-9);
    if (!(parts <= 1e7)) {
        instance_error(inst, "doStep: %g s in sub-steps of %g s is over 1e7 sub-steps",
                      step, inst->real[VR_SUBSTEP]);
        return ST_ERROR;
    }
    const int stop_before = inst->s.stop;
    model_advance(&inst->p, &inst->s, inst->real[VR_F], step, parts < 1.0 ? 1 : (int)parts);
    inst->real[VR_TIME] = current_time + step;
    publish_outputs(inst);
    if (inst->s.stop != stop_before) {
        if (inst->s.stop)
            instance_log(inst, LOG_EVENTS, ST_OK,
                         "the cart is at the %s end stop (x = %g m) at t = %g s",
                         inst->s.stop > 0 ? "right" : "left", inst->s.q[0], current_time + step);
        else
            instance_log(inst, LOG_EVENTS, ST_OK, "the cart left the end stop by t = %g s",
                         current_time + step);
    }
    for (int i = 0; i < STATE_SIZE; i++) {
        if (!isfinite(inst->s.q[i])) {
            instance_error(inst, "state became non-finite at t=%g", current_time + step);
            inst->mode = MODE_TERMINATED;
            return ST_ERROR;
        }
    }
    return ST_OK;
}

/* Not FMI: the rig's hot path (cosim.plant.fmu_plant) in one call instead of three, for an
 * instance of either glue (each embeds the Instance first). Exactly setFloat64(F) -> doStep(t, h)
 * -> getFloat64(the six states): the same checks, the same arithmetic, the same messages. */
DIP_EXPORT int dipStepState(void *instance, double current_time, double step, double force,
                            double state[STATE_SIZE]) {
    Instance *inst = (Instance *)instance;
    const unsigned vr_f = VR_F;
    const Status set = instance_set_real(inst, &vr_f, 1, &force);
    if (set != ST_OK) return (int)set;
    const Status status = instance_do_step(inst, current_time, step);
    for (int i = 0; i < STATE_SIZE; i++) state[i] = inst->real[state_outputs[i]];
    return (int)status;
}

/* Not FMI: n communication steps holding one force, each exactly dipStepState: the first of
 * first_ns, then step_ns each, the time counted in integer ns from time_ns and passed as
 * ns * 1e-9 s (as the rig's importer counts it). After step k, states[6k..6k+5] are the six
 * states and at_limit[k] is getBoolean(at_limit); last[] holds the states after the last good
 * step. Returns the number of steps that succeeded: n, or the index of the one refused (its
 * Status worse than a warning; the FMU logged why). */
DIP_EXPORT int dipStepGrid(void *instance, long long time_ns, long long first_ns,
                           long long step_ns, int n, double force, double states[],
                           int at_limit[], double last[STATE_SIZE]) {
    const unsigned vr_limit = VR_AT_LIMIT;
    long long t = time_ns, h = first_ns;
    for (int k = 0; k < n; k++) {
        double *s = states + (size_t)k * STATE_SIZE;
        if (dipStepState(instance, (double)t * 1e-9, (double)h * 1e-9, force, s) > ST_WARNING)
            return k;
        instance_get_bool((Instance *)instance, &vr_limit, 1, &at_limit[k]);
        memcpy(last, s, STATE_SIZE * sizeof *s);
        t += h;
        h = step_ns;
    }
    return n;
}

static Status bad_vr(Instance *inst, unsigned vr, const char *what) {
    instance_error(inst, "%s: value reference %u is not accessible this way", what, vr);
    return ST_ERROR;
}

Status instance_get_real(Instance *inst, const unsigned vr[], size_t n, double values[]) {
    for (size_t i = 0; i < n; i++) {
        const VariableKind k = kind_of(vr[i]);
        if (k == VK_NONE || k == VK_BOOLEAN_OUTPUT) return bad_vr(inst, vr[i], "get Float64");
        values[i] = inst->real[vr[i]];
    }
    return ST_OK;
}

Status instance_set_real(Instance *inst, const unsigned vr[], size_t n, const double values[]) {
    for (size_t i = 0; i < n; i++) {
        const VariableKind k = kind_of(vr[i]);
        if (k == VK_REAL_INPUT) {
            inst->real[vr[i]] = values[i];
        } else if (k == VK_REAL_PARAMETER) {
            if (inst->mode != MODE_INSTANTIATED && inst->mode != MODE_INIT) {
                instance_error(inst, "parameter (value reference %u) is fixed after "
                              "initialization; call reset first", vr[i]);
                return ST_ERROR;
            }
            inst->real[vr[i]] = values[i];
        } else {
            return bad_vr(inst, vr[i], "set Float64");
        }
    }
    return ST_OK;
}

Status instance_get_bool(Instance *inst, const unsigned vr[], size_t n, int values[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != VR_AT_LIMIT) return bad_vr(inst, vr[i], "get Boolean"); /* the only one */
        values[i] = inst->s.stop != 0;
    }
    return ST_OK;
}

Status instance_unsupported(Instance *inst, const char *function) {
    if (inst) instance_error(inst, "%s is not supported by this FMU", function);
    return ST_ERROR;
}

static Status state_error(Instance *inst, const char *what) {
    if (inst) instance_error(inst, "%s", what);
    return ST_ERROR;
}

void instance_save(const Instance *inst, Snapshot *snap) {
    memset(snap, 0, sizeof *snap); /* padding too: a state serializes to the same bytes */
    memcpy(snap->real, inst->real, sizeof snap->real);
    snap->p = inst->p;
    snap->s = inst->s;
    snap->mode = inst->mode;
}

void instance_restore(Instance *inst, const Snapshot *snap) {
    memcpy(inst->real, snap->real, sizeof snap->real);
    inst->p = snap->p;
    inst->s = snap->s;
    inst->mode = snap->mode;
}

Status instance_get_state(Instance *inst, void **state) {
    if (!*state) *state = malloc(sizeof(Snapshot));
    if (!*state) return state_error(inst, "get FMU state: out of memory");
    instance_save(inst, (Snapshot *)*state);
    return ST_OK;
}

Status instance_set_state(Instance *inst, const void *state) {
    if (!state) return state_error(inst, "set FMU state: no state given");
    instance_restore(inst, (const Snapshot *)state);
    return ST_OK;
}

void instance_free_state(void **state) {
    free(*state);
    *state = 0;
}

Status instance_serialize(Instance *inst, const void *state, unsigned char bytes[], size_t size) {
    if (!state || size != sizeof(Snapshot))
        return state_error(inst, "serialize FMU state: wrong size or no state");
    memcpy(bytes, state, sizeof(Snapshot));
    return ST_OK;
}

Status instance_deserialize(Instance *inst, const unsigned char bytes[], size_t size,
                            void **state) {
    if (size != sizeof(Snapshot))
        return state_error(inst, "deserialize FMU state: wrong size");
    if (!*state) *state = malloc(sizeof(Snapshot));
    if (!*state) return state_error(inst, "deserialize FMU state: out of memory");
    memcpy(*state, bytes, sizeof(Snapshot));
    return ST_OK;
}
