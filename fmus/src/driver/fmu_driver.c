/* fmu_driver.c -- minimal C importer for the FMUs built by fmus/export.py.
 * Not part of the FMU; used by tests/test_fmu.py (valgrind leak check) and
 * bench/fmu_step.py (time the C stepping alone, without Python).
 *
 *   fmu_driver <library.so> <guid> leak  <rounds>   instantiate/step/state/misuse/free loops
 *   fmu_driver <library.so> <guid> bench <steps>    prints "<steps> <seconds>"
 *
 * Value references: input 0, output 1, the first two entries of
 * fmus.export.VARIABLES (V, tip_displacement) and PASSTHROUGH_VARIABLES (u, y);
 * tests/test_export.py checks that they stay there.  Exit code 0 on success;
 * in "leak" mode also checks that every block from allocateMemory was given
 * back.
 *
 * Build: cc -std=c99 -O2 -I <fmpy>/c-code fmu_driver.c -ldl  (the FMI 2.0 headers:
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
static long g_messages = 0;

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
    g_messages++;
}

typedef struct {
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
} Api;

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
/* fmi2DoStep returns fmi2Warning for a step whose input was clamped */
#define CHECK_STEP(x) do { fmi2Status st_ = (x); if (st_ != fmi2OK && st_ != fmi2Warning) { fprintf(stderr, "line %d: %s failed\n", __LINE__, #x); return 3; } } while (0)
#define EXPECT_ERROR(x) do { if ((x) != fmi2Error) { fprintf(stderr, "line %d: %s not rejected\n", __LINE__, #x); return 4; } } while (0)

int main(int argc, char **argv) {
    void *lib;
    Api f;
    fmi2CallbackFunctions cb;
    const fmi2ValueReference vin = 0, vout = 1;
    long rounds, r, k;
    if (argc != 5) {
        fprintf(stderr, "usage: %s library.so guid leak|bench n\n", argv[0]);
        return 1;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    *(void **)&f.instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&f.freeInstance = sym(lib, "fmi2FreeInstance");
    *(void **)&f.setupExperiment = sym(lib, "fmi2SetupExperiment");
    *(void **)&f.enterInit = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&f.exitInit = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&f.setReal = sym(lib, "fmi2SetReal");
    *(void **)&f.getReal = sym(lib, "fmi2GetReal");
    *(void **)&f.doStep = sym(lib, "fmi2DoStep");
    *(void **)&f.reset = sym(lib, "fmi2Reset");
    *(void **)&f.terminate = sym(lib, "fmi2Terminate");
    *(void **)&f.getState = sym(lib, "fmi2GetFMUstate");
    *(void **)&f.setState = sym(lib, "fmi2SetFMUstate");
    *(void **)&f.freeState = sym(lib, "fmi2FreeFMUstate");
    *(void **)&f.serialSize = sym(lib, "fmi2SerializedFMUstateSize");
    *(void **)&f.serialize = sym(lib, "fmi2SerializeFMUstate");
    *(void **)&f.deserialize = sym(lib, "fmi2DeSerializeFMUstate");
    memset(&cb, 0, sizeof cb);
    cb.logger = logger_cb;
    cb.allocateMemory = alloc_cb;
    cb.freeMemory = free_cb;
    rounds = atol(argv[4]);

    if (strcmp(argv[3], "bench") == 0) {
        fmi2Component c = f.instantiate("bench", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        double t = 0.0, h = 5e-5, v, y = 0.0, acc = 0.0, t0, t1;
        if (!c) return 3;
        CHECK(f.setupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CHECK(f.enterInit(c));
        CHECK(f.exitInit(c));
        t0 = now();
        for (k = 0; k < rounds; k++) {
            v = 30.0 + 25.0 * (double)((k * 7919) % 1000) / 1000.0 - 12.5;
            f.setReal(c, &vin, 1, &v);
            f.doStep(c, t, h, fmi2True);
            f.getReal(c, &vout, 1, &y);
            acc += y;
            t += h;
        }
        t1 = now();
        printf("%ld %.9f %g\n", rounds, t1 - t0, acc);
        f.freeInstance(c);
        dlclose(lib);
        return 0;
    }

    for (r = 0; r < rounds; r++) {
        fmi2Component c, d;
        fmi2FMUstate s = NULL, s2 = NULL;
        size_t size = 0;
        fmi2Byte *buf;
        double t = 0.0, v, y, h, nan = strtod("nan", NULL);
        /* wrong GUID and wrong type: NULL, nothing allocated */
        if (f.instantiate("x", fmi2CoSimulation, "{wrong}", NULL, &cb, fmi2False, fmi2False) != NULL) return 5;
        if (f.instantiate("x", fmi2ModelExchange, argv[2], NULL, &cb, fmi2False, fmi2False) != NULL) return 5;
        c = f.instantiate("a", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2True);
        d = f.instantiate("b", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        if (!c || !d) return 3;
        EXPECT_ERROR(f.doStep(c, 0.0, 1e-4, fmi2True));
        CHECK(f.setupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CHECK(f.enterInit(c));
        CHECK(f.exitInit(c));
        for (k = 0; k < 2000; k++) {
            v = (double)((k * 37 + r) % 90) - 10.0; /* also beyond the input range */
            h = 1e-5 * (double)(1 + (k % 7));
            CHECK(f.setReal(c, &vin, 1, &v));
            CHECK_STEP(f.doStep(c, t, h, fmi2False));
            CHECK(f.getReal(c, &vout, 1, &y));
            t += h;
            if (k == 1000) CHECK(f.getState(c, &s));
        }
        EXPECT_ERROR(f.setReal(c, &vin, 1, &nan));
        EXPECT_ERROR(f.doStep(c, t, -1.0, fmi2False));
        EXPECT_ERROR(f.setReal(c, &vout, 1, &v));
        CHECK(f.serialSize(c, s, &size));
        buf = (fmi2Byte *)malloc(size);
        CHECK(f.serialize(c, s, buf, size));
        CHECK(f.deserialize(d, buf, size, &s2));
        CHECK(f.setState(d, s2));
        buf[0] ^= 1;
        EXPECT_ERROR(f.deserialize(d, buf, size, &s2));
        free(buf);
        CHECK(f.getState(c, &s)); /* re-use */
        CHECK(f.setState(c, s));
        CHECK(f.freeState(c, &s));
        CHECK(f.freeState(d, &s2));
        CHECK(f.terminate(c));
        CHECK(f.reset(c));
        f.freeInstance(c);
        f.freeInstance(d);
    }
    dlclose(lib);
    if (g_outstanding != 0) {
        fprintf(stderr, "%ld blocks from allocateMemory not freed\n", g_outstanding);
        return 6;
    }
    printf("ok rounds=%ld messages=%ld\n", rounds, g_messages);
    return 0;
}
