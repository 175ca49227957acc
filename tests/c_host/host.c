/* A host that is not a Python process: loads an FMU's binary with dlopen and flies one step,
 * the way a C tool (Simulink, OpenModelica, libcosim's command line) does. tests/test_fmus.py
 * builds and runs it. Usage: host <binary.so> <resources folder> <guid> <vr p[3]> <vr mass> <vr p_start[3]>.
 * It sets p_start[3] = 10 m and lets the plant fall for 0.1 s with the rotors off. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env, (void)category;
    va_list ap;
    va_start(ap, message);
    printf("LOG %d %s: ", (int)status, name);
    vprintf(message, ap);
    printf("\n");
    va_end(ap);
}

#define LOAD(T, name) T name = (T)dlsym(lib, #name); if (!name) { printf("MISSING %s\n", #name); return 2; }

int main(int argc, char **argv)
{
    if (argc != 7) return 2;
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("DLOPEN %s\n", dlerror()); return 2; }
    LOAD(fmi2InstantiateTYPE *, fmi2Instantiate)
    LOAD(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
    LOAD(fmi2DoStepTYPE *, fmi2DoStep)
    LOAD(fmi2GetRealTYPE *, fmi2GetReal)
    LOAD(fmi2SetRealTYPE *, fmi2SetReal)
    LOAD(fmi2ResetTYPE *, fmi2Reset)
    LOAD(fmi2TerminateTYPE *, fmi2Terminate)
    LOAD(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    char uri[4096];
    snprintf(uri, sizeof uri, "file://%s", argv[2]);
    fmi2Component c = fmi2Instantiate("c_host", fmi2CoSimulation, argv[3], uri, &cb, fmi2False, fmi2True);
    if (!c) { printf("INSTANTIATE failed\n"); return 1; }
    fmi2ValueReference p3 = (fmi2ValueReference)atoi(argv[4]), mass = (fmi2ValueReference)atoi(argv[5]);
    fmi2ValueReference z0 = (fmi2ValueReference)atoi(argv[6]);
    fmi2Real ten = 10.0;
    /* a bad parameter first: fmi2Error, then reset and a good run */
    fmi2Real bad = -1.0;
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2EnterInitializationMode(c);
    fmi2SetReal(c, &mass, 1, &bad);
    printf("BAD %d\n", (int)fmi2ExitInitializationMode(c));
    printf("RESET %d\n", (int)fmi2Reset(c));
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2EnterInitializationMode(c);
    fmi2SetReal(c, &z0, 1, &ten);
    fmi2ExitInitializationMode(c);
    fmi2Status st = fmi2OK;
    for (int k = 0; k < 10 && st == fmi2OK; k++)   /* no thrust: 0.1 s of free fall */
        st = fmi2DoStep(c, 0.01 * k, 0.01, fmi2True);
    fmi2Real z = 0.0;
    fmi2GetReal(c, &p3, 1, &z);
    printf("STEP %d Z %.17g\n", (int)st, z);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
