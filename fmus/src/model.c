/* model.c -- BimorphPlant physics (Chao et al. 2011): Preisach hysteresis
 * V -> V_eff (Everett function, paper Eqs 8-9) followed by n decoupled
 * second-order modes advanced with their exact zero-order-hold solution.
 *
 *   y_i'' + 2 zeta_i w_i y_i' + w_i^2 y_i = w_i^2 g_i V_eff,   tip = sum_i y_i
 *
 * Each fmi2DoStep(h): V_eff = Preisach(clamp(V)) (held over the step), then
 * x_i <- Phi_i(h) x_i + Gamma_i(h) V_eff with Phi = e^{A h} and
 * Gamma = A^{-1}(Phi - I) B in closed form (any zeta >= 0), cached per h and
 * recomputed after initialisation from the fixed parameters frequency_<i>,
 * damping_<i> and gain_scale (start values: the exported plant).
 *
 * The Preisach algorithm is a port of models.preisach (PreisachOperator.step,
 * which models.reference uses; the Python version also interpolates on the
 * current linear piece, the same numbers to rounding); keep the two in step.
 * The value references VR_<NAME> come from the generated variables.h.
 */
#include <math.h>
#include <string.h>

#include "fmu_layer.h"

#define PLANT_DATA_TABLES
#include "plant_data.h"

#define TWO_PI 6.283185307179586476925286766559

/* --------------------------------------------------------------------------
 * Everett function F(alpha, beta) on the generated grid
 * ------------------------------------------------------------------------ */

/* clamp(bisect_right(nodes, a) - 1, 0, m - 2) */
static int cell_index(double a) {
    int lo = 0, hi = PLANT_N_NODES, i;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (a < PLANT_EVERETT_NODES_V[mid]) hi = mid;
        else lo = mid + 1;
    }
    i = lo - 1;
    if (i < 0) i = 0;
    if (i > PLANT_N_NODES - 2) i = PLANT_N_NODES - 2;
    return i;
}

static double everett(double alpha, double beta) {
    const double *n = PLANT_EVERETT_NODES_V;
    int i, j;
    if (beta > alpha) beta = alpha;
    i = cell_index(alpha);
    j = cell_index(beta);
    if (i > j) { /* bilinear, Eq 8 */
        double s = (alpha - n[i]) / (n[i + 1] - n[i]);
        double t = (beta - n[j]) / (n[j + 1] - n[j]);
        return (1.0 - s) * (1.0 - t) * PLANT_EVERETT_VALUES_V[i][j]
             + s * (1.0 - t) * PLANT_EVERETT_VALUES_V[i + 1][j]
             + (1.0 - s) * t * PLANT_EVERETT_VALUES_V[i][j + 1]
             + s * t * PLANT_EVERETT_VALUES_V[i + 1][j + 1];
    }
    /* i == j: triangle plane, Eq 9 */
    return PLANT_EVERETT_VALUES_V[i + 1][i] * (alpha - beta) / (n[i + 1] - n[i]);
}

/* --------------------------------------------------------------------------
 * Preisach memory
 * ------------------------------------------------------------------------ */

static void preisach_reset(ModelData *d) {
    d->n = 0;
    memset(d->ext, 0, sizeof d->ext);
    memset(d->out, 0, sizeof d->out);
    d->ext[0] = PLANT_EVERETT_NODES_V[0];
    d->out[0] = 0.0;
    d->dir = +1;
    d->u = PLANT_INPUT_MIN_V;
    d->y = d->out[0] + everett(d->u, d->ext[0]);
}

static void preisach_commit(ModelData *d, double e, double value) {
    d->n += 1;
    d->ext[d->n] = e;
    d->out[d->n] = value;
    if (d->n >= 2 && (fabs(d->ext[d->n] - d->ext[d->n - 1]) < PLANT_DEADBAND_V ||
                      d->n + 1 > PLANT_MEMORY_CAPACITY)) {
        d->n -= 2; /* forget the newest minor loop */
    }
}

