/* fmu_layer.h -- contract between a generic Co-Simulation layer (fmi2_layer.c
 * for FMI 2.0, fmi3_layer.c for FMI 3.0, both on fmu_common.h) and one model
 * (model.c + config.h). The model is written in FMI 2.0 types (fmi2Status,
 * fmi2Real, ...); the FMI 3.0 layer maps them.
 *
 * The layer owns: instantiation, the FMI state machine, logging, the
 * value-reference checks (unknown vr, wrong type, causality/variability vs.
 * state) against the variable table, FMU-state get/set/serialize, reset and
 * doStep argument checks.
 * The model owns: ModelData (its complete, plain-old-data state: parameters,
 * inputs, outputs, internal states), ModelCache (what is not FMU state:
 * derived data that is a pure function of the parameters, e.g.
 * discretisations, or a step's scratch space; never serialized) and the
 * physics.
 * The variables (value references VR_<NAME> and the table MODEL_VARIABLES)
 * are in variables.h, which fmus/export.py GENERATES from the same list it
 * writes modelDescription.xml from; config.h includes it.
 *
 * There is no global mutable state: everything lives in ModelInstance.
 */
#ifndef FMU_LAYER_H
#define FMU_LAYER_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include "fmi2Functions.h"
#include "config.h" /* model: MODEL_GUID, ModelData, ModelCache, the VR_ defines */

/* the layer/model contract stays inside the shared library: only the fmi2
 * functions are exported, so several FMUs built from this layer can be loaded
 * into one process (even with RTLD_GLOBAL) without symbol clashes */
#if defined(__GNUC__) && !defined(_WIN32) && !defined(__CYGWIN__)
#define FMU_INTERNAL __attribute__((visibility("hidden")))
#else
#define FMU_INTERNAL
#endif

typedef enum {
    VT_REAL = 0,
    VT_INTEGER = 1,
    VT_BOOLEAN = 2,
    VT_STRING = 3
} VarType;

typedef enum {
    VC_PARAMETER = 0,
    VC_CALCULATED_PARAMETER = 1,
    VC_INPUT = 2,
    VC_OUTPUT = 3,
    VC_LOCAL = 4
} VarCausality;

typedef enum {
    VV_CONSTANT = 0,
    VV_FIXED = 1,
    VV_TUNABLE = 2,
    VV_DISCRETE = 3,
    VV_CONTINUOUS = 4
} VarVariability;

typedef struct {
    fmi2ValueReference vr;
    VarType type;
    VarCausality causality;
    VarVariability variability;
    const char *name;
} VarInfo;

/* FMI 2.0 Co-Simulation states (bit flags so that allowed sets are masks). */
typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_STEP_FAILED = 1 << 3,
    ST_TERMINATED = 1 << 4
} FmuState;

/* log categories (indices into LOG_CATEGORY_NAMES in fmi2_layer.c);
 * the modelDescription.xml lists them in this order */
typedef enum {
    LOG_EVENTS = 0,
    LOG_STATUS_WARNING = 1,
    LOG_STATUS_ERROR = 2,
    LOG_N_CATEGORIES = 3
} LogCategory;

typedef struct ModelInstance {
    char *instanceName;
    fmi2CallbackFunctions cb;
    fmi2Boolean loggingOn;
    unsigned categories;   /* bit i set: category i enabled (when loggingOn) */
    FmuState state;
    double time;
    double startTime;
    unsigned warnedFlags;  /* model's "warn once" bookkeeping; not FMU state */
    ModelData data;        /* complete model state, plain old data */
    ModelCache cache;      /* not FMU state: derived from parameters, or scratch */
} ModelInstance;

/* --- provided by the layer ------------------------------------------------ */

/* printf-like; errors (fmi2Error/fmi2Fatal) are always passed to the logger,
 * other messages only when logging is on and their category is enabled. */
FMU_INTERNAL void fmu_log(ModelInstance *inst, fmi2Status status, LogCategory category,
             const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* for the models' checks: whether all n values of a are finite */
static inline int fmu_all_finite(const double *a, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

/* --- provided by the model (model.c) -------------------------------------
 *
 * Required hooks: */

/* parameters and inputs to their start values (instantiate, reset) */
FMU_INTERNAL void model_set_start_values(ModelInstance *inst);
/* dynamic state to the initial state for the current parameters
 * (enter/exit initialization mode) */
FMU_INTERNAL void model_initialize(ModelInstance *inst);
/* the value of a Real variable; the layer has already checked that vr is a
 * Real variable of the table and that variables may be read now */
FMU_INTERNAL fmi2Status model_get_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real *value);
/* advance the model by h > 0 (finite; checked by the layer): fmi2OK, or
 * fmi2Error (logged; ModelData must then be unchanged) */
FMU_INTERNAL fmi2Status model_do_step(ModelInstance *inst, double h);

/* Optional hooks: a model that has them defines the macro of the same name in
 * upper case in config.h (e.g. #define MODEL_SET_REAL); the layer supplies a
 * default for each one that is not defined.
 *
 * Setters check the value (range, finiteness); the layer has already checked
 * the value reference, the type and whether the variable may be set now.
 * Default getters/setters log and return fmi2Error (a table entry without a
 * hook is a model bug, never reached for a consistent model). */
FMU_INTERNAL fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value);
FMU_INTERNAL fmi2Status model_get_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer *value);
FMU_INTERNAL fmi2Status model_set_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer value);
FMU_INTERNAL fmi2Status model_get_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean *value);
FMU_INTERNAL fmi2Status model_set_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean value);
FMU_INTERNAL fmi2Status model_get_string(ModelInstance *inst, fmi2ValueReference vr, fmi2String *value);
FMU_INTERNAL fmi2Status model_set_string(ModelInstance *inst, fmi2ValueReference vr, fmi2String value);
/* consistency check of a ModelData that came from outside (deserialization,
 * after the layer's checksum); fmi2OK if it can be used, else logs and
 * returns fmi2Error. Default: fmi2OK */
FMU_INTERNAL fmi2Status model_check_data(ModelInstance *inst, const ModelData *data);
/* called after the ModelData was replaced (fmi2SetFMUstate). Default: nothing */
FMU_INTERNAL void model_data_replaced(ModelInstance *inst);

#endif /* FMU_LAYER_H */
