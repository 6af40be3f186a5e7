/* controller/model.c -- a testbench controller (testbench.controllers) as a
 * sampled Co-Simulation slave at the loop period T (CTRL_LOOP_PERIOD_S).
 *
 * fmi2DoStep(t_k, T), with r_k = reference and y_k = y_measured as set before
 * the step (metres, converted to um as the Python blocks work in um):
 *
 *   u_k     = r_k - y_k (feedback) or r_k (feed-forward), um
 *   V_hat_k = C x_k + D u_k,  x_{k+1} = A x_k + B u_k         (dense, as given)
 *   V_k     = canceller(V_hat_k) (CTRL_CANCEL) or V_hat_k
 *   V       = V_{k-d}, d = CTRL_DELAY_SAMPLES (0 V for k < d)
 *
 * The controller runs on its own clock (config.h): sample k at
 * t_k = startTime + k T, computed by the step during which it falls, with the
 * inputs as set before that step (held over the step); a sample at the step's
 * end, to within CTRL_SAMPLE_RTOL T, belongs to the next step, and a regular
 * step (h = T to within CTRL_REGULAR_STEP_RTOL) computes exactly one sample,
 * whatever the drift of a master that sums its time. V is held
 * between samples. So fmi2DoStep(t_k, T) computes sample k, as above, and so
 * does any other pattern of steps that reaches t_k: a master's shortened last
 * step (which then computes nothing), steps of T that drift by some ulps,
 * shorter or longer steps. Non-finite or non-positive steps are refused by the
 * layer; a step over more than CTRL_MAX_SAMPLES_PER_STEP samples here.
 *
 * There is no direct feedthrough: setting an input changes no output, and the
 * V read after fmi2DoStep(t_k, T) is the command from the inputs of t_k, to be
 * held over [t_k, t_k + T] by a master that steps the controller before the
 * plant (Gauss-Seidel; a master that steps both in parallel adds one sample).
 *
 * The canceller is testbench.controllers.HysteresisCanceller: it solves
 * P_hat(V) = V_hat exactly on its own Preisach memory of the design model
 * (the port of models.preisach.PreisachOperator.track below, on preisach.h),
 * and past the end of the input range returns the end plus the missing
 * effective voltage. Its memory follows the command it computes, not the
 * amplifier's output (as the Python block).
 */
#include <math.h>
#include <string.h>

#include "fmu_layer.h"

#define CTRL_DATA_TABLES
#include "controller_data.h"

#if CTRL_CANCEL
/* the shared Preisach operator (preisach.h) on the design model's table */
#define PREISACH_N_NODES CTRL_N_NODES
#define PREISACH_NODES_V CTRL_EVERETT_NODES_V
#define PREISACH_VALUES_V CTRL_EVERETT_VALUES_V
#define PREISACH_INPUT_MIN_V CTRL_INPUT_MIN_V
#define PREISACH_INPUT_MAX_V CTRL_INPUT_MAX_V
#define PREISACH_DEADBAND_V CTRL_DEADBAND_V
#define PREISACH_MEMORY_CAPACITY CTRL_MEMORY_CAPACITY
typedef ModelData PreisachData;
#include "preisach.h"

/* first k with nodes[k] > a (bisect_right) */
static int first_node_above(double a) {
    int lo = 0, hi = CTRL_N_NODES;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (a < CTRL_EVERETT_NODES_V[mid]) hi = mid;
        else lo = mid + 1;
    }
    return lo;
}

/* last k with nodes[k] < a (bisect_left - 1; -1 if none) */
static int last_node_below(double a) {
    int lo = 0, hi = CTRL_N_NODES;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (CTRL_EVERETT_NODES_V[mid] < a) lo = mid + 1;
        else hi = mid;
    }
    return lo - 1;
}

/* models.preisach.PreisachOperator.track (its _solve walk): move the memory to
 * the input whose output is y_target (finite) and return that input. Along
 * the path from the current input the output is piecewise linear in the input
 * (breakpoints at grid nodes and at the extrema wiped out), so the solution is
 * exact to rounding; a target beyond reach ends at the input range's end, one
 * inside the jump left by a forgotten minor loop where the jump starts. The
 * memory only changes if the input does (as the Python version). */
