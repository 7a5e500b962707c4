/* The plant's two fast calls (fmu/src/instance.h: dipStepState, dipStepGrid) made through
 * their function pointers without ctypes' per-call argument machinery (about a microsecond a
 * call there, a tenth of that here). Part of the compiled hot path (tools/build_compiled.py,
 * rig.compiled): cosim.plant.fmu_plant uses it when the build is there and calls through ctypes
 * otherwise. Nothing but the call: every rule stays in the FMU and in fmu_plant.
 *
 * step_state(fn, instance, time_s, step_s, force, state_at) -> status
 * step_grid(fn, instance, time_ns, first_ns, step_ns, n, force, states_at, limits_at,
 *           last_at) -> steps done
 * fn, instance and the *_at buffers are addresses (int), as ctypes.addressof gives them. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

typedef int (*StepState)(void *, double, double, double, double *);
typedef int (*StepGrid)(void *, long long, long long, long long, int, double, double *, int *,
                        double *);

static int addresses(PyObject *const *args, Py_ssize_t n, void **out) {
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyLong_AsVoidPtr(args[i]);
        if (!out[i]) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "a null address");
            return -1;
        }
    }
    return 0;
}

static PyObject *step_state(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    (void)module;
    void *at[3];
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "step_state takes 6 arguments");
        return NULL;
    }
    if (addresses(args, 2, at) < 0 || addresses(args + 5, 1, at + 2) < 0) return NULL;
    const double t = PyFloat_AsDouble(args[2]), h = PyFloat_AsDouble(args[3]),
                 force = PyFloat_AsDouble(args[4]);
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromLong(((StepState)at[0])(at[1], t, h, force, (double *)at[2]));
}

static PyObject *step_grid(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    (void)module;
    void *at[5];
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "step_grid takes 10 arguments");
        return NULL;
    }
    if (addresses(args, 2, at) < 0 || addresses(args + 7, 3, at + 2) < 0) return NULL;
    const long long time_ns = PyLong_AsLongLong(args[2]), first_ns = PyLong_AsLongLong(args[3]),
                    step_ns = PyLong_AsLongLong(args[4]);
    const long n = PyLong_AsLong(args[5]);
    const double force = PyFloat_AsDouble(args[6]);
    if (PyErr_Occurred()) return NULL;
    if (n < 0 || n > 1 << 20) {
        PyErr_SetString(PyExc_ValueError, "step_grid: n out of range");
        return NULL;
    }
    return PyLong_FromLong(((StepGrid)at[0])(at[1], time_ns, first_ns, step_ns, (int)n, force,
                                             (double *)at[2], (int *)at[3], (double *)at[4]));
}

static PyMethodDef methods[] = {
    {"step_state", (PyCFunction)(void (*)(void))step_state, METH_FASTCALL,
     "dipStepState through its address: the status"},
    {"step_grid", (PyCFunction)(void (*)(void))step_grid, METH_FASTCALL,
     "dipStepGrid through its address: the steps done"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "cosim.plant._fmucall",
    "The plant's fast calls without ctypes (cosim.plant.fmu_plant).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fmucall(void) { return PyModule_Create(&module_def); }
