/*
 * tedhr_fmi2.c: the FMI 2.0 co-simulation binary of the TedHR FMUs.
 *
 * Every FMU built by `tedhr build-fmus` carries this library as
 * binaries/<platform>/<modelIdentifier>.so. It forwards each fmi2 call to the pythonfmu slave
 * (a pythonfmu.Fmi2Slave subclass from the FMU's resources folder) through the CPython C API,
 * written against the FMI 2.0.4 standard (section 4, co-simulation). It replaces pythonfmu
 * 0.7.0's generic binary for two reasons (README, "Importing the FMUs"):
 *
 *   - errors: a Python exception in the slave returns fmi2Error with the slave's message; the
 *     instance stays valid, so the host may fmi2Reset or fmi2FreeInstance it (FMI 2.0 2.1.3).
 *     pythonfmu's binary turns every exception into fmi2Fatal;
 *   - cost: fmi2GetReal/fmi2SetReal of Real inputs and outputs read and write the slave's flat
 *     buffer directly (TedhrSlave._native_table), with the slave's finiteness and minimum checks;
 *     any other call is one method call of the slave.
 *
 * Slave interface used (pythonfmu.Fmi2Slave): the class named like the model identifier in the
 * module named by resources/slavemodule.txt, constructed with the keywords instance_name,
 * resources and visible; setup_experiment, enter_initialization_mode,
 * exit_initialization_mode, do_step (a false result is fmi2Discard), terminate,
 * get_/set_{real,integer,boolean,string}, _get_fmu_state, _set_fmu_state, _serialize_state and
 * _deserialize_state (a data-only layout, fmus/fmu_state.py: the bytes a host passes are parsed and
 * checked by the slave, never unpickled), and log_queue (LogMsg: status, category, msg);
 * optionally _advance(t, h), do_step without its checks of t and h (made here, in C, instead).
 * fmi2Reset calls the slave's optional _reset() (TedhrSlave: back to the just-instantiated state on the
 * same object, keeping its variables, value table and buffer), and constructs a new slave object, as
 * fmi2Instantiate does, for a slave without one or when it fails. The slave is constructed with
 * the keyword guid (the host's fmuGUID) too, and refuses a GUID other than its build's.
 *
 * Python: a host that is a Python process (fmpy, libcosimpy) already has an interpreter; in any
 * other host the library initialises one (never finalised) and needs the CPython shared library
 * loaded first (LD_PRELOAD), like pythonfmu's. Built with the limited API of Python 3.10, so
 * one binary serves CPython 3.10 and newer.
 */
#define Py_LIMITED_API 0x030A0000
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef int (*native_step_fn)(double t, double h, const intptr_t *table, double *cells);
/* the C steps' return codes (fmus/native_steps.py: DONE, FALLBACK, NOT_FINITE and above); 0 is what a
 * numba cfunc returns when it raised, never "made" */
enum { NATIVE_DONE = 1, NATIVE_FALLBACK = 2, NATIVE_REST = 3 };

typedef struct {
    PyObject *cls;          /* the slave class */
    PyObject *slave;        /* the slave object */
    PyObject *strings;      /* list keeping the bytes behind the last fmi2GetString alive */
    PyObject *queue;        /* the slave's log_queue list */
    PyObject *do_step;      /* the slave's bound do_step method */
    PyObject *advance;      /* its bound _advance (TedhrSlave: do_step once t, h are checked), or NULL */
    PyObject *reset;        /* its bound _reset (TedhrSlave: fmi2Reset on the same object), or NULL */
    char *instance_name;
    char *guid;             /* the host's fmuGUID, checked by the slave */
    char *resources;        /* resources folder, a file system path */
    int visible;
    int logging_on;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    double last_time;
    int terminated;
    /* the slave's flat Real buffer (TedhrSlave._native_table): get/set of Real inputs and outputs
     * run here, without Python; everything else goes to the slave's methods */
    double *rbuf;
    size_t ntab;            /* table size: value references 0 .. ntab-1 */
    long *pos;              /* position in rbuf, -1: not a Real input/output */
    double *lo;             /* minimum of an input, -inf: none */
    unsigned char *is_in;
    /* the slave's C step (TedhrSlave._native_step, fmus/native_steps.py): fmi2DoStep calls it without
     * Python; it returns NATIVE_DONE (made), NATIVE_FALLBACK (nothing changed: the Python path), >=
     * NATIVE_REST (_native_rest finishes) or 0 (it raised: the Python path, which reports the error) */
    native_step_fn native;
    const intptr_t *ntable; /* its arrays: (address, rows, columns) each */
    double *ncells;         /* [0] armed, [1] the slave's time, [2] the time check's slack, then its scalars */
    PyObject *rest;         /* the slave's bound _native_rest */
} Component;

