/* fmu_common.h -- what the two generic layers (fmi2_layer.c, fmi3_layer.c)
 * share, so that both run the same model the same way: the variable table
 * lookups and the settability rules, the state-machine checks, the default
 * model hooks, the FMU state with its serialized form (the same layout and
 * FNV-1a 64 checksum in both), and the bodies of the API functions the two
 * standards have in common (instantiation, initialization, terminate, reset,
 * debug logging, the FMU-state functions, the doStep checks). Each body
 * takes the name of the API function it serves (for its log messages) and
 * answers fmi2Status, whose values fmi3Status shares.
 *
 * Static definitions only: a layer includes it once, after fmu_layer.h and
 * after defining
 *   FMU_API          the prefix of its function names in messages ("fmi2")
 *   FMU_ERROR        its error status (fmi2Error)
 *   FMU_TYPE_NAMES   the names of VT_REAL..VT_STRING in its API
 *   FMU_STATE_ARG    its name of the FMU-state argument ("FMUstate")
 * and it provides fmu_log (fmu_layer.h). All memory comes from the
 * instance's cb.allocateMemory / cb.freeMemory, which the layer sets at
 * instantiation (the importer's callbacks in FMI 2.0, calloc/free in 3.0).
 */
#ifndef FMU_COMMON_H
#define FMU_COMMON_H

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

static uint64_t serial_checksum(const void *serialized) {
    const unsigned char *p = (const unsigned char *)serialized;
    const size_t at = offsetof(SerialHeader, checksum);
    uint64_t h = fnv1a(FNV_OFFSET, p, at);
    return fnv1a(h, p + sizeof(SerialHeader), sizeof(StatePayload));
}

#define LOG_ERR(inst, ...) fmu_log((inst), fmi2Error, LOG_STATUS_ERROR, __VA_ARGS__)
/* if cond: log the message as an error and return ret (REJECT_IF: the
 * layer's error status FMU_ERROR; HOOK_REJECT_IF: fmi2Error, for the helpers
 * here that answer in the model's status type) */
#define FAIL_IF(inst, cond, ret, ...) do { if (cond) { LOG_ERR((inst), __VA_ARGS__); return (ret); } } while (0)
#define REJECT_IF(inst, cond, ...) FAIL_IF((inst), (cond), FMU_ERROR, __VA_ARGS__)
#define HOOK_REJECT_IF(inst, cond, ...) FAIL_IF((inst), (cond), fmi2Error, __VA_ARGS__)

/* whether fmu_log passes a message of this status and category on: an error
 * always, any other message when logging is on and its category enabled */
static int log_wanted(const ModelInstance *inst, fmi2Status status, LogCategory category) {
    return status >= fmi2Error || (inst->loggingOn && (inst->categories & (1u << category)));
}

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

/* the name of a table type in the layer's API (FMU_TYPE_NAMES) */
static const char *type_name(VarType t) {
    static const char *const names[4] = FMU_TYPE_NAMES;
    return (unsigned)t < 4u ? names[t] : "?";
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
                v->causality == VC_PARAMETER ? " (fixed parameters only before " FMU_API "ExitInitializationMode)"
                                             : "");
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

/* the checks of a Get/Set call before its values: the state (in allowed) and
 * the arrays for nvr values; 1 if they pass, else logs */
static int check_call(ModelInstance *inst, const char *fname, unsigned allowed, const void *vr, size_t nvr,
                      const void *value) {
    return check_state(inst, fname, allowed) && check_args(inst, fname, vr, nvr, value);
}

/* the variable of value reference vr and type type that Set may set now, or
 * NULL (logged) */
static const VarInfo *settable_var(ModelInstance *inst, const char *fname, fmi2ValueReference vr, VarType type) {
    const VarInfo *v = lookup(inst, fname, vr, type);
    return v != NULL && check_settable(inst, fname, v) ? v : NULL;
}

