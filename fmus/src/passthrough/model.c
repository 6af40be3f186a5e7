/* passthrough/model.c -- y = u, for measuring the cost of the FMI layer
 * and of the importer's call overhead (bench/fmu_step.py). */
#include <math.h>

#include "fmu_layer.h"

const VarInfo MODEL_VARIABLES[] = {
    {VR_U, VT_REAL, VC_INPUT, VV_CONTINUOUS, "u"},
    {VR_Y, VT_REAL, VC_OUTPUT, VV_CONTINUOUS, "y"},
};
const size_t MODEL_N_VARIABLES = sizeof MODEL_VARIABLES / sizeof MODEL_VARIABLES[0];

void model_set_start_values(ModelInstance *inst) { inst->data.u = 0.0; }

void model_initialize(ModelInstance *inst) { inst->data.y = inst->data.u; }

fmi2Status model_get_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real *value) {
    if (vr == VR_U) { *value = inst->data.u; return fmi2OK; }
    if (vr == VR_Y) { *value = inst->data.y; return fmi2OK; }
    return fmi2Error;
}

fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value) {
    if (vr != VR_U) return fmi2Error;
    if (!isfinite(value)) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "fmi2SetReal: u must be finite.");
        return fmi2Error;
    }
    inst->data.u = value;
    return fmi2OK;
}

fmi2Status model_get_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer *value) {
    (void)inst; (void)vr; (void)value;
    return fmi2Error;
}

fmi2Status model_set_integer(ModelInstance *inst, fmi2ValueReference vr, fmi2Integer value) {
    (void)inst; (void)vr; (void)value;
    return fmi2Error;
}

fmi2Status model_get_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean *value) {
    (void)inst; (void)vr; (void)value;
    return fmi2Error;
}

fmi2Status model_set_boolean(ModelInstance *inst, fmi2ValueReference vr, fmi2Boolean value) {
    (void)inst; (void)vr; (void)value;
    return fmi2Error;
}

fmi2Status model_do_step(ModelInstance *inst, double h) {
    (void)h;
    inst->data.y = inst->data.u;
    return fmi2OK;
}

fmi2Status model_check_data(ModelInstance *inst, const ModelData *d) {
    if (!isfinite(d->u) || !isfinite(d->y)) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "corrupt FMU state.");
        return fmi2Error;
    }
    return fmi2OK;
}

void model_data_replaced(ModelInstance *inst) { (void)inst; }