typedef struct {
    PyObject *state;        /* what _get_fmu_state returned */
    PyObject *bytes;        /* its serialisation, cached between the size and serialize calls */
} State;

/* ------------------------------------------------------------------ interpreter */
static pthread_once_t py_once = PTHREAD_ONCE_INIT;

static void py_init(void)
{
    if (!Py_IsInitialized()) {  /* a host that is not a Python process */
        Py_InitializeEx(0);
        PyEval_SaveThread();    /* every call takes the GIL with PyGILState_Ensure */
    }
}

/* ------------------------------------------------------------------ logging */
/* The host's logger gets the message as its format with no arguments: many hosts (fmpy's ctypes
 * callbacks among them) cannot read variadic arguments. So the text must be printf-safe: slave
 * messages already are (TedhrSlave.log doubles '%'), this library's own go through say(). */
static void emit(Component *c, fmi2Status status, const char *category, const char *format)
{
    if (c->logger == NULL || (status == fmi2OK && !c->logging_on))
        return;
    c->logger(c->env, c->instance_name, status, category, format);
}

static void say(Component *c, fmi2Status status, const char *category, const char *text)
{
    size_t n = strlen(text), k = 0;
    char *f = malloc(2 * n + 1);
    if (f == NULL)
        return;
    for (size_t i = 0; i < n; i++) {
        if (text[i] == '%')
            f[k++] = '%';
        f[k++] = text[i];
    }
    f[k] = 0;
    emit(c, status, category, f);
    free(f);
}

/* Forward the slave's queued LogMsg objects to the host; returns the worst status among them. */
static fmi2Status drain_log(Component *c)
{
    fmi2Status worst = fmi2OK;
    PyObject *queue = c->queue;
    if (queue == NULL || !PyList_Check(queue) || PyList_Size(queue) == 0)
        return worst;       /* the common case: nothing to say */
    Py_ssize_t n = PyList_Check(queue) ? PyList_Size(queue) : 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *m = PyList_GetItem(queue, i); /* borrowed */
        PyObject *st = PyObject_GetAttrString(m, "status");
        PyObject *cat = PyObject_GetAttrString(m, "category");
        PyObject *msg = PyObject_GetAttrString(m, "msg");
        long status = st ? PyLong_AsLong(st) : (long)fmi2OK;
        const char *cs = (cat && cat != Py_None) ? PyUnicode_AsUTF8AndSize(cat, NULL) : NULL;
        PyObject *text = msg ? PyObject_Str(msg) : NULL;
        const char *ms = text ? PyUnicode_AsUTF8AndSize(text, NULL) : NULL;
        PyErr_Clear();
        if (status < fmi2OK || status > fmi2Pending)
            status = fmi2OK;
        if ((fmi2Status)status > worst)
            worst = (fmi2Status)status;
        emit(c, (fmi2Status)status, cs ? cs : "logAll", ms ? ms : "(unreadable log message)");
        Py_XDECREF(st);
        Py_XDECREF(cat);
        Py_XDECREF(msg);
        Py_XDECREF(text);
    }
    PyList_SetSlice(queue, 0, n, NULL);
    PyErr_Clear();
    return worst;
}

/* After a failed Python call: forward the slave's own messages; if none of them was an error,
 * log the exception itself. Always fmi2Error: the slave object is intact. */
static fmi2Status fail(Component *c, const char *where)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    fmi2Status worst = drain_log(c);
    if (worst < fmi2Error) {
        PyObject *text = value ? PyObject_Str(value) : NULL;
        PyObject *tname = type ? PyObject_GetAttrString(type, "__name__") : NULL;
        const char *ts = tname ? PyUnicode_AsUTF8AndSize(tname, NULL) : NULL;
        const char *vs = text ? PyUnicode_AsUTF8AndSize(text, NULL) : NULL;
        PyErr_Clear();
        size_t len = strlen(where) + (ts ? strlen(ts) : 9) + (vs ? strlen(vs) : 0) + 64;
        char *buf = malloc(len);
        if (buf != NULL) {
            snprintf(buf, len, "%s: %s: %s", where, ts ? ts : "exception", vs ? vs : "");
            say(c, fmi2Error, "logStatusError", buf);
            free(buf);
        }
        Py_XDECREF(text);
        Py_XDECREF(tname);
    }
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    return fmi2Error;
}

/* The result of a slave method call: fmi2OK (queued messages forwarded) or fmi2Error. */
static fmi2Status done(Component *c, PyObject *result, const char *where)
{
    if (result == NULL)
        return fail(c, where);
    Py_DECREF(result);
    return drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK;
}

/* ------------------------------------------------------------------ helpers */
static char *copy_str(const char *s)
{
    size_t n = strlen(s) + 1;
    char *d = malloc(n);
    if (d != NULL)
        memcpy(d, s, n);
    return d;
}

