/* fuelsim's FMI 2.0 wrapper around the trapezoid step: Co-Simulation and Model Exchange
 * (docs/model.md#numerical-method, #fmu).
 *
 * One translation unit: it includes the generated configuration (sizes, variables, GUID) and the
 * CasADi-generated model functions, whose symbols are all kept local, so that only the fmi2*
 * functions are exported whatever the compiler flags and two fuelsim FMUs never share a symbol.
 *
 * The model functions (built by fuelsim.solver.trapezoid, the back-end's own):
 *   fs_parametric(p) -> e                      the parameter-only terms
 *   fs_initial_state(p) -> x0
 *   fs_first(z_guess, [x; u; e]) -> z          the network at a start (the back-end's first sample)
 *   fs_sample(x, z, u, e) -> (f, y, max|g|)
 *   fs_interval(S, [u1; jump], e, dt) -> (S', v, y, [max|g|; Newton steps])   one trapezoid step
 *   fs_consistent(z_guess, [x; u; p]) -> z     the solve of the back-end's continuation
 *   fs_gnorm(x, z, u, p) -> (max|g|, f)        its check, and the derivative of its Euler step
 * with S = [x; z; f; u; P] the sample (P the Newton predictor).
 *
 * Co-Simulation samples as the back-end samples: the sample at a communication point is the network
 * solved with the inputs and parameters just after it. It is solved when first needed (an output
 * read, the next step, a saved state keeps it pending), from the last sub-step with the inputs the
 * master set there (their jump from the end of that sub-step's line enters as in the back-end) and
 * the parameters set there, so a fault switched on at t acts from the sample at t on, as a fuelsim
 * fault with onset t. Where the step's Newton does not converge (an abrupt change of an input or a
 * parameter), the sample is found as the back-end finds it (fuelsim.solver.restarts.Continuation): the tank
 * volume by an Euler step, the network by moving the inputs and parameters from the last sample's to
 * the new ones in adaptive steps, and the step restarts from there. The first sample is the network at
 * x0 solved from z = 0 (the back-end's), or where that fails, by a continuation from the reference at
 * rest: in the inputs, then in the parameters and the tank volume.
 *
 * Model Exchange: the tank volume is the continuous state; every call that needs the network solves
 * it at the state, inputs and parameters set, from the last solution (the same continuation where
 * Newton alone does not converge).
 *
 * A model parameter the FMU takes as an input (the fuel temperature of the optional temperature part,
 * docs/model.md#optional-physics; fs_parameter_tunable 2) can be set at any time, in any mode, and acts
 * as a tunable parameter does: from the sample at the time it is set, held over each step.
 *
 * A sample that cannot be solved (residual above the limit or not finite) is refused: fmi2Error with
 * a message, the instance keeps its last good sample (after a failed initialisation the reference at
 * rest), outputs_valid reads 0 and outputs never carry NaN.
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
#define FS_NPOINT (FS_NX + FS_NU + FS_NP) /* a point of a continuation: [x; u; p] */
#define FS_PARAMETER_INPUT 2 /* fs_parameter_tunable: 0 fixed, 1 tunable, 2 an input of the FMU (any time) */

typedef enum {
    MODE_INSTANTIATED,
    MODE_INITIALIZATION,
    MODE_STEPPING,   /* Co-Simulation, after initialisation */
    MODE_EVENT,      /* Model Exchange */
    MODE_CONTINUOUS, /* Model Exchange */
    MODE_TERMINATED,
    MODE_ERROR
} Mode;

