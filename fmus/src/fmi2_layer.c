/* fmi2_layer.c -- generic FMI 2.0 Co-Simulation layer (model independent).
 *
 * Structure modelled on modelica/Reference-FMUs: this file implements every
 * fmi2 function of the Co-Simulation interface once (the typed get/set pairs,
 * the status queries and the default hooks each come from one macro; a
 * rejected argument is one REJECT_IF), the state machine, logging, the value-reference
 * bookkeeping against the generated variable table and the FMU state
 * (get/set/serialize); the model-specific part is reached only through the
 * hooks of fmu_layer.h; what it shares with the FMI 3.0 layer (the table
 * lookups, the state checks, the default hooks, the FMU state and its
 * serialized form, and the bodies of the functions both standards have) is
 * in fmu_common.h: this file keeps the fmi2 signatures and what only FMI 2.0
 * has (the memory callbacks, fmi2SetupExperiment, the status queries).
 *
 * Conventions:
 *  - a rejected call returns fmi2Error, logs why, and leaves the instance
 *    unchanged (so the importer may fmi2Reset or fmi2FreeInstance it);
 *  - all memory comes from the importer's allocateMemory/freeMemory;
 *  - no global mutable state.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmu_layer.h"

#define FMU_API "fmi2"
#define FMU_ERROR fmi2Error
#define FMU_TYPE_NAMES {"Real", "Integer", "Boolean", "String"}
#define FMU_STATE_ARG "FMUstate"
#include "fmu_common.h"

/* --------------------------------------------------------------------------
 * logging
 * ------------------------------------------------------------------------ */

void fmu_log(ModelInstance *inst, fmi2Status status, LogCategory category,
             const char *fmt, ...) {
    char raw[1024];
    char msg[2048];
    va_list args;
    size_t i, k;

    if (inst == NULL || inst->cb.logger == NULL || !log_wanted(inst, status, category)) return;
    va_start(args, fmt);
    vsnprintf(raw, sizeof raw, fmt, args);
    va_end(args);
    /* the logger's message is itself a format string: escape '%' */
    for (i = 0, k = 0; raw[i] != '\0' && k + 2 < sizeof msg; i++) {
        if (raw[i] == '%') msg[k++] = '%';
        msg[k++] = raw[i];
    }
    msg[k] = '\0';
    inst->cb.logger(inst->cb.componentEnvironment,
                    inst->instanceName ? inst->instanceName : "?", status,
                    LOG_CATEGORY_NAMES[category], msg);
}

/* --------------------------------------------------------------------------
 * common functions
 * ------------------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[]) {
    return set_debug_logging((ModelInstance *)c, "fmi2SetDebugLogging", loggingOn, nCategories, categories);
}


fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                              fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    ModelInstance tmp;
    (void)fmuResourceLocation;
    (void)visible;

    if (functions == NULL || functions->logger == NULL) return NULL; /* nobody to tell */

    /* a stack instance that routes the messages below through fmu_log and
     * that the new instance is a copy of: the importer's callbacks */
    memset(&tmp, 0, sizeof tmp);
    tmp.cb = *functions;
    tmp.instanceName = (char *)(instanceName ? instanceName : "?");

    FAIL_IF(&tmp, functions->allocateMemory == NULL || functions->freeMemory == NULL, NULL,
            "fmi2Instantiate: allocateMemory and freeMemory callbacks are required.");
    FAIL_IF(&tmp, instanceName == NULL || instanceName[0] == '\0', NULL, "fmi2Instantiate: missing instanceName.");
    FAIL_IF(&tmp, fmuType != fmi2CoSimulation, NULL,
            "fmi2Instantiate: %s supports Co-Simulation only (fmuType = %d).", MODEL_IDENTIFIER_STR, (int)fmuType);
    FAIL_IF(&tmp, fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0, NULL,
            "fmi2Instantiate: wrong GUID \"%s\", this binary is \"%s\".", fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
    return (fmi2Component)new_instance(&tmp, sizeof tmp, "fmi2Instantiate", loggingOn);
}

