/* model.c -- BimorphPlant physics (Chao et al. 2011): Preisach hysteresis
 * V -> V_eff (Everett function, paper Eqs 8-9) followed by n decoupled
 * second-order modes advanced with their exact zero-order-hold solution.
 *
 *   y_i'' + 2 zeta_i w_i y_i' + w_i^2 y_i = w_i^2 g_i V_eff,   tip = sum_i y_i
 *
 * Each fmi2DoStep(h): u = Preisach(clamp(V)) (held over the step), then
 * x_i <- Phi_i(h) x_i + Gamma_i(h) u with Phi = e^{A h} and
 * Gamma = A^{-1}(Phi - I) B in closed form (any zeta >= 0), cached per h and
 * recomputed after initialisation from the fixed parameters frequency_<i>,
 * damping_<i> and gain_scale (start values: the exported plant).
 *
 * Creep (models.creep, parameter creep_pct_per_decade > 0): the actuation is
 * V_eff = c0 u + c sum_k z_k with z_k' = (u - z_k) / tau_k, i.e. u plus
 * c sum_k (z_k - u) e^{-t / tau_k} over the step. Exactly: z_k <- u + (z_k - u)
 * e^{-h / tau_k} and x_i gains c sum_k (z_k - u) Psi_ik with Psi_ik =
 * (A_i + I / tau_k)^{-1} (Phi_i - e^{-h / tau_k} I) B_i (cached per h).
 * The Preisach density (parameter preisach_density) selects one of the
 * generated Everett tables.
 *
 * The Preisach algorithm (preisach.h, shared with the controller FMU) is a
 * port of models.preisach (PreisachOperator.step, which models.reference
 * uses; the Python version also interpolates on the current linear piece,
 * the same numbers to rounding); keep the two in step.
 * The value references VR_<NAME> come from the generated variables.h.
 */
#include <math.h>
#include <string.h>

#include "fmu_layer.h"

#define PLANT_DATA_TABLES
#include "plant_data.h"

#define TWO_PI 6.283185307179586476925286766559

/* the shared Preisach operator (preisach.h) on the table preisach_density selects */
#define PREISACH_NODE_COUNT(d) (PLANT_DENSITIES[(d)->density].n)
#define PREISACH_NODE(d, i) (PLANT_DENSITIES[(d)->density].nodes[i])
#define PREISACH_VALUE(d, i, j) (PLANT_DENSITIES[(d)->density].values[(i) * PLANT_DENSITIES[(d)->density].n + (j)])
#define PREISACH_INPUT_MIN_V PLANT_INPUT_MIN_V
#define PREISACH_INPUT_MAX_V PLANT_INPUT_MAX_V
#define PREISACH_DEADBAND_V PLANT_DEADBAND_V
#define PREISACH_MEMORY_CAPACITY PLANT_MEMORY_CAPACITY
typedef ModelData PreisachData;
#include "preisach.h"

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

/* Psi = (A + lam I)^{-1} (Phi - e^{-lam h} I) B of one mode, B = [0, w^2 g]: its response over h
 * to the input e^{-lam t}. det(A + lam I) = lam^2 - 2 zeta w lam + w^2 > 0 for zeta < 1; the
 * export refuses an overdamped mode with a pole at a relaxation rate. */
static void creep_coupling(double f_hz, double zeta, double g, double lam, double decay,
                           const double phi[4], double psi[2]) {
    const double w = TWO_PI * f_hz;
    const double det = lam * (lam - 2.0 * zeta * w) + w * w;
    const double k = w * w * g / det;
    psi[0] = k * ((lam - 2.0 * zeta * w) * phi[1] - (phi[3] - decay));
    psi[1] = k * (w * w * phi[1] + lam * (phi[3] - decay));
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
    int i, k;
    if (inst->cache.h == h) return;
    mode_gains(&inst->data, g);
    for (k = 0; k < PLANT_N_CREEP; k++) inst->cache.decay[k] = exp(-h / PLANT_CREEP_TAU_S[k]);
    for (i = 0; i < PLANT_N_MODES; i++) {
        discretize_mode(inst->data.frequency_hz[i], inst->data.damping[i], g[i], h,
                        inst->cache.phi[i], inst->cache.gam[i]);
        for (k = 0; k < PLANT_N_CREEP; k++)
            creep_coupling(inst->data.frequency_hz[i], inst->data.damping[i], g[i],
                           1.0 / PLANT_CREEP_TAU_S[k], inst->cache.decay[k], inst->cache.phi[i],
                           inst->cache.psi[i][k]);
    }
    inst->cache.h = h;
}

/* the equal creep weight c = gamma / (m + gamma S(t0)) of models.creep.creep_spectrum */
static double creep_weight(const ModelData *d) {
    const double gamma = d->creep_pct / 100.0;
    return gamma / (PLANT_CREEP_TAUS_PER_DECADE + gamma * PLANT_CREEP_S_T0);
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
    inst->data.density = PLANT_PREISACH_DENSITY_DEFAULT;
    inst->data.creep_pct = PLANT_CREEP_PCT_DEFAULT;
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
    memset(d->z, 0, sizeof d->z); /* relaxed at V_eff = 0 */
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
    case VR_CREEP_PCT_PER_DECADE: *value = d->creep_pct; return fmi2OK;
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

/* in a setter: if ok, inst->data.FIELD = value and fmi2OK, else log the message
 * (printf-like) and return fmi2Error with FIELD unchanged */
#define SET_CHECKED(FIELD, ok, ...)                                      \
    do {                                                                 \
        if (!(ok)) {                                                     \
            fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, __VA_ARGS__);     \
            return fmi2Error;                                            \
        }                                                                \
        inst->data.FIELD = value;                                        \
        return fmi2OK;                                                   \
    } while (0)

fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value) {
    if (vr == VR_V)
        SET_CHECKED(V, isfinite(value), "fmi2SetReal: V must be finite (got %.17g); the input was not changed.", value);
    if (vr == VR_CREEP_PCT_PER_DECADE)
        SET_CHECKED(creep_pct, value >= 0.0 && value <= PLANT_CREEP_MAX_PCT,
                    "fmi2SetReal: creep_pct_per_decade must be in [0, %.17g] (got %.17g); it was not changed.",
                    PLANT_CREEP_MAX_PCT, value);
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
    case VR_PREISACH_DENSITY: *value = inst->data.density; return fmi2OK;
    default: break;
    }
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: no Integer variable with vr %u.", (unsigned)vr);
    return fmi2Error;
}

fmi2Status model_set_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer value) {
    if (vr == VR_PREISACH_DENSITY)
        SET_CHECKED(density, value >= 0 && value < PLANT_N_DENSITIES,
                    "fmi2SetInteger: preisach_density must be 0 (paper) or 1 (smooth) (got %d); it was not changed.",
                    (int)value);
    fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "model: Integer vr %u is not settable.", (unsigned)vr);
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

/* fmi2OK, also for a clamped input (input_clamped tells; the clamp is logged
 * once per instance under logStatusWarning, since importers abort on a
 * fmi2Warning from fmi2DoStep). fmi2Error (non-finite result) leaves ModelData
 * unchanged: the new modal state is computed into a temporary and committed,
 * with the Preisach step, only once it is known to be finite */
fmi2Status model_do_step(ModelInstance *inst, double h) {
    ModelData *d = &inst->data;
    double v = d->V, u, v_eff, tip = 0.0;
    double x_new[2 * PLANT_N_MODES], z_new[PLANT_N_CREEP], dz[PLANT_N_CREEP];
    PreisachUndo undo;
    const int clamped = v < PLANT_INPUT_MIN_V || v > PLANT_INPUT_MAX_V;
    const int creep = d->creep_pct > 0.0;
    const double c = creep ? creep_weight(d) : 0.0;
    int i, k;

    if (clamped) v = v < PLANT_INPUT_MIN_V ? PLANT_INPUT_MIN_V : PLANT_INPUT_MAX_V;
    preisach_save(d, &undo);
    u = d->hysteresis ? preisach_step(d, v) : v;

    ensure_cache(inst, h);
    v_eff = u;
    if (creep) {
        v_eff = (1.0 - PLANT_N_CREEP * c) * u;
        for (k = 0; k < PLANT_N_CREEP; k++) {
            dz[k] = c * (d->z[k] - u);
            z_new[k] = u + (d->z[k] - u) * inst->cache.decay[k];
            v_eff += c * z_new[k];
        }
    }
    for (i = 0; i < PLANT_N_MODES; i++) {
        const double *p = inst->cache.phi[i];
        const double *g = inst->cache.gam[i];
        const double y = d->x[2 * i], yd = d->x[2 * i + 1];
        x_new[2 * i] = p[0] * y + p[1] * yd + g[0] * u;
        x_new[2 * i + 1] = p[2] * y + p[3] * yd + g[1] * u;
        if (creep) {
            for (k = 0; k < PLANT_N_CREEP; k++) {
                x_new[2 * i] += dz[k] * inst->cache.psi[i][k][0];
                x_new[2 * i + 1] += dz[k] * inst->cache.psi[i][k][1];
            }
        }
        tip += x_new[2 * i];
    }
    if (!isfinite(tip) || !fmu_all_finite(x_new, 2 * PLANT_N_MODES)) {
        preisach_restore(d, &undo);
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR,
                "fmi2DoStep: non-finite modal state after a step of h = %.17g s; the state was not changed.", h);
        return fmi2Error;
    }
    memcpy(d->x, x_new, sizeof x_new);
    if (creep) memcpy(d->z, z_new, sizeof z_new);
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
    else if (d->density < 0 || d->density >= PLANT_N_DENSITIES) why = "Preisach density";
    else if (!(d->creep_pct >= 0.0 && d->creep_pct <= PLANT_CREEP_MAX_PCT)) why = "creep parameter";
    else if (!fmu_all_finite(d->z, PLANT_N_CREEP)) why = "non-finite creep state";
    else if (d->input_clamped != fmi2True && d->input_clamped != fmi2False) why = "input_clamped flag";
    else if (!isfinite(d->V) || !isfinite(d->tip) || !isfinite(d->V_eff) || !isfinite(d->V_applied))
        why = "non-finite input/output";
    else if (!fmu_all_finite(d->x, 2 * PLANT_N_MODES)) why = "non-finite modal state";
    else if (!plant_parameters_valid(d)) why = "plant parameters";
    else why = preisach_check(d); /* on the density's table: checked above */
    if (why != NULL) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "corrupt FMU state: %s.", why);
        return fmi2Error;
    }
    return fmi2OK;
}
