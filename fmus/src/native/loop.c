/* native/loop.c -- the closed loop of testbench.cosim.Loop in one compiled loop
 * (testbench.native builds it with the plant FMU's own sources/ and calls it
 * through ctypes, once per chunk of samples).
 *
 * Each sample k does what Loop.advance does with the Python blocks, with the
 * same floating-point operations in the same order (the build is -std=c99:
 * no contraction into fused multiply-adds), so the columns are the Python
 * engine's bit for bit:
 *
 *   y_m[k]    = y                                        (tip, m, before the step)
 *   y_meas[k] = quantise(lowpass(y) + noise[k])          blocks.Sensor.step
 *   V_cmd[k]  = controller(r[k], y_meas[k])              controllers.FeedbackController /
 *                                                        FeedforwardController (+ HysteresisCanceller)
 *   V[k]      = amplifier(V_cmd[k - d])                  blocks.Amplifier.step, delay line of d
 *   y, V_eff[k] = plant(V[k], dt)                        fmi2SetReal / fmi2DoStep / fmi2GetReal of the
 *                                                        FMU's own layer and model, compiled in
 *
 * The noise and the reference come in as arrays (drawn and evaluated in
 * Python from the same generator and function); the bounded-response check
 * is Loop's (blocks of `block` samples counted from sample 0).
 *
 * The canceller's Preisach operator is a port of models.preisach
 * (PreisachOperator.step / track / _solve, with its linear-piece cache and
 * EverettTable.F on the reciprocal cell widths), not of preisach.h, whose
 * Everett interpolation rounds differently: keep the two in step.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* status of native_loop_run (the first sample concerned in *where) */
#define NATIVE_OK 0
#define NATIVE_FMU_ERROR 1      /* an fmi2 call returned more than fmi2Warning: *fmi_status says which */
#define NATIVE_NONFINITE 2      /* a non-finite canceller target or input (models.preisach raises ValueError) */

/* --------------------------------------------------------------------------
 * models.preisach.EverettTable.F and PreisachOperator
 * ------------------------------------------------------------------------ */

typedef struct {
    int m;                    /* nodes */
    double *nodes;            /* (m,) */
    double *values;           /* (m, m) row major, lower triangle */
    double *inv_width;        /* (m - 1,): 1 / diff(nodes), as numpy computed it */
    double input_min, input_max, deadband;
    int capacity;
} Everett;

/* bisect.bisect_right */
static int bisect_right(const double *a, int m, double x) {
    int lo = 0, hi = m;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (x < a[mid]) hi = mid;
        else lo = mid + 1;
    }
    return lo;
}

/* bisect.bisect_left */
static int bisect_left(const double *a, int m, double x) {
    int lo = 0, hi = m;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (a[mid] < x) lo = mid + 1;
        else hi = mid;
    }
    return lo;
}

/* EverettTable.F, Eqs 8-9 */
static double everett_F(const Everett *ev, double alpha, double beta) {
    const int last = ev->m - 2;
    const double *n = ev->nodes, *w = ev->inv_width;
    double s, t;
    const double *vi, *vi1;
    int i, j;
    if (beta > alpha) beta = alpha;
    i = bisect_right(n, ev->m, alpha) - 1;
    i = i > last ? last : (i < 0 ? 0 : i);
    j = bisect_right(n, ev->m, beta) - 1;
    j = j > last ? last : (j < 0 ? 0 : j);
    if (i == j) return ev->values[(i + 1) * ev->m + i] * (alpha - beta) * w[i]; /* Eq 9 */
    s = (alpha - n[i]) * w[i];
    t = (beta - n[j]) * w[j];
    vi = ev->values + i * ev->m;
    vi1 = vi + ev->m;
    return (1 - s) * ((1 - t) * vi[j] + t * vi[j + 1]) + s * ((1 - t) * vi1[j] + t * vi1[j + 1]); /* Eq 8 */
}

/* the memory: ext[0..len), out[0..len), direction, input, output */
typedef struct {
    int len, dir;
    double u, y;
    double *ext, *out;        /* capacity + 2 entries */
} Memory;

