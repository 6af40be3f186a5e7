/* controller_driver.c -- minimal C importer for the controller FMU built by
 * fmus/controller_export.py. Not part of the FMU; used by
 * tests/test_controller_fmu.py (valgrind leak check, C step cost).
 *
 *   controller_driver <library.so> <guid> <step_s> leak  <rounds>   instantiate/step/state/misuse/free loops
 *   controller_driver <library.so> <guid> <step_s> bench <steps>    prints "<steps> <seconds> <checksum>"
 *
 * Value references: the first three entries of
 * fmus.controller_export.CONTROLLER_VARIABLES (reference 0, y_measured 1,
 * V 2). bench: the reference is 50 um and the measurement differs from it by
 * a zero-mean triangle wave (+-0.2 um, 400 steps a period), so the command
 * keeps moving inside the amplifier range and the canceller (if any) reverses
 * twice a period. Exit code 0 on success; in
 * "leak" mode also checks that every block from allocateMemory was given back.
 *
 * Build: cc -std=c99 -O2 -I <fmpy>/c-code controller_driver.c -ldl  (the FMI 2.0 headers:
 *        piezobench.fmus.export.fmi2_headers_dir())
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

static long g_outstanding = 0; /* driver-local bookkeeping, not FMU state */

static void *alloc_cb(size_t n, size_t size) {
    void *p = calloc(n, size);
    if (p) g_outstanding++;
    return p;
}

static void free_cb(void *p) {
    if (p) g_outstanding--;
    free(p);
}

static void logger_cb(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                      fmi2String category, fmi2String message, ...) {
    (void)env; (void)name; (void)status; (void)category; (void)message;
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(2);
    }
    return p;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#define CHECK(x) do { if ((x) != fmi2OK) { fprintf(stderr, "line %d: %s failed\n", __LINE__, #x); return 3; } } while (0)
#define EXPECT_ERROR(x) do { if ((x) != fmi2Error) { fprintf(stderr, "line %d: %s not rejected\n", __LINE__, #x); return 4; } } while (0)

int main(int argc, char **argv) {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInit;
    fmi2ExitInitializationModeTYPE *exitInit;
    fmi2SetRealTYPE *setReal;
    fmi2GetRealTYPE *getReal;
    fmi2DoStepTYPE *doStep;
    fmi2ResetTYPE *reset;
    fmi2TerminateTYPE *terminate;
    fmi2GetFMUstateTYPE *getState;
    fmi2SetFMUstateTYPE *setState;
    fmi2FreeFMUstateTYPE *freeState;
    fmi2SerializedFMUstateSizeTYPE *serialSize;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    fmi2CallbackFunctions cb;
    const fmi2ValueReference vin[2] = {0, 1}, vout = 2;
    double h, u[2], V = 0.0, acc = 0.0;
    long n, r, k;
    if (argc != 6) {
        fprintf(stderr, "usage: %s library.so guid step_s leak|bench n\n", argv[0]);
        return 1;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    *(void **)&instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&freeInstance = sym(lib, "fmi2FreeInstance");
    *(void **)&setupExperiment = sym(lib, "fmi2SetupExperiment");
    *(void **)&enterInit = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&exitInit = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&setReal = sym(lib, "fmi2SetReal");
    *(void **)&getReal = sym(lib, "fmi2GetReal");
    *(void **)&doStep = sym(lib, "fmi2DoStep");
    *(void **)&reset = sym(lib, "fmi2Reset");
    *(void **)&terminate = sym(lib, "fmi2Terminate");
    *(void **)&getState = sym(lib, "fmi2GetFMUstate");
    *(void **)&setState = sym(lib, "fmi2SetFMUstate");
    *(void **)&freeState = sym(lib, "fmi2FreeFMUstate");
    *(void **)&serialSize = sym(lib, "fmi2SerializedFMUstateSize");
    *(void **)&serialize = sym(lib, "fmi2SerializeFMUstate");
    *(void **)&deserialize = sym(lib, "fmi2DeSerializeFMUstate");
    memset(&cb, 0, sizeof cb);
    cb.logger = logger_cb;
    cb.allocateMemory = alloc_cb;
    cb.freeMemory = free_cb;
    h = strtod(argv[3], NULL);
    n = atol(argv[5]);

    if (strcmp(argv[4], "bench") == 0) {
        fmi2Component c = instantiate("bench", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        double t = 0.0, t0, t1;
        if (!c) return 3;
        CHECK(setupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CHECK(enterInit(c));
        CHECK(exitInit(c));
        u[0] = 5e-5;
        t0 = now();
        for (k = 0; k < n; k++) {
            const long phase = k % 400;
            u[1] = u[0] + 2e-7 * ((phase < 200 ? (double)phase : (double)(400 - phase)) / 100.0 - 1.0);
            setReal(c, vin, 2, u);
            doStep(c, t, h, fmi2True);
            getReal(c, &vout, 1, &V);
            acc += V;
            t += h;
        }
        t1 = now();
        printf("%ld %.9f %g\n", n, t1 - t0, acc);
        freeInstance(c);
        dlclose(lib);
        return 0;
    }

    for (r = 0; r < n; r++) {
        fmi2Component c, d;
        fmi2FMUstate s = NULL, s2 = NULL;
        size_t size = 0;
        fmi2Byte *buf;
        double t = 0.0, nan = strtod("nan", NULL);
        if (instantiate("x", fmi2CoSimulation, "{wrong}", NULL, &cb, fmi2False, fmi2False) != NULL) return 5;
        c = instantiate("a", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2True);
        d = instantiate("b", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        if (!c || !d) return 3;
        EXPECT_ERROR(doStep(c, 0.0, h, fmi2True));
        CHECK(setupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CHECK(enterInit(c));
        CHECK(exitInit(c));
        u[1] = 0.0;
        for (k = 0; k < 2000; k++) {
            u[0] = (k / 500) % 2 ? 1e-4 : 2e-5; /* steps up and down: canceller reversals */
            u[1] += 0.01 * (u[0] - u[1]);
            CHECK(setReal(c, vin, 2, u));
            CHECK(doStep(c, t, h, fmi2False));
            CHECK(getReal(c, &vout, 1, &V));
            t += h;
            if (k == 1000) CHECK(getState(c, &s));
        }
        EXPECT_ERROR(setReal(c, vin, 1, &nan));
        EXPECT_ERROR(setReal(c, &vout, 1, &V));
        CHECK(serialSize(c, s, &size));
        buf = (fmi2Byte *)malloc(size);
        CHECK(serialize(c, s, buf, size));
        CHECK(deserialize(d, buf, size, &s2));
        CHECK(setState(d, s2));
        buf[0] ^= 1;
        EXPECT_ERROR(deserialize(d, buf, size, &s2));
        free(buf);
        CHECK(getState(c, &s)); /* re-use */
        CHECK(setState(c, s));
        CHECK(freeState(c, &s));
        CHECK(freeState(d, &s2));
        EXPECT_ERROR(doStep(c, t, 2.0 * h, fmi2False)); /* not the loop period: the step fails */
        CHECK(terminate(c));
        CHECK(reset(c));
        freeInstance(c);
        freeInstance(d);
    }
    dlclose(lib);
    if (g_outstanding != 0) {
        fprintf(stderr, "%ld blocks from allocateMemory not freed\n", g_outstanding);
        return 6;
    }
    printf("ok rounds=%ld\n", n);
    return 0;
}
