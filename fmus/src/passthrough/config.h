/* passthrough/config.h -- trivial model for benchmarking the FMI layer:
 * y = u (copied in fmi2DoStep).  Built by fmus.export.export_passthrough_fmu,
 * whose sources/ hold this config.h and this model.c instead of the plant's,
 * and a variables.h generated from fmus.export.PASSTHROUGH_VARIABLES.
 * Only the required hooks of fmu_layer.h and model_set_real: the layer's
 * defaults stand in for the others. */
#ifndef CONFIG_H
#define CONFIG_H

#include <stdint.h>

#include "variables.h"

#define MODEL_IDENTIFIER_STR "PassThrough"
#define MODEL_GUID "{6b0f3c2e-passthrough-bench-0001}"

#define MODEL_SET_REAL

typedef struct {
    double u;
    double y;
} ModelData;

typedef struct {
    int32_t unused;
} ModelCache;

#endif