/* the linear piece of PreisachOperator._seg: (x0, y0, x1, y1, end), valid or None */
typedef struct {
    int valid, end;
    double x0, y0, x1, y1;
} Piece;

typedef struct {
    Everett ev;
    Memory mem, scratch, before;  /* the operator's, _solve's copy, the amplifier step's saved state */
    Piece seg;
} Preisach;

static void memory_copy(Memory *to, const Memory *from) {
    to->len = from->len;
    to->dir = from->dir;
    to->u = from->u;
    to->y = from->y;
    memcpy(to->ext, from->ext, sizeof(double) * (size_t)from->len);
    memcpy(to->out, from->out, sizeof(double) * (size_t)from->len);
}

static void memory_swap(Memory *a, Memory *b) {
    Memory t = *a;
    *a = *b;
    *b = t;
}

/* PreisachOperator.reset */
static void preisach_reset(Preisach *p) {
    Memory *m = &p->mem;
    m->len = 1;
    m->ext[0] = p->ev.nodes[0];
    m->out[0] = 0.0;
    m->dir = 1;
    m->u = p->ev.input_min;
    m->y = everett_F(&p->ev, m->u, m->ext[0]);
    p->seg.valid = 0;
}

/* PreisachOperator._commit */
static void preisach_commit(const Preisach *p, Memory *m, double e, double value) {
    m->ext[m->len] = e;
    m->out[m->len] = value;
    m->len++;
    if (m->len >= 3 && (fabs(m->ext[m->len - 1] - m->ext[m->len - 2]) < p->ev.deadband || m->len > p->ev.capacity))
        m->len -= 2;
}

/* PreisachOperator._evaluate: wipe out, then Eqs 6-7 */
static double preisach_evaluate(const Preisach *p, Memory *m, int direction, double u) {
    while (m->len >= 3 && (direction > 0 ? u >= m->ext[m->len - 2] : u <= m->ext[m->len - 2])) m->len -= 2;
    if (direction > 0) return m->out[m->len - 1] + everett_F(&p->ev, u, m->ext[m->len - 1]);
    return m->out[m->len - 1] - everett_F(&p->ev, m->ext[m->len - 1], u);
}

/* PreisachOperator._piece_end: x1, and *end */
static double preisach_piece_end(const Preisach *p, int *end) {
    const Everett *ev = &p->ev;
    const Memory *m = &p->mem;
    const double x0 = m->u;
    double limit;
    int k;
    *end = m->len < 3;
    if (m->dir > 0) {
        limit = *end ? ev->input_max : m->ext[m->len - 2];
        k = bisect_right(ev->nodes, ev->m, x0);
        if (k < ev->m && ev->nodes[k] < limit) {
            *end = 0;
            return ev->nodes[k];
        }
    } else {
        limit = *end ? ev->input_min : m->ext[m->len - 2];
        k = bisect_left(ev->nodes, ev->m, x0) - 1;
        if (k >= 0 && ev->nodes[k] > limit) {
            *end = 0;
            return ev->nodes[k];
        }
    }
    return limit;
}

/* PreisachOperator._segment */
static const Piece *preisach_segment(Preisach *p) {
    const Memory *m = &p->mem;
    int end;
    const double x1 = preisach_piece_end(p, &end);
    const double top = m->ext[m->len - 1], y_top = m->out[m->len - 1];
    const double y1 = m->dir > 0 ? y_top + everett_F(&p->ev, x1, top) : y_top - everett_F(&p->ev, top, x1);
    p->seg.valid = 1;
    p->seg.end = end;
    p->seg.x0 = m->u;
    p->seg.y0 = m->y;
    p->seg.x1 = x1;
    p->seg.y1 = y1;
    return &p->seg;
}

