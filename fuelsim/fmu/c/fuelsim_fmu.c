/* fuelsim's FMI 2.0 Co-Simulation wrapper around the trapezoid step (docs/model.md sections 6.4 and 12).
 *
 * One translation unit: it includes the generated configuration (sizes, variables, GUID) and the
 * CasADi-generated model functions, whose symbols are all kept local, so that only the fmi2*
 * functions are exported whatever the compiler flags and two fuelsim FMUs never share a symbol.
 *
 * The model functions (built by fuelsim.solver.trapezoid.step_functions, the back-end's own step):
 *   fs_parametric(p) -> e                      the parameter-only terms
 *   fs_initial_state(p) -> x0
 *   fs_first(z_guess, [x; u; e]) -> z          the network at the start
 *   fs_sample(x, z, u, e) -> (f, y, max|g|)
 *   fs_interval(S, [u1; jump], e, dt) -> (S', v, y, [max|g|; Newton steps])   one trapezoid step
 * with S = [x; z; f; u; P] the sample (P the Newton predictor).
 *
 * Sampling as the back-end samples: the sample at a communication point is the network solved with
 * the inputs and parameters just after it. It is solved when first needed (an output read, the next
 * step, a saved state keeps it pending), from the last sub-step with the inputs the master set there
 * (their jump from the end of that sub-step's line enters as in the back-end) and the parameters set
 * there, so a fault switched on at t acts from the sample at t on, as a fuelsim fault with onset t.
 * A sample whose Newton residual exceeds the limit or that is not finite is refused: fmi2Error with
 * a message, the instance keeps its last good sample, and outputs never carry NaN.
 */

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fuelsim_circuit_config.h"

/* The generated model: every symbol hidden (GCC, Clang) and nothing exported (Windows). */
#define CASADI_SYMBOL_EXPORT
#if defined(__GNUC__)
#pragma GCC visibility push(hidden)
#endif
#include "fuelsim_circuit_model.c"
#if defined(__GNUC__)
#pragma GCC visibility pop
#endif

#define FS_NV (FS_NX + FS_NZ)
#define FS_STATE_U (FS_NV + FS_NX) /* offset of u in S */

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEPPING, MODE_TERMINATED, MODE_ERROR } Mode;

/* Everything an FMU state holds: plain data, copied whole by get/set and (de)serialisation. */
typedef struct {
    double time;
    double state[FS_NS];     /* the sample at time (valid unless stale) */
    double previous[FS_NS];  /* the sample at the start of the last sub-step */
    double u[FS_NU];         /* the inputs just after time */
    double du[FS_NU];        /* their derivatives from time on */
    double u_end[FS_NU];     /* the inputs at the end of the last sub-step, before any jump at time */
    double h_last;           /* the last sub-step's length */
    double p[FS_NP];
    double e[FS_NE];
    double y[FS_NY];
    double residual;
    int has_previous;        /* a sub-step has been taken */
    int stale;               /* the sample at time is still to be solved */
    int e_stale;             /* p changed since e was computed */
    int mode;
} Data;

typedef struct {
    Data d;
    fmi2CallbackFunctions cb;
    char* name;
    int logging_on;
    const casadi_real** arg;
    casadi_real** res;
    casadi_int* iw;
    casadi_real* w;
} Instance;

#define SERIAL_MAGIC "fuelsim-fmu-state-1"
typedef struct {
    char magic[24];
    char guid[48];
    Data d;
} Serialized;

/* ---------------------------------------------------------------- logging ---------------------- */

static void vsay(Instance* c, fmi2Status status, const char* category, const char* format, va_list args) {
    char message[512];
    size_t i;
    if (c == NULL || c->cb.logger == NULL) return;
    if (status == fmi2OK && !c->logging_on) return;
    vsnprintf(message, sizeof message, format, args);
    for (i = 0; message[i] != '\0'; i++)
        if (message[i] == '%') message[i] = '?'; /* a logger may take the message for a format */
    c->cb.logger(c->cb.componentEnvironment, c->name ? c->name : FS_MODEL_IDENTIFIER, status, category, message);
}

