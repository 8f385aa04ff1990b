/* granfail stepping kernel: the contact forces on several threads, bitwise
 * equal to the serial loop of _dem_kernel.c for any number of threads.
 *
 * The serial loop visits the pairs in list order (sorted by (i, j)) and adds
 * each pair's force to both its grains as it goes, so grain g receives, in
 * this order, the forces of its pairs (i, g) with i < g by increasing i, then
 * those of its pairs (g, j) by increasing j, then its wall forces. Here the
 * pairs are split into contiguous blocks, one per thread, and each pair's
 * force is computed by gf_pair_force (the serial loop's own arithmetic) into
 * per-pair slots; then the grains are split, and each grain sums its slots
 * in exactly the serial order, from the incoming and outgoing index of the
 * pair list. No atomics and no reduction of floating-point sums: every
 * addition is the one the serial loop makes, in its order. Status changes
 * are collected per thread and appended to the event buffer block after
 * block, which is pair order. The wall contacts and the damping stay serial
 * (a few per cent of the work). Without OpenMP the pragmas are ignored and
 * this is a serial loop of the same result.
 */
#include "_dem_internal.h"

#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

typedef struct {
    int n, cap;
    int32_t *pair;
    int8_t *old, *new_;
} gf_evbuf;

struct gf_work {
    int cap_pairs, n_grains, threads;
    double *c;                 /* 4 per pair: fx, fy, lever r_i F_t, lever r_j F_t */
    int8_t *carries;           /* 1 when the pair's slots are to be added */
    int32_t *in_start, *in_pair, *out_start;  /* incoming (i < g) and outgoing pairs of each grain */
    int64_t index_of_build;    /* the neighbour-list build the index describes */
    gf_evbuf *ev;              /* one per thread */
    int failed;
};

int gf_openmp(void) {
#ifdef _OPENMP
    return 1;
#else
    return 0;
#endif
}

void gf_work_free(struct gf_work *w) {
    if (!w) return;
    free(w->c); free(w->carries); free(w->in_start); free(w->in_pair); free(w->out_start);
    if (w->ev)
        for (int t = 0; t < w->threads; t++) { free(w->ev[t].pair); free(w->ev[t].old); free(w->ev[t].new_); }
    free(w->ev);
    free(w);
}

/* the workspace for this list and thread count, its index rebuilt after each list build */
static struct gf_work *workspace(gf_nlist *nl, int n, int threads) {
    struct gf_work *w = nl->work;
    const int np = nl->n_pairs;
    if (w && (w->n_grains != n || w->threads != threads)) { gf_work_free(w); w = nl->work = NULL; }
    if (!w) {
        w = (struct gf_work *)calloc(1, sizeof(*w));
        if (!w) return NULL;
        w->n_grains = n; w->threads = threads; w->index_of_build = -1;
        w->in_start = (int32_t *)calloc((size_t)n + 1, sizeof(int32_t));
        w->out_start = (int32_t *)calloc((size_t)n + 1, sizeof(int32_t));
        w->ev = (gf_evbuf *)calloc((size_t)threads, sizeof(gf_evbuf));
        nl->work = w;
        if (!w->in_start || !w->out_start || !w->ev) return NULL;
    }
    if (np > w->cap_pairs) {
        const int cap = np + np / 2 + 16;
        double *c = (double *)realloc(w->c, (size_t)cap * 4 * sizeof(double));
        if (c) w->c = c;
        int8_t *cr = (int8_t *)realloc(w->carries, (size_t)cap);
        if (cr) w->carries = cr;
        int32_t *ip = (int32_t *)realloc(w->in_pair, (size_t)cap * sizeof(int32_t));
        if (ip) w->in_pair = ip;
        if (!c || !cr || !ip) return NULL;
        w->cap_pairs = cap;
        w->index_of_build = -1;
    }
    if (w->index_of_build != nl->n_builds) {
        /* outgoing: the pairs (g, j) form the g-th block of the sorted list; incoming: a
           counting sort of the pairs by j, which keeps them in list order (increasing i) */
        memset(w->in_start, 0, ((size_t)n + 1) * sizeof(int32_t));
        memset(w->out_start, 0, ((size_t)n + 1) * sizeof(int32_t));
        for (int k = 0; k < np; k++) { w->out_start[nl->pi[k] + 1]++; w->in_start[nl->pj[k] + 1]++; }
        for (int g = 0; g < n; g++) { w->out_start[g + 1] += w->out_start[g]; w->in_start[g + 1] += w->in_start[g]; }
        int32_t *fill = (int32_t *)malloc((size_t)n * sizeof(int32_t));
        if (!fill) return NULL;
        memcpy(fill, w->in_start, (size_t)n * sizeof(int32_t));
        for (int k = 0; k < np; k++) w->in_pair[fill[nl->pj[k]]++] = k;
        free(fill);
        w->index_of_build = nl->n_builds;
    }
    return w;
}

