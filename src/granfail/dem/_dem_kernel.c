/* granfail stepping kernel; see _dem_kernel.h for the data layout.
 *
 * Contact kinematics (shared with granfail.mechanics.stiffness, which must agree with
 * this file to rounding): for a pair i<j with X = x_i - x_j, X = |X|,
 * n = X/X, t = (-n_y, n_x), R = r_i + r_j, overlap delta = R - X:
 *   normal rate      dDn/dt = n.(v_i - v_j)                     (Eq. 2)
 *   tangential rate  dDt/dt = t.(v_i - v_j) - (X/R)(r_i w_i + r_j w_j)
 * The lever arm of grain i is r_i X / R (the contact point divides X in the
 * ratio of the radii), which is the overlap correction of Appendix C; using
 * it both here and in the torque makes the tangential work F_t dDt exact and
 * makes c^T v the rate of the spring lengths (Eq. 4 up to that factor).
 * Forces: F_n = kn delta - gamma_n dDn/dt (clipped at 0, repulsive only),
 * F_t = -kt xi - gamma_t dDt/dt capped at mu F_n (Eq. 5). Grain i receives
 * F_n n + F_t t and torque -(X/R) r_i F_t; grain j the opposite force and the
 * same-sign torque -(X/R) r_j F_t.
 */
#include "_dem_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static int grow(void **ptr, int cap, size_t elem) {
    void *q = realloc(*ptr, (size_t)cap * elem);
    if (!q) return -1;
    *ptr = q;
    return 0;
}

int gf_nlist_init(gf_nlist *nl, int n) {
    memset(nl, 0, sizeof(*nl));
    nl->n = n;
    nl->ref_pos = (double *)calloc((size_t)(2 * (n > 0 ? n : 1)), sizeof(double));
    return nl->ref_pos ? 0 : -1;
}

void gf_nlist_free(gf_nlist *nl) {
    free(nl->pi); free(nl->pj); free(nl->xi); free(nl->fn); free(nl->ft); free(nl->status);
    free(nl->wg); free(nl->ww); free(nl->wstatus); free(nl->wfn); free(nl->ref_pos);
    free(nl->ev_step); free(nl->ev_time); free(nl->ev_i); free(nl->ev_j); free(nl->ev_old); free(nl->ev_new);
    gf_work_free(nl->work);
    memset(nl, 0, sizeof(*nl));
}

static int reserve_pairs(gf_nlist *nl, int need) {
    if (need <= nl->cap_pairs) return 0;
    int cap = need + need / 2 + 16;
    if (grow((void **)&nl->pi, cap, sizeof(int32_t)) || grow((void **)&nl->pj, cap, sizeof(int32_t)) ||
        grow((void **)&nl->xi, cap, sizeof(double)) || grow((void **)&nl->fn, cap, sizeof(double)) ||
        grow((void **)&nl->ft, cap, sizeof(double)) || grow((void **)&nl->status, cap, sizeof(int8_t)))
        return -1;
    nl->cap_pairs = cap;
    return 0;
}

static int reserve_walls(gf_nlist *nl, int need) {
    if (need <= nl->cap_wall) return 0;
    int cap = need + need / 2 + 16;
    if (grow((void **)&nl->wg, cap, sizeof(int32_t)) || grow((void **)&nl->ww, cap, sizeof(int8_t)) ||
        grow((void **)&nl->wstatus, cap, sizeof(int8_t)) || grow((void **)&nl->wfn, cap, sizeof(double)))
        return -1;
    nl->cap_wall = cap;
    return 0;
}