static void say(Instance* c, fmi2Status status, const char* category, const char* format, ...) {
    va_list args;
    va_start(args, format);
    vsay(c, status, category, format, args);
    va_end(args);
}

/* An error: logged, and fmi2Error returned. */
static fmi2Status refuse(Instance* c, const char* format, ...) {
    va_list args;
    va_start(args, format);
    vsay(c, fmi2Error, "logStatusError", format, args);
    va_end(args);
    return fmi2Error;
}

/* ---------------------------------------------------------------- the model -------------------- */

static int all_finite(const double* v, int n) {
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static int update_terms(Instance* c) {
    if (!c->d.e_stale) return 0;
    c->arg[0] = c->d.p;
    c->res[0] = c->d.e;
    if (fs_parametric(c->arg, c->res, c->iw, c->w, 0) || !all_finite(c->d.e, FS_NE)) return 1;
    c->d.e_stale = 0;
    return 0;
}

/* The sample at c->d.time from the start (x0, z from 0) or from the last sub-step; 0 when accepted. */
static fmi2Status solve_sample(Instance* c) {
    double trial[FS_NS], y[FS_NY], v[FS_NV], diagnostics[2], jump[2 * FS_NU];
    double residual;
    int i, failed;
    if (!c->d.stale) return fmi2OK;
    if (update_terms(c))
        return refuse(c, "the parameters give non-finite terms of the model at t = %g s", c->d.time);
    if (c->d.has_previous) {
        for (i = 0; i < FS_NU; i++) {
            jump[i] = c->d.u[i];
            jump[FS_NU + i] = c->d.u_end[i] - c->d.u[i];
        }
        c->arg[0] = c->d.previous;
        c->arg[1] = jump;
        c->arg[2] = c->d.e;
        c->arg[3] = &c->d.h_last;
        c->res[0] = trial;
        c->res[1] = v;
        c->res[2] = y;
        c->res[3] = diagnostics;
        failed = fs_interval(c->arg, c->res, c->iw, c->w, 0);
        residual = diagnostics[0];
        if (!failed && diagnostics[1] > FS_NEWTON_LEVELS)
            say(c, fmi2OK, "logNonlinearSystems", "the sample at t = %g s needed the fallback rootfinder",
                c->d.time);
    } else {
        double zero[FS_NZ], par[FS_NX + FS_NU + FS_NE], f[FS_NX];
        memset(zero, 0, sizeof zero);
        memset(trial, 0, sizeof trial);
        c->arg[0] = c->d.p;
        c->res[0] = trial; /* x0 */
        failed = fs_initial_state(c->arg, c->res, c->iw, c->w, 0);
        memcpy(par, trial, FS_NX * sizeof(double));
        memcpy(par + FS_NX, c->d.u, FS_NU * sizeof(double));
        memcpy(par + FS_NX + FS_NU, c->d.e, FS_NE * sizeof(double));
        c->arg[0] = zero;
        c->arg[1] = par;
        c->res[0] = trial + FS_NX; /* z */
        failed = failed || fs_first(c->arg, c->res, c->iw, c->w, 0);
        c->arg[0] = trial;
        c->arg[1] = trial + FS_NX;
        c->arg[2] = c->d.u;
        c->arg[3] = c->d.e;
        c->res[0] = f;
        c->res[1] = y;
        c->res[2] = &residual;
        failed = failed || fs_sample(c->arg, c->res, c->iw, c->w, 0);
        memcpy(trial + FS_NV, f, FS_NX * sizeof(double));
        memcpy(trial + FS_STATE_U, c->d.u, FS_NU * sizeof(double));
    }
    /* max|g| skips NaN, so a non-finite sample is checked apart. */
    if (failed || !(residual <= FS_RESIDUAL_LIMIT) || !all_finite(trial, FS_NS) || !all_finite(y, FS_NY)) {
        c->d.mode = MODE_ERROR;
        return refuse(c, "Newton did not converge at t = %g s (residual %g in g/s or bar); the instance keeps "
                      "its last good sample: restore a saved FMU state or reset it",
                      c->d.time, residual);
    }
    memcpy(c->d.state, trial, sizeof trial);
    memcpy(c->d.y, y, sizeof y);
    c->d.residual = residual;
    c->d.stale = 0;
    return fmi2OK;
}

/* One sub-step of length h from the (solved) sample to inputs u1 with no jump; 0 when accepted. */
static fmi2Status sub_step(Instance* c, double h, const double* u1, double t_end) {
    int i;
    memcpy(c->d.previous, c->d.state, sizeof c->d.state);
    for (i = 0; i < FS_NU; i++) {
        c->d.u[i] = u1[i];
        c->d.u_end[i] = u1[i];
    }
    c->d.h_last = h;
    c->d.has_previous = 1;
    c->d.time = t_end;
    c->d.stale = 1;
    return solve_sample(c);
}

/* ---------------------------------------------------------------- variables -------------------- */

/* Whether `value` may be set to `vr` now (fmi2Error with a message if not). */
static fmi2Status check_one(Instance* c, fmi2ValueReference vr, double value) {
    const char* name = vr < FS_N_VARIABLES ? fs_names[vr] : "?";
    int k;
    if (vr >= FS_N_VARIABLES) return refuse(c, "no variable has value reference %u", (unsigned)vr);
    if (vr >= FS_VR_INPUT && vr < FS_VR_INPUT + FS_NU) {
        k = (int)(vr - FS_VR_INPUT);
        if (!isfinite(value) || value < fs_input_min[k] || value > fs_input_max[k])
            return refuse(c, "input %s = %.17g is not finite or out of its range [%g, %g]", name, value, fs_input_min[k],
                          fs_input_max[k]);
        return fmi2OK;
    }
    if (vr >= FS_VR_PARAMETER && vr < FS_VR_PARAMETER + FS_NP) {
        k = (int)(vr - FS_VR_PARAMETER);
        if (!fs_parameter_tunable[k] && c->d.mode != MODE_INSTANTIATED && c->d.mode != MODE_INITIALIZATION)
            return refuse(c, "parameter %s is fixed: set it before fmi2ExitInitializationMode (t = %g s)", name,
                          c->d.time);
        if (!isfinite(value) || value < fs_parameter_min[k] || value > fs_parameter_max[k])
            return refuse(c, "parameter %s = %.17g is not finite or out of its range [%g, %g]", name, value,
                          fs_parameter_min[k], fs_parameter_max[k]);
        return fmi2OK;
    }
    return refuse(c, "%s cannot be set: only inputs and parameters can", name);
}

/* Set a checked value; a change leaves the sample at the current time to be solved again. */
static void set_one(Instance* c, fmi2ValueReference vr, double value) {
    double* slot = vr < FS_VR_PARAMETER ? &c->d.u[vr - FS_VR_INPUT] : &c->d.p[vr - FS_VR_PARAMETER];
    if (value == *slot) return;
    *slot = value;
    c->d.stale = 1;
    if (vr >= FS_VR_PARAMETER) c->d.e_stale = 1;
}

/* ---------------------------------------------------------------- the interface ---------------- */

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component component, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance* c = (Instance*)component;
    (void)nCategories;
    (void)categories;
    if (c == NULL) return fmi2Error;
    c->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

static void defaults(Instance* c) {
    int i;
    memset(&c->d, 0, sizeof c->d);
    for (i = 0; i < FS_NU; i++) c->d.u[i] = fs_input_start[i];
    for (i = 0; i < FS_NP; i++) c->d.p[i] = fs_parameter_start[i];
    c->d.stale = 1;
    c->d.e_stale = 1;
    c->d.mode = MODE_INSTANTIATED;
}

static void release(Instance* c) {
    fmi2CallbackFreeMemory free_memory = c->cb.freeMemory;
    if (c->arg) free_memory((void*)c->arg);
    if (c->res) free_memory(c->res);
    if (c->iw) free_memory(c->iw);
    if (c->w) free_memory(c->w);
    if (c->name) free_memory(c->name);
    free_memory(c);
}

typedef int (*WorkFunction)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    WorkFunction works[] = {fs_parametric_work, fs_initial_state_work, fs_first_work, fs_sample_work,
                            fs_interval_work};
    casadi_int sizes[4] = {0, 0, 0, 0};
    Instance probe, *c;
    size_t i, k;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) return NULL;
    memset(&probe, 0, sizeof probe);
    probe.cb = *functions;
    if (fmuType != fmi2CoSimulation) {
        refuse(&probe, "this FMU is for Co-Simulation only");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, FS_GUID) != 0) {
        refuse(&probe, "the GUID %s is not this FMU's (%s)", fmuGUID ? fmuGUID : "(none)", FS_GUID);
        return NULL;
    }
    c = (Instance*)functions->allocateMemory(1, sizeof(Instance));
    if (c == NULL) return NULL;
    memset(c, 0, sizeof *c);
    c->cb = *functions;
    c->logging_on = loggingOn ? 1 : 0;
    if (instanceName != NULL) {
        c->name = (char*)functions->allocateMemory(strlen(instanceName) + 1, 1);
        if (c->name) strcpy(c->name, instanceName);
    }
    for (i = 0; i < sizeof works / sizeof works[0]; i++) {
        casadi_int n[4];
        works[i](&n[0], &n[1], &n[2], &n[3]);
        for (k = 0; k < 4; k++)
            if (n[k] > sizes[k]) sizes[k] = n[k];
    }
    c->arg = (const casadi_real**)functions->allocateMemory((size_t)sizes[0] + 1, sizeof(casadi_real*));
    c->res = (casadi_real**)functions->allocateMemory((size_t)sizes[1] + 1, sizeof(casadi_real*));
    c->iw = (casadi_int*)functions->allocateMemory((size_t)sizes[2] + 1, sizeof(casadi_int));
    c->w = (casadi_real*)functions->allocateMemory((size_t)sizes[3] + 1, sizeof(casadi_real));
    if (c->arg == NULL || c->res == NULL || c->iw == NULL || c->w == NULL) {
        refuse(c, "out of memory");
        release(c);
        return NULL;
    }
    defaults(c);
    return (fmi2Component)c;
}

