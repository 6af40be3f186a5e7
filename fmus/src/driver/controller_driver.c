/* controller_driver.c -- minimal C importer for the controller FMU built by
 * fmus/controller_export.py. Not part of the FMU; used by
 * tests/test_controller_fmu.py (valgrind leak check, C step cost, a summing master's drift).
 *
 *   controller_driver <library.so> <guid> <step_s> leak  <rounds>   instantiate/step/state/misuse/free loops
 *   controller_driver <library.so> <guid> <step_s> bench <steps>    prints "<steps> <seconds> <checksum>"
 *   controller_driver <library.so> <guid> <step_s> drift <steps>    two instances on the bench inputs, one at
 *       t = k h, the other at t += h (a master summing its time): prints "<steps> <first step whose V
 *       differs, or -1> <drift of the summed time at the end, in steps h>"
 *
 * Value references: the first three entries of
 * fmus.controller_export.CONTROLLER_VARIABLES (reference 0, y_measured 1,
 * V 2). bench: the reference is 50 um and the measurement differs from it by
 * a zero-mean triangle wave (+-0.2 um, 400 steps a period), so the command
 * keeps moving inside the amplifier range and the canceller (if any) reverses
 * twice a period. Exit code 0 on success; in
 * "leak" mode also checks that every block from allocateMemory was given back.
 *
 * Build: cc -std=c99 -O2 -I <fmpy>/c-code controller_driver.c -ldl  (driver_common.h next to it; the FMI 2.0 headers:
 *        piezobench.fmus.export.fmi2_headers_dir())
 */
#include "driver_common.h"

/* bench: reference 50 um, the measurement off it by the triangle wave */
static void bench_inputs(long k, double *u) {
    const long phase = k % 400;
    u[0] = 5e-5;
    u[1] = u[0] + 2e-7 * ((phase < 200 ? (double)phase : (double)(400 - phase)) / 100.0 - 1.0);
}

int main(int argc, char **argv) {
    void *lib;
    Api f;
    fmi2CallbackFunctions cb;
    const fmi2ValueReference vin[2] = {0, 1}, vout = 2;
    double h, u[2], V = 0.0;
    long n, r, k;
    if (argc != 6) {
        fprintf(stderr, "usage: %s library.so guid step_s leak|bench n\n", argv[0]);
        return 1;
    }
    lib = load_fmu(argv[1], &f, &cb);
    h = strtod(argv[3], NULL);
    n = atol(argv[5]);

    if (strcmp(argv[4], "bench") == 0) {
        TRY(bench(&f, &cb, argv[2], n, h, vin, 2, vout, bench_inputs));
        dlclose(lib);
        return 0;
    }

    if (strcmp(argv[4], "drift") == 0) {
        fmi2Component a = f.instantiate("k_h", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        fmi2Component b = f.instantiate("summed", fmi2CoSimulation, argv[2], NULL, &cb, fmi2False, fmi2False);
        double t = 0.0, Va = 0.0, Vb = 0.0;
        long first = -1;
        if (!a || !b) return 3;
        TRY(initialise(&f, a));
        TRY(initialise(&f, b));
        for (k = 0; k < n && first < 0; k++) {
            bench_inputs(k, u);
            CHECK(f.setReal(a, vin, 2, u));
            CHECK(f.setReal(b, vin, 2, u));
            CHECK(f.doStep(a, (double)k * h, h, fmi2True));
            CHECK(f.doStep(b, t, h, fmi2True));
            CHECK(f.getReal(a, &vout, 1, &Va));
            CHECK(f.getReal(b, &vout, 1, &Vb));
            if (memcmp(&Va, &Vb, sizeof Va) != 0) first = k;
            t += h;
        }
        printf("%ld %ld %.6g\n", k, first, (t - (double)k * h) / h);
        f.freeInstance(a);
        f.freeInstance(b);
        dlclose(lib);
        return 0;
    }

    for (r = 0; r < n; r++) {
        fmi2Component c, d;
        fmi2FMUstate s = NULL;
        double t = 0.0, nan = strtod("nan", NULL);
        TRY(start_round(&f, &cb, argv[2], h, &c, &d));
        u[1] = 0.0;
        for (k = 0; k < 2000; k++) {
            u[0] = (k / 500) % 2 ? 1e-4 : 2e-5; /* steps up and down: canceller reversals */
            u[1] += 0.01 * (u[0] - u[1]);
            CHECK(f.setReal(c, vin, 2, u));
            CHECK(f.doStep(c, t, h, fmi2False));
            CHECK(f.getReal(c, &vout, 1, &V));
            t += h;
            if (k == 1000) CHECK(f.getState(c, &s));
        }
        EXPECT_ERROR(f.setReal(c, vin, 1, &nan));
        EXPECT_ERROR(f.setReal(c, &vout, 1, &V));
        TRY(state_round_trip(&f, c, d, &s));
        EXPECT_ERROR(f.doStep(c, t, 0.0, fmi2False)); /* a non-positive step fails */
        EXPECT_ERROR(f.doStep(c, t, nan, fmi2False));
        TRY(end_round(&f, c, d));
    }
    dlclose(lib);
    TRY(leak_result());
    printf("ok rounds=%ld\n", n);
    return 0;
}