static double preisach_track(PreisachData *d, double y_target) {
    const double *nodes = CTRL_EVERETT_NODES_V;
    PreisachUndo undo;
    double x0, y0, x1, y1, limit, top, y_top, u, y;
    int direction, k;

    if (y_target == d->y) return d->u;
    preisach_save(d, &undo);
    direction = y_target > d->y ? +1 : -1;
    if (direction != d->dir) preisach_commit(d, d->u, d->y);
    x0 = d->u;
    for (;;) {
        top = d->ext[d->n];
        y_top = d->out[d->n];
        y0 = direction > 0 ? y_top + everett(d, x0, top) : y_top - everett(d, top, x0);
        if ((y0 - y_target) * direction >= 0) { /* inside the jump of a forgotten minor loop */
            u = x0;
            y = y0;
            break;
        }
        if (direction > 0) {
            limit = d->n >= 2 ? d->ext[d->n - 1] : CTRL_INPUT_MAX_V;
            for (k = first_node_above(x0); k < CTRL_N_NODES && nodes[k] < limit; k++) {
                x1 = nodes[k];
                y1 = y_top + everett(d, x1, top);
                if (y1 >= y_target) {
                    u = x0 + (y_target - y0) / (y1 - y0) * (x1 - x0);
                    y = y_target;
                    goto found;
                }
                x0 = x1;
                y0 = y1;
            }
            y1 = y_top + everett(d, limit, top);
            if (y1 >= y_target) {
                u = x0 + (y_target - y0) / (y1 - y0) * (limit - x0);
                y = y_target;
                break;
            }
        } else {
            limit = d->n >= 2 ? d->ext[d->n - 1] : CTRL_INPUT_MIN_V;
            for (k = last_node_below(x0); k >= 0 && nodes[k] > limit; k--) {
                x1 = nodes[k];
                y1 = y_top - everett(d, top, x1);
                if (y1 <= y_target) {
                    u = x0 + (y_target - y0) / (y1 - y0) * (x1 - x0);
                    y = y_target;
                    goto found;
                }
                x0 = x1;
                y0 = y1;
            }
            y1 = y_top - everett(d, top, limit);
            if (y1 <= y_target) {
                u = x0 + (y_target - y0) / (y1 - y0) * (limit - x0);
                y = y_target;
                break;
            }
        }
        if (d->n < 2) { /* beyond reach: the end of the input range */
            u = limit;
            y = y1;
            break;
        }
        x0 = limit;
        d->n -= 2; /* wiping-out */
    }
found:
    if (u == undo.u) {
        preisach_restore(d, &undo);
        return u;
    }
    d->dir = direction;
    d->u = u;
    d->y = y;
    return u;
}

/* testbench.controllers.HysteresisCanceller.step */
static double cancel(PreisachData *d, double V_hat) {
    const double V = preisach_track(d, V_hat);
    if (V == CTRL_INPUT_MIN_V || V == CTRL_INPUT_MAX_V) {
        const double missing = V_hat - d->y;
        if ((missing < 0.0 && V == CTRL_INPUT_MIN_V) || (missing > 0.0 && V == CTRL_INPUT_MAX_V))
            return V + missing;
    }
    return V;
}
#endif /* CTRL_CANCEL */

/* --------------------------------------------------------------------------
 * model interface
 * ------------------------------------------------------------------------ */

void model_set_start_values(ModelInstance *inst) {
    inst->data.reference = 0.0;
    inst->data.y_measured = 0.0;
}

void model_initialize(ModelInstance *inst) {
    ModelData *d = &inst->data;
    memset(d->x, 0, sizeof d->x);
    memset(d->delay, 0, sizeof d->delay);
    d->delay_head = 0;
    d->reserved = 0;
    d->next_sample = 0;
    d->V = 0.0;
    d->V_hat = 0.0;
#if CTRL_CANCEL
    preisach_reset(d);
#endif
}

fmi2Status model_get_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real *value) {
    const ModelData *d = &inst->data;
    switch (vr) {
    case VR_REFERENCE: *value = d->reference; return fmi2OK;
    case VR_Y_MEASURED: *value = d->y_measured; return fmi2OK;
    case VR_V: *value = d->V; return fmi2OK;
    case VR_V_HAT: *value = d->V_hat; return fmi2OK;
    case VR_LOOP_PERIOD: *value = CTRL_LOOP_PERIOD_S; return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Real variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value) {
    const char *name = vr == VR_REFERENCE ? "reference" : vr == VR_Y_MEASURED ? "y_measured" : NULL;
    if (name == NULL) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: Real vr %u is not settable.", (unsigned)vr);
        return fmi2Error;
    }
    if (!isfinite(value)) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2SetReal: %s must be finite (got %.17g); the input was not changed.", name, value);
        return fmi2Error;
    }
    if (vr == VR_REFERENCE) inst->data.reference = value;
    else inst->data.y_measured = value;
    return fmi2OK;
}