void fmi2FreeInstance(fmi2Component component) {
    if (component != NULL) release((Instance*)component);
}

fmi2Status fmi2SetupExperiment(fmi2Component component, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance* c = (Instance*)component;
    (void)toleranceDefined;
    (void)tolerance; /* the Newton tolerance is the back-end's, fixed */
    (void)stopTimeDefined;
    (void)stopTime;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INSTANTIATED)
        return refuse(c, "fmi2SetupExperiment comes before fmi2EnterInitializationMode");
    if (!isfinite(startTime)) return refuse(c, "the start time %g is not finite", startTime);
    c->d.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component component) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INSTANTIATED)
        return refuse(c, "fmi2EnterInitializationMode only after fmi2Instantiate or fmi2Reset");
    c->d.mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component component) {
    Instance* c = (Instance*)component;
    fmi2Status status;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_INITIALIZATION)
        return refuse(c, "fmi2ExitInitializationMode only in initialisation mode");
    status = solve_sample(c);
    if (status == fmi2OK) c->d.mode = MODE_STEPPING;
    return status;
}

fmi2Status fmi2Terminate(fmi2Component component) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    c->d.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component component) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    defaults(c);
    return fmi2OK;
}

static int solved_variable(fmi2ValueReference vr) { return vr >= FS_VR_OUTPUT && vr < FS_VR_PARAMETER; }