/* the instance as instantiation leaves it (also reset) */
static void start_over(ModelInstance *inst) {
    inst->state = ST_INSTANTIATED;
    inst->time = 0.0;
    inst->startTime = 0.0;
    inst->warnedFlags = 0;
    model_set_start_values(inst);
    model_initialize(inst);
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

/* after a parameter changed in initialization mode the initial state is
 * recomputed so that the outputs seen in initialization mode are consistent */
static void after_set(ModelInstance *inst, const VarInfo *v) {
    if (inst->state == ST_INIT_MODE && v->causality == VC_PARAMETER) model_initialize(inst);
}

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
    HOOK_REJECT_IF(inst, s != ST_INSTANTIATED && s != ST_INIT_MODE && s != ST_STEP_COMPLETE && s != ST_STEP_FAILED &&
              s != ST_TERMINATED, "%s: corrupt FMU state (state machine value %d).", fname, (int)s);
    HOOK_REJECT_IF(inst, !isfinite(p->time) || !isfinite(p->startTime), "%s: corrupt FMU state (non-finite time).",
                   fname);
    return model_check_data(inst, &p->data);
}

static FmuStateObject *as_state(ModelInstance *inst, const char *fname, void *s) {
    FmuStateObject *o = (FmuStateObject *)s;
    FAIL_IF(inst, o == NULL, NULL, "%s: FMU state is NULL.", fname);
    FAIL_IF(inst, o->magic != STATE_MAGIC, NULL, "%s: the pointer is not an FMU state of %s.", fname,
            MODEL_IDENTIFIER_STR);
    return o;
}

/* the FMU state object to write into: *FMUstate re-used, or a new one if it is NULL */
static FmuStateObject *state_to_write(ModelInstance *inst, const char *fname, void **FMUstate) {
    FmuStateObject *o;
    if (*FMUstate != NULL) return as_state(inst, fname, *FMUstate);
    o = (FmuStateObject *)inst->cb.allocateMemory(1, sizeof(FmuStateObject));
    FAIL_IF(inst, o == NULL, NULL, "%s: out of memory.", fname);
    memset(o, 0, sizeof *o);
    o->magic = STATE_MAGIC;
    return o;
}

/* the serialized form of the FMU state o into buf (SERIAL_SIZE bytes) */
static void serialize_state(const FmuStateObject *o, unsigned char *buf) {
    SerialHeader h;
    memset(&h, 0, sizeof h);
    h.magic = SERIAL_MAGIC;
    h.version = SERIAL_VERSION;
    h.totalSize = (uint64_t)SERIAL_SIZE;
    h.guidHash = guid_hash();
    memcpy(buf, &h, sizeof h);
    memcpy(buf + sizeof h, &o->payload, sizeof(StatePayload));
    h.checksum = serial_checksum(buf);
    memcpy(buf, &h, sizeof h);
}

/* the payload of a serialized state of size bytes after every check (size,
 * magic, version, GUID hash, checksum, then the payload itself): fmi2OK, or
 * logs why not and returns fmi2Error */
static fmi2Status deserialize_payload(ModelInstance *inst, const char *fn, const unsigned char *buf, size_t size,
                                      StatePayload *p) {
    SerialHeader h;
    HOOK_REJECT_IF(inst, size != SERIAL_SIZE, "%s: serialized state has %lu bytes, expected %lu.", fn,
              (unsigned long)size, (unsigned long)SERIAL_SIZE);
    memcpy(&h, buf, sizeof h);
    HOOK_REJECT_IF(inst, h.magic != SERIAL_MAGIC, "%s: not a serialized %s state (bad magic).", fn,
                   MODEL_IDENTIFIER_STR);
    HOOK_REJECT_IF(inst, h.version != SERIAL_VERSION, "%s: serialized state version %u, this binary reads version %u.",
              fn, (unsigned)h.version, (unsigned)SERIAL_VERSION);
    HOOK_REJECT_IF(inst, h.totalSize != (uint64_t)SERIAL_SIZE, "%s: serialized state declares %lu bytes, expected %lu.",
              fn, (unsigned long)h.totalSize, (unsigned long)SERIAL_SIZE);
    HOOK_REJECT_IF(inst, h.guidHash != guid_hash(),
              "%s: serialized state was written by a different build (GUID hash mismatch).", fn);
    HOOK_REJECT_IF(inst, h.checksum != serial_checksum(buf), "%s: serialized state is corrupt (checksum mismatch).",
                   fn);
    memcpy(p, buf + sizeof h, sizeof *p);
    return check_payload(inst, fn, p);
}

