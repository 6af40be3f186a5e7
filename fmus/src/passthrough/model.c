/* passthrough/model.c -- y = u, for measuring the cost of the FMI layer
 * and of the importer's call overhead (bench/fmu_step.py). */
#include <math.h>

#include "fmu_layer.h"

void model_set_start_values(ModelInstance *inst) { inst->data.u = 0.0; }

void model_initialize(ModelInstance *inst) { inst->data.y = inst->data.u; }

fmi2Status model_get_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real *value) {
    *value = vr == VR_U ? inst->data.u : inst->data.y; /* the layer passes Real vrs only: u or y */
    return fmi2OK;
}

fmi2Status model_set_real(ModelInstance *inst, fmi2ValueReference vr, fmi2Real value) {
    (void)vr; /* the layer passes settable Real vrs only: u */
    if (!isfinite(value)) {
        fmu_log(inst, fmi2Error, LOG_STATUS_ERROR, "fmi2SetReal: u must be finite (got %.17g).", value);
        return fmi2Error;
    }
    inst->data.u = value;
    return fmi2OK;
}

fmi2Status model_do_step(ModelInstance *inst, double h) {
    (void)h;
    inst->data.y = inst->data.u;
    return fmi2OK;
}
