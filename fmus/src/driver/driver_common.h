/* driver_common.h -- what the two minimal C importers share (fmu_driver.c,
 * controller_driver.c; neither is part of an FMU): the counting memory
 * callbacks and the logger, the fmi2 functions they call (dlsym), a monotonic
 * clock, the check macros and the steps of one "leak" round that do not depend
 * on the model. Static functions only, so that each driver stays one file to
 * compile; include it first (it sets _POSIX_C_SOURCE).
 *
 * The functions return 0 on success, else the driver's exit code:
 * 2 a missing library or symbol, 3 a call that failed, 4 a misuse that was
 * not rejected, 5 an instance for a wrong GUID, 6 memory not given back.
 */
#ifndef DRIVER_COMMON_H
#define DRIVER_COMMON_H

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

/* dlopen the FMU's library and look up its functions (exit 2 if one is missing);
 * cb: the counting callbacks above */
static void *load_fmu(const char *path, Api *f, fmi2CallbackFunctions *cb) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        exit(2);
    }
    *(void **)&f->instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&f->freeInstance = sym(lib, "fmi2FreeInstance");
    *(void **)&f->setupExperiment = sym(lib, "fmi2SetupExperiment");
    *(void **)&f->enterInit = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&f->exitInit = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&f->setReal = sym(lib, "fmi2SetReal");
    *(void **)&f->getReal = sym(lib, "fmi2GetReal");
    *(void **)&f->doStep = sym(lib, "fmi2DoStep");
    *(void **)&f->reset = sym(lib, "fmi2Reset");
    *(void **)&f->terminate = sym(lib, "fmi2Terminate");
    *(void **)&f->getState = sym(lib, "fmi2GetFMUstate");
    *(void **)&f->setState = sym(lib, "fmi2SetFMUstate");
    *(void **)&f->freeState = sym(lib, "fmi2FreeFMUstate");
    *(void **)&f->serialSize = sym(lib, "fmi2SerializedFMUstateSize");
    *(void **)&f->serialize = sym(lib, "fmi2SerializeFMUstate");
    *(void **)&f->deserialize = sym(lib, "fmi2DeSerializeFMUstate");
    memset(cb, 0, sizeof *cb);
    cb->logger = logger_cb;
    cb->allocateMemory = alloc_cb;
    cb->freeMemory = free_cb;
    return lib;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#define CHECK(x) do { if ((x) != fmi2OK) { fprintf(stderr, "line %d: %s failed\n", __LINE__, #x); return 3; } } while (0)
#define EXPECT_ERROR(x) do { if ((x) != fmi2Error) { fprintf(stderr, "line %d: %s not rejected\n", __LINE__, #x); return 4; } } while (0)
#define TRY(x) do { int rc_ = (x); if (rc_ != 0) return rc_; } while (0)

/* setup experiment at t = 0, through initialization mode: c is in StepComplete */
static int initialise(const Api *f, fmi2Component c) {
    CHECK(f->setupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(f->enterInit(c));
    CHECK(f->exitInit(c));
    return 0;
}

/* a leak round's start: no instance for a wrong GUID; instances c (logging
 * on) and d; a step of c before its initialization rejected; c initialised */
static int start_round(const Api *f, const fmi2CallbackFunctions *cb, const char *guid, double h,
                       fmi2Component *c, fmi2Component *d) {
    if (f->instantiate("x", fmi2CoSimulation, "{wrong}", NULL, cb, fmi2False, fmi2False) != NULL) return 5;
    *c = f->instantiate("a", fmi2CoSimulation, guid, NULL, cb, fmi2False, fmi2True);
    *d = f->instantiate("b", fmi2CoSimulation, guid, NULL, cb, fmi2False, fmi2False);
    if (!*c || !*d) return 3;
    EXPECT_ERROR(f->doStep(*c, 0.0, h, fmi2True));
    return initialise(f, *c);
}

/* the FMU state s of c serialized, deserialized into d and set there (a
 * corrupted copy rejected), s re-used for c's current state and set back,
 * both states freed */
static int state_round_trip(const Api *f, fmi2Component c, fmi2Component d, fmi2FMUstate *s) {
    fmi2FMUstate s2 = NULL;
    size_t size = 0;
    fmi2Byte *buf;
    CHECK(f->serialSize(c, *s, &size));
    buf = (fmi2Byte *)malloc(size);
    CHECK(f->serialize(c, *s, buf, size));
    CHECK(f->deserialize(d, buf, size, &s2));
    CHECK(f->setState(d, s2));
    buf[0] ^= 1;
    EXPECT_ERROR(f->deserialize(d, buf, size, &s2));
    free(buf);
    CHECK(f->getState(c, s)); /* re-use */
    CHECK(f->setState(c, *s));
    CHECK(f->freeState(c, s));
    CHECK(f->freeState(d, &s2));
    return 0;
}

/* a leak round's end: c terminated and reset, both instances freed */
static int end_round(const Api *f, fmi2Component c, fmi2Component d) {
    CHECK(f->terminate(c));
    CHECK(f->reset(c));
    f->freeInstance(c);
    f->freeInstance(d);
    return 0;
}

/* after the rounds: 0 if every block from allocateMemory was given back, else 6 */
static int leak_result(void) {
    if (g_outstanding != 0) {
        fprintf(stderr, "%ld blocks from allocateMemory not freed\n", g_outstanding);
        return 6;
    }
    return 0;
}

/* "bench" mode: n steps of h of one instance, inputs(k, u) written to the
 * nin inputs vin before step k and the output vout read after it; prints
 * "<steps> <seconds> <sum of the outputs>" */
static int bench(const Api *f, const fmi2CallbackFunctions *cb, const char *guid, long n, double h,
                 const fmi2ValueReference *vin, size_t nin, fmi2ValueReference vout,
                 void (*inputs)(long k, double *u)) {
    fmi2Component c = f->instantiate("bench", fmi2CoSimulation, guid, NULL, cb, fmi2False, fmi2False);
    double t = 0.0, u[2], y = 0.0, acc = 0.0, t0, t1;
    long k;
    if (!c || nin > 2) return 3;
    TRY(initialise(f, c));
    t0 = now();
    for (k = 0; k < n; k++) {
        inputs(k, u);
        f->setReal(c, vin, nin, u);
        f->doStep(c, t, h, fmi2True);
        f->getReal(c, &vout, 1, &y);
        acc += y;
        t += h;
    }
    t1 = now();
    printf("%ld %.9f %g\n", n, t1 - t0, acc);
    f->freeInstance(c);
    return 0;
}

#endif /* DRIVER_COMMON_H */