/* PreisachOperator.step on a finite input inside the range (the canceller's only use); -1: non-finite */
static int preisach_step(Preisach *p, double u) {
    Memory *m = &p->mem;
    const int d = m->dir;
    if (!isfinite(u)) return -1;
    if (u < p->ev.input_min || u > p->ev.input_max) u = fmin(fmax(u, p->ev.input_min), p->ev.input_max);
    if (u == m->u) return 0;
    if ((u - m->u) * d > 0) {
        const Piece *seg = p->seg.valid ? &p->seg : NULL;
        int end;
        if (seg == NULL && (preisach_piece_end(p, &end) - u) * d > 0) seg = preisach_segment(p);
        if (seg != NULL && (seg->x1 - u) * d > 0) { /* short of the piece's end */
            m->y = seg->y0 + (u - seg->x0) / (seg->x1 - seg->x0) * (seg->y1 - seg->y0);
            m->u = u;
            return 0;
        }
    }
    p->seg.valid = 0;
    if ((u - m->u) * d < 0) { /* reversal */
        preisach_commit(p, m, m->u, m->y);
        m->dir = -d;
    }
    m->y = preisach_evaluate(p, m, m->dir, u);
    m->u = u;
    return 0;
}

/* PreisachOperator._solve into p->scratch (and *piece), y_target finite and != the output: the input */
static double preisach_solve(Preisach *p, double y_target, Piece *piece) {
    const Everett *ev = &p->ev;
    const double *nodes = ev->nodes;
    Memory *s = &p->scratch;
    const int direction = y_target > p->mem.y ? 1 : -1;
    double x0, y0, x1 = 0.0, y1 = 0.0, limit = 0.0, top, y_top;
    int k;
    memory_copy(s, &p->mem);
    if (direction != p->mem.dir) preisach_commit(p, s, p->mem.u, p->mem.y);
    s->dir = direction;
    x0 = p->mem.u;
    for (;;) {
        top = s->ext[s->len - 1];
        y_top = s->out[s->len - 1];
        y0 = direction > 0 ? y_top + everett_F(ev, x0, top) : y_top - everett_F(ev, top, x0);
        if ((y0 - y_target) * direction >= 0) { /* inside the jump of a forgotten minor loop */
            piece->valid = 0;
            s->y = y0;
            return x0;
        }
        if (direction > 0) {
            limit = s->len >= 3 ? s->ext[s->len - 2] : ev->input_max;
            for (k = bisect_right(nodes, ev->m, x0); k < ev->m && nodes[k] < limit; k++) {
                x1 = nodes[k];
                y1 = y_top + everett_F(ev, x1, top);
                if (y1 >= y_target) goto on_piece;
                x0 = x1;
                y0 = y1;
            }
            x1 = limit;
            y1 = y_top + everett_F(ev, limit, top);
            if (y1 >= y_target) goto on_piece;
        } else {
            limit = s->len >= 3 ? s->ext[s->len - 2] : ev->input_min;
            for (k = bisect_left(nodes, ev->m, x0) - 1; k >= 0 && nodes[k] > limit; k--) {
                x1 = nodes[k];
                y1 = y_top - everett_F(ev, top, x1);
                if (y1 <= y_target) goto on_piece;
                x0 = x1;
                y0 = y1;
            }
            x1 = limit;
            y1 = y_top - everett_F(ev, top, limit);
            if (y1 <= y_target) goto on_piece;
        }
        if (s->len < 3) { /* beyond reach: the end of the input range */
            *piece = (Piece){1, 1, x0, y0, limit, y1};
            s->y = y1;
            return limit;
        }
        x0 = limit;
        s->len -= 2; /* wiping-out */
    }
on_piece:
    *piece = (Piece){1, x1 == limit && s->len < 3, x0, y0, x1, y1};
    s->y = y_target;
    return x0 + (y_target - y0) / (y1 - y0) * (x1 - x0);
}