fmi2Status fmi2GetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance* c = (Instance*)component;
    fmi2Status status = fmi2OK;
    size_t i;
    if (c == NULL) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r >= FS_N_VARIABLES) return refuse(c, "no variable has value reference %u", (unsigned)r);
        if (solved_variable(r) && c->d.stale) {
            if (c->d.mode == MODE_ERROR) status = fmi2Error; /* the last good sample, at an earlier time */
            else if (solve_sample(c) != fmi2OK) status = fmi2Error;
        }
        if (r == FS_VR_TIME) value[i] = c->d.time;
        else if (r < FS_VR_OUTPUT) value[i] = c->d.u[r - FS_VR_INPUT];
        else if (r < FS_VR_LOCAL) value[i] = c->d.y[r - FS_VR_OUTPUT];
        else if (r < FS_VR_LOCAL + FS_NV) value[i] = c->d.state[r - FS_VR_LOCAL];
        else if (r == FS_VR_LOCAL + FS_NV) value[i] = c->d.residual;
        else value[i] = c->d.p[r - FS_VR_PARAMETER];
    }
    return status;
}

fmi2Status fmi2SetReal(fmi2Component component, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance* c = (Instance*)component;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (c->d.mode == MODE_ERROR || c->d.mode == MODE_TERMINATED)
        return refuse(c, "fmi2SetReal after an error or fmi2Terminate: reset the instance");
    for (i = 0; i < nvr; i++) /* all or nothing */
        if (check_one(c, vr[i], value[i]) != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) set_one(c, vr[i], value[i]);
    return fmi2OK;
}