int gf_push_event(gf_nlist *nl, int64_t step, double time, int i, int j, int old, int new_) {
    if (nl->n_events >= nl->cap_events) {
        int cap = 2 * nl->cap_events + 64;
        if (grow((void **)&nl->ev_step, cap, sizeof(int64_t)) || grow((void **)&nl->ev_time, cap, sizeof(double)) ||
            grow((void **)&nl->ev_i, cap, sizeof(int32_t)) || grow((void **)&nl->ev_j, cap, sizeof(int32_t)) ||
            grow((void **)&nl->ev_old, cap, sizeof(int8_t)) || grow((void **)&nl->ev_new, cap, sizeof(int8_t)))
            return -1;
        nl->cap_events = cap;
    }
    int k = nl->n_events++;
    nl->ev_step[k] = step; nl->ev_time[k] = time;
    nl->ev_i[k] = i; nl->ev_j[k] = j;
    nl->ev_old[k] = (int8_t)old; nl->ev_new[k] = (int8_t)new_;
    return 0;
}

int gf_build(gf_nlist *nl, const gf_sys *s, const gf_params *p) {
    const int n = s->n;
    const double *x = s->pos, *r = s->radius;
    double rmax = 0.0, xmin = x[0], xmax = x[0], ymin = x[1], ymax = x[1];
    for (int i = 0; i < n; i++) {
        if (r[i] > rmax) rmax = r[i];
        double a = x[2 * i], b = x[2 * i + 1];
        if (a < xmin) xmin = a;
        if (a > xmax) xmax = a;
        if (b < ymin) ymin = b;
        if (b > ymax) ymax = b;
    }
    const double h = 2.0 * rmax + p->skin;
    int ncx = (int)((xmax - xmin) / h) + 1, ncy = (int)((ymax - ymin) / h) + 1;
    /* a pathological spread (grains that flew away) must not exhaust memory */
    while ((double)ncx * (double)ncy > 4.0 * n + 16) {
        ncx = ncx / 2 + 1;
        ncy = ncy / 2 + 1;
    }
    const double hx = (xmax - xmin) / ncx + 1e-300, hy = (ymax - ymin) / ncy + 1e-300;
    const double hxi = (hx >= h ? 1.0 / hx : 1.0 / h), hyi = (hy >= h ? 1.0 / hy : 1.0 / h);
    const int ncell = ncx * ncy;
    int *cstart = (int *)calloc((size_t)ncell + 1, sizeof(int));
    int *cell_of = (int *)malloc((size_t)n * sizeof(int));
    int *order = (int *)malloc((size_t)n * sizeof(int));
    int *cand = (int *)malloc((size_t)n * sizeof(int));
    int32_t *npi = NULL, *npj = NULL;
    double *nxi = NULL, *nfn = NULL, *nft = NULL;
    int8_t *nst = NULL;
    int ok = cstart && cell_of && order && cand;
    if (!ok) goto fail;
    for (int i = 0; i < n; i++) {
        int cx = (int)((x[2 * i] - xmin) * hxi), cy = (int)((x[2 * i + 1] - ymin) * hyi);
        if (cx >= ncx) cx = ncx - 1;
        if (cy >= ncy) cy = ncy - 1;
        if (cx < 0) cx = 0;
        if (cy < 0) cy = 0;
        cell_of[i] = cy * ncx + cx;
        cstart[cell_of[i] + 1]++;
    }
    for (int c = 0; c < ncell; c++) cstart[c + 1] += cstart[c];
    {
        int *fill = (int *)malloc((size_t)ncell * sizeof(int));
        if (!fill) goto fail;
        memcpy(fill, cstart, (size_t)ncell * sizeof(int));
        for (int i = 0; i < n; i++) order[fill[cell_of[i]]++] = i;
        free(fill);
    }
    /* pairs i<j within r_i + r_j + skin, in canonical (i, j) order: force sums
       then do not depend on when the list was rebuilt, which keeps runs and
       restarts bitwise identical. */
    int cap = nl->n_pairs + n + 16, m = 0;
    npi = (int32_t *)malloc((size_t)cap * sizeof(int32_t));
    npj = (int32_t *)malloc((size_t)cap * sizeof(int32_t));
    if (!npi || !npj) goto fail;
    for (int i = 0; i < n; i++) {
        int c = cell_of[i], cx = c % ncx, cy = c / ncx, nc = 0;
        double xi_ = x[2 * i], yi_ = x[2 * i + 1];
        for (int dy = -1; dy <= 1; dy++) {
            int yy = cy + dy;
            if (yy < 0 || yy >= ncy) continue;
            for (int dx = -1; dx <= 1; dx++) {
                int xx = cx + dx;
                if (xx < 0 || xx >= ncx) continue;
                int cc = yy * ncx + xx;
                for (int k = cstart[cc]; k < cstart[cc + 1]; k++) {
                    int j = order[k];
                    if (j <= i) continue;
                    double ddx = xi_ - x[2 * j], ddy = yi_ - x[2 * j + 1], cut = r[i] + r[j] + p->skin;
                    if (ddx * ddx + ddy * ddy < cut * cut) cand[nc++] = j;
                }
            }
        }
        for (int a = 1; a < nc; a++) { /* insertion sort: a handful of entries */
            int v = cand[a], b = a - 1;
            while (b >= 0 && cand[b] > v) { cand[b + 1] = cand[b]; b--; }
            cand[b + 1] = v;
        }
        if (m + nc > cap) {
            cap = 2 * (m + nc) + 16;
            if (grow((void **)&npi, cap, sizeof(int32_t)) || grow((void **)&npj, cap, sizeof(int32_t))) goto fail;
        }
        for (int a = 0; a < nc; a++) { npi[m] = i; npj[m] = cand[a]; m++; }
    }
    nxi = (double *)calloc((size_t)m + 1, sizeof(double));
    nfn = (double *)calloc((size_t)m + 1, sizeof(double));
    nft = (double *)calloc((size_t)m + 1, sizeof(double));
    nst = (int8_t *)calloc((size_t)m + 1, sizeof(int8_t));
    if (!nxi || !nfn || !nft || !nst) goto fail;
    /* carry springs and statuses over by a merge of the two sorted lists */
    for (int a = 0, b = 0; a < nl->n_pairs && b < m;) {
        int64_t ka = ((int64_t)nl->pi[a] << 32) | (uint32_t)nl->pj[a];
        int64_t kb = ((int64_t)npi[b] << 32) | (uint32_t)npj[b];
        if (ka == kb) {
            nxi[b] = nl->xi[a]; nfn[b] = nl->fn[a]; nft[b] = nl->ft[a]; nst[b] = nl->status[a];
            a++; b++;
        } else if (ka < kb) a++;
        else b++;
    }
    if (reserve_pairs(nl, m)) goto fail;
    memcpy(nl->pi, npi, (size_t)m * sizeof(int32_t));
    memcpy(nl->pj, npj, (size_t)m * sizeof(int32_t));
    memcpy(nl->xi, nxi, (size_t)m * sizeof(double));
    memcpy(nl->fn, nfn, (size_t)m * sizeof(double));
    memcpy(nl->ft, nft, (size_t)m * sizeof(double));
    memcpy(nl->status, nst, (size_t)m * sizeof(int8_t));
    nl->n_pairs = m;
    free(npi); free(npj); free(nxi); free(nfn); free(nft); free(nst);
    npi = npj = NULL; nxi = nfn = nft = NULL; nst = NULL;

    /* grain-wall candidates, (grain, wall) order, statuses carried over */
    {
        int mw = 0, old = nl->n_wall;
        int32_t *og = NULL; int8_t *ow = NULL, *os = NULL; double *of = NULL;
        if (old > 0) {
            og = (int32_t *)malloc((size_t)old * sizeof(int32_t));
            ow = (int8_t *)malloc((size_t)old);
            os = (int8_t *)malloc((size_t)old);
            of = (double *)malloc((size_t)old * sizeof(double));
            if (!og || !ow || !os || !of) { free(og); free(ow); free(os); free(of); goto fail; }
            memcpy(og, nl->wg, (size_t)old * sizeof(int32_t));
            memcpy(ow, nl->ww, (size_t)old);
            memcpy(os, nl->wstatus, (size_t)old);
            memcpy(of, nl->wfn, (size_t)old * sizeof(double));
        }
        int a = 0;
        for (int i = 0; i < n; i++) {
            for (int w = 0; w < 4; w++) {
                if (gf_wall_gap(x + 2 * i, s->wall_pos, w) - r[i] >= p->skin) continue;
                if (reserve_walls(nl, mw + 1)) { free(og); free(ow); free(os); free(of); goto fail; }
                nl->wg[mw] = i; nl->ww[mw] = (int8_t)w; nl->wstatus[mw] = GF_OPEN; nl->wfn[mw] = 0.0;
                while (a < old && (og[a] < i || (og[a] == i && ow[a] < w))) a++;
                if (a < old && og[a] == i && ow[a] == w) { nl->wstatus[mw] = os[a]; nl->wfn[mw] = of[a]; }
                mw++;
            }
        }
        nl->n_wall = mw;
        free(og); free(ow); free(os); free(of);
    }
    memcpy(nl->ref_pos, x, (size_t)(2 * n) * sizeof(double));
    memcpy(nl->ref_wall, s->wall_pos, 4 * sizeof(double));
    nl->built = 1;
    nl->n_builds++;
    free(cstart); free(cell_of); free(order); free(cand);
    return 0;
fail:
    free(cstart); free(cell_of); free(order); free(cand);
    free(npi); free(npj); free(nxi); free(nfn); free(nft); free(nst);
    return -1;
}