/* PreisachOperator.track; -1 for a non-finite target */
static int preisach_track(Preisach *p, double y_target, double *u_out) {
    Memory *m = &p->mem;
    const int d = m->dir;
    Piece piece;
    double u;
    if ((y_target - m->y) * d > 0 && isfinite(y_target)) { /* onward along the current branch */
        const Piece *seg = p->seg.valid ? &p->seg : preisach_segment(p);
        if ((seg->y1 - y_target) * d >= 0) {
            m->u = *u_out = seg->x0 + (y_target - seg->y0) / (seg->y1 - seg->y0) * (seg->x1 - seg->x0);
            m->y = y_target;
            return 0;
        }
        if (seg->end && m->u == seg->x1) {
            *u_out = seg->x1;
            return 0;
        }
    }
    if (!isfinite(y_target)) return -1;
    if (y_target == m->y) {
        *u_out = m->u;
        return 0;
    }
    u = preisach_solve(p, y_target, &piece);
    if (u != m->u) {
        p->scratch.u = u;
        memory_swap(&p->mem, &p->scratch);
        p->seg = piece;
    }
    *u_out = u;
    return 0;
}

/* --------------------------------------------------------------------------
 * blocks.Amplifier, controllers.HysteresisCanceller, blocks.DiscreteStateSpace
 * ------------------------------------------------------------------------ */

typedef struct {
    double min_V, max_V, max_dV, V0, V;
    int slew;                 /* a slew limit (Amplifier.slew_V_per_s truthy) */
} Amplifier;

static double amplifier_step(Amplifier *a, double V_cmd) {
    double V = V_cmd < a->min_V ? a->min_V : (V_cmd > a->max_V ? a->max_V : V_cmd), dV;
    const double last = a->V;
    if (!a->slew) return V;
    dV = V - last;
    if (dV > a->max_dV) V = last + a->max_dV;
    else if (dV < -a->max_dV) V = last - a->max_dV;
    a->V = V;
    return V;
}

typedef struct {
    Preisach op;
    int has_amplifier;        /* HysteresisCanceller.amplifier is not None */
    Amplifier amp;
} Canceller;

/* HysteresisCanceller.step (ideal amplifier); -1 for a non-finite target */
static int canceller_ideal(Canceller *c, double V_hat, double *command) {
    const double lo = c->op.ev.input_min, hi = c->op.ev.input_max;
    double V;
    if (preisach_track(&c->op, V_hat, &V) != 0) return -1;
    if (V == lo || V == hi) {
        const double missing = V_hat - c->op.mem.y;
        if ((missing < 0 && V == lo) || (missing > 0 && V == hi)) {
            *command = V + missing;
            return 0;
        }
    }
    *command = V;
    return 0;
}

/* HysteresisCanceller.step, or _step_through_amplifier */
static int canceller_step(Canceller *c, double V_hat, double *command) {
    const double lo = c->op.ev.input_min, hi = c->op.ev.input_max;
    double applied;
    if (!c->has_amplifier) return canceller_ideal(c, V_hat, command);
    memory_copy(&c->op.before, &c->op.mem);
    if (canceller_ideal(c, V_hat, command) != 0) return -1;
    applied = amplifier_step(&c->amp, *command);
    applied = applied < lo ? lo : (applied > hi ? hi : applied);
    if (applied != c->op.mem.u) { /* the memory goes to the amplifier's output from where it was */
        memory_swap(&c->op.mem, &c->op.before);
        c->op.seg.valid = 0;
        return preisach_step(&c->op, applied);
    }
    return 0;
}

typedef struct {
    int n, modal, n_blocks;
    double D;
    int *block_size;          /* modal: 2 (complex pair) or 1, in the order stepped */
    double *coef;             /* modal: 8 or 3 per block as blocks._block_diagonal; dense: A (n*n), B (n), C (n) */
    double *x, *x_new;
} StateSpace;