/* the remembered entries (memory_entries): the stack, base included, without a
 * newest extremum still within the dead-band of the input -- the next reversal
 * forgets it, unless the input first moves the dead-band away (as
 * models.preisach.PreisachOperator.memory), so a reversal within the dead-band
 * never counts, the first one included */
static int32_t preisach_entries(const ModelData *d) {
    return d->n + 1 - (d->n >= 1 && fabs(d->u - d->ext[d->n]) < PLANT_DEADBAND_V);
}

/* u_new is finite and already clamped */
static double preisach_step(ModelData *d, double u_new) {
    double delta;
    if (u_new == d->u) return d->y;
    delta = u_new - d->u;
    if ((delta > 0.0 && d->dir == -1) || (delta < 0.0 && d->dir == +1)) {
        preisach_commit(d, d->u, d->y);
        d->dir = -d->dir;
    }
    while (d->n >= 2 && ((d->dir == +1 && u_new >= d->ext[d->n - 1]) ||
                         (d->dir == -1 && u_new <= d->ext[d->n - 1]))) {
        d->n -= 2; /* wiping-out */
    }
    if (d->dir == +1) d->y = d->out[d->n] + everett(u_new, d->ext[d->n]);
    else d->y = d->out[d->n] - everett(d->ext[d->n], u_new);
    d->u = u_new;
    return d->y;
}

/* --------------------------------------------------------------------------
 * exact ZOH discretisation of one mode, any zeta >= 0
 * ------------------------------------------------------------------------ */

static void discretize_mode(double f_hz, double zeta, double g, double h,
                            double phi[4], double gam[2]) {
    const double w = TWO_PI * f_hz;
    const double sigma = zeta * w;
    const double q = w * w * (1.0 - zeta) * (1.0 + zeta); /* w_d^2, < 0 if overdamped */
    const double z = q * h * h;
    double eC, eS; /* e^{-sigma h} C and e^{-sigma h} S, e^{Ah} = eC I + eS (A + sigma I) */
    if (fabs(z) < 1e-3) {
        /* near critical damping: C = cos(sqrt(z)), S = h sin(sqrt(z))/sqrt(z) as series */
        const double e = exp(-sigma * h);
        const double C = 1.0 - z / 2.0 * (1.0 - z / 12.0 * (1.0 - z / 30.0 * (1.0 - z / 56.0)));
        const double S = h * (1.0 - z / 6.0 * (1.0 - z / 20.0 * (1.0 - z / 42.0 * (1.0 - z / 72.0))));
        eC = e * C;
        eS = e * S;
    } else if (q > 0.0) {
        const double e = exp(-sigma * h);
        const double wd = sqrt(q);
        eC = e * cos(wd * h);
        eS = e * sin(wd * h) / wd;
    } else {
        /* overdamped: combine the exponentials so nothing overflows */
        const double wo = sqrt(-q);
        const double ep = exp((wo - sigma) * h); /* wo < sigma: <= 1 */
        const double em = exp(-(wo + sigma) * h);
        eC = 0.5 * (ep + em);
        eS = 0.5 * (ep - em) / wo;
    }
    phi[0] = eC + sigma * eS;
    phi[1] = eS;
    phi[2] = -w * w * eS;
    phi[3] = eC - sigma * eS;
    /* Gamma = A^{-1}(Phi - I) B with B = [0, w^2 g] */
    gam[0] = g * (1.0 - phi[0]);
    gam[1] = g * w * w * phi[1];
}

/* mode gains of the parameters, as models.modal.ModalPlant.calibrated(f, zeta, gain_scale * G):
 * g_i = G_i (f0_i / f_i)^2 keeps each mode's participation g_i w_i^2, then one factor restores the
 * exported static gain G = sum G_i times gain_scale (the exported values give G_i exactly) */