/* fmuResourceLocation is a URI (file:///path, file:/path, file://host/path); percent-decoded. */
static char *uri_to_path(const char *uri)
{
    const char *p = uri;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (*p != '/') {        /* file://host/path: skip the host (localhost) */
            const char *slash = strchr(p, '/');
            p = slash ? slash : p + strlen(p);
        }
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    char *out = malloc(strlen(p) + 1), *o = out;
    if (out == NULL)
        return NULL;
    for (; *p; p++) {
        if (p[0] == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], 0};
            *o++ = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            *o++ = *p;
        }
    }
    *o = 0;
    size_t n = strlen(out);     /* no trailing slash, as pythonfmu passes it */
    while (n > 1 && out[n - 1] == '/')
        out[--n] = 0;
    return out;
}

/* The model identifier: the file name of this library without its extension. */
static char *model_identifier(void)
{
    Dl_info info;
    if (dladdr((void *)&fmi2Instantiate, &info) == 0 || info.dli_fname == NULL)
        return NULL;
    const char *base = strrchr(info.dli_fname, '/');
    base = base ? base + 1 : info.dli_fname;
    char *id = copy_str(base);
    if (id != NULL) {
        char *dot = strrchr(id, '.');
        if (dot != NULL)
            *dot = 0;
    }
    return id;
}

/* The slave class: with the resources folder first on sys.path (for the import only), the module of
 * slavemodule.txt is imported, and its attribute named like the model identifier is the class. */
static PyObject *load_class(Component *c, char **why)
{
    static char msg[1024];
    char *id = model_identifier();
    size_t n = strlen(c->resources) + 32;
    char *txt = malloc(n);
    PyObject *cls = NULL;
    if (id == NULL || txt == NULL) {
        *why = "cannot determine the model identifier from the library's file name";
        goto out;
    }
    snprintf(txt, n, "%s/slavemodule.txt", c->resources);
    FILE *f = fopen(txt, "r");
    char module[512] = {0};
    if (f == NULL || fgets(module, sizeof module, f) == NULL) {
        snprintf(msg, sizeof msg, "cannot read %s: is fmuResourceLocation the FMU's resources folder?", txt);
        *why = msg;
        if (f)
            fclose(f);
        goto out;
    }
    fclose(f);
    module[strcspn(module, "\r\n")] = 0;
    PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
    PyObject *res = PyUnicode_FromString(c->resources);
    int inserted = sys_path != NULL && res != NULL && PySequence_Contains(sys_path, res) == 0 &&
                   PyList_Insert(sys_path, 0, res) == 0;
    PyObject *mod = PyImport_ImportModule(module);
    if (inserted) {
        /* The slave's packages are imported now. Left on sys.path, the folder would shadow the host's
         * own packages of the same names in every later import and in the processes it spawns (a
         * campaign's Dask workers inherit sys.path): take it off again. */
        PyObject *type, *value, *tb;
        PyErr_Fetch(&type, &value, &tb);
        Py_ssize_t i = PySequence_Index(sys_path, res);
        if (i >= 0)
            PySequence_DelItem(sys_path, i);
        PyErr_Clear();
        PyErr_Restore(type, value, tb);
    }
    Py_XDECREF(res);
    if (mod == NULL) {
        PyObject *type, *value, *tb;
        PyErr_Fetch(&type, &value, &tb);
        PyObject *text = value ? PyObject_Str(value) : NULL;
        const char *vs = text ? PyUnicode_AsUTF8AndSize(text, NULL) : NULL;
        snprintf(msg, sizeof msg, "importing %s from %s failed: %s", module, c->resources, vs ? vs : "?");
        *why = msg;
        Py_XDECREF(text);
        Py_XDECREF(type);
        Py_XDECREF(value);
        Py_XDECREF(tb);
        PyErr_Clear();
        goto out;
    }
    cls = PyObject_GetAttrString(mod, id);
    Py_DECREF(mod);
    if (cls == NULL) {
        PyErr_Clear();
        snprintf(msg, sizeof msg, "module %s has no slave class %s", module, id);
        *why = msg;
    }
out:
    free(id);
    free(txt);
    return cls;
}

/* A new slave object from the class (fmi2Instantiate, fmi2Reset); NULL with a Python error set. */
static PyObject *construct(Component *c)
{
    PyObject *args = PyTuple_New(0);
    PyObject *kw = Py_BuildValue("{s:s,s:s,s:O,s:s}", "instance_name", c->instance_name,
                                 "resources", c->resources, "visible", c->visible ? Py_True : Py_False,
                                 "guid", c->guid);
    PyObject *obj = (args && kw) ? PyObject_Call(c->cls, args, kw) : NULL;
    Py_XDECREF(args);
    Py_XDECREF(kw);
    return obj;
}