double gf_wall_applied_force(const gf_params *p, int w, double t) {
    double s = t - p->wall_t_start[w], ts = p->wall_t_smooth[w], ramp;
    if (s <= 0.0) ramp = 0.0;
    else if (s < ts) ramp = 0.5 * s * s / ts;
    else ramp = s - 0.5 * ts;
    return p->wall_f0[w] + p->wall_rate[w] * ramp;
}

/* One body for every mode; the dispatcher below instantiates it with the
   mode as a compile-time constant so the hot stepping path carries no
   branches for the frozen-status (finite-difference) and frictionless modes.
   Each grain receives its pair forces in the order of the pair list, then
   its wall forces: the order _dem_threads.c reproduces. */
static inline __attribute__((always_inline)) int forces_impl(gf_nlist *nl, const gf_sys *s, const gf_params *p,
                                                              const int freeze, const int friction,
                                                              const int zero_first, const int store) {
    const int n = s->n;
    double *f = s->force, *tq = s->torque;
    const int rec = p->record_events && !freeze;
    const int64_t step = *s->step;
    const double time = *s->time;
    if (zero_first) { /* gf_run zeroes them inside its drift loop instead */
        memset(f, 0, (size_t)(2 * n) * sizeof(double));
        memset(tq, 0, (size_t)n * sizeof(double));
    }
    const int np = nl->n_pairs;
    const int32_t *PI = nl->pi, *PJ = nl->pj;
    const gf_pairs q = gf_pairs_of(nl, s, p);
    for (int k = 0; k < np; k++) {
        double c[4];
        int ev_old, ev_new;
        const int carries = gf_pair_force(q, k, freeze, friction, store, c, &ev_old, &ev_new);
        const int i = PI[k], j = PJ[k];
        if (ev_old >= 0 && rec && gf_push_event(nl, step, time, i, j, ev_old, ev_new)) return -1;
        if (!carries) continue;
        f[2 * i] += c[0]; f[2 * i + 1] += c[1];
        f[2 * j] -= c[0]; f[2 * j + 1] -= c[1];
        tq[i] -= c[2];
        tq[j] -= c[3];
    }
    return gf_wall_and_damping_forces(nl, s, p, freeze, store);
}

