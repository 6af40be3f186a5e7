/* preisach.h -- the Preisach operator on a tabulated Everett function, shared
 * by the models built on the FMI layer: the plant (model.c, V -> V_eff) and
 * the controller's hysteresis canceller (controller/model.c, which adds the
 * exact inverse). A port of models.preisach (PreisachOperator.step); keep the
 * two in step.
 *
 * The including model.c defines, before including this header:
 *   the Everett table, either as fixed arrays
 *       PREISACH_N_NODES, PREISACH_NODES_V[], PREISACH_VALUES_V[][]
 *   or through accessors of the instance d (a table chosen at run time):
 *       PREISACH_NODE_COUNT(d), PREISACH_NODE(d, i), PREISACH_VALUE(d, i, j)
 *   PREISACH_INPUT_MIN_V, PREISACH_INPUT_MAX_V, PREISACH_DEADBAND_V, PREISACH_MEMORY_CAPACITY
 *   PreisachData  a struct type with the fields
 *       int32_t n, dir; double u, y; double ext[], out[]  (at least capacity + 2 entries)
 * Everything here is static inline (a model need not use all of it): each model gets its own copy on its own table.
 */
#ifndef PREISACH_H
#define PREISACH_H

#include <math.h>
#include <stdint.h>
#include <string.h>

#ifndef PREISACH_NODE /* a fixed table */
#define PREISACH_NODE_COUNT(d) PREISACH_N_NODES
#define PREISACH_NODE(d, i) PREISACH_NODES_V[i]
#define PREISACH_VALUE(d, i, j) PREISACH_VALUES_V[i][j]
#endif

/* --------------------------------------------------------------------------
 * Everett function F(alpha, beta) on the generated grid
 * ------------------------------------------------------------------------ */

/* clamp(bisect_right(nodes, a) - 1, 0, m - 2) */
static inline int cell_index(const PreisachData *d, double a) {
    const int m = PREISACH_NODE_COUNT(d);
    int lo = 0, hi = m, i;
    (void)d;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (a < PREISACH_NODE(d, mid)) hi = mid;
        else lo = mid + 1;
    }
    i = lo - 1;
    if (i < 0) i = 0;
    if (i > m - 2) i = m - 2;
    return i;
}

static inline double everett(const PreisachData *d, double alpha, double beta) {
    int i, j;
    if (beta > alpha) beta = alpha;
    i = cell_index(d, alpha);
    j = cell_index(d, beta);
    if (i > j) { /* bilinear, Eq 8 */
        double s = (alpha - PREISACH_NODE(d, i)) / (PREISACH_NODE(d, i + 1) - PREISACH_NODE(d, i));
        double t = (beta - PREISACH_NODE(d, j)) / (PREISACH_NODE(d, j + 1) - PREISACH_NODE(d, j));
        return (1.0 - s) * (1.0 - t) * PREISACH_VALUE(d, i, j)
             + s * (1.0 - t) * PREISACH_VALUE(d, i + 1, j)
             + (1.0 - s) * t * PREISACH_VALUE(d, i, j + 1)
             + s * t * PREISACH_VALUE(d, i + 1, j + 1);
    }
    /* i == j: triangle plane, Eq 9 */
    return PREISACH_VALUE(d, i + 1, i) * (alpha - beta) / (PREISACH_NODE(d, i + 1) - PREISACH_NODE(d, i));
}

/* --------------------------------------------------------------------------
 * Preisach memory
 * ------------------------------------------------------------------------ */

static inline void preisach_reset(PreisachData *d) {
    d->n = 0;
    memset(d->ext, 0, sizeof d->ext);
    memset(d->out, 0, sizeof d->out);
    d->ext[0] = PREISACH_NODE(d, 0);
    d->out[0] = 0.0;
    d->dir = +1;
    d->u = PREISACH_INPUT_MIN_V;
    d->y = d->out[0] + everett(d, d->u, d->ext[0]);
}