/* Read the slave's table; without one (another slave class) every call goes to Python. */
static void clear_table(Component *c)
{
    free(c->pos);
    free(c->lo);
    free(c->is_in);
    c->rbuf = NULL;
    c->pos = NULL;
    c->lo = NULL;
    c->is_in = NULL;
    c->ntab = 0;
}

static void load_table(Component *c)
{
    clear_table(c);
    PyObject *t = PyObject_CallMethod(c->slave, "_native_table", NULL);
    PyObject *rows = NULL;
    if (t == NULL || !PyTuple_Check(t) || PyTuple_Size(t) != 3)
        goto out;
    void *addr = PyLong_AsVoidPtr(PyTuple_GetItem(t, 0));
    Py_ssize_t len = PyLong_AsSsize_t(PyTuple_GetItem(t, 1));
    rows = PySequence_List(PyTuple_GetItem(t, 2));
    if (addr == NULL || len < 0 || rows == NULL || PyErr_Occurred())
        goto out;
    Py_ssize_t n = PyList_Size(rows);
    size_t ntab = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *row = PyList_GetItem(rows, i);
        if (!PyTuple_Check(row) || PyTuple_Size(row) != 4)
            goto out;   /* not the table this library knows: every call goes to Python */
        long vr = PyLong_AsLong(PyTuple_GetItem(row, 0));
        if (vr >= 0 && (size_t)vr + 1 > ntab)
            ntab = (size_t)vr + 1;
    }
    c->pos = malloc(ntab * sizeof *c->pos + 1);
    c->lo = malloc(ntab * sizeof *c->lo + 1);
    c->is_in = calloc(ntab + 1, 1);
    if (c->pos == NULL || c->lo == NULL || c->is_in == NULL || PyErr_Occurred())
        goto fail;
    for (size_t k = 0; k < ntab; k++)
        c->pos[k] = -1;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *row = PyList_GetItem(rows, i);
        long vr = PyLong_AsLong(PyTuple_GetItem(row, 0));
        long j = PyLong_AsLong(PyTuple_GetItem(row, 1));
        double lo = PyFloat_AsDouble(PyTuple_GetItem(row, 2));
        int in = PyObject_IsTrue(PyTuple_GetItem(row, 3));
        if (PyErr_Occurred() || vr < 0 || j < 0 || j >= len)
            goto fail;
        c->pos[vr] = j;
        c->lo[vr] = lo;
        c->is_in[vr] = in == 1;
    }
    c->rbuf = (double *)addr;
    c->ntab = ntab;     /* the buffer lives as long as c->slave, which holds it (adopt) */
    goto out;
fail:
    clear_table(c);
out:
    Py_XDECREF(rows);
    Py_XDECREF(t);
    PyErr_Clear();
}

/* The slave's C step, when it has one: (function, table, cells) addresses from _native_step. */
static void load_native(Component *c)  /* after adopt has cleared them */
{
    PyObject *t = PyObject_CallMethod(c->slave, "_native_step", NULL);
    if (t != NULL && PyTuple_Check(t) && PyTuple_Size(t) == 3) {
        void *fn = PyLong_AsVoidPtr(PyTuple_GetItem(t, 0));
        void *table = PyLong_AsVoidPtr(PyTuple_GetItem(t, 1));
        void *cells = PyLong_AsVoidPtr(PyTuple_GetItem(t, 2));
        PyObject *rest = PyObject_GetAttrString(c->slave, "_native_rest");
        if (fn && table && cells && rest && !PyErr_Occurred()) {
            c->native = (native_step_fn)fn;   /* the arrays live as long as c->slave, which holds them */
            c->ntable = (const intptr_t *)table;
            c->ncells = (double *)cells;
            c->rest = rest;
        } else {
            Py_XDECREF(rest);
        }
    }
    Py_XDECREF(t);
    PyErr_Clear();  /* no C step (no numba, another slave): every doStep goes to Python */
}

/* Make `slave` (a new reference, taken over) the instance's slave object, with what is looked up
 * once per object: its log queue, its bound do_step, its value table and its C step. NULL releases it all. */
static void adopt(Component *c, PyObject *slave)
{
    clear_table(c);
    c->native = NULL;
    c->ntable = NULL;
    c->ncells = NULL;
    Py_CLEAR(c->rest);
    Py_CLEAR(c->queue);
    Py_CLEAR(c->do_step);
    Py_CLEAR(c->advance);
    Py_CLEAR(c->reset);
    Py_XDECREF(c->slave);
    c->slave = slave;
    if (slave == NULL)
        return;
    c->queue = PyObject_GetAttrString(slave, "log_queue");
    c->do_step = PyObject_GetAttrString(slave, "do_step");
    c->advance = PyObject_GetAttrString(slave, "_advance");
    PyErr_Clear();
    c->reset = PyObject_GetAttrString(slave, "_reset");
    PyErr_Clear();
    load_table(c);
    load_native(c);
}

