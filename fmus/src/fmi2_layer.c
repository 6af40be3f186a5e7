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
 * serialized form) is in fmu_common.h.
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
#define FMU_ALLOC(inst, size) ((inst)->cb.allocateMemory(1, (size)))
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

    if (inst == NULL || inst->cb.logger == NULL) return;
    if (status < fmi2Error) {
        if (!inst->loggingOn) return;
        if (!(inst->categories & (1u << category))) return;
    }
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
    ModelInstance *inst = (ModelInstance *)c;
    unsigned mask = 0;
    size_t i;
    int k;
    if (inst == NULL) return fmi2Error;
    REJECT_IF(inst, nCategories > 0 && categories == NULL,
              "fmi2SetDebugLogging: categories is NULL with nCategories = %lu.", (unsigned long)nCategories);
    for (i = 0; i < nCategories; i++) {
        int found = 0;
        for (k = 0; k < LOG_N_CATEGORIES; k++) {
            if (categories[i] != NULL && strcmp(categories[i], LOG_CATEGORY_NAMES[k]) == 0) {
                mask |= 1u << k;
                found = 1;
            }
        }
        REJECT_IF(inst, !found, "fmi2SetDebugLogging: unknown log category \"%s\".",
                  categories[i] ? categories[i] : "(null)");
    }
    inst->loggingOn = loggingOn ? fmi2True : fmi2False;
    inst->categories = nCategories == 0 ? (1u << LOG_N_CATEGORIES) - 1u : mask;
    return fmi2OK;
}


fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                              fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    ModelInstance tmp;
    ModelInstance *inst;
    char *name;
    size_t len;
    (void)fmuResourceLocation;
    (void)visible;

    if (functions == NULL || functions->logger == NULL) return NULL; /* nobody to tell */

    /* a stack instance only to route the messages below through fmu_log */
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

    len = strlen(instanceName);
    inst = (ModelInstance *)functions->allocateMemory(1, sizeof(ModelInstance));
    name = inst != NULL ? (char *)functions->allocateMemory(len + 1, 1) : NULL;
    if (inst != NULL && name == NULL) functions->freeMemory(inst);
    FAIL_IF(&tmp, name == NULL, NULL, "fmi2Instantiate: out of memory.");
    memset(inst, 0, sizeof *inst);
    inst->cb = *functions;
    inst->instanceName = name;
    memcpy(inst->instanceName, instanceName, len + 1);
    inst->loggingOn = loggingOn ? fmi2True : fmi2False;
    inst->categories = (1u << LOG_N_CATEGORIES) - 1u;
    start_over(inst);
    fmu_log(inst, fmi2OK, LOG_EVENTS, "fmi2Instantiate: %s instantiated.", MODEL_IDENTIFIER_STR);
    return (fmi2Component)inst;
}

