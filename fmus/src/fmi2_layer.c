/* fmi2_layer.c -- generic FMI 2.0 Co-Simulation layer (model independent).
 *
 * Structure modelled on modelica/Reference-FMUs: this file implements every
 * fmi2 function of the Co-Simulation interface once (the typed get/set pairs,
 * the status queries and the default hooks each come from one macro; a
 * rejected argument is one REJECT_IF), the state machine, logging, the value-reference
 * bookkeeping against the generated variable table and the FMU state
 * (get/set/serialize); the model-specific part is reached only through the
 * hooks of fmu_layer.h, with defaults here for the optional ones.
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

#define MODEL_VARIABLE_TABLE /* this translation unit holds MODEL_VARIABLES */
#include "variables.h"

#define STATE_MAGIC 0x53504D42u      /* "BMPS" in memory: live FMU state */
#define SERIAL_MAGIC 0x5A504D42u     /* "BMPZ": serialized FMU state */
#define SERIAL_VERSION 2u            /* 2: FNV-1a 64 checksum in the header */

static const char *const LOG_CATEGORY_NAMES[LOG_N_CATEGORIES] = {
    "logEvents", "logStatusWarning", "logStatusError"};

#define ALL_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED)
#define GET_STATES (ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED)
/* fmi2SetFMUstate: not after fmi2Terminate (fmi2Reset or fmi2FreeInstance then);
 * in StepFailed it restores the data but the instance stays StepFailed */
#define SET_STATE_STATES (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_STEP_FAILED)

/* --------------------------------------------------------------------------
 * FMU state object (fmi2FMUstate) and its serialized form
 * ------------------------------------------------------------------------ */

typedef struct {
    double time;
    double startTime;
    int32_t fmuState;
    int32_t reserved;
    ModelData data;
} StatePayload;

typedef struct {
    uint32_t magic;
    uint32_t reserved;
    StatePayload payload;
} FmuStateObject;

/* checksum: FNV-1a 64 over every serialized byte but its own 8, i.e. the
 * header from magic to guidHash and the whole payload. Each byte step
 * (xor, then multiply by an odd prime mod 2^64) is a bijection of the hash
 * state, so any change of a single byte changes the checksum for certain. */
typedef struct {
    uint32_t magic;
    uint32_t version;
    uint64_t totalSize;
    uint64_t guidHash;
    uint64_t checksum;
} SerialHeader;

#define SERIAL_SIZE (sizeof(SerialHeader) + sizeof(StatePayload))
#define FNV_OFFSET 1469598103934665603ull
#define FNV_PRIME 1099511628211ull

static uint64_t fnv1a(uint64_t h, const unsigned char *p, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) {
        h ^= (uint64_t)p[i];
        h *= FNV_PRIME;
    }
    return h;
}

static uint64_t guid_hash(void) {
    /* FNV-1a 64 of the GUID: a serialized state only loads into the build
     * (same data + sources) that wrote it */
    return fnv1a(FNV_OFFSET, (const unsigned char *)MODEL_GUID, strlen(MODEL_GUID));
}

/* the checksum is the header's last field: nothing lies between it and the payload */
typedef char serial_header_checksum_is_last[
    sizeof(SerialHeader) == offsetof(SerialHeader, checksum) + sizeof(uint64_t) ? 1 : -1];

static uint64_t serial_checksum(const fmi2Byte *serialized) {
    const unsigned char *p = (const unsigned char *)serialized;
    const size_t at = offsetof(SerialHeader, checksum);
    uint64_t h = fnv1a(FNV_OFFSET, p, at);
    return fnv1a(h, p + sizeof(SerialHeader), sizeof(StatePayload));
}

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

#define LOG_ERR(inst, ...) fmu_log((inst), fmi2Error, LOG_STATUS_ERROR, __VA_ARGS__)
/* if cond: log the message as an error and return ret (REJECT_IF: fmi2Error) */
#define FAIL_IF(inst, cond, ret, ...) do { if (cond) { LOG_ERR((inst), __VA_ARGS__); return (ret); } } while (0)
#define REJECT_IF(inst, cond, ...) FAIL_IF((inst), (cond), fmi2Error, __VA_ARGS__)

static const char *state_name(FmuState s) {
    switch (s) {
    case ST_INSTANTIATED: return "Instantiated";
    case ST_INIT_MODE: return "InitializationMode";
    case ST_STEP_COMPLETE: return "StepComplete";
    case ST_STEP_FAILED: return "StepFailed";
    case ST_TERMINATED: return "Terminated";
    }
    return "?";
}

/* returns 1 if the call is allowed in the current state, else logs */
static int check_state(ModelInstance *inst, const char *fname, unsigned allowed) {
    if (inst == NULL) return 0;
    if (((unsigned)inst->state & allowed) == 0) {
        LOG_ERR(inst, "%s: not allowed in state %s.", fname, state_name(inst->state));
        return 0;
    }
    return 1;
}

static const VarInfo *find_var(fmi2ValueReference vr) {
    size_t i;
    for (i = 0; i < MODEL_N_VARIABLES; i++)
        if (MODEL_VARIABLES[i].vr == vr) return &MODEL_VARIABLES[i];
    return NULL;
}

