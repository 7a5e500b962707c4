/* The FMU instance shared by the FMI 2 and FMI 3 glue: variable storage, life cycle and
 * stepping. The glue files only translate FMI types and calls onto these functions.
 *
 * Call sequence (both FMI versions):
 *   instance_init -> [set parameters/start values] -> instance_enter_init -> instance_exit_init
 *   -> { set F, instance_do_step, get outputs }* -> instance_reset -> ... -> instance_release.
 * Parameters can be set only before instance_exit_init; a failed exit_init (bad parameter)
 * leaves the instance in initialization so the caller can fix the value and try again. */
#ifndef DIP_INSTANCE_H
#define DIP_INSTANCE_H

#include <stddef.h>
#include "fmu_variables.h" /* generated from cosim/fmu_variables.py by the build */
#include "model.h"

typedef enum { ST_OK = 0, ST_WARNING = 1, ST_ERROR = 3 } Status;
typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED } Mode;

/* Logger supplied by the glue: level is a Status, message already formatted (plain text: a
 * glue whose logger takes a format, as FMI 2's does, escapes it). */
typedef void (*LogFunction)(void *env, const char *instance_name, Status level,
                            const char *category, const char *message);

typedef struct {
    double real[VR_COUNT]; /* FMI-visible Float64 values, indexed by value reference */
    int log_on[LOG_CATEGORY_COUNT]; /* which categories reach the logger (not FMU state) */
    Params p;              /* copied from real[] when initialization ends */
    PlantState s;
    Mode mode;
    char *name;
    LogFunction log;
    void *log_env;
} Instance;

/* Initializes an instance in caller-owned memory (the glue embeds it); 0 on failure.
 * logging_on switches the debug log categories; errors are logged either way. */
int instance_init(Instance *inst, const char *name, int logging_on, LogFunction log,
                  void *log_env);
void instance_release(Instance *inst);
void instance_reset(Instance *inst); /* keeps the log settings */
/* setDebugLogging of both FMI versions. n = 0: on switches every category on, off switches the
 * debug ones off (errors stay on). n > 0: the named categories go on or off; an unknown or NULL
 * name is an error and changes nothing. */
Status instance_set_debug_logging(Instance *inst, int on, size_t n, const char *const names[]);
Status instance_enter_init(Instance *inst, double start_time);
/* current_time must be the instance's time (see TIME_TOLERANCE in instance.c). */
Status instance_exit_init(Instance *inst);
Status instance_do_step(Instance *inst, double current_time, double step);
Status instance_get_real(Instance *inst, const unsigned vr[], size_t n, double values[]);
Status instance_set_real(Instance *inst, const unsigned vr[], size_t n, const double values[]);
Status instance_get_bool(Instance *inst, const unsigned vr[], size_t n, int values[]);
Status instance_unsupported(Instance *inst, const char *function);
#ifdef __GNUC__
#define DIP_EXPORT __attribute__((visibility("default")))
#else
#define DIP_EXPORT
#endif
/* Outside FMI, for the rig's own importer: set F, doStep, read the six states into state[]
 * (as getFloat64 of the state outputs would), in one call; returns the worst Status. */
DIP_EXPORT int dipStepState(void *instance, double current_time, double step, double force,
                            double state[STATE_SIZE]);
/* n such steps in one call (the stepper's whole grid steps between two events): see instance.c. */
DIP_EXPORT int dipStepGrid(void *instance, long long time_ns, long long first_ns,
                           long long step_ns, int n, double force, double states[],
                           int at_limit[], double last[STATE_SIZE]);

/* Snapshot of everything that evolves: a plain copy of the instance minus the identity. */
typedef struct { double real[VR_COUNT]; Params p; PlantState s; Mode mode; } Snapshot;
void instance_save(const Instance *inst, Snapshot *snap);
void instance_restore(Instance *inst, const Snapshot *snap);

/* FMU state objects for both glues: *state is allocated on first use and then reused. */
Status instance_get_state(Instance *inst, void **state);
Status instance_set_state(Instance *inst, const void *state);
void instance_free_state(void **state);
Status instance_serialize(Instance *inst, const void *state, unsigned char bytes[], size_t size);
Status instance_deserialize(Instance *inst, const unsigned char bytes[], size_t size,
                            void **state);

#ifdef __GNUC__
#define DIP_PRINTF(f, a) __attribute__((format(printf, f, a)))
#else
#define DIP_PRINTF(f, a)
#endif
/* A printf-formatted message in a category, if that category is on. */
void instance_log(Instance *inst, LogCategory category, Status level, const char *fmt, ...)
    DIP_PRINTF(4, 5);
/* An error message (category logStatusError, status Error). */
void instance_error(Instance *inst, const char *fmt, ...) DIP_PRINTF(2, 3);

#endif