/* DiscreteStateSpace.step: the sums of its compiled source, left to right */
static double state_space_step(StateSpace *s, double u) {
    const int n = s->n;
    const double *c = s->coef, *x = s->x;
    double *x_new = s->x_new, y;
    int i, j, b;
    if (s->modal) {
        y = s->D * u;
        for (b = 0, i = 0; b < s->n_blocks; b++) {
            if (s->block_size[b] == 2) { /* (a11, a12, a21, a22, b1, b2, c1, c2) */
                y = y + (c[6] * x[i] + c[7] * x[i + 1]);
                x_new[i] = c[0] * x[i] + c[1] * x[i + 1] + c[4] * u;
                x_new[i + 1] = c[2] * x[i] + c[3] * x[i + 1] + c[5] * u;
                c += 8;
                i += 2;
            } else { /* (a, b, c) */
                y = y + c[2] * x[i];
                x_new[i] = c[0] * x[i] + c[1] * u;
                c += 3;
                i += 1;
            }
        }
    } else {
        const double *A = c, *B = c + n * n, *C = B + n;
        double cx = 0.0;
        for (j = 0; j < n; j++) cx = cx + C[j] * x[j];
        y = s->D * u + cx;
        for (i = 0; i < n; i++) {
            double ax = 0.0;
            for (j = 0; j < n; j++) ax = ax + A[i * n + j] * x[j];
            x_new[i] = ax + B[i] * u;
        }
    }
    memcpy(s->x, x_new, sizeof(double) * (size_t)n);
    return y;
}

/* --------------------------------------------------------------------------
 * the loop
 * ------------------------------------------------------------------------ */

typedef struct {
    /* plant */
    fmi2Component plant;
    fmi2CallbackFunctions callbacks;
    fmi2ValueReference vr_in, vr_out[2];
    double scale;             /* the output's unit in m */
    double t;                 /* the plant's time, s (summed as FmuPlant sums it) */
    /* sensor */
    double pole, resolution_um, filtered;
    /* controller */
    int feedback, has_canceller;
    double inv_gain;
    StateSpace K;
    Canceller cancel;
    /* delay line: the last d commands, oldest at head */
    int delay, head;
    double *pending;
    Amplifier amp;
    double y;                 /* tip displacement at the current sample, m */
} NativeLoop;

static void quiet_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...) {
    (void)env, (void)name, (void)status, (void)category, (void)message;
}

void native_loop_free(NativeLoop *L);

static double *copy_of(const double *a, int n) {
    double *c = malloc(sizeof(double) * (size_t)(n > 0 ? n : 1));
    if (c != NULL && n > 0) memcpy(c, a, sizeof(double) * (size_t)n);
    return c;
}

/* A loop in its initial state (the blocks reset, the plant instantiated and initialised with the
 * parameters: n_par of them, vr / type (0 Real, 1 Integer, 2 Boolean) / value), or NULL.
 *
 * sensor: pole, resolution_um; amplifier: min_V, max_V, max_dV, slew;
 * controller: feedback (1: K on r - y_meas; 0: r * inv_gain), K (n, modal, n_blocks, block_size, coef, D),
 * canceller (has_canceller; Everett m, nodes, values, inv_width, input range, deadband, capacity;
 * its amplifier's min_V, max_V, max_dV, slew when has_canceller_amp). */
