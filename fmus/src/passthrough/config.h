/* passthrough/config.h -- trivial model for benchmarking the FMI layer:
 * y = u (copied in fmi2DoStep).  Built by fmus.export.export_passthrough_fmu
 * with -Ifmus/src/passthrough ahead of fmus/src, so this config.h and this
 * model.c replace the plant's. */
#ifndef CONFIG_H
#define CONFIG_H

#include <stdint.h>

#define MODEL_IDENTIFIER_STR "PassThrough"
#define MODEL_GUID "{6b0f3c2e-passthrough-bench-0001}"

enum { VR_U = 0, VR_Y = 1 };

typedef struct {
    double u;
    double y;
} ModelData;

typedef struct {
    int32_t unused;
} ModelCache;

#endif
