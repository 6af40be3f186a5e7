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
 * CTRL_LOOP_PERIOD_S), computed by the step during which it falls, on the
 * inputs set before that step. Two rules (model_do_step):
 *
 * - a regular step, |h - T| <= CTRL_REGULAR_STEP_RTOL * T, whose next sample
 *   lies within T/2 of the step's start (before or after it) computes exactly
 *   that one sample. A master that accumulates t += h (ecos, OMSimulator)
 *   drifts off k T by a rounding of each step, biased within a binade of t
 *   (measured: 1e-7 T after 1e5 steps of 50 us; 1e-4 T ahead after 2.27e7
 *   steps at 20 kHz, t = 1136 s, or 3.25e6 steps at 1 MHz, t = 3.25 s); with
 *   this rule its samples stay one per step, the regular run's, whatever that
 *   drift (below T/2). The tolerance is far below any step a master means as
 *   another step size; it admits h computed as a difference of communication
 *   points k T while ulp(t) < 1e-9 T (t < 256 s at 20 kHz), beyond which such
 *   a master, which does not drift, is served by the rule below;
 * - any other step from t to t + h computes every sample not yet computed
 *   with t_k < t + h - CTRL_SAMPLE_RTOL * T, i.e. the samples inside the
 *   step, a sample at its end (to within that tolerance) being left to the
 *   next step, whose inputs it needs: OMSimulator's last step shortened to
 *   2.9e-15 s computes nothing, sub-steps of T/4 hold V between samples,
 *   points jittered by some ulps give the regular run. This rule holds
 *   while the master's time is within CTRL_SAMPLE_RTOL * T of k T.
 */
#define CTRL_REGULAR_STEP_RTOL 1e-9
#define CTRL_SAMPLE_RTOL 1e-4
/* fmu_common.h check_step: how far the master's currentCommunicationPoint may
 * be from the FMU's time (t + h of the last step). The FMU follows the
 * master's point, so an accepted mismatch shifts the controller's clock by it:
 * at most an eighth of CTRL_SAMPLE_RTOL * T (6.25e-10 s at 20 kHz; the
 * default 1e-9 (1 + |t|) is 1e-3 T at t = 50 s), so that one accepted call
 * cannot move a sample across the time-based rule's tolerance, and never
 * below 4 eps |t| (a few ulps: a master computing startTime + k h instead of
 * summing is accepted at any t). */
#define MODEL_TIME_MATCH_TOL(time)                                                      \
    fmin(1e-9 * (1.0 + fabs(time)),                                                     \
         fmax(0.125 * CTRL_SAMPLE_RTOL * CTRL_LOOP_PERIOD_S, 4.0 * 2.220446049250313e-16 * fabs(time)))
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