NativeLoop *native_loop_new(const char *guid, const char *resources, unsigned vr_in, unsigned vr_tip,
                            unsigned vr_eff, double scale, int n_par, const unsigned *par_vr, const int *par_type,
                            const double *par_value, double pole, double resolution_um, const double *amp,
                            int delay, int feedback, double inv_gain, int n, int modal, int n_blocks,
                            const int *block_size, const double *coef, double D, int has_canceller, int m,
                            const double *nodes, const double *values, const double *inv_width,
                            const double *range_dead, int capacity, int has_canceller_amp,
                            const double *canceller_amp) {
    NativeLoop *L = calloc(1, sizeof *L);
    int i, n_coef = 0, ok = 1;
    if (L == NULL) return NULL;
    L->callbacks = (fmi2CallbackFunctions){quiet_logger, calloc, free, NULL, NULL};
    L->vr_in = vr_in;
    L->vr_out[0] = vr_tip;
    L->vr_out[1] = vr_eff;
    L->scale = scale;
    L->pole = pole;
    L->resolution_um = resolution_um;
    L->amp = (Amplifier){amp[0], amp[1], amp[2], amp[3], amp[3], amp[4] != 0.0};
    L->delay = delay;
    L->pending = calloc((size_t)(delay > 0 ? delay : 1), sizeof(double));
    L->feedback = feedback;
    L->inv_gain = inv_gain;
    L->K = (StateSpace){n, modal, n_blocks, D, NULL, NULL, NULL, NULL};
    for (i = 0; modal && i < n_blocks; i++) n_coef += block_size[i] == 2 ? 8 : 3;
    if (!modal) n_coef = n * n + 2 * n;
    L->K.block_size = malloc(sizeof(int) * (size_t)(n_blocks > 0 ? n_blocks : 1));
    L->K.coef = copy_of(coef, n_coef);
    L->K.x = calloc((size_t)(n > 0 ? n : 1), sizeof(double));
    L->K.x_new = calloc((size_t)(n > 0 ? n : 1), sizeof(double));
    if (L->pending == NULL || L->K.block_size == NULL || L->K.coef == NULL || L->K.x == NULL || L->K.x_new == NULL) {
        native_loop_free(L);
        return NULL;
    }
    if (n_blocks > 0) memcpy(L->K.block_size, block_size, sizeof(int) * (size_t)n_blocks);
    L->has_canceller = has_canceller;
    if (has_canceller) {
        Preisach *p = &L->cancel.op;
        p->ev = (Everett){m, copy_of(nodes, m), copy_of(values, m * m), copy_of(inv_width, m - 1), range_dead[0],
                          range_dead[1], range_dead[2], capacity};
        p->mem.ext = calloc((size_t)capacity + 2, sizeof(double));
        p->mem.out = calloc((size_t)capacity + 2, sizeof(double));
        p->scratch.ext = calloc((size_t)capacity + 2, sizeof(double));
        p->scratch.out = calloc((size_t)capacity + 2, sizeof(double));
        p->before.ext = calloc((size_t)capacity + 2, sizeof(double));
        p->before.out = calloc((size_t)capacity + 2, sizeof(double));
        if (!p->ev.nodes || !p->ev.values || !p->ev.inv_width || !p->mem.ext || !p->mem.out || !p->scratch.ext ||
            !p->scratch.out || !p->before.ext || !p->before.out) {
            native_loop_free(L);
            return NULL;
        }
        preisach_reset(p);
        L->cancel.has_amplifier = has_canceller_amp;
        if (has_canceller_amp)
            L->cancel.amp = (Amplifier){canceller_amp[0], canceller_amp[1], canceller_amp[2], canceller_amp[3],
                                        canceller_amp[3], canceller_amp[4] != 0.0};
    }
    /* FmuPlant: instantiate, the parameters, setupExperiment(0), initialisation */
    L->plant = fmi2Instantiate("piezobench", fmi2CoSimulation, guid, resources, &L->callbacks, fmi2False, fmi2False);
    if (L->plant == NULL) {
        native_loop_free(L);
        return NULL;
    }
    for (i = 0; ok && i < n_par; i++) {
        const fmi2ValueReference vr = par_vr[i];
        if (par_type[i] == 2) {
            const fmi2Boolean b = par_value[i] != 0.0;
            ok = fmi2SetBoolean(L->plant, &vr, 1, &b) <= fmi2Warning;
        } else if (par_type[i] == 1) {
            const fmi2Integer v = (fmi2Integer)par_value[i];
            ok = fmi2SetInteger(L->plant, &vr, 1, &v) <= fmi2Warning;
        } else {
            ok = fmi2SetReal(L->plant, &vr, 1, &par_value[i]) <= fmi2Warning;
        }
    }
    ok = ok && fmi2SetupExperiment(L->plant, fmi2False, 0.0, 0.0, fmi2False, 0.0) <= fmi2Warning;
    ok = ok && fmi2EnterInitializationMode(L->plant) <= fmi2Warning;
    ok = ok && fmi2ExitInitializationMode(L->plant) <= fmi2Warning;
    if (!ok) {
        native_loop_free(L);
        return NULL;
    }
    return L;
}