/* Everything an FMU state holds: plain data, copied whole by get/set and (de)serialisation. */
typedef struct {
    double time;
    double state[FS_NS];      /* the last good sample (at time unless stale) */
    double p_state[FS_NP];    /* the parameters it was solved with */
    double previous[FS_NS];   /* Co-Simulation: the sample at the start of the last sub-step */
    double p_previous[FS_NP]; /* and its parameters */
    double u[FS_NU];          /* the inputs just after time */
    double du[FS_NU];         /* their derivatives from time on */
    double u_end[FS_NU];      /* the inputs at the end of the last sub-step, before any jump at time */
    double h_last;            /* the last sub-step's length */
    double x[FS_NX];          /* Model Exchange: the continuous state */
    double p[FS_NP];
    double e[FS_NE];
    double y[FS_NY];
    double residual;
    double good_time;         /* the time of the last good sample */
    int has_previous;         /* a sub-step has been taken */
    int stale;                /* the sample at time is still to be solved */
    int e_stale;              /* p changed since e was computed */
    int valid;                /* the outputs are the sample at time */
    int mode;
    int type;                 /* the interface: fmi2ModelExchange or fmi2CoSimulation */
} Data;

typedef struct {
    Data d;
    fmi2Type type;
    fmi2CallbackFunctions cb;
    char* name;
    int logging_on;
    double rest[FS_NS]; /* the reference at rest, what a failed initialisation shows */
    double y_rest[FS_NY];
    double residual_rest;
    int rest_ok;
    const casadi_real** arg;
    casadi_real** res;
    casadi_int* iw;
    casadi_real* w;
} Instance;

#define SERIAL_MAGIC "fuelsim-fmu-state-2"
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

/* e from p; 0 when they are finite. */
static int terms(Instance* c, const double* p, double* e) {
    c->arg[0] = p;
    c->res[0] = e;
    return fs_parametric(c->arg, c->res, c->iw, c->w, 0) || !all_finite(e, FS_NE);
}

static int update_terms(Instance* c) {
    if (!c->d.e_stale) return 0;
    if (terms(c, c->d.p, c->d.e)) return 1;
    c->d.e_stale = 0;
    return 0;
}

static int accepted(double residual, const double* trial, const double* y) {
    /* max|g| skips NaN, so a non-finite sample is checked apart. */
    return residual <= FS_RESIDUAL_LIMIT && all_finite(trial, FS_NS) && all_finite(y, FS_NY);
}

/* The network at x with inputs u and terms e, from z_guess, as the back-end's first sample (and its
 * restart after a continuation): trial = [x; z; f; u; 0], the signals y and max|g|; 0 when accepted. */
static int settle(Instance* c, const double* x, const double* z_guess, const double* u, const double* e,
                  double* trial, double* y, double* residual) {
    double par[FS_NX + FS_NU + FS_NE];
    int failed;
    memset(trial, 0, FS_NS * sizeof(double));
    memcpy(trial, x, FS_NX * sizeof(double));
    memcpy(par, x, FS_NX * sizeof(double));
    memcpy(par + FS_NX, u, FS_NU * sizeof(double));
    memcpy(par + FS_NX + FS_NU, e, FS_NE * sizeof(double));
    c->arg[0] = z_guess;
    c->arg[1] = par;
    c->res[0] = trial + FS_NX;
    failed = fs_first(c->arg, c->res, c->iw, c->w, 0);
    c->arg[0] = trial;
    c->arg[1] = trial + FS_NX;
    c->arg[2] = u;
    c->arg[3] = e;
    c->res[0] = trial + FS_NV;
    c->res[1] = y;
    c->res[2] = residual;
    failed = failed || fs_sample(c->arg, c->res, c->iw, c->w, 0);
    memcpy(trial + FS_STATE_U, u, FS_NU * sizeof(double));
    return !failed && accepted(*residual, trial, y);
}

/* max|g| at `point` = [x; u; p] and z, and f there (if f is not NULL); HUGE_VAL when it fails. */
static double gnorm(Instance* c, const double* point, const double* z, double* f) {
    double norm, derivative[FS_NX];
    c->arg[0] = point;
    c->arg[1] = z;
    c->arg[2] = point + FS_NX;
    c->arg[3] = point + FS_NX + FS_NU;
    c->res[0] = &norm;
    c->res[1] = f ? f : derivative;
    if (fs_gnorm(c->arg, c->res, c->iw, c->w, 0)) return HUGE_VAL;
    return norm;
}