/* --------------------------------------------------------------------------
 * bodies of the API functions both standards have: fname is the API
 * function's name (for the messages); the answer is fmi2Status (the FMI 3.0
 * layer casts it: the values agree)
 * ------------------------------------------------------------------------ */

/* a function of the API that this FMU does not support (its
 * modelDescription.xml says so): logs why, fmi2Error */
static fmi2Status unsupported(void *instance, const char *why) {
    if (instance == NULL) return fmi2Error;
    LOG_ERR((ModelInstance *)instance, "%s", why);
    return fmi2Error;
}

/* SetDebugLogging: logging on or off, for the nCategories named categories
 * (all of them when nCategories is 0) */
static fmi2Status set_debug_logging(ModelInstance *inst, const char *fname, int loggingOn, size_t nCategories,
                                    const char *const categories[]) {
    unsigned mask = 0;
    size_t i;
    int k;
    if (inst == NULL) return fmi2Error;
    HOOK_REJECT_IF(inst, nCategories > 0 && categories == NULL,
                   "%s: categories is NULL with nCategories = %lu.", fname, (unsigned long)nCategories);
    for (i = 0; i < nCategories; i++) {
        int found = 0;
        for (k = 0; k < LOG_N_CATEGORIES; k++) {
            if (categories[i] != NULL && strcmp(categories[i], LOG_CATEGORY_NAMES[k]) == 0) {
                mask |= 1u << k;
                found = 1;
            }
        }
        HOOK_REJECT_IF(inst, !found, "%s: unknown log category \"%s\".", fname,
                       categories[i] ? categories[i] : "(null)");
    }
    inst->loggingOn = loggingOn ? fmi2True : fmi2False;
    inst->categories = nCategories == 0 ? (1u << LOG_N_CATEGORIES) - 1u : mask;
    return fmi2OK;
}

/* Instantiate, once the layer has checked its arguments: the new instance, a
 * copy of the layer's stack instance tmp (size bytes: a ModelInstance first,
 * then the layer's own fields) in memory of tmp's allocator, with its own
 * copy of tmp's instanceName, at the start values; NULL (logged) if out of
 * memory */
static ModelInstance *new_instance(ModelInstance *tmp, size_t size, const char *fname, int loggingOn) {
    const size_t len = strlen(tmp->instanceName);
    ModelInstance *inst = (ModelInstance *)tmp->cb.allocateMemory(1, size);
    char *name = inst != NULL ? (char *)tmp->cb.allocateMemory(len + 1, 1) : NULL;
    if (inst != NULL && name == NULL) tmp->cb.freeMemory(inst);
    FAIL_IF(tmp, name == NULL, NULL, "%s: out of memory.", fname);
    memcpy(inst, tmp, size);
    inst->instanceName = name;
    memcpy(inst->instanceName, tmp->instanceName, len + 1);
    inst->loggingOn = loggingOn ? fmi2True : fmi2False;
    inst->categories = (1u << LOG_N_CATEGORIES) - 1u;
    start_over(inst);
    fmu_log(inst, fmi2OK, LOG_EVENTS, "%s: %s instantiated.", fname, MODEL_IDENTIFIER_STR);
    return inst;
}

/* FreeInstance: the instance's memory back to its allocator */
static void free_instance(ModelInstance *inst) {
    fmi2CallbackFreeMemory freeMemory;
    if (inst == NULL) return;
    freeMemory = inst->cb.freeMemory;
    freeMemory(inst->instanceName);
    inst->instanceName = NULL;
    freeMemory(inst);
}