void fmi2FreeInstance(fmi2Component c) { free_instance((ModelInstance *)c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    return setup_experiment((ModelInstance *)c, "fmi2SetupExperiment", startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return enter_initialization((ModelInstance *)c, "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return exit_initialization((ModelInstance *)c, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c) { return terminate_instance((ModelInstance *)c, "fmi2Terminate"); }

fmi2Status fmi2Reset(fmi2Component c) { return reset_instance((ModelInstance *)c, "fmi2Reset"); }


/* --------------------------------------------------------------------------
 * get / set
 * ------------------------------------------------------------------------ */


/* fmi2Get<T> and fmi2Set<T> of one FMI type T (C type CTYPE, table type VT):
 * state and argument checks, then per value reference the table lookup, the
 * settability check and the model hook; the first failure stops the call */
#define FMI2_GET_SET(T, CTYPE, VT, GET_HOOK, SET_HOOK)                                      \
    fmi2Status fmi2Get##T(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                          CTYPE value[]) {                                                  \
        ModelInstance *inst = (ModelInstance *)c;                                           \
        size_t i;                                                                           \
        if (!check_call(inst, "fmi2Get" #T, GET_STATES, vr, nvr, value)) return fmi2Error;  \
        for (i = 0; i < nvr; i++) {                                                         \
            if (!lookup(inst, "fmi2Get" #T, vr[i], VT)) return fmi2Error;                   \
            if (GET_HOOK(inst, vr[i], &value[i]) > fmi2Warning) return fmi2Error;           \
        }                                                                                   \
        return fmi2OK;                                                                      \
    }                                                                                       \
    fmi2Status fmi2Set##T(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                          const CTYPE value[]) {                                            \
        ModelInstance *inst = (ModelInstance *)c;                                           \
        const VarInfo *v;                                                                   \
        size_t i;                                                                           \
        if (!check_call(inst, "fmi2Set" #T, ALL_STATES, vr, nvr, value)) return fmi2Error;  \
        for (i = 0; i < nvr; i++) {                                                         \
            v = settable_var(inst, "fmi2Set" #T, vr[i], VT);                                \
            if (v == NULL || SET_HOOK(inst, vr[i], value[i]) > fmi2Warning) return fmi2Error; \
            after_set(inst, v);                                                             \
        }                                                                                   \
        return fmi2OK;                                                                      \
    }

FMI2_GET_SET(Real, fmi2Real, VT_REAL, model_get_real, model_set_real)
FMI2_GET_SET(Integer, fmi2Integer, VT_INTEGER, model_get_integer, model_set_integer)
FMI2_GET_SET(Boolean, fmi2Boolean, VT_BOOLEAN, model_get_boolean, model_set_boolean)
FMI2_GET_SET(String, fmi2String, VT_STRING, model_get_string, model_set_string)


/* --------------------------------------------------------------------------
 * FMU state (fmu_common.h: the same object and serialized form as FMI 3.0)
 * ------------------------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return get_fmu_state((ModelInstance *)c, "fmi2GetFMUstate", FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    return set_fmu_state((ModelInstance *)c, "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    return free_fmu_state((ModelInstance *)c, "fmi2FreeFMUstate", FMUstate);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    return serialized_state_size((ModelInstance *)c, "fmi2SerializedFMUstateSize", FMUstate, size);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    return serialize_fmu_state((ModelInstance *)c, "fmi2SerializeFMUstate", FMUstate,
                               (unsigned char *)serializedState, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    return deserialize_fmu_state((ModelInstance *)c, "fmi2DeSerializeFMUstate",
                                 (const unsigned char *)serializedState, size, FMUstate);
}


fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative: not supported (providesDirectionalDerivative=false).");
}

/* --------------------------------------------------------------------------
 * Co-Simulation
 * ------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=false).");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=0).");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    ModelInstance *inst = (ModelInstance *)c;
    const double t = currentCommunicationPoint, h = communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!check_state(inst, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    if (check_step(inst, "fmi2DoStep", t, h) != fmi2OK) return fmi2Error;
    return do_step(inst, t, h);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return unsupported(c, "fmi2CancelStep: not supported (fmi2DoStep is synchronous).");
}

/* fmi2Get<T>Status (T empty: fmi2GetStatus): after the state and argument checks, *value = VALUE
 * and fmi2OK if ANSWERED (the kind s is one this FMU answers), else fmi2Discard */
#define FMI2_GET_STATUS(T, CTYPE, ANSWERED, VALUE)                                                  \
    fmi2Status fmi2Get##T##Status(fmi2Component c, const fmi2StatusKind s, CTYPE *value) {        \
        ModelInstance *inst = (ModelInstance *)c;                                                 \
        if (!check_state(inst, "fmi2Get" #T "Status", GET_STATES)) return fmi2Error;               \
        REJECT_IF(inst, value == NULL, "fmi2Get" #T "Status: value is NULL.");                     \
        if (!(ANSWERED)) return fmi2Discard;                                                       \
        *value = (VALUE);                                                                          \
        return fmi2OK;                                                                             \
    }

FMI2_GET_STATUS(, fmi2Status, s == fmi2DoStepStatus, inst->state == ST_STEP_FAILED ? fmi2Error : fmi2OK)
FMI2_GET_STATUS(Real, fmi2Real, s == fmi2LastSuccessfulTime, inst->time)
FMI2_GET_STATUS(Boolean, fmi2Boolean, s == fmi2Terminated, fmi2False) /* fmi2DoStep is synchronous */
/* no Integer status is defined, and no String one but fmi2PendingStatus (never pending) */
FMI2_GET_STATUS(Integer, fmi2Integer, ((void)s, 0), 0)
FMI2_GET_STATUS(String, fmi2String, ((void)s, 0), NULL)