int gf_forces(gf_nlist *nl, const gf_sys *s, const gf_params *p) {
    if (p->freeze_status) return forces_impl(nl, s, p, 1, 1, 1, 1);
    if (p->friction) return forces_impl(nl, s, p, 0, 1, 1, 1);
    return forces_impl(nl, s, p, 0, 0, 1, 1);
}

/* the stepping path: forces already zeroed, never frozen */
static int forces_step(gf_nlist *nl, const gf_sys *s, const gf_params *p, int store) {
    if (p->threads > 1) return gf_forces_threaded(nl, s, p, p->friction, store);
    if (p->friction) return forces_impl(nl, s, p, 0, 1, 0, store);
    return forces_impl(nl, s, p, 0, 0, 0, store);
}

GF_INLINE void kick_one(double *v, double *om, const double *f, const double *tq, const double *inv_m,
                        const double *inv_I, double h, int i) {
    const double a = h * inv_m[i];
    v[2 * i] += a * f[2 * i];
    v[2 * i + 1] += a * f[2 * i + 1];
    om[i] += h * inv_I[i] * tq[i];
}

static inline void kick(gf_sys *s, const double *inv_m, const double *inv_I, double h, int threads) {
    const int n = s->n;
    double *v = s->vel, *om = s->omega;
    const double *f = s->force, *tq = s->torque;
    if (threads > 1) {
#pragma omp parallel for schedule(static) num_threads(threads)
        for (int i = 0; i < n; i++) kick_one(v, om, f, tq, inv_m, inv_I, h, i);
    } else {
        for (int i = 0; i < n; i++) kick_one(v, om, f, tq, inv_m, inv_I, h, i);
    }
}