/* the experiment's start time (FMI 2.0 SetupExperiment; the first half of
 * FMI 3.0 EnterInitializationMode) */
static fmi2Status setup_experiment(ModelInstance *inst, const char *fname, double startTime, int stopTimeDefined,
                                   double stopTime) {
    if (!check_state(inst, fname, ST_INSTANTIATED)) return fmi2Error;
    HOOK_REJECT_IF(inst, !isfinite(startTime), "%s: startTime must be finite.", fname);
    HOOK_REJECT_IF(inst, stopTimeDefined && !(stopTime >= startTime), "%s: stopTime < startTime.", fname);
    inst->startTime = startTime;
    inst->time = startTime;
    return fmi2OK;
}

/* EnterInitializationMode: the initial state at the start time */
static fmi2Status enter_initialization(ModelInstance *inst, const char *fname) {
    if (!check_state(inst, fname, ST_INSTANTIATED)) return fmi2Error;
    inst->state = ST_INIT_MODE;
    inst->time = inst->startTime;
    model_initialize(inst);
    return fmi2OK;
}

/* ExitInitializationMode: the initial state for the parameters set, then
 * StepComplete (FMI 3.0: Step Mode, there is no event mode) */
static fmi2Status exit_initialization(ModelInstance *inst, const char *fname) {
    if (!check_state(inst, fname, ST_INIT_MODE)) return fmi2Error;
    model_initialize(inst);
    inst->state = ST_STEP_COMPLETE;
    return fmi2OK;
}

/* Terminate: after a step (completed or failed) */
static fmi2Status terminate_instance(ModelInstance *inst, const char *fname) {
    if (!check_state(inst, fname, ST_STEP_COMPLETE | ST_STEP_FAILED)) return fmi2Error;
    inst->state = ST_TERMINATED;
    return fmi2OK;
}

/* Reset: the instance as instantiation leaves it, from any state */
static fmi2Status reset_instance(ModelInstance *inst, const char *fname) {
    if (!check_state(inst, fname, ALL_STATES)) return fmi2Error;
    start_over(inst);
    return fmi2OK;
}

/* GetFMUstate: the instance's state into *FMUstate (a new FMU state object if
 * it is NULL) */
static fmi2Status get_fmu_state(ModelInstance *inst, const char *fname, void **FMUstate) {
    FmuStateObject *o;
    if (!check_state(inst, fname, ALL_STATES)) return fmi2Error;
    HOOK_REJECT_IF(inst, FMUstate == NULL, "%s: " FMU_STATE_ARG " is NULL.", fname);
    o = state_to_write(inst, fname, FMUstate);
    if (o == NULL) return fmi2Error;
    capture(inst, &o->payload);
    *FMUstate = o;
    return fmi2OK;
}

/* SetFMUstate: the time and model data of FMUstate; the state machine stays
 * where it is (the saved one is only validated), so a state cannot bring a
 * terminated instance back to StepComplete */
static fmi2Status set_fmu_state(ModelInstance *inst, const char *fname, void *FMUstate) {
    FmuStateObject *o;
    if (!check_state(inst, fname, SET_STATE_STATES)) return fmi2Error;
    o = as_state(inst, fname, FMUstate);
    if (o == NULL) return fmi2Error;
    if (check_payload(inst, fname, &o->payload) != fmi2OK) return fmi2Error;
    inst->time = o->payload.time;
    inst->startTime = o->payload.startTime;
    memcpy(&inst->data, &o->payload.data, sizeof(ModelData));
    model_data_replaced(inst);
    return fmi2OK;
}

/* FreeFMUstate: *FMUstate (if not NULL) back to the allocator, then NULL */
static fmi2Status free_fmu_state(ModelInstance *inst, const char *fname, void **FMUstate) {
    FmuStateObject *o;
    if (inst == NULL) return fmi2Error;
    HOOK_REJECT_IF(inst, FMUstate == NULL, "%s: " FMU_STATE_ARG " is NULL.", fname);
    if (*FMUstate == NULL) return fmi2OK;
    o = as_state(inst, fname, *FMUstate);
    if (o == NULL) return fmi2Error;
    o->magic = 0;
    inst->cb.freeMemory(o);
    *FMUstate = NULL;
    return fmi2OK;
}