/* The FMU has Real variables only. */
static fmi2Status no_such(fmi2Component c, size_t nvr, const char* type, const void* vr, const void* value) {
    (void)vr;
    (void)value;
    return nvr == 0 ? fmi2OK : refuse((Instance*)c, "this FMU has no %s variables", type);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return no_such(c, nvr, "Integer", vr, value);
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return no_such(c, nvr, "Boolean", vr, value);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    return no_such(c, nvr, "String", vr, value);
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return no_such(c, nvr, "Integer", vr, value);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return no_such(c, nvr, "Boolean", vr, value);
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    return no_such(c, nvr, "String", vr, value);
}

/* ---------------------------------------------------------------- FMU states ------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component component, fmi2FMUstate* FMUstate) {
    Instance* c = (Instance*)component;
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    if (*FMUstate == NULL) {
        *FMUstate = c->cb.allocateMemory(1, sizeof(Data));
        if (*FMUstate == NULL) return refuse(c, "out of memory for an FMU state");
    }
    memcpy(*FMUstate, &c->d, sizeof(Data));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component component, fmi2FMUstate FMUstate) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL) return refuse(c, "fmi2SetFMUstate without a state");
    memcpy(&c->d, FMUstate, sizeof(Data));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component component, fmi2FMUstate* FMUstate) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (FMUstate != NULL && *FMUstate != NULL) {
        c->cb.freeMemory(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component component, fmi2FMUstate FMUstate, size_t* size) {
    (void)FMUstate;
    if (component == NULL || size == NULL) return fmi2Error;
    *size = sizeof(Serialized);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component component, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    Instance* c = (Instance*)component;
    Serialized s;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL || size < sizeof s)
        return refuse(c, "fmi2SerializeFMUstate needs a state and %u bytes", (unsigned)sizeof s);
    memset(&s, 0, sizeof s);
    strncpy(s.magic, SERIAL_MAGIC, sizeof s.magic - 1);
    strncpy(s.guid, FS_GUID, sizeof s.guid - 1);
    memcpy(&s.d, FMUstate, sizeof(Data));
    memcpy(serializedState, &s, sizeof s);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component component, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate* FMUstate) {
    Instance* c = (Instance*)component;
    Serialized s;
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    if (serializedState == NULL || size != sizeof s)
        return refuse(c, "a serialised state of this FMU has %u bytes, not %u", (unsigned)sizeof s,
                      (unsigned)size);
    memcpy(&s, serializedState, sizeof s);
    if (strncmp(s.magic, SERIAL_MAGIC, sizeof s.magic) != 0 || strncmp(s.guid, FS_GUID, sizeof s.guid) != 0)
        return refuse(c, "the serialised state is not one of this FMU");
    if (*FMUstate == NULL) {
        *FMUstate = c->cb.allocateMemory(1, sizeof(Data));
        if (*FMUstate == NULL) return refuse(c, "out of memory for an FMU state");
    }
    memcpy(*FMUstate, &s.d, sizeof(Data));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return refuse((Instance*)c, "this FMU provides no directional derivatives");
}

/* ---------------------------------------------------------------- stepping --------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance* c = (Instance*)component;
    fmi2Status status = fmi2OK;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (c->d.mode == MODE_ERROR || c->d.mode == MODE_TERMINATED)
        return refuse(c, "input derivatives after an error or fmi2Terminate");
    for (i = 0; i < nvr; i++) { /* all or nothing */
        if (vr[i] < FS_VR_INPUT || vr[i] >= FS_VR_INPUT + FS_NU)
            return refuse(c, "value reference %u is not an input", (unsigned)vr[i]);
        if (!isfinite(value[i])) return refuse(c, "an input derivative is not finite");
    }
    for (i = 0; i < nvr; i++) {
        if (order[i] == 1) {
            c->d.du[vr[i] - FS_VR_INPUT] = value[i];
        } else {
            say(c, fmi2Warning, "logStatusWarning", "input derivatives of order %d ignored: the inputs are "
                "straight lines over a step", (int)order[i]);
            status = fmi2Warning;
        }
    }
    return status;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return refuse((Instance*)c, "this FMU gives no output derivatives");
}