/* The back-end's continuation (fuelsim.solver.restarts.Continuation): z, which solves the network at `from`,
 * carried to `to` by moving the point along the straight line between them in adaptive steps, each a
 * converged consistent solve (the step doubled after one, halved after a failed one); 1 when it
 * arrives, 0 when the steps shrink below FS_CONTINUATION_MIN_STEP of the change (z is then the last
 * point reached). Returns the number of solves in *solves. */
static int continuation(Instance* c, const double* from, const double* to, double* z, int* solves) {
    double done = 0.0, step = FS_CONTINUATION_FIRST_STEP, trial, point[FS_NPOINT], z_trial[FS_NZ];
    int i;
    while (done < 1.0) {
        if (step < FS_CONTINUATION_MIN_STEP) return 0;
        trial = done + step < 1.0 ? done + step : 1.0;
        for (i = 0; i < FS_NPOINT; i++) point[i] = from[i] + trial * (to[i] - from[i]);
        c->arg[0] = z;
        c->arg[1] = point;
        c->res[0] = z_trial;
        (*solves)++;
        if (!fs_consistent(c->arg, c->res, c->iw, c->w, 0) && gnorm(c, point, z_trial, NULL) <= FS_NEWTON_ABSTOL &&
            all_finite(z_trial, FS_NZ)) {
            memcpy(z, z_trial, sizeof z_trial);
            done = trial;
            step = 2 * step;
        } else {
            step = step / 2;
        }
    }
    return 1;
}

static void pack(double* point, const double* x, const double* u, const double* p) {
    memcpy(point, x, FS_NX * sizeof(double));
    memcpy(point + FS_NX, u, FS_NU * sizeof(double));
    memcpy(point + FS_NX + FS_NU, p, FS_NP * sizeof(double));
}

/* The reference at rest (its first sample): where the first sample's continuation starts. */
static void solve_rest(Instance* c) {
    double x[FS_NX], e[FS_NE], zero[FS_NZ];
    memset(zero, 0, sizeof zero);
    c->arg[0] = fs_reference_p;
    c->res[0] = x;
    c->rest_ok = !fs_initial_state(c->arg, c->res, c->iw, c->w, 0) && !terms(c, fs_reference_p, e) &&
                 settle(c, x, zero, fs_reference_u, e, c->rest, c->y_rest, &c->residual_rest);
    if (!c->rest_ok) { /* never for the shipped model; still no garbage */
        memset(c->rest, 0, sizeof c->rest);
        memset(c->y_rest, 0, sizeof c->y_rest);
    }
}

/* The first sample at x: the network from z = 0 (the back-end's first sample), or where that fails, a
 * continuation from the reference at rest in the inputs, then in the parameters and the tank volume. */
static int solve_first(Instance* c, const double* x, double* trial, double* y, double* residual) {
    double zero[FS_NZ], z[FS_NZ], from[FS_NPOINT], middle[FS_NPOINT], to[FS_NPOINT];
    int solves = 0;
    memset(zero, 0, sizeof zero);
    if (settle(c, x, zero, c->d.u, c->d.e, trial, y, residual)) return 1;
    if (!c->rest_ok) return 0;
    memcpy(z, c->rest + FS_NX, sizeof z);
    pack(from, c->rest, fs_reference_u, fs_reference_p);
    pack(middle, c->rest, c->d.u, fs_reference_p);
    pack(to, x, c->d.u, c->d.p);
    if (!continuation(c, from, middle, z, &solves) || !continuation(c, middle, to, z, &solves)) return 0;
    say(c, fmi2OK, "logNonlinearSystems", "the first sample at t = %g s needed a continuation from the reference "
        "at rest (%d solves)", c->d.time, solves);
    return settle(c, x, z, c->d.u, c->d.e, trial, y, residual);
}