static int fast_get(const Component *c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (c->rbuf == NULL)
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= c->ntab || c->pos[vr[i]] < 0)
            return 0;
    for (size_t i = 0; i < nvr; i++)
        value[i] = c->rbuf[c->pos[vr[i]]];
    return 1;
}

/* Only Real inputs, every value finite and within its minimum: else the slave checks and reports. */
static int fast_set(const Component *c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    if (c->rbuf == NULL)
        return 0;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= c->ntab || !c->is_in[vr[i]] || !isfinite(value[i]) || !(value[i] >= c->lo[vr[i]]))
            return 0;
    for (size_t i = 0; i < nvr; i++)
        c->rbuf[c->pos[vr[i]]] = value[i];
    return 1;
}

#define ENTER(c)                                        \
    Component *c = (Component *)component;              \
    if (c == NULL)                                      \
        return fmi2Error;                               \
    PyGILState_STATE gil_ = PyGILState_Ensure();        \
    fmi2Status status_ = fmi2OK

#define LEAVE()                 \
    PyGILState_Release(gil_);   \
    return status_

/* ------------------------------------------------------------------ inquire, instantiate */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Component *c = calloc(1, sizeof *c);
    if (c == NULL)
        return NULL;
    c->instance_name = copy_str(instanceName ? instanceName : "");
    c->guid = copy_str(fmuGUID ? fmuGUID : "");
    c->logger = functions ? functions->logger : NULL;
    c->env = functions ? functions->componentEnvironment : NULL;
    c->visible = visible;
    c->logging_on = loggingOn;
    if (fmuType != fmi2CoSimulation) {
        say(c, fmi2Error, "logStatusError", "this FMU supports co-simulation only (fmuType fmi2CoSimulation)");
        free(c->instance_name);
        free(c->guid);
        free(c);
        return NULL;
    }
    if (fmuResourceLocation == NULL) {
        say(c, fmi2Error, "logStatusError", "fmuResourceLocation is missing: pass the URI of the FMU's resources folder");
        free(c->instance_name);
        free(c->guid);
        free(c);
        return NULL;
    }
    c->resources = uri_to_path(fmuResourceLocation);
    pthread_once(&py_once, py_init);
    PyGILState_STATE gil = PyGILState_Ensure();
    char *why = NULL;
    c->cls = load_class(c, &why);
    if (c->cls != NULL) {
        PyObject *slave = construct(c);
        if (slave == NULL) {
            fail(c, "fmi2Instantiate");
        } else {
            c->strings = PyList_New(0);
            adopt(c, slave);
            drain_log(c);
        }
    } else {
        say(c, fmi2Error, "logStatusError", why);
    }
    int ok = c->slave != NULL;
    if (!ok)
        Py_XDECREF(c->cls);
    PyGILState_Release(gil);
    if (!ok) {
        free(c->resources);
        free(c->instance_name);
        free(c->guid);
        free(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component component)
{
    Component *c = (Component *)component;
    if (c == NULL)
        return;
    PyGILState_STATE gil = PyGILState_Ensure();
    adopt(c, NULL);
    Py_XDECREF(c->cls);
    Py_XDECREF(c->strings);
    PyGILState_Release(gil);
    free(c->resources);
    free(c->instance_name);
    free(c->guid);
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    Component *c = (Component *)component;
    if (c == NULL)
        return fmi2Error;
    c->logging_on = loggingOn;
    return fmi2OK;
}

/* ------------------------------------------------------------------ initialisation, stepping */
fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ENTER(c);
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : (Py_INCREF(Py_None), Py_None);
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : (Py_INCREF(Py_None), Py_None);
    c->last_time = startTime;
    status_ = done(c, PyObject_CallMethod(c->slave, "setup_experiment", "(dOO)", startTime, stop, tol),
                   "fmi2SetupExperiment");
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    LEAVE();
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component)
{
    ENTER(c);
    status_ = done(c, PyObject_CallMethod(c->slave, "enter_initialization_mode", NULL),
                   "fmi2EnterInitializationMode");
    LEAVE();
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component)
{
    ENTER(c);
    status_ = done(c, PyObject_CallMethod(c->slave, "exit_initialization_mode", NULL),
                   "fmi2ExitInitializationMode");
    LEAVE();
}

fmi2Status fmi2Terminate(fmi2Component component)
{
    ENTER(c);
    status_ = done(c, PyObject_CallMethod(c->slave, "terminate", NULL), "fmi2Terminate");
    c->terminated = 1;
    LEAVE();
}