static const char *type_name(VarType t) {
    switch (t) {
    case VT_REAL: return "Real";
    case VT_INTEGER: return "Integer";
    case VT_BOOLEAN: return "Boolean";
    case VT_STRING: return "String";
    }
    return "?";
}

static const VarInfo *lookup(ModelInstance *inst, const char *fname,
                             fmi2ValueReference vr, VarType type) {
    const VarInfo *v = find_var(vr);
    if (v == NULL) {
        LOG_ERR(inst, "%s: unknown value reference %u.", fname, (unsigned)vr);
        return NULL;
    }
    if (v->type != type) {
        LOG_ERR(inst, "%s: value reference %u (%s) is of type %s.", fname,
                (unsigned)vr, v->name, type_name(v->type));
        return NULL;
    }
    return v;
}

/* may variable v be set in the current state? */
static int check_settable(ModelInstance *inst, const char *fname, const VarInfo *v) {
    unsigned allowed = 0;
    if (v->causality == VC_INPUT) {
        allowed = ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE;
    } else if (v->causality == VC_PARAMETER && v->variability == VV_FIXED) {
        allowed = ST_INSTANTIATED | ST_INIT_MODE;
    } else if (v->causality == VC_PARAMETER && v->variability == VV_TUNABLE) {
        allowed = ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE;
    } else {
        LOG_ERR(inst, "%s: variable %s (vr %u) cannot be set (it is not an input or a parameter).",
                fname, v->name, (unsigned)v->vr);
        return 0;
    }
    if (((unsigned)inst->state & allowed) == 0) {
        LOG_ERR(inst, "%s: variable %s (vr %u) cannot be set in state %s%s.", fname,
                v->name, (unsigned)v->vr, state_name(inst->state),
                v->causality == VC_PARAMETER ? " (fixed parameters only before fmi2ExitInitializationMode)" : "");
        return 0;
    }
    return 1;
}