static int record(gf_evbuf *b, int k, int old, int new_) {
    if (b->n >= b->cap) {
        const int cap = 2 * b->cap + 16;
        int32_t *p = (int32_t *)realloc(b->pair, (size_t)cap * sizeof(int32_t));
        if (p) b->pair = p;
        int8_t *o = (int8_t *)realloc(b->old, (size_t)cap);
        if (o) b->old = o;
        int8_t *q = (int8_t *)realloc(b->new_, (size_t)cap);
        if (q) b->new_ = q;
        if (!p || !o || !q) return -1;
        b->cap = cap;
    }
    b->pair[b->n] = k; b->old[b->n] = (int8_t)old; b->new_[b->n] = (int8_t)new_;
    b->n++;
    return 0;
}

GF_INLINE void pair_phase(gf_nlist *nl, const gf_sys *s, const gf_params *p, struct gf_work *w, const int friction,
                          const int store, const int rec) {
    const int np = nl->n_pairs;
#ifdef _OPENMP
    gf_evbuf *b = &w->ev[omp_get_thread_num()];
#else
    gf_evbuf *b = &w->ev[0];
#endif
    b->n = 0;
    const gf_pairs q = gf_pairs_of(nl, s, p);
    double *c = w->c;
    int8_t *carries = w->carries;
#pragma omp for schedule(static)
    for (int k = 0; k < np; k++) {
        int ev_old, ev_new;
        carries[k] = (int8_t)gf_pair_force(q, k, 0, friction, store, c + 4 * k, &ev_old, &ev_new);
        if (ev_old >= 0 && rec && record(b, k, ev_old, ev_new)) {
#pragma omp atomic write
            w->failed = 1;
        }
    }
}

GF_INLINE void grain_phase(const gf_sys *s, const struct gf_work *w) {
    const int n = s->n;
    double *f = s->force, *tq = s->torque;
    const double *c = w->c;
    const int8_t *carries = w->carries;
#pragma omp for schedule(static)
    for (int g = 0; g < n; g++) {
        double fx = f[2 * g], fy = f[2 * g + 1], t = tq[g];
        for (int q = w->in_start[g]; q < w->in_start[g + 1]; q++) {
            const int k = w->in_pair[q];
            if (!carries[k]) continue;
            fx -= c[4 * k]; fy -= c[4 * k + 1];
            t -= c[4 * k + 3];
        }
        for (int k = w->out_start[g]; k < w->out_start[g + 1]; k++) {
            if (!carries[k]) continue;
            fx += c[4 * k]; fy += c[4 * k + 1];
            t -= c[4 * k + 2];
        }
        f[2 * g] = fx; f[2 * g + 1] = fy; tq[g] = t;
    }
}

int gf_forces_threaded(gf_nlist *nl, const gf_sys *s, const gf_params *p, int friction, int store) {
    const int threads = p->threads > 1 ? p->threads : 1;
    const int rec = p->record_events;
    struct gf_work *w = workspace(nl, s->n, threads);
    if (!w) return -1;
    w->failed = 0;
    int used = 1;
#pragma omp parallel num_threads(threads)
    {
#ifdef _OPENMP
#pragma omp single
        used = omp_get_num_threads();
#endif
        if (friction) pair_phase(nl, s, p, w, 1, store, rec);
        else pair_phase(nl, s, p, w, 0, store, rec);
        grain_phase(s, w);
    }
    if (w->failed) return -1;
    /* the blocks of a static schedule are contiguous and in thread order: so are the events */
    const int64_t step = *s->step;
    const double time = *s->time;
    for (int t = 0; t < used; t++) {
        const gf_evbuf *b = &w->ev[t];
        for (int e = 0; e < b->n; e++) {
            const int k = b->pair[e];
            if (gf_push_event(nl, step, time, nl->pi[k], nl->pj[k], b->old[e], b->new_[e])) return -1;
        }
    }
    return gf_wall_and_damping_forces(nl, s, p, 0, store);
}