fmi2Status fmi2Reset(fmi2Component component)
{
    ENTER(c);
    PyObject *again = c->reset ? PyObject_CallObject(c->reset, NULL) : NULL;
    if (again != NULL) {  /* the same object, as after fmi2Instantiate: its buffer and table stay valid */
        Py_DECREF(again);
        c->terminated = 0;
        status_ = drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK;
        LEAVE();
    }
    PyErr_Clear();  /* no _reset, or it failed: a new slave object */
    PyObject *fresh = construct(c);
    if (fresh == NULL) {
        status_ = fail(c, "fmi2Reset");
    } else {
        adopt(c, fresh);
        c->terminated = 0;
        status_ = drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK;
    }
    LEAVE();
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    Component *c0 = (Component *)component;
    if (c0 == NULL)
        return fmi2Error;
    /* The C step: armed (step mode, arrays bound), a finite h >= 0 and a finite t not behind the slave's
     * time by more than the slave's slack (relative, as its Python step checks: a master's sum of steps
     * may differ from the slave's by rounding). Everything else, and what the C step leaves
     * (NATIVE_FALLBACK, or 0 when it raised), goes to Python as before. */
    int code = NATIVE_FALLBACK;
    double tc = currentCommunicationPoint, hc = communicationStepSize;
    const double *cells = c0->ncells;
    if (c0->native != NULL && cells[0] == 1.0 && isfinite(tc) && isfinite(hc) && hc >= 0.0 &&
        !(tc < cells[1] && cells[1] - tc > cells[2] * fmax(1.0, fabs(cells[1])))) {
        code = c0->native(tc, hc, c0->ntable, c0->ncells);
        if (code == NATIVE_DONE) {
            c0->ncells[1] = tc + hc;    /* the slave's time, as its Python step sets it */
            c0->last_time = tc + hc;
            return fmi2OK;
        }
    }
    ENTER(c);
    PyObject *r;
    if (code >= NATIVE_REST && c->rest != NULL) {
        r = PyObject_CallFunction(c->rest, "idd", code, tc, hc);  /* the kernel ran: the slave finishes */
    } else {
        PyObject *t = PyFloat_FromDouble(tc), *h = PyFloat_FromDouble(hc);
        /* a finite t and a finite h >= 0 go straight to _advance; anything else (or a slave without
         * _advance) to do_step, which reports it */
        PyObject *step = (c->advance && isfinite(tc) && isfinite(hc) && hc >= 0.0) ? c->advance : c->do_step;
        r = (step && t && h) ? PyObject_CallFunctionObjArgs(step, t, h, NULL) : NULL;
        Py_XDECREF(t);
        Py_XDECREF(h);
    }
    if (r == NULL) {
        status_ = fail(c, "fmi2DoStep");
    } else {
        int ok = PyObject_IsTrue(r);
        Py_DECREF(r);
        fmi2Status logged = drain_log(c);
        if (ok == 1 && logged < fmi2Error) {
            c->last_time = currentCommunicationPoint + communicationStepSize;
        } else {
            status_ = logged >= fmi2Error ? fmi2Error : fmi2Discard;
            if (status_ == fmi2Discard)
                c->terminated = 1;
        }
    }
    LEAVE();
}

fmi2Status fmi2CancelStep(fmi2Component component)
{
    Component *c = (Component *)component;
    if (c != NULL)
        say(c, fmi2Error, "logStatusError", "fmi2CancelStep: doStep is synchronous (canRunAsynchronuously = false)");
    return fmi2Error;
}

/* ------------------------------------------------------------------ values */
static PyObject *refs(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *t = PyTuple_New((Py_ssize_t)nvr);
    for (size_t i = 0; t != NULL && i < nvr; i++)
        PyTuple_SetItem(t, (Py_ssize_t)i, PyLong_FromUnsignedLong(vr[i]));
    return t;
}

/* Call getter `name` and return its result as a list of exactly nvr items (new reference). */
static PyObject *get_values(Component *c, const char *name, const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *t = refs(vr, nvr);
    PyObject *r = t ? PyObject_CallMethod(c->slave, name, "(O)", t) : NULL;
    Py_XDECREF(t);
    if (r == NULL)
        return NULL;
    PyObject *list = PySequence_List(r);
    Py_DECREF(r);
    if (list != NULL && PyList_Size(list) != (Py_ssize_t)nvr) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references", name,
                     PyList_Size(list), nvr);
        Py_DECREF(list);
        return NULL;
    }
    return list;
}

