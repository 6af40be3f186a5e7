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
 * Build: cc -std=c99 -O2 -I <fmpy>/c-code fmu_driver.c -ldl  (driver_common.h next to it; the FMI 2.0 headers:
 *        piezobench.fmus.export.fmi2_headers_dir())
 */
#include "driver_common.h"

/* fmi2DoStep returns fmi2Warning for a step whose input was clamped */
#define CHECK_STEP(x) do { fmi2Status st_ = (x); if (st_ != fmi2OK && st_ != fmi2Warning) { fprintf(stderr, "line %d: %s failed\n", __LINE__, #x); return 3; } } while (0)

/* bench: V(k) inside the input range */
static void bench_input(long k, double *u) {
    u[0] = 30.0 + 25.0 * (double)((k * 7919) % 1000) / 1000.0 - 12.5;
}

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
    lib = load_fmu(argv[1], &f, &cb);
    rounds = atol(argv[4]);

    if (strcmp(argv[3], "bench") == 0) {
        TRY(bench(&f, &cb, argv[2], rounds, 5e-5, &vin, 1, vout, bench_input));
        dlclose(lib);
        return 0;
    }

    for (r = 0; r < rounds; r++) {
        fmi2Component c, d;
        fmi2FMUstate s = NULL;
        double t = 0.0, v, y, h, nan = strtod("nan", NULL);
        /* wrong type (and, in start_round, wrong GUID): NULL, nothing allocated */
        if (f.instantiate("x", fmi2ModelExchange, argv[2], NULL, &cb, fmi2False, fmi2False) != NULL) return 5;
        TRY(start_round(&f, &cb, argv[2], 1e-4, &c, &d));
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
        TRY(state_round_trip(&f, c, d, &s));
        TRY(end_round(&f, c, d));
    }
    dlclose(lib);
    TRY(leak_result());
    printf("ok rounds=%ld messages=%ld\n", rounds, g_messages);
    return 0;
}