void native_loop_free(NativeLoop *L) {
    Preisach *p;
    if (L == NULL) return;
    if (L->plant != NULL) {
        fmi2Terminate(L->plant);
        fmi2FreeInstance(L->plant);
    }
    p = &L->cancel.op;
    free(p->ev.nodes);
    free(p->ev.values);
    free(p->ev.inv_width);
    free(p->mem.ext);
    free(p->mem.out);
    free(p->scratch.ext);
    free(p->scratch.out);
    free(p->before.ext);
    free(p->before.out);
    free(L->K.block_size);
    free(L->K.coef);
    free(L->K.x);
    free(L->K.x_new);
    free(L->pending);
    free(L);
}

/* Samples k0 .. k0 + m - 1 of the run (Loop.advance over one chunk): r and noise in, the columns out
 * (v_hat may be NULL without a canceller). Returns the samples run: m, or fewer when the response left
 * its bounds (bound_m on |y|, bound_V on |V_eff|; checked per block of `block` samples counted from
 * sample 0 and at the chunk's end; *unbounded is then 1). *status: NATIVE_OK or the error at sample
 * *where (its fmi2 status in *fmi_status). */
long native_loop_run(NativeLoop *L, long k0, long m, const double *r, const double *noise, double h, long block,
                     double bound_m, double bound_V, double *y_m, double *y_meas, double *v_hat, double *v_cmd,
                     double *v_out, double *v_eff, int *unbounded, int *status, long *where, int *fmi_status) {
    const double pole = L->pole, q = L->resolution_um, scale = L->scale;
    const int check_V = !isinf(bound_V);
    double y = L->y, out[2];
    long k, block_end;
    int exceeded = 0;
    *unbounded = 0;
    *status = NATIVE_OK;
    for (k = 0; k < m; k = block_end) {
        block_end = k + block - (k0 + k) % block;
        if (block_end > m) block_end = m;
        for (; k < block_end; k++) {
            double filtered, reading, ym, vc, v;
            fmi2Status st;
            y_m[k] = y;
            /* Sensor.step */
            L->filtered = filtered = pole * L->filtered + (1.0 - pole) * y * 1e6;
            reading = filtered + noise[k];
            y_meas[k] = ym = q != 0.0 ? nearbyint(reading / q) * q : reading;
            /* FeedbackController / FeedforwardController */
            vc = L->feedback ? state_space_step(&L->K, r[k] - ym) : r[k] * L->inv_gain;
            if (L->has_canceller) {
                v_hat[k] = vc;
                if (canceller_step(&L->cancel, vc, &vc) != 0) {
                    *status = NATIVE_NONFINITE;
                    *where = k0 + k;
                    L->y = y;
                    return k;
                }
            }
            v_cmd[k] = vc;
            if (L->delay) { /* pending.append(vc); vc = pending.popleft() */
                const double oldest = L->pending[L->head];
                L->pending[L->head] = vc;
                L->head = (L->head + 1) % L->delay;
                vc = oldest;
            }
            v_out[k] = v = amplifier_step(&L->amp, vc);
            /* FmuPlant.do_step */
            st = fmi2SetReal(L->plant, &L->vr_in, 1, &v);
            if (st <= fmi2Warning) {
                const fmi2Status s2 = fmi2DoStep(L->plant, L->t, h, fmi2True);
                st = s2 > st ? s2 : st;
            }
            if (st <= fmi2Warning) {
                const fmi2Status s3 = fmi2GetReal(L->plant, L->vr_out, 2, out);
                st = s3 > st ? s3 : st;
            }
            if (st > fmi2Warning) {
                *status = NATIVE_FMU_ERROR;
                *where = k0 + k;
                *fmi_status = (int)st;
                L->y = y;
                return k;
            }
            L->t += h;
            y = scale == 1.0 ? out[0] : out[0] * scale;
            v_eff[k] = out[1];
            if (!(fabs(y) <= bound_m) || (check_V && !(fabs(out[1]) <= bound_V))) exceeded = 1;
        }
        if (exceeded) {
            *unbounded = 1;
            break;
        }
    }
    L->y = y;
    return k;
}