/* After a failed step from `last` (solved at [x_from; u_from; p_from]): the network at x with the
 * current inputs and parameters by a continuation, then settled there (the back-end's restart). */
static int continue_to(Instance* c, const double* last, const double* p_last, const double* x, double* trial,
                       double* y, double* residual) {
    double z[FS_NZ], from[FS_NPOINT], to[FS_NPOINT];
    int solves = 0;
    memcpy(z, last + FS_NX, sizeof z);
    pack(from, x, last + FS_STATE_U, p_last);
    pack(to, x, c->d.u, c->d.p);
    if (!continuation(c, from, to, z, &solves)) return 0;
    say(c, fmi2OK, "logNonlinearSystems", "the sample at t = %g s needed a continuation in the inputs and "
        "parameters (%d solves)", c->d.time, solves);
    return settle(c, x, z, c->d.u, c->d.e, trial, y, residual);
}

/* Co-Simulation: the sample at time from the last sub-step: the trapezoid step, else the back-end's
 * continuation (the tank volume by an Euler step from the last sample); 1 when accepted. */
static int step_sample(Instance* c, double* trial, double* y, double* residual) {
    double v[FS_NV], diagnostics[2], jump[2 * FS_NU], point[FS_NPOINT], f[FS_NX], x[FS_NX];
    int i, failed;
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
    *residual = diagnostics[0];
    if (!failed && accepted(*residual, trial, y)) {
        if (diagnostics[1] > FS_NEWTON_LEVELS)
            say(c, fmi2OK, "logNonlinearSystems", "the sample at t = %g s needed the fallback rootfinder",
                c->d.time);
        return 1;
    }
    pack(point, c->d.previous, c->d.previous + FS_STATE_U, c->d.p_previous);
    if (!(gnorm(c, point, c->d.previous + FS_NX, f) < HUGE_VAL)) return 0;
    for (i = 0; i < FS_NX; i++) x[i] = c->d.previous[i] + c->d.h_last * f[i];
    return continue_to(c, c->d.previous, c->d.p_previous, x, trial, y, residual);
}

/* Model Exchange: the network at the state x from the last sample, else a continuation; 1 when accepted. */
static int state_sample(Instance* c, double* trial, double* y, double* residual) {
    if (settle(c, c->d.x, c->d.state + FS_NX, c->d.u, c->d.e, trial, y, residual)) return 1;
    return continue_to(c, c->d.state, c->d.p_state, c->d.x, trial, y, residual);
}

/* The sample at c->d.time, if still to be solved; fmi2Error (and the error mode) when it cannot be. */
static fmi2Status solve_sample(Instance* c) {
    double trial[FS_NS], y[FS_NY], x[FS_NX], residual = HUGE_VAL;
    int ok;
    if (!c->d.stale) return fmi2OK;
    if (update_terms(c)) {
        ok = 0;
    } else if (c->type == fmi2ModelExchange && c->d.mode != MODE_INITIALIZATION && c->d.mode != MODE_INSTANTIATED) {
        ok = state_sample(c, trial, y, &residual);
    } else if (c->d.has_previous) {
        ok = step_sample(c, trial, y, &residual);
    } else {
        c->arg[0] = c->d.p;
        c->res[0] = x;
        ok = !fs_initial_state(c->arg, c->res, c->iw, c->w, 0) && solve_first(c, x, trial, y, &residual);
    }
    if (!ok) {
        int first = c->d.mode == MODE_INITIALIZATION || c->d.mode == MODE_INSTANTIATED;
        c->d.valid = 0;
        c->d.mode = MODE_ERROR;
        if (first) { /* nothing good yet: the reference at rest */
            memcpy(c->d.state, c->rest, sizeof c->rest);
            memcpy(c->d.y, c->y_rest, sizeof c->y_rest);
            c->d.residual = c->residual_rest;
        }
        return refuse(c, "Newton did not converge at t = %g s (residual %g in g/s or bar), not even by a "
                      "continuation; the outputs hold %s (outputs_valid = 0): restore a saved FMU state or reset "
                      "the instance", c->d.time, residual, first ? "the reference at rest" : "the last good sample");
    }
    memcpy(c->d.state, trial, sizeof trial);
    memcpy(c->d.p_state, c->d.p, sizeof c->d.p);
    memcpy(c->d.y, y, sizeof y);
    memcpy(c->d.x, trial, sizeof c->d.x);
    c->d.residual = residual;
    c->d.good_time = c->d.time;
    c->d.valid = 1;
    c->d.stale = 0;
    return fmi2OK;
}

