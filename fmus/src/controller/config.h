/* controller/config.h -- BimorphController: a designed discrete controller of
 * the testbench (testbench.controllers) on the FMI layer.
 *
 * Built by fmus.controller_export.export_controller_fmu, whose sources/ hold
 * this config.h and controller/model.c instead of the plant's, preisach.h
 * (shared with the plant) and two GENERATED headers:
 *  - controller_data.h: the state space, the loop period, the computation
 *    delay, the canceller's Everett table (CTRL_CANCEL) and MODEL_GUID;
 *  - variables.h: the value references VR_<NAME> and the variable table,
 *    from fmus.controller_export.CONTROLLER_VARIABLES.
 */
#ifndef CONFIG_H
#define CONFIG_H

#include <stdint.h>

#include "controller_data.h"
#include "variables.h"

#define MODEL_IDENTIFIER_STR "BimorphController"

/* optional hooks model.c provides (fmu_layer.h) */
#define MODEL_SET_REAL
#define MODEL_GET_INTEGER
#define MODEL_GET_BOOLEAN
#define MODEL_CHECK_DATA

/* The controller's own clock: sample k at t_k = startTime + k * T (T =
 * CTRL_LOOP_PERIOD_S). A step from t to t + h computes every sample not yet
 * computed with t_k < t + h - CTRL_SAMPLE_RTOL * T, i.e. the samples inside the
 * step, a sample at its end (to within that tolerance) being left to the next
 * step, whose inputs it needs. The tolerance is far above the drift of a master
 * that accumulates t += h (n ulp(t): below 1e-10 T after 1e5 steps of 50 us)
 * and far below any step a master means (a fraction 1e-4 of the period). */
#define CTRL_SAMPLE_RTOL 1e-4
/* at most this many samples in one fmi2DoStep (50 s at 20 kHz): a longer step
 * is refused rather than run for minutes inside one call */
#define CTRL_MAX_SAMPLES_PER_STEP 1000000

#if CTRL_CANCEL
/* the stack may transiently hold capacity + 1 entries inside commit() */
#define STACK_SIZE (CTRL_MEMORY_CAPACITY + 2)
#endif

typedef struct {
    /* inputs, as set by the importer */
    double reference;                    /* m */
    double y_measured;                   /* m */
    /* outputs of the last step */
    double V;                            /* command for the amplifier, V (after the delay line) */
    double V_hat;                        /* linear part's output, V (before the canceller) */
    /* linear part: x[k+1] = A x[k] + B u[k] */
    double x[CTRL_N_STATES_ALLOC];
    /* computation delay: the last CTRL_DELAY_SAMPLES commands, oldest at delay_head */
    double delay[CTRL_DELAY_ALLOC];
    int32_t delay_head;
    int32_t reserved;                    /* zero: keeps next_sample 8-byte aligned */
    int64_t next_sample;                 /* index k of the next sample to compute */
#if CTRL_CANCEL
    /* the canceller's Preisach memory (preisach.h): ext[0..n], out[0..n] */
    int32_t n;
    int32_t dir;                         /* +1 ascending (top is a minimum), -1 descending */
    double u;                            /* current input of the design model, V */
    double y;                            /* its output (effective voltage), V */
    double ext[STACK_SIZE];
    double out[STACK_SIZE];
#endif
} ModelData;

/* nothing derived from parameters; the scratch space of a step (not FMU state,
 * never serialized) */
typedef struct {
    ModelData before;                    /* ModelData before a step over several samples, restored if a
                                            later one fails (a step of one sample fails before changing it) */
} ModelCache;

#endif /* CONFIG_H */