static void mode_gains(const ModelData *d, double g[PLANT_N_MODES]) {
    double exported = 0.0, shifted = 0.0, r;
    int i;
    for (i = 0; i < PLANT_N_MODES; i++) {
        r = PLANT_FREQUENCIES_HZ[i] / d->frequency_hz[i];
        g[i] = PLANT_MODE_GAINS_M_PER_V[i] * r * r;
        exported += PLANT_MODE_GAINS_M_PER_V[i];
        shifted += g[i];
    }
    for (i = 0; i < PLANT_N_MODES; i++) g[i] *= d->gain_scale * exported / shifted;
}

static void ensure_cache(ModelInstance *inst, double h) {
    double g[PLANT_N_MODES];
    int i;
    if (inst->cache.h == h) return;
    mode_gains(&inst->data, g);
    for (i = 0; i < PLANT_N_MODES; i++)
        discretize_mode(inst->data.frequency_hz[i], inst->data.damping[i], g[i], h,
                        inst->cache.phi[i], inst->cache.gam[i]);
    inst->cache.h = h;
}

/* the ZOH of the current parameters is computed at the next step */
void model_data_replaced(ModelInstance *inst) { inst->cache.h = 0.0; }

/* index of a per-mode parameter vr in [first, first + PLANT_N_MODES), else -1 */
static int mode_index(fmi2ValueReference vr, fmi2ValueReference first) {
    return vr >= first && vr < first + PLANT_N_MODES ? (int)(vr - first) : -1;
}

/* --------------------------------------------------------------------------
 * model interface
 * ------------------------------------------------------------------------ */

void model_set_start_values(ModelInstance *inst) {
    int i;
    inst->data.hysteresis = PLANT_HYSTERESIS_DEFAULT ? fmi2True : fmi2False;
    inst->data.V = 0.0;
    for (i = 0; i < PLANT_N_MODES; i++) {
        inst->data.frequency_hz[i] = PLANT_FREQUENCIES_HZ[i];
        inst->data.damping[i] = PLANT_DAMPING[i];
    }
    inst->data.gain_scale = 1.0;
}

void model_initialize(ModelInstance *inst) {
    ModelData *d = &inst->data;
    memset(d->x, 0, sizeof d->x);
    preisach_reset(d);
    d->tip = 0.0;
    /* at rest, as models.reference.ReferencePlant.reset: V_eff = 0 until the
     * first step (the Preisach memory itself starts at input_min) */
    d->V_applied = PLANT_INPUT_MIN_V;
    d->V_eff = 0.0;
    d->input_clamped = fmi2False;
    inst->cache.h = 0.0; /* the parameters may have changed: exact ZOH recomputed */
}