/* Co-Simulation: the sample is taken as the start of a sub-step of length h to time t_end. */
static void begin_sub_step(Instance* c, double h, double t_end) {
    memcpy(c->d.previous, c->d.state, sizeof c->d.state);
    memcpy(c->d.p_previous, c->d.p_state, sizeof c->d.p_state);
    c->d.h_last = h;
    c->d.has_previous = 1;
    c->d.time = t_end;
    c->d.stale = 1;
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
        if (fs_parameter_tunable[k] == FS_PARAMETER_INPUT) { /* an input of the FMU: at any time */
            if (!isfinite(value) || value < fs_parameter_min[k] || value > fs_parameter_max[k])
                return refuse(c, "input %s = %.17g is not finite or out of its range [%g, %g]", name, value,
                              fs_parameter_min[k], fs_parameter_max[k]);
            return fmi2OK;
        }
        if (!fs_parameter_tunable[k] && c->d.mode != MODE_INSTANTIATED && c->d.mode != MODE_INITIALIZATION)
            return refuse(c, "parameter %s is fixed: set it before fmi2ExitInitializationMode (t = %g s)", name,
                          c->d.time);
        if (c->d.mode == MODE_CONTINUOUS)
            return refuse(c, "parameter %s is tunable in event mode only: call fmi2EnterEventMode first (t = %g s)",
                          name, c->d.time);
        if (!isfinite(value) || value < fs_parameter_min[k] || value > fs_parameter_max[k])
            return refuse(c, "parameter %s = %.17g is not finite or out of its range [%g, %g]", name, value,
                          fs_parameter_min[k], fs_parameter_max[k]);
        return fmi2OK;
    }
    return refuse(c, "%s cannot be set: only inputs and parameters can", name);
}