static fmi2Status set_values(Component *c, const char *name, const fmi2ValueReference vr[], size_t nvr,
                             PyObject *values, const char *where)
{
    PyObject *t = refs(vr, nvr);
    PyObject *r = (t && values) ? PyObject_CallMethod(c->slave, name, "(OO)", t, values) : NULL;
    Py_XDECREF(t);
    Py_XDECREF(values);
    return done(c, r, where);
}

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (component != NULL && fast_get((Component *)component, vr, nvr, value))
        return fmi2OK;
    ENTER(c);
    PyObject *list = get_values(c, "get_real", vr, nvr);
    if (list == NULL) {
        status_ = fail(c, "fmi2GetReal");
    } else {
        for (size_t i = 0; i < nvr; i++)
            value[i] = PyFloat_AsDouble(PyList_GetItem(list, (Py_ssize_t)i));
        Py_DECREF(list);
        status_ = PyErr_Occurred() ? fail(c, "fmi2GetReal") : (drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK);
    }
    LEAVE();
}

fmi2Status fmi2GetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    ENTER(c);
    PyObject *list = get_values(c, "get_integer", vr, nvr);
    if (list == NULL) {
        status_ = fail(c, "fmi2GetInteger");
    } else {
        for (size_t i = 0; i < nvr; i++)
            value[i] = (fmi2Integer)PyLong_AsLong(PyList_GetItem(list, (Py_ssize_t)i));
        Py_DECREF(list);
        status_ = PyErr_Occurred() ? fail(c, "fmi2GetInteger") : (drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK);
    }
    LEAVE();
}

fmi2Status fmi2GetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    ENTER(c);
    PyObject *list = get_values(c, "get_boolean", vr, nvr);
    if (list == NULL) {
        status_ = fail(c, "fmi2GetBoolean");
    } else {
        for (size_t i = 0; i < nvr; i++) {
            int b = PyObject_IsTrue(PyList_GetItem(list, (Py_ssize_t)i));
            value[i] = b > 0 ? fmi2True : fmi2False;
        }
        Py_DECREF(list);
        status_ = PyErr_Occurred() ? fail(c, "fmi2GetBoolean") : (drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK);
    }
    LEAVE();
}

fmi2Status fmi2GetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    ENTER(c);
    PyObject *list = get_values(c, "get_string", vr, nvr);
    if (list == NULL) {
        status_ = fail(c, "fmi2GetString");
    } else {
        /* the strings stay valid until the next fmi2GetString of this instance (FMI 2.0 2.1.7) */
        PyObject *keep = PyList_New(0);
        for (size_t i = 0; keep != NULL && i < nvr; i++) {
            PyObject *s = PyObject_Str(PyList_GetItem(list, (Py_ssize_t)i));
            PyObject *b = s ? PyUnicode_AsUTF8String(s) : NULL;
            Py_XDECREF(s);
            if (b == NULL)
                break;
            PyList_Append(keep, b);
            value[i] = PyBytes_AsString(b);
            Py_DECREF(b);
        }
        Py_DECREF(list);
        if (PyErr_Occurred() || keep == NULL) {
            Py_XDECREF(keep);
            status_ = fail(c, "fmi2GetString");
        } else {
            Py_XDECREF(c->strings);
            c->strings = keep;
            status_ = drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK;
        }
    }
    LEAVE();
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    if (component != NULL && fast_set((Component *)component, vr, nvr, value))
        return fmi2OK;
    ENTER(c);
    PyObject *v = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; v != NULL && i < nvr; i++)
        PyList_SetItem(v, (Py_ssize_t)i, PyFloat_FromDouble(value[i]));
    status_ = set_values(c, "set_real", vr, nvr, v, "fmi2SetReal");
    LEAVE();
}

fmi2Status fmi2SetInteger(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    ENTER(c);
    PyObject *v = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; v != NULL && i < nvr; i++)
        PyList_SetItem(v, (Py_ssize_t)i, PyLong_FromLong(value[i]));
    status_ = set_values(c, "set_integer", vr, nvr, v, "fmi2SetInteger");
    LEAVE();
}

fmi2Status fmi2SetBoolean(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    ENTER(c);
    PyObject *v = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; v != NULL && i < nvr; i++)
        PyList_SetItem(v, (Py_ssize_t)i, PyBool_FromLong(value[i] != fmi2False));
    status_ = set_values(c, "set_boolean", vr, nvr, v, "fmi2SetBoolean");
    LEAVE();
}