static int check_args(ModelInstance *inst, const char *fname, const void *vr,
                      size_t nvr, const void *value) {
    FAIL_IF(inst, nvr > 0 && (vr == NULL || value == NULL), 0,
            "%s: NULL value reference or value array with nvr = %lu.", fname, (unsigned long)nvr);
    return 1;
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

/* the instance as fmi2Instantiate leaves it (also fmi2Reset) */
static void start_over(ModelInstance *inst) {
    inst->state = ST_INSTANTIATED;
    inst->time = 0.0;
    inst->startTime = 0.0;
    inst->warnedFlags = 0;
    model_set_start_values(inst);
    model_initialize(inst);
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
 * default model hooks (fmu_layer.h): used when config.h does not define the
 * macro of the same name
 * ------------------------------------------------------------------------ */

static fmi2Status no_hook(ModelInstance *inst, const char *what, VarType type, fmi2ValueReference vr) {
    LOG_ERR(inst, "model: %s %s variable with vr %u.", what, type_name(type), (unsigned)vr);
    return fmi2Error;
}

/* a default getter or setter: there is no hook for a variable of this type */
#define NO_HOOK(FN, CTYPE, WHAT, VT)                                                  \
    fmi2Status FN(ModelInstance *inst, fmi2ValueReference vr, CTYPE value) {         \
        (void)value;                                                                 \
        return no_hook(inst, WHAT, VT, vr);                                          \
    }
#ifndef MODEL_SET_REAL
NO_HOOK(model_set_real, fmi2Real, "no setter for the", VT_REAL)
#endif
#ifndef MODEL_GET_INTEGER
NO_HOOK(model_get_integer, fmi2Integer *, "no getter for the", VT_INTEGER)
#endif
#ifndef MODEL_SET_INTEGER
NO_HOOK(model_set_integer, fmi2Integer, "no setter for the", VT_INTEGER)
#endif
#ifndef MODEL_GET_BOOLEAN
NO_HOOK(model_get_boolean, fmi2Boolean *, "no getter for the", VT_BOOLEAN)
#endif
#ifndef MODEL_SET_BOOLEAN
NO_HOOK(model_set_boolean, fmi2Boolean, "no setter for the", VT_BOOLEAN)
#endif
#ifndef MODEL_GET_STRING
NO_HOOK(model_get_string, fmi2String *, "no getter for the", VT_STRING)
#endif
#ifndef MODEL_SET_STRING
NO_HOOK(model_set_string, fmi2String, "no setter for the", VT_STRING)
#endif
#ifndef MODEL_CHECK_DATA
fmi2Status model_check_data(ModelInstance *inst, const ModelData *data) {
    (void)inst;
    (void)data;
    return fmi2OK;
}
#endif
#ifndef MODEL_DATA_REPLACED
void model_data_replaced(ModelInstance *inst) { (void)inst; }
#endif

/* --------------------------------------------------------------------------
 * get / set
 * ------------------------------------------------------------------------ */

/* after a parameter changed in initialization mode the initial state is
 * recomputed so that the outputs seen in initialization mode are consistent */
static void after_set(ModelInstance *inst, const VarInfo *v) {
    if (inst->state == ST_INIT_MODE && v->causality == VC_PARAMETER) model_initialize(inst);
}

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

/* --------------------------------------------------------------------------
 * FMU state
 * ------------------------------------------------------------------------ */

static void capture(const ModelInstance *inst, StatePayload *p) {
    memset(p, 0, sizeof *p);
    p->time = inst->time;
    p->startTime = inst->startTime;
    p->fmuState = (int32_t)inst->state;
    memcpy(&p->data, &inst->data, sizeof(ModelData));
}

static fmi2Status check_payload(ModelInstance *inst, const char *fname, const StatePayload *p) {
    int32_t s = p->fmuState;
    REJECT_IF(inst, s != ST_INSTANTIATED && s != ST_INIT_MODE && s != ST_STEP_COMPLETE && s != ST_STEP_FAILED &&
              s != ST_TERMINATED, "%s: corrupt FMU state (state machine value %d).", fname, (int)s);
    REJECT_IF(inst, !isfinite(p->time) || !isfinite(p->startTime), "%s: corrupt FMU state (non-finite time).", fname);
    return model_check_data(inst, &p->data);
}

static FmuStateObject *as_state(ModelInstance *inst, const char *fname, fmi2FMUstate s) {
    FmuStateObject *o = (FmuStateObject *)s;
    FAIL_IF(inst, o == NULL, NULL, "%s: FMU state is NULL.", fname);
    FAIL_IF(inst, o->magic != STATE_MAGIC, NULL, "%s: the pointer is not an FMU state of %s.", fname,
            MODEL_IDENTIFIER_STR);
    return o;
}

/* the FMU state object to write into: *FMUstate re-used, or a new one if it is NULL */
static FmuStateObject *state_to_write(ModelInstance *inst, const char *fname, fmi2FMUstate *FMUstate) {
    FmuStateObject *o;
    if (*FMUstate != NULL) return as_state(inst, fname, *FMUstate);
    o = (FmuStateObject *)inst->cb.allocateMemory(1, sizeof(FmuStateObject));
    FAIL_IF(inst, o == NULL, NULL, "%s: out of memory.", fname);
    memset(o, 0, sizeof *o);
    o->magic = STATE_MAGIC;
    return o;
}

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
    SerialHeader h;
    if (!check_state(inst, "fmi2SerializeFMUstate", ALL_STATES)) return fmi2Error;
    o = as_state(inst, "fmi2SerializeFMUstate", FMUstate);
    if (o == NULL) return fmi2Error;
    REJECT_IF(inst, serializedState == NULL, "fmi2SerializeFMUstate: serializedState is NULL.");
    REJECT_IF(inst, size < SERIAL_SIZE, "fmi2SerializeFMUstate: buffer of %lu bytes is too small (%lu needed).",
              (unsigned long)size, (unsigned long)SERIAL_SIZE);
    memset(&h, 0, sizeof h);
    h.magic = SERIAL_MAGIC;
    h.version = SERIAL_VERSION;
    h.totalSize = (uint64_t)SERIAL_SIZE;
    h.guidHash = guid_hash();
    memcpy(serializedState, &h, sizeof h);
    memcpy(serializedState + sizeof h, &o->payload, sizeof(StatePayload));
    h.checksum = serial_checksum(serializedState);
    memcpy(serializedState, &h, sizeof h);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    const char *fn = "fmi2DeSerializeFMUstate";
    SerialHeader h;
    StatePayload p;
    FmuStateObject *o;
    if (!check_state(inst, fn, ALL_STATES)) return fmi2Error;
    REJECT_IF(inst, serializedState == NULL || FMUstate == NULL, "%s: NULL argument.", fn);
    REJECT_IF(inst, size != SERIAL_SIZE, "%s: serialized state has %lu bytes, expected %lu.", fn,
              (unsigned long)size, (unsigned long)SERIAL_SIZE);
    memcpy(&h, serializedState, sizeof h);
    REJECT_IF(inst, h.magic != SERIAL_MAGIC, "%s: not a serialized %s state (bad magic).", fn, MODEL_IDENTIFIER_STR);
    REJECT_IF(inst, h.version != SERIAL_VERSION, "%s: serialized state version %u, this binary reads version %u.",
              fn, (unsigned)h.version, (unsigned)SERIAL_VERSION);
    REJECT_IF(inst, h.totalSize != (uint64_t)SERIAL_SIZE, "%s: serialized state declares %lu bytes, expected %lu.",
              fn, (unsigned long)h.totalSize, (unsigned long)SERIAL_SIZE);
    REJECT_IF(inst, h.guidHash != guid_hash(),
              "%s: serialized state was written by a different build (GUID hash mismatch).", fn);
    REJECT_IF(inst, h.checksum != serial_checksum(serializedState),
              "%s: serialized state is corrupt (checksum mismatch).", fn);
    memcpy(&p, serializedState + sizeof h, sizeof p);
    if (check_payload(inst, fn, &p) != fmi2OK) return fmi2Error;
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