/* Whether `vr` is a model parameter that the FMU takes as an input (the fuel temperature). */
static int is_parameter_input(fmi2ValueReference vr) {
    return vr >= FS_VR_PARAMETER && vr < FS_VR_PARAMETER + FS_NP &&
           fs_parameter_tunable[vr - FS_VR_PARAMETER] == FS_PARAMETER_INPUT;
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
    memcpy(c->d.state, c->rest, sizeof c->rest);
    memcpy(c->d.y, c->y_rest, sizeof c->y_rest);
    memcpy(c->d.x, c->rest, sizeof c->d.x);
    c->d.residual = c->residual_rest;
    c->d.stale = 1;
    c->d.e_stale = 1;
    c->d.mode = MODE_INSTANTIATED;
    c->d.type = (int)c->type;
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
                            fs_interval_work,   fs_consistent_work,    fs_gnorm_work};
    casadi_int sizes[4] = {0, 0, 0, 0};
    Instance probe, *c;
    size_t i, k;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) return NULL;
    memset(&probe, 0, sizeof probe);
    probe.cb = *functions;
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        refuse(&probe, "fmuType %d is neither Model Exchange nor Co-Simulation", (int)fmuType);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, FS_GUID) != 0) {
        refuse(&probe, "the GUID %s is not this FMU's (%s)", fmuGUID ? fmuGUID : "(none)", FS_GUID);
        return NULL;
    }
    c = (Instance*)functions->allocateMemory(1, sizeof(Instance));
    if (c == NULL) return NULL;
    memset(c, 0, sizeof *c);
    c->type = fmuType;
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
    solve_rest(c);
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
    c->d.good_time = startTime;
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
    if (status == fmi2OK) c->d.mode = c->type == fmi2ModelExchange ? MODE_EVENT : MODE_STEPPING;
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
        if (solved_variable(r)) {
            if (c->d.mode == MODE_ERROR) status = fmi2Error; /* the values that say so, see the header */
            else if (solve_sample(c) != fmi2OK) status = fmi2Error;
        }
        if (r == FS_VR_TIME) value[i] = c->d.time;
        else if (r < FS_VR_OUTPUT) value[i] = c->d.u[r - FS_VR_INPUT];
        else if (r < FS_VR_VALID) value[i] = c->d.y[r - FS_VR_OUTPUT];
        else if (r == FS_VR_VALID) value[i] = c->d.valid ? 1.0 : 0.0;
        else if (r < FS_VR_DERIVATIVE) value[i] = c->d.state[r - FS_VR_STATE];
        else if (r < FS_VR_ALGEBRAIC) value[i] = c->d.state[FS_NV + r - FS_VR_DERIVATIVE];
        else if (r < FS_VR_RESIDUAL) value[i] = c->d.state[FS_NX + r - FS_VR_ALGEBRAIC];
        else if (r == FS_VR_RESIDUAL) value[i] = c->d.residual;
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
    const Data* d = (const Data*)FMUstate;
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL) return refuse(c, "fmi2SetFMUstate without a state");
    if (d->type != (int)c->type)
        return refuse(c, "the FMU state is one of the other interface (Model Exchange or Co-Simulation)");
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

/* ---------------------------------------------------------------- Co-Simulation ---------------- */