fmi2Status model_get_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real *value) {
    const ModelData *d = &inst->data;
    switch (vr) {
    case VR_V: *value = d->V; return fmi2OK;
    case VR_TIP_DISPLACEMENT: *value = d->tip; return fmi2OK;
    case VR_V_EFF: *value = d->V_eff; return fmi2OK;
    case VR_POLARIZATION_TERM: *value = d->V_eff - d->V_applied; return fmi2OK;
    case VR_V_APPLIED: *value = d->V_applied; return fmi2OK;
    case VR_INPUT_MIN: *value = PLANT_INPUT_MIN_V; return fmi2OK;
    case VR_INPUT_MAX: *value = PLANT_INPUT_MAX_V; return fmi2OK;
    case VR_DEADBAND: *value = PLANT_DEADBAND_V; return fmi2OK;
    case VR_GAIN_SCALE: *value = d->gain_scale; return fmi2OK;
    default: break;
    }
    if (mode_index(vr, VR_FREQUENCY_1) >= 0) {
        *value = d->frequency_hz[mode_index(vr, VR_FREQUENCY_1)];
        return fmi2OK;
    }
    if (mode_index(vr, VR_DAMPING_1) >= 0) {
        *value = d->damping[mode_index(vr, VR_DAMPING_1)];
        return fmi2OK;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Real variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value) {
    if (vr == VR_V) {
        if (!isfinite(value)) {
            fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetReal: V must be finite (got %.17g); the input was not changed.", value);
            return fmi2Error;
        }
        inst->data.V = value;
        return fmi2OK;
    }
    /* plant parameters: frequencies > 0, damping >= 0, gain scale > 0, all finite */
    if (mode_index(vr, VR_FREQUENCY_1) >= 0 || mode_index(vr, VR_DAMPING_1) >= 0 || vr == VR_GAIN_SCALE) {
        const int is_damping = mode_index(vr, VR_DAMPING_1) >= 0;
        if (!isfinite(value) || (is_damping ? value < 0.0 : value <= 0.0)) {
            fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                    "fmi2SetReal: vr %u must be finite and %s (got %.17g); not changed.", (unsigned)vr,
                    is_damping ? ">= 0" : "> 0", value);
            return fmi2Error;
        }
        if (is_damping) inst->data.damping[mode_index(vr, VR_DAMPING_1)] = value;
        else if (vr == VR_GAIN_SCALE) inst->data.gain_scale = value;
        else inst->data.frequency_hz[mode_index(vr, VR_FREQUENCY_1)] = value;
        inst->cache.h = 0.0;
        return fmi2OK;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: Real vr %u is not settable.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_get_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer *value) {
    switch (vr) {
    case VR_N_MODES: *value = PLANT_N_MODES; return fmi2OK;
    case VR_MEMORY_CAPACITY: *value = PLANT_MEMORY_CAPACITY; return fmi2OK;
    case VR_MEMORY_ENTRIES: *value = (fmi2Integer)preisach_entries(&inst->data); return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Integer variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_get_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean *value) {
    switch (vr) {
    case VR_HYSTERESIS: *value = inst->data.hysteresis ? fmi2True : fmi2False; return fmi2OK;
    case VR_INPUT_CLAMPED: *value = inst->data.input_clamped ? fmi2True : fmi2False; return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Boolean variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_set_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean value) {
    if (vr == VR_HYSTERESIS) {
        inst->data.hysteresis = value ? fmi2True : fmi2False;
        return fmi2OK;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: Boolean vr %u is not settable.", (unsigned)vr);
    return fmi2Error;
}

static int finite_all(const double *a, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

/* Everything a step may change in the Preisach memory: the scalars and the one
 * stack slot preisach_commit may write (index n + 1; wiping-out only lowers n).
 * Restoring it undoes preisach_step exactly, so a failed step leaves ModelData
 * byte-for-byte unchanged without copying the whole stack on every step. */
typedef struct {
    int32_t n, dir;
    double u, y, ext_next, out_next;
} PreisachUndo;

static void preisach_save(const ModelData *d, PreisachUndo *s) {
    s->n = d->n;
    s->dir = d->dir;
    s->u = d->u;
    s->y = d->y;
    s->ext_next = d->ext[d->n + 1]; /* n + 1 < STACK_SIZE (model_check_data, preisach_commit) */
    s->out_next = d->out[d->n + 1];
}

static void preisach_restore(ModelData *d, const PreisachUndo *s) {
    d->ext[s->n + 1] = s->ext_next;
    d->out[s->n + 1] = s->out_next;
    d->n = s->n;
    d->dir = s->dir;
    d->u = s->u;
    d->y = s->y;
}

/* fmi2OK, also for a clamped input (input_clamped tells; the clamp is logged
 * once per instance under logStatusWarning, since importers abort on a
 * fmi2Warning from fmi2DoStep). fmi2Error (non-finite result) leaves ModelData
 * unchanged: the new modal state is computed into a temporary and committed,
 * with the Preisach step, only once it is known to be finite */
fmi2Status model_do_step(ModelInstance *inst, double h) {
    ModelData *d = &inst->data;
    double v = d->V, v_eff, tip = 0.0;
    double x_new[2 * PLANT_N_MODES];
    PreisachUndo undo;
    const int clamped = v < PLANT_INPUT_MIN_V || v > PLANT_INPUT_MAX_V;
    int i;

    if (clamped) v = v < PLANT_INPUT_MIN_V ? PLANT_INPUT_MIN_V : PLANT_INPUT_MAX_V;
    preisach_save(d, &undo);
    v_eff = d->hysteresis ? preisach_step(d, v) : v;

    ensure_cache(inst, h);
    for (i = 0; i < PLANT_N_MODES; i++) {
        const double *p = inst->cache.phi[i];
        const double *g = inst->cache.gam[i];
        const double y = d->x[2 * i], yd = d->x[2 * i + 1];
        x_new[2 * i] = p[0] * y + p[1] * yd + g[0] * v_eff;
        x_new[2 * i + 1] = p[2] * y + p[3] * yd + g[1] * v_eff;
        tip += x_new[2 * i];
    }
    if (!isfinite(tip) || !finite_all(x_new, 2 * PLANT_N_MODES)) {
        preisach_restore(d, &undo);
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2DoStep: non-finite modal state after a step of h = %.17g s; the state was not changed.", h);
        return fmi2Error;
    }
    memcpy(d->x, x_new, sizeof x_new);
    d->tip = tip;
    d->V_eff = v_eff;
    d->V_applied = v;
    d->input_clamped = clamped ? fmi2True : fmi2False;
    if (clamped && !(inst->warnedFlags & WARN_CLAMP)) {
        fmu_log(inst, fmi2Warning, LOG_STATUS_WARNING,
                "V = %.17g V is outside [%.17g, %.17g] V and is clamped; the output input_clamped is true "
                "for every clamped step (logged once per instance).",
                d->V, PLANT_INPUT_MIN_V, PLANT_INPUT_MAX_V);
        inst->warnedFlags |= WARN_CLAMP; /* whether or not logging is on */
    }
    return fmi2OK;
}

static int plant_parameters_valid(const ModelData *d) {
    int i;
    if (!(isfinite(d->gain_scale) && d->gain_scale > 0.0)) return 0;
    for (i = 0; i < PLANT_N_MODES; i++)
        if (!(isfinite(d->frequency_hz[i]) && d->frequency_hz[i] > 0.0 && isfinite(d->damping[i]) &&
              d->damping[i] >= 0.0)) return 0;
    return 1;
}

fmi2Status model_check_data(ModelInstance *inst, const ModelData *d) {
    const char *why = NULL;
    if (d->hysteresis != fmi2True && d->hysteresis != fmi2False) why = "hysteresis flag";
    else if (d->input_clamped != fmi2True && d->input_clamped != fmi2False) why = "input_clamped flag";
    else if (!isfinite(d->V) || !isfinite(d->tip) || !isfinite(d->V_eff) || !isfinite(d->V_applied))
        why = "non-finite input/output";
    else if (!finite_all(d->x, 2 * PLANT_N_MODES)) why = "non-finite modal state";
    else if (d->n < 0 || d->n >= STACK_SIZE - 1) why = "Preisach stack depth";
    else if (!((d->dir == +1 && d->n % 2 == 0) || (d->dir == -1 && d->n % 2 == 1)))
        why = "Preisach direction";
    else if (!(d->u >= PLANT_INPUT_MIN_V && d->u <= PLANT_INPUT_MAX_V) || !isfinite(d->y))
        why = "Preisach input/output";
    else if (d->ext[0] != PLANT_EVERETT_NODES_V[0] || d->out[0] != 0.0) why = "Preisach base entry";
    else if (!finite_all(d->ext, d->n + 1) || !finite_all(d->out, d->n + 1)) why = "Preisach stack values";
    else if (!plant_parameters_valid(d)) why = "plant parameters";
    if (why != NULL) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "corrupt FMU state: %s.", why);
        return fmi2Error;
    }
    return fmi2OK;
}