fmi2Status fmi2DoStep(fmi2Component component, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance* c = (Instance*)component;
    double t = currentCommunicationPoint, h = communicationStepSize, u0[FS_NU], u1[FS_NU], done;
    long n, k;
    int i;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    if (c->d.mode != MODE_STEPPING)
        return refuse(c, "fmi2DoStep only after fmi2ExitInitializationMode and before an error");
    if (!(h > 0) || !isfinite(h)) return refuse(c, "the communication step %g s is not positive", h);
    if (!(fabs(t - c->d.time) <= 1e-9 * (1.0 + fabs(t))))
        return refuse(c, "fmi2DoStep from t = %.17g s, but the FMU is at %.17g s", t, c->d.time);
    if (h / FS_SUB_STEP > 1e9) return refuse(c, "the communication step %g s is too long", h);
    c->d.time = t;
    if (solve_sample(c) != fmi2OK) return fmi2Error;
    memcpy(u0, c->d.u, sizeof u0);
    /* Sub-steps of the grid step, the last one shorter; the inputs follow their straight lines. */
    n = (long)ceil(h / FS_SUB_STEP - 1e-9);
    if (n < 1) n = 1;
    done = 0.0;
    for (k = 1; k < n; k++) {
        done = k * FS_SUB_STEP;
        for (i = 0; i < FS_NU; i++) u1[i] = u0[i] + c->d.du[i] * done;
        if (sub_step(c, FS_SUB_STEP, u1, t + done) != fmi2OK) return fmi2Error;
    }
    /* The last sub-step's end is solved when first needed, with the inputs the master sets there. */
    memcpy(c->d.previous, c->d.state, sizeof c->d.state);
    for (i = 0; i < FS_NU; i++) {
        c->d.u_end[i] = u0[i] + c->d.du[i] * h;
        c->d.u[i] = c->d.u_end[i];
    }
    c->d.h_last = h - done;
    c->d.has_previous = 1;
    c->d.time = t + h;
    c->d.stale = 1;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return refuse((Instance*)c, "fmi2DoStep never runs asynchronously: nothing to cancel");
}

/* Status queries: fmi2DoStep never returns fmi2Pending, so only two statuses are kept. */
static fmi2Status no_status(fmi2Component c, const char* query, fmi2StatusKind kind, const void* value) {
    (void)kind;
    (void)value;
    return refuse((Instance*)c, "%s: this FMU has no such status (its steps never return fmi2Pending)", query);
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value) {
    return no_status(c, "fmi2GetStatus", s, value);
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* value) {
    return no_status(c, "fmi2GetIntegerStatus", s, value);
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* value) {
    return no_status(c, "fmi2GetStringStatus", s, value);
}

fmi2Status fmi2GetRealStatus(fmi2Component component, const fmi2StatusKind s, fmi2Real* value) {
    Instance* c = (Instance*)component;
    if (c == NULL || value == NULL || s != fmi2LastSuccessfulTime)
        return no_status(component, "fmi2GetRealStatus other than fmi2LastSuccessfulTime", s, value);
    *value = c->d.time;
    return fmi2OK;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean* value) {
    Instance* c = (Instance*)component;
    if (c == NULL || value == NULL || s != fmi2Terminated)
        return no_status(component, "fmi2GetBooleanStatus other than fmi2Terminated", s, value);
    *value = c->d.mode == MODE_ERROR ? fmi2True : fmi2False;
    return fmi2OK;
}