static int is_co_simulation(Instance* c, const char* function) {
    if (c->type == fmi2CoSimulation) return 1;
    refuse(c, "%s is a Co-Simulation function; this instance is Model Exchange", function);
    return 0;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component component, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance* c = (Instance*)component;
    fmi2Status status = fmi2OK;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (!is_co_simulation(c, "fmi2SetRealInputDerivatives")) return fmi2Error;
    if (c->d.mode == MODE_ERROR || c->d.mode == MODE_TERMINATED)
        return refuse(c, "input derivatives after an error or fmi2Terminate");
    for (i = 0; i < nvr; i++) { /* all or nothing */
        if ((vr[i] < FS_VR_INPUT || vr[i] >= FS_VR_INPUT + FS_NU) && !is_parameter_input(vr[i]))
            return refuse(c, "value reference %u is not an input", (unsigned)vr[i]);
        if (!isfinite(value[i])) return refuse(c, "an input derivative is not finite");
    }
    for (i = 0; i < nvr; i++) {
        if (is_parameter_input(vr[i])) { /* a parameter of the model: held over the step */
            if (value[i] != 0.0) {
                say(c, fmi2Warning, "logStatusWarning", "the derivative of %s is ignored: a parameter of the "
                    "model, it is held over a step", fs_names[vr[i]]);
                status = fmi2Warning;
            }
        } else if (order[i] == 1) {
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
    double t = currentCommunicationPoint, h = communicationStepSize, u0[FS_NU], done;
    long n, k;
    int i;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    if (!is_co_simulation(c, "fmi2DoStep")) return fmi2Error;
    if (c->d.mode != MODE_STEPPING)
        return refuse(c, "fmi2DoStep only after fmi2ExitInitializationMode and before an error");
    if (!(h > 0) || !isfinite(h)) return refuse(c, "the communication step %g s is not positive", h);
    if (!(fabs(t - c->d.time) <= 1e-9 * (1.0 + fabs(t))))
        return refuse(c, "fmi2DoStep from t = %.17g s, but the FMU is at %.17g s", t, c->d.time);
    if (h / FS_SUB_STEP > 1e9) return refuse(c, "the communication step %g s is too long", h);
    for (i = 0; i < FS_NU; i++) { /* a straight line leaves its range at an end, if anywhere */
        double end = c->d.u[i] + c->d.du[i] * h, slack = 1e-12 * (fs_input_max[i] - fs_input_min[i]);
        if (!(end >= fs_input_min[i] - slack && end <= fs_input_max[i] + slack))
            return refuse(c, "input %s = %.17g + %.17g (s - t) leaves its range [%g, %g] within the step: %.17g at "
                          "t = %.17g s; set a smaller derivative", fs_names[FS_VR_INPUT + i], c->d.u[i], c->d.du[i],
                          fs_input_min[i], fs_input_max[i], end, t + h);
    }
    c->d.time = t;
    if (solve_sample(c) != fmi2OK) return fmi2Error;
    memcpy(u0, c->d.u, sizeof u0);
    /* Sub-steps of the grid step, the last one shorter; the inputs follow their straight lines. */
    n = (long)ceil(h / FS_SUB_STEP - 1e-9);
    if (n < 1) n = 1;
    done = 0.0;
    for (k = 1; k < n; k++) {
        done = k * FS_SUB_STEP;
        begin_sub_step(c, FS_SUB_STEP, t + done);
        for (i = 0; i < FS_NU; i++) {
            c->d.u[i] = u0[i] + c->d.du[i] * done;
            c->d.u_end[i] = c->d.u[i];
        }
        if (solve_sample(c) != fmi2OK) return fmi2Error;
    }
    /* The last sub-step's end is solved when first needed, with the inputs the master sets there. */
    begin_sub_step(c, h - done, t + h);
    for (i = 0; i < FS_NU; i++) {
        c->d.u_end[i] = u0[i] + c->d.du[i] * h;
        c->d.u[i] = c->d.u_end[i];
    }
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
    *value = c->d.good_time; /* the time of the last good sample (the outputs' after an error) */
    return fmi2OK;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component component, const fmi2StatusKind s, fmi2Boolean* value) {
    Instance* c = (Instance*)component;
    if (c == NULL || value == NULL || s != fmi2Terminated)
        return no_status(component, "fmi2GetBooleanStatus other than fmi2Terminated", s, value);
    *value = c->d.mode == MODE_ERROR ? fmi2True : fmi2False;
    return fmi2OK;
}

/* ---------------------------------------------------------------- Model Exchange --------------- */

/* Whether a Model Exchange call may run now (fmi2Error with a message if not). */
static fmi2Status model_exchange(Instance* c, const char* function, int modes) {
    static const char* names[] = {"instantiated", "initialisation", "stepping", "event", "continuous-time",
                                  "terminated", "error"};
    if (c->type != fmi2ModelExchange)
        return refuse(c, "%s is a Model Exchange function; this instance is Co-Simulation", function);
    if (!(modes & (1 << c->d.mode)))
        return refuse(c, "%s cannot be called in %s mode", function, names[c->d.mode]);
    return fmi2OK;
}

#define IN(m) (1 << (m))
#define ME_RUNNING (IN(MODE_INITIALIZATION) | IN(MODE_EVENT) | IN(MODE_CONTINUOUS))

fmi2Status fmi2EnterEventMode(fmi2Component component) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2EnterEventMode", IN(MODE_EVENT) | IN(MODE_CONTINUOUS)) != fmi2OK) return fmi2Error;
    c->d.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component component, fmi2EventInfo* info) {
    Instance* c = (Instance*)component;
    if (c == NULL || info == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2NewDiscreteStates", IN(MODE_EVENT)) != fmi2OK) return fmi2Error;
    memset(info, 0, sizeof *info); /* no discrete states, no events: nothing changes */
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component component) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2EnterContinuousTimeMode", IN(MODE_EVENT)) != fmi2OK) return fmi2Error;
    c->d.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component component, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean* enterEventMode, fmi2Boolean* terminateSimulation) {
    Instance* c = (Instance*)component;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL || enterEventMode == NULL || terminateSimulation == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2CompletedIntegratorStep", IN(MODE_CONTINUOUS)) != fmi2OK) return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component component, fmi2Real time) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2SetTime", IN(MODE_INSTANTIATED) | ME_RUNNING) != fmi2OK) return fmi2Error;
    if (!isfinite(time)) return refuse(c, "the time %g is not finite", time);
    c->d.time = time; /* the model is autonomous: the sample stays */
    return fmi2OK;
}