fmi2Status model_get_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer *value) {
    switch (vr) {
    case VR_N_STATES: *value = CTRL_N_STATES; return fmi2OK;
    case VR_COMPUTATION_DELAY_SAMPLES: *value = CTRL_DELAY_SAMPLES; return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Integer variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_get_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean *value) {
    switch (vr) {
    case VR_CANCELLER: *value = CTRL_CANCEL ? fmi2True : fmi2False; return fmi2OK;
    case VR_FEEDBACK: *value = CTRL_FEEDBACK ? fmi2True : fmi2False; return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Boolean variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

/* one sample of the controller on the inputs in d: fmi2OK, or fmi2Error for
 * a non-finite result (an unstable controller), d then unchanged */
static fmi2Status sample(ModelInstance *inst, ModelData *d) {
    const double r_um = d->reference * 1e6, y_um = d->y_measured * 1e6;
    const double u = CTRL_FEEDBACK ? r_um - y_um : r_um;
    double x_new[CTRL_N_STATES_ALLOC];
    double cx = 0.0, V_hat, V;
    int i, j;

    for (i = 0; i < CTRL_N_STATES; i++) {
        double ax = 0.0;
        cx += CTRL_C[i] * d->x[i];
        for (j = 0; j < CTRL_N_STATES; j++) ax += CTRL_A[i][j] * d->x[j];
        x_new[i] = ax + CTRL_B[i] * u;
    }
    V_hat = CTRL_D * u + cx;
    if (!isfinite(V_hat) || !fmu_all_finite(x_new, CTRL_N_STATES)) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2DoStep: non-finite controller state or output at sample %lld (reference %.17g m, "
                "y_measured %.17g m); the state was not changed.", (long long)d->next_sample, d->reference,
                d->y_measured);
        return fmi2Error;
    }
    memcpy(d->x, x_new, sizeof(double) * CTRL_N_STATES);
#if CTRL_CANCEL
    V = cancel(d, V_hat);
#else
    V = V_hat;
#endif
    d->V_hat = V_hat;
    if (CTRL_DELAY_SAMPLES > 0) {
        d->V = d->delay[d->delay_head];
        d->delay[d->delay_head] = V;
        d->delay_head = (d->delay_head + 1) % CTRL_DELAY_ALLOC;
    } else {
        d->V = V;
    }
    d->next_sample++;
    return fmi2OK;
}

/* the time of sample k on the controller's clock */
static double sample_time(const ModelInstance *inst, int64_t k) {
    return inst->startTime + (double)k * CTRL_LOOP_PERIOD_S;
}

/* every sample due in the step from inst->time to inst->time + h (the two
 * rules of config.h); fmi2Error for too many of them or a non-finite result:
 * ModelData is then unchanged */
fmi2Status model_do_step(ModelInstance *inst, double h) {
    const double T = CTRL_LOOP_PERIOD_S, end = inst->time + h - CTRL_SAMPLE_RTOL * T;
    ModelData *d = &inst->data;
    const int64_t first = d->next_sample;
    int64_t due = 0, k;

    if (fabs(h - T) <= CTRL_REGULAR_STEP_RTOL * T && fabs(sample_time(inst, first) - inst->time) <= 0.5 * T)
        due = 1; /* a regular step at its sample: that one, whatever the master's drift */
    else if (sample_time(inst, first + CTRL_MAX_SAMPLES_PER_STEP) < end) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2DoStep: communicationStepSize %.17g s spans more than %d samples of %.17g s "
                "(CTRL_MAX_SAMPLES_PER_STEP); the state was not changed.", h, CTRL_MAX_SAMPLES_PER_STEP,
                CTRL_LOOP_PERIOD_S);
        return fmi2Error;
    } else {
        while (sample_time(inst, first + due) < end) due++;
    }
    if (due > 1) memcpy(&inst->cache.before, d, sizeof *d);
    for (k = 0; k < due; k++) {
        if (sample(inst, d) != fmi2OK) {
            if (k > 0) memcpy(d, &inst->cache.before, sizeof *d);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status model_check_data(ModelInstance *inst, const ModelData *d) {
    const char *why = NULL;
    if (!isfinite(d->reference) || !isfinite(d->y_measured) || !isfinite(d->V) || !isfinite(d->V_hat))
        why = "non-finite input/output";
    else if (!fmu_all_finite(d->x, CTRL_N_STATES)) why = "non-finite controller state";
    else if (!fmu_all_finite(d->delay, CTRL_DELAY_ALLOC) || d->delay_head < 0 || d->delay_head >= CTRL_DELAY_ALLOC)
        why = "delay line";
    else if (d->next_sample < 0 || d->reserved != 0) why = "sample counter";
#if CTRL_CANCEL
    else why = preisach_check(d);
#endif
    if (why != NULL) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "corrupt FMU state: %s.", why);
        return fmi2Error;
    }
    return fmi2OK;
}
