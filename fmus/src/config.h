/* config.h -- BimorphPlant: model-specific configuration of the FMI layer.
 *
 * The plant's numbers (mode data, Everett table, limits, GUID, defaults) are
 * in plant_data.h, which fmus/export.py GENERATES from a models.plant
 * PlantSpec; do not edit it by hand.  Value references below must agree with
 * the modelDescription.xml written by fmus/export.py (_VARIABLES).
 */
#ifndef CONFIG_H
#define CONFIG_H

#include "plant_data.h"

#define MODEL_IDENTIFIER_STR "BimorphPlant"

/* value references (unique over all types) */
enum {
    VR_V = 0,                 /* Real input      [V] */
    VR_TIP = 1,               /* Real output     [m] */
    VR_V_EFF = 2,             /* Real output     [V] */
    VR_POLARIZATION = 3,      /* Real output     [V]  V_eff - V_applied */
    VR_V_APPLIED = 4,         /* Real output     [V]  clamp(V) held over the last step */
    VR_INPUT_MIN = 10,        /* Real calculatedParameter [V] */
    VR_INPUT_MAX = 11,        /* Real calculatedParameter [V] */
    VR_DEADBAND = 12,         /* Real calculatedParameter [V] */
    VR_HYSTERESIS = 20,       /* Boolean parameter, fixed */
    VR_N_MODES = 30,          /* Integer calculatedParameter */
    VR_MEMORY_CAPACITY = 31,  /* Integer calculatedParameter */
    VR_MEMORY_ENTRIES = 32    /* Integer output (discrete): Preisach stack entries incl. base */
};

/* the stack may transiently hold capacity + 1 entries inside commit() */
#define STACK_SIZE (PLANT_MEMORY_CAPACITY + 2)

typedef struct {
    /* parameter and input */
    int32_t hysteresis;            /* fmi2Boolean */
    int32_t reserved;
    double V;                      /* input as set by the importer (unclamped) */
    /* outputs */
    double tip;                    /* m */
    double V_eff;                  /* V */
    double V_applied;              /* V */
    /* modal state x = [y1, y1', y2, y2', ...] */
    double x[2 * PLANT_N_MODES];
    /* Preisach memory: ext[0..n], out[0..n] */
    int32_t n;
    int32_t dir;                   /* +1 ascending (top is a minimum), -1 descending */
    double u;                      /* current (clamped) input */
    double y;                      /* current Preisach output = V_eff */
    double ext[STACK_SIZE];
    double out[STACK_SIZE];
} ModelData;

typedef struct {
    double h;                      /* step size of phi/gam; NaN = none */
    double phi[PLANT_N_MODES][4];  /* e^{A_i h}, row major */
    double gam[PLANT_N_MODES][2];  /* A_i^{-1}(e^{A_i h} - I) B_i */
} ModelCache;

#define WARN_CLAMP 1u

#endif /* CONFIG_H */