/* SerializedFMUstateSize: SERIAL_SIZE, for any FMU state of this build */
static fmi2Status serialized_state_size(ModelInstance *inst, const char *fname, void *FMUstate, size_t *size) {
    if (!check_state(inst, fname, ALL_STATES)) return fmi2Error;
    if (as_state(inst, fname, FMUstate) == NULL) return fmi2Error;
    HOOK_REJECT_IF(inst, size == NULL, "%s: size is NULL.", fname);
    *size = SERIAL_SIZE;
    return fmi2OK;
}

/* SerializeFMUstate: the serialized form of FMUstate into the size bytes of buf */
static fmi2Status serialize_fmu_state(ModelInstance *inst, const char *fname, void *FMUstate, unsigned char *buf,
                                      size_t size) {
    FmuStateObject *o;
    if (!check_state(inst, fname, ALL_STATES)) return fmi2Error;
    o = as_state(inst, fname, FMUstate);
    if (o == NULL) return fmi2Error;
    HOOK_REJECT_IF(inst, buf == NULL, "%s: serializedState is NULL.", fname);
    HOOK_REJECT_IF(inst, size < SERIAL_SIZE, "%s: buffer of %lu bytes is too small (%lu needed).", fname,
                   (unsigned long)size, (unsigned long)SERIAL_SIZE);
    serialize_state(o, buf);
    return fmi2OK;
}

/* DeSerializeFMUstate: the checked serialized state of size bytes into
 * *FMUstate (a new FMU state object if it is NULL) */
static fmi2Status deserialize_fmu_state(ModelInstance *inst, const char *fname, const unsigned char *buf, size_t size,
                                        void **FMUstate) {
    StatePayload p;
    FmuStateObject *o;
    if (!check_state(inst, fname, ALL_STATES)) return fmi2Error;
    HOOK_REJECT_IF(inst, buf == NULL || FMUstate == NULL, "%s: NULL argument.", fname);
    if (deserialize_payload(inst, fname, buf, size, &p) != fmi2OK) return fmi2Error;
    o = state_to_write(inst, fname, FMUstate);
    if (o == NULL) return fmi2Error;
    memcpy(&o->payload, &p, sizeof p);
    *FMUstate = o;
    return fmi2OK;
}

/* how far a master's communication point may be from the FMU's time (t + h of
 * the last step, rounding of a master that computes its points otherwise); a
 * model whose steps depend on the exact time (the controller's clock) sets a
 * tighter one in its config.h */
#ifndef MODEL_TIME_MATCH_TOL
#define MODEL_TIME_MATCH_TOL(time) (1e-9 * (1.0 + fabs(time)))
#endif

/* the arguments of DoStep (in StepComplete, checked by the layer): a finite
 * step h > 0 from the FMU's time t */
static fmi2Status check_step(ModelInstance *inst, const char *fname, double t, double h) {
    HOOK_REJECT_IF(inst, !isfinite(h) || !(h > 0.0), "%s: communicationStepSize must be finite and > 0 (got %g).",
                   fname, h);
    HOOK_REJECT_IF(inst, !isfinite(t) || fabs(t - inst->time) > MODEL_TIME_MATCH_TOL(inst->time),
                   "%s: currentCommunicationPoint %.17g does not match the FMU time %.17g.", fname, t, inst->time);
    return fmi2OK;
}

/* DoStep after check_step: the model's step from t by h; its status, and
 * StepFailed (the time unchanged) if it is above fmi2Warning */
static fmi2Status do_step(ModelInstance *inst, double t, double h) {
    const fmi2Status status = model_do_step(inst, h);
    if (status > fmi2Warning) {
        inst->state = ST_STEP_FAILED;
        return status;
    }
    inst->time = t + h;
    return status;
}

#endif /* FMU_COMMON_H */