static inline void kick_walls(gf_sys *s, double h) {
    for (int w = 0; w < 4; w++) s->wall_vel[w] += h / s->wall_mass[w] * s->wall_force[w];
}

/* One pass over the grains: the closing half kick of the previous step (if
   `close_previous`), the opening half kick and the drift of this one, the
   largest displacement since the last neighbour-list build, and the zeroing
   of the force accumulators. Fusing the passes saves memory traffic; each
   element still sees exactly the operations, in the order, of separate
   loops, so results are bitwise those of the unfused scheme whatever the
   chunk boundaries. kick_drift_one does element i and returns its squared
   displacement; kick_drift returns the largest. */
GF_INLINE double kick_drift_one(double *x, double *v, double *th, double *om, double *f, double *tq,
                                const double *x0, const double *inv_m, const double *inv_I, double h, double dt,
                                const int close_previous, int i) {
    const double a = h * inv_m[i], b = h * inv_I[i];
    double vx = v[2 * i], vy = v[2 * i + 1], w = om[i];
    const double fx = f[2 * i], fy = f[2 * i + 1], t = tq[i];
    if (close_previous) { vx += a * fx; vy += a * fy; w += b * t; }
    vx += a * fx; vy += a * fy; w += b * t;
    v[2 * i] = vx; v[2 * i + 1] = vy; om[i] = w;
    const double px = x[2 * i] + dt * vx, py = x[2 * i + 1] + dt * vy;
    x[2 * i] = px; x[2 * i + 1] = py;
    th[i] += dt * w;
    f[2 * i] = 0.0; f[2 * i + 1] = 0.0; tq[i] = 0.0;
    const double dx = px - x0[2 * i], dy = py - x0[2 * i + 1];
    return dx * dx + dy * dy;
}

GF_INLINE double kick_drift(gf_sys *s, const gf_nlist *nl, const double *inv_m, const double *inv_I, double h,
                            double dt, const int close_previous, int threads) {
    const int n = s->n;
    double *x = s->pos, *v = s->vel, *th = s->theta, *om = s->omega, *f = s->force, *tq = s->torque;
    const double *x0 = nl->ref_pos;
    double dmax = 0.0;
    if (threads > 1) {
        /* each element is independent; the largest displacement is a max, exact in any order */
#pragma omp parallel for schedule(static) num_threads(threads) reduction(max : dmax)
        for (int i = 0; i < n; i++) {
            const double d = kick_drift_one(x, v, th, om, f, tq, x0, inv_m, inv_I, h, dt, close_previous, i);
            dmax = d > dmax ? d : dmax;
        }
    } else {
        for (int i = 0; i < n; i++) {
            const double d = kick_drift_one(x, v, th, om, f, tq, x0, inv_m, inv_I, h, dt, close_previous, i);
            dmax = d > dmax ? d : dmax;
        }
    }
    return dmax;
}