static inline void preisach_commit(PreisachData *d, double e, double value) {
    d->n += 1;
    d->ext[d->n] = e;
    d->out[d->n] = value;
    if (d->n >= 2 && (fabs(d->ext[d->n] - d->ext[d->n - 1]) < PREISACH_DEADBAND_V ||
                      d->n + 1 > PREISACH_MEMORY_CAPACITY)) {
        d->n -= 2; /* forget the newest minor loop */
    }
}

/* the remembered entries (memory_entries): the stack, base included, without a
 * newest extremum still within the dead-band of the input -- the next reversal
 * forgets it, unless the input first moves the dead-band away (as
 * models.preisach.PreisachOperator.memory), so a reversal within the dead-band
 * never counts, the first one included */
static inline int32_t preisach_entries(const PreisachData *d) {
    return d->n + 1 - (d->n >= 1 && fabs(d->u - d->ext[d->n]) < PREISACH_DEADBAND_V);
}

/* Everything preisach_step (or a walk on preisach_commit, such as the
 * controller's preisach_track) may change in the memory: the scalars and the
 * one stack slot preisach_commit may write (index n + 1; wiping-out only
 * lowers n). Restoring it undoes the step exactly, so a failed step leaves the
 * data byte-for-byte unchanged without copying the whole stack on every step. */
typedef struct {
    int32_t n, dir;
    double u, y, ext_next, out_next;
} PreisachUndo;

static inline void preisach_save(const PreisachData *d, PreisachUndo *s) {
    s->n = d->n;
    s->dir = d->dir;
    s->u = d->u;
    s->y = d->y;
    s->ext_next = d->ext[d->n + 1]; /* n + 1 < capacity + 2 (the model's check of its data, preisach_commit) */
    s->out_next = d->out[d->n + 1];
}

static inline void preisach_restore(PreisachData *d, const PreisachUndo *s) {
    d->ext[s->n + 1] = s->ext_next;
    d->out[s->n + 1] = s->out_next;
    d->n = s->n;
    d->dir = s->dir;
    d->u = s->u;
    d->y = s->y;
}

/* u_new is finite and already clamped */
static inline double preisach_step(PreisachData *d, double u_new) {
    double delta;
    if (u_new == d->u) return d->y;
    delta = u_new - d->u;
    if ((delta > 0.0 && d->dir == -1) || (delta < 0.0 && d->dir == +1)) {
        preisach_commit(d, d->u, d->y);
        d->dir = -d->dir;
    }
    while (d->n >= 2 && ((d->dir == +1 && u_new >= d->ext[d->n - 1]) ||
                         (d->dir == -1 && u_new <= d->ext[d->n - 1]))) {
        d->n -= 2; /* wiping-out */
    }
    if (d->dir == +1) d->y = d->out[d->n] + everett(d, u_new, d->ext[d->n]);
    else d->y = d->out[d->n] - everett(d, d->ext[d->n], u_new);
    d->u = u_new;
    return d->y;
}

/* --------------------------------------------------------------------------
 * consistency of a memory that came from outside (the models' model_check_data;
 * fmu_all_finite is fmu_layer.h's)
 * ------------------------------------------------------------------------ */

/* NULL if d is a memory preisach_step can go on from, else what is wrong */
static inline const char *preisach_check(const PreisachData *d) {
    const int32_t size = (int32_t)(sizeof d->ext / sizeof d->ext[0]);
    if (d->n < 0 || d->n >= size - 1) return "Preisach stack depth";
    if (!((d->dir == +1 && d->n % 2 == 0) || (d->dir == -1 && d->n % 2 == 1))) return "Preisach direction";
    if (!(d->u >= PREISACH_INPUT_MIN_V && d->u <= PREISACH_INPUT_MAX_V) || !isfinite(d->y))
        return "Preisach input/output";
    if (d->ext[0] != PREISACH_NODE(d, 0) || d->out[0] != 0.0) return "Preisach base entry";
    if (!fmu_all_finite(d->ext, d->n + 1) || !fmu_all_finite(d->out, d->n + 1)) return "Preisach stack values";
    return NULL;
}

#endif /* PREISACH_H */