/* nx against the number of states (fmi2Error with a message if it differs). */
static fmi2Status check_size(Instance* c, const char* function, size_t n, size_t expected, const void* array) {
    if (n != expected) return refuse(c, "%s: %u values, but the FMU has %u", function, (unsigned)n, (unsigned)expected);
    if (n > 0 && array == NULL) return refuse(c, "%s: no array", function);
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component component, const fmi2Real x[], size_t nx) {
    Instance* c = (Instance*)component;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2SetContinuousStates", IN(MODE_EVENT) | IN(MODE_CONTINUOUS)) != fmi2OK ||
        check_size(c, "fmi2SetContinuousStates", nx, FS_NX, x) != fmi2OK)
        return fmi2Error;
    for (i = 0; i < nx; i++)
        if (!isfinite(x[i])) return refuse(c, "fmi2SetContinuousStates: %s = %g is not finite", fs_names[FS_VR_STATE + i], x[i]);
    for (i = 0; i < nx; i++) {
        if (x[i] != c->d.x[i]) c->d.stale = 1;
        c->d.x[i] = x[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component component, fmi2Real derivatives[], size_t nx) {
    Instance* c = (Instance*)component;
    fmi2Status status;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2GetDerivatives", ME_RUNNING | IN(MODE_ERROR)) != fmi2OK ||
        check_size(c, "fmi2GetDerivatives", nx, FS_NX, derivatives) != fmi2OK)
        return fmi2Error;
    status = c->d.mode == MODE_ERROR ? fmi2Error : solve_sample(c);
    memcpy(derivatives, c->d.state + FS_NV, FS_NX * sizeof(double));
    return status;
}

fmi2Status fmi2GetEventIndicators(fmi2Component component, fmi2Real eventIndicators[], size_t ni) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2GetEventIndicators", ME_RUNNING) != fmi2OK) return fmi2Error;
    return check_size(c, "fmi2GetEventIndicators", ni, 0, eventIndicators);
}

fmi2Status fmi2GetContinuousStates(fmi2Component component, fmi2Real x[], size_t nx) {
    Instance* c = (Instance*)component;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2GetContinuousStates", ME_RUNNING | IN(MODE_ERROR)) != fmi2OK ||
        check_size(c, "fmi2GetContinuousStates", nx, FS_NX, x) != fmi2OK)
        return fmi2Error;
    if (c->d.mode == MODE_INITIALIZATION && solve_sample(c) != fmi2OK) return fmi2Error;
    memcpy(x, c->d.x, FS_NX * sizeof(double));
    return c->d.mode == MODE_ERROR ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component component, fmi2Real x_nominal[], size_t nx) {
    Instance* c = (Instance*)component;
    size_t i;
    if (c == NULL) return fmi2Error;
    if (model_exchange(c, "fmi2GetNominalsOfContinuousStates", IN(MODE_INSTANTIATED) | ME_RUNNING) != fmi2OK ||
        check_size(c, "fmi2GetNominalsOfContinuousStates", nx, FS_NX, x_nominal) != fmi2OK)
        return fmi2Error;
    for (i = 0; i < nx; i++) x_nominal[i] = fs_state_nominal[i];
    return fmi2OK;
}