int64_t gf_run(gf_nlist *nl, gf_sys *s, const gf_params *p, int64_t nsteps, int max_events) {
    const int n = s->n;
    const double dt = p->dt, h = 0.5 * dt;
    const int threads = p->threads > 1 ? p->threads : 1;
    if (nsteps <= 0) return 0;
    if (!nl->built && gf_build(nl, s, p)) return -1;
    /* reciprocals once per call: divisions would dominate the kicks */
    double *inv_m = (double *)malloc((size_t)(2 * n) * sizeof(double));
    if (!inv_m) return -1;
    double *inv_I = inv_m + n;
    for (int i = 0; i < n; i++) { inv_m[i] = 1.0 / s->mass[i]; inv_I[i] = 1.0 / s->inertia[i]; }
    const double lim = 0.25 * p->skin * p->skin; /* rebuild once anything moved skin/2 */
    int64_t done = 0;
    for (; done < nsteps; done++) {
        double dmax = done == 0 ? kick_drift(s, nl, inv_m, inv_I, h, dt, 0, threads)
                                : kick_drift(s, nl, inv_m, inv_I, h, dt, 1, threads);
        if (done > 0) kick_walls(s, h);
        kick_walls(s, h);
        for (int w = 0; w < 4; w++) {
            s->wall_pos[w] += dt * s->wall_vel[w];
            const double d = s->wall_pos[w] - nl->ref_wall[w];
            dmax = d * d > dmax ? d * d : dmax;
        }
        *s->step += 1;
        /* time as step * dt, not a running sum, so it never drifts */
        *s->time = (double)(*s->step) * dt;
        if (dmax >= lim && gf_build(nl, s, p)) { free(inv_m); return -1; }
        /* contact forces are stored on the last step only, or on every step
           once a stop for a full event buffer could come (no step can add
           more events than there are listed contacts) */
        const int store = done == nsteps - 1 || 2 * (int64_t)nl->n_events >= max_events ||
                          (int64_t)max_events < 2 * ((int64_t)nl->n_pairs + nl->n_wall) + 2;
        if (forces_step(nl, s, p, store)) { free(inv_m); return -1; }
        if (nl->n_events >= max_events) { done++; break; }
    }
    kick(s, inv_m, inv_I, h, threads); /* the closing half kick of the last step */
    kick_walls(s, h);
    free(inv_m);
    return done;
}

int gf_set_pair(gf_nlist *nl, int i, int j, double xi, int status, double fn, double ft) {
    int lo = 0, hi = nl->n_pairs - 1;
    int64_t key = ((int64_t)i << 32) | (uint32_t)j;
    while (lo <= hi) {
        int mid = (lo + hi) / 2;
        int64_t km = ((int64_t)nl->pi[mid] << 32) | (uint32_t)nl->pj[mid];
        if (km == key) {
            nl->xi[mid] = xi; nl->status[mid] = (int8_t)status; nl->fn[mid] = fn; nl->ft[mid] = ft;
            return 0;
        }
        if (km < key) lo = mid + 1; else hi = mid - 1;
    }
    return -1;
}

int gf_set_wall(gf_nlist *nl, int g, int w, int status, double fn) {
    for (int k = 0; k < nl->n_wall; k++)
        if (nl->wg[k] == g && nl->ww[k] == w) { nl->wstatus[k] = (int8_t)status; nl->wfn[k] = fn; return 0; }
    return -1;
}