fmi2Status fmi2SetString(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    ENTER(c);
    PyObject *v = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; v != NULL && i < nvr; i++)
        PyList_SetItem(v, (Py_ssize_t)i, PyUnicode_FromString(value[i] ? value[i] : ""));
    if (PyErr_Occurred()) {
        Py_XDECREF(v);
        status_ = fail(c, "fmi2SetString");
    } else {
        status_ = set_values(c, "set_string", vr, nvr, v, "fmi2SetString");
    }
    LEAVE();
}

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate *FMUstate)
{
    ENTER(c);
    PyObject *s = PyObject_CallMethod(c->slave, "_get_fmu_state", NULL);
    if (s == NULL) {
        status_ = fail(c, "fmi2GetFMUstate");
    } else {
        State *st = (State *)*FMUstate;
        if (st == NULL)
            st = calloc(1, sizeof *st);
        if (st == NULL) {
            Py_DECREF(s);
            say(c, fmi2Error, "logStatusError", "fmi2GetFMUstate: out of memory");
            status_ = fmi2Error;
        } else {
            Py_XDECREF(st->state);
            Py_XDECREF(st->bytes);
            st->state = s;
            st->bytes = NULL;
            *FMUstate = st;
            status_ = drain_log(c) >= fmi2Error ? fmi2Error : fmi2OK;
        }
    }
    LEAVE();
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate)
{
    ENTER(c);
    State *st = (State *)FMUstate;
    if (st == NULL || st->state == NULL) {
        say(c, fmi2Error, "logStatusError", "fmi2SetFMUstate: no FMU state given");
        status_ = fmi2Error;
    } else {
        status_ = done(c, PyObject_CallMethod(c->slave, "_set_fmu_state", "(O)", st->state), "fmi2SetFMUstate");
    }
    LEAVE();
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate *FMUstate)
{
    ENTER(c);
    (void)c;
    if (FMUstate != NULL && *FMUstate != NULL) {
        State *st = (State *)*FMUstate;
        Py_XDECREF(st->state);
        Py_XDECREF(st->bytes);
        free(st);
        *FMUstate = NULL;
    }
    LEAVE();
}

/* The serialised state (cached in the State): a new reference to bytes, or NULL with a Python error. */
static PyObject *state_bytes(Component *c, State *st)
{
    if (st->bytes == NULL) {
        PyObject *b = PyObject_CallMethod(c->slave, "_serialize_state", "(O)", st->state);
        if (b == NULL)
            return NULL;
        if (!PyBytes_Check(b)) {
            Py_DECREF(b);
            PyErr_SetString(PyExc_TypeError, "_serialize_state did not return bytes");
            return NULL;
        }
        st->bytes = b;
    }
    Py_INCREF(st->bytes);
    return st->bytes;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate, size_t *size)
{
    ENTER(c);
    State *st = (State *)FMUstate;
    PyObject *b = st ? state_bytes(c, st) : NULL;
    if (b == NULL) {
        status_ = st ? fail(c, "fmi2SerializedFMUstateSize") : fmi2Error;
    } else {
        *size = (size_t)PyBytes_Size(b);
        Py_DECREF(b);
    }
    LEAVE();
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    ENTER(c);
    State *st = (State *)FMUstate;
    PyObject *b = st ? state_bytes(c, st) : NULL;
    if (b == NULL) {
        status_ = st ? fail(c, "fmi2SerializeFMUstate") : fmi2Error;
    } else {
        size_t n = (size_t)PyBytes_Size(b);
        if (n > size) {
            say(c, fmi2Error, "logStatusError", "fmi2SerializeFMUstate: buffer smaller than fmi2SerializedFMUstateSize");
            status_ = fmi2Error;
        } else {
            memcpy(serializedState, PyBytes_AsString(b), n);
        }
        Py_DECREF(b);
    }
    LEAVE();
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    ENTER(c);
    PyObject *b = PyBytes_FromStringAndSize(serializedState, (Py_ssize_t)size);
    PyObject *s = b ? PyObject_CallMethod(c->slave, "_deserialize_state", "(O)", b) : NULL;
    if (s == NULL) {
        Py_XDECREF(b);
        status_ = fail(c, "fmi2DeSerializeFMUstate");
    } else {
        State *st = calloc(1, sizeof *st);
        if (st == NULL) {
            Py_DECREF(s);
            Py_XDECREF(b);
            status_ = fmi2Error;
        } else {
            st->state = s;
            st->bytes = b;
            *FMUstate = st;
        }
    }
    LEAVE();
}

/* ------------------------------------------------------------------ not provided */
static fmi2Status unsupported(fmi2Component component, const char *what)
{
    Component *c = (Component *)component;
    if (c != NULL)
        say(c, fmi2Error, "logStatusError", what);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative = false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives: not provided (canInterpolateInputs = false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder = 0)");
}

/* ------------------------------------------------------------------ status */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus: doStep is synchronous, there is no pending status");
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real *value)
{
    Component *c = (Component *)component;
    if (c == NULL || s != fmi2LastSuccessfulTime)
        return unsupported(component, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is provided");
    *value = c->last_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetIntegerStatus: no integer status is provided");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean *value)
{
    Component *c = (Component *)component;
    if (c == NULL || s != fmi2Terminated)
        return unsupported(component, "fmi2GetBooleanStatus: only fmi2Terminated is provided");
    *value = c->terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStringStatus: doStep is synchronous, there is no pending status");
}