void fmi2FreeInstance(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    fmi2CallbackFreeMemory freeMemory;
    if (inst == NULL) return;
    freeMemory = inst->cb.freeMemory;
    freeMemory(inst->instanceName);
    inst->instanceName = NULL;
    freeMemory(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ModelInstance *inst = (ModelInstance *)c;
    (void)toleranceDefined;
    (void)tolerance;
    if (!check_state(inst, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    REJECT_IF(inst, !isfinite(startTime), "fmi2SetupExperiment: startTime must be finite.");
    REJECT_IF(inst, stopTimeDefined && !(stopTime >= startTime), "fmi2SetupExperiment: stopTime < startTime.");
    inst->startTime = startTime;
    inst->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!check_state(inst, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    inst->state = ST_INIT_MODE;
    inst->time = inst->startTime;
    model_initialize(inst);
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!check_state(inst, "fmi2ExitInitializationMode", ST_INIT_MODE)) return fmi2Error;
    model_initialize(inst);
    inst->state = ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!check_state(inst, "fmi2Terminate", ST_STEP_COMPLETE | ST_STEP_FAILED)) return fmi2Error;
    inst->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!check_state(inst, "fmi2Reset", ALL_STATES)) return fmi2Error;
    start_over(inst);
    return fmi2OK;
}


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
        if (!check_state(inst, "fmi2Get" #T, GET_STATES)) return fmi2Error;                 \
        if (!check_args(inst, "fmi2Get" #T, vr, nvr, value)) return fmi2Error;              \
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
        if (!check_state(inst, "fmi2Set" #T, ALL_STATES)) return fmi2Error;                 \
        if (!check_args(inst, "fmi2Set" #T, vr, nvr, value)) return fmi2Error;              \
        for (i = 0; i < nvr; i++) {                                                         \
            v = lookup(inst, "fmi2Set" #T, vr[i], VT);                                      \
            if (v == NULL || !check_settable(inst, "fmi2Set" #T, v)) return fmi2Error;      \
            if (SET_HOOK(inst, vr[i], value[i]) > fmi2Warning) return fmi2Error;            \
            after_set(inst, v);                                                             \
        }                                                                                   \
        return fmi2OK;                                                                      \
    }

FMI2_GET_SET(Real, fmi2Real, VT_REAL, model_get_real, model_set_real)
FMI2_GET_SET(Integer, fmi2Integer, VT_INTEGER, model_get_integer, model_set_integer)
FMI2_GET_SET(Boolean, fmi2Boolean, VT_BOOLEAN, model_get_boolean, model_set_boolean)
FMI2_GET_SET(String, fmi2String, VT_STRING, model_get_string, model_set_string)


fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    FmuStateObject *o;
    if (!check_state(inst, "fmi2GetFMUstate", ALL_STATES)) return fmi2Error;
    REJECT_IF(inst, FMUstate == NULL, "fmi2GetFMUstate: FMUstate is NULL.");
    o = state_to_write(inst, "fmi2GetFMUstate", FMUstate);
    if (o == NULL) return fmi2Error;
    capture(inst, &o->payload);
    *FMUstate = (fmi2FMUstate)o;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    FmuStateObject *o;
    if (!check_state(inst, "fmi2SetFMUstate", SET_STATE_STATES)) return fmi2Error;
    o = as_state(inst, "fmi2SetFMUstate", FMUstate);
    if (o == NULL) return fmi2Error;
    if (check_payload(inst, "fmi2SetFMUstate", &o->payload) != fmi2OK) return fmi2Error;
    /* time and model data only: the state machine stays where it is (the saved
     * fmuState is only validated), so a state cannot bring a terminated
     * instance back to StepComplete */
    inst->time = o->payload.time;
    inst->startTime = o->payload.startTime;
    memcpy(&inst->data, &o->payload.data, sizeof(ModelData));
    model_data_replaced(inst);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    FmuStateObject *o;
    if (inst == NULL) return fmi2Error;
    REJECT_IF(inst, FMUstate == NULL, "fmi2FreeFMUstate: FMUstate is NULL.");
    if (*FMUstate == NULL) return fmi2OK;
    o = as_state(inst, "fmi2FreeFMUstate", *FMUstate);
    if (o == NULL) return fmi2Error;
    o->magic = 0;
    inst->cb.freeMemory(o);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!check_state(inst, "fmi2SerializedFMUstateSize", ALL_STATES)) return fmi2Error;
    if (as_state(inst, "fmi2SerializedFMUstateSize", FMUstate) == NULL) return fmi2Error;
    REJECT_IF(inst, size == NULL, "fmi2SerializedFMUstateSize: size is NULL.");
    *size = SERIAL_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    ModelInstance *inst = (ModelInstance *)c;
    FmuStateObject *o;
    if (!check_state(inst, "fmi2SerializeFMUstate", ALL_STATES)) return fmi2Error;
    o = as_state(inst, "fmi2SerializeFMUstate", FMUstate);
    if (o == NULL) return fmi2Error;
    REJECT_IF(inst, serializedState == NULL, "fmi2SerializeFMUstate: serializedState is NULL.");
    REJECT_IF(inst, size < SERIAL_SIZE, "fmi2SerializeFMUstate: buffer of %lu bytes is too small (%lu needed).",
              (unsigned long)size, (unsigned long)SERIAL_SIZE);
    serialize_state(o, (unsigned char *)serializedState);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    const char *fn = "fmi2DeSerializeFMUstate";
    StatePayload p;
    FmuStateObject *o;
    if (!check_state(inst, fn, ALL_STATES)) return fmi2Error;
    REJECT_IF(inst, serializedState == NULL || FMUstate == NULL, "%s: NULL argument.", fn);
    if (deserialize_payload(inst, fn, (const unsigned char *)serializedState, size, &p) != fmi2OK) return fmi2Error;
    o = state_to_write(inst, fn, FMUstate);
    if (o == NULL) return fmi2Error;
    memcpy(&o->payload, &p, sizeof p);
    *FMUstate = (fmi2FMUstate)o;
    return fmi2OK;
}

/* a function of the API that this FMU does not support (its modelDescription.xml says so) */
static fmi2Status unsupported(fmi2Component c, const char *why) {
    if (c == NULL) return fmi2Error;
    LOG_ERR((ModelInstance *)c, "%s", why);
    return fmi2Error;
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
    fmi2Status status;
    double t = currentCommunicationPoint;
    double h = communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!check_state(inst, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    REJECT_IF(inst, !isfinite(h) || !(h > 0.0), "fmi2DoStep: communicationStepSize must be finite and > 0 (got %g).",
              h);
    REJECT_IF(inst, !isfinite(t) || fabs(t - inst->time) > 1e-9 * (1.0 + fabs(inst->time)),
              "fmi2DoStep: currentCommunicationPoint %.17g does not match the FMU time %.17g.", t, inst->time);
    status = model_do_step(inst, h);
    if (status > fmi2Warning) {
        inst->state = ST_STEP_FAILED;
        return status;
    }
    inst->time = t + h;
    return status;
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
