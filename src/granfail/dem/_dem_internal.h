/* granfail stepping kernel: what _dem_kernel.c and _dem_threads.c share.
 *
 * The force of one pair and the wall and damping forces are written once, here,
 * as always-inline functions: the serial loop of _dem_kernel.c and the threaded
 * one of _dem_threads.c run the very same arithmetic, which is what makes a
 * threaded run bitwise equal to a serial one.
 */
#ifndef GRANFAIL_DEM_INTERNAL_H
#define GRANFAIL_DEM_INTERNAL_H
#include "_dem_kernel.h"

#include <math.h>

#define GF_INLINE static inline __attribute__((always_inline))

int gf_push_event(gf_nlist *nl, int64_t step, double time, int i, int j, int old, int new_);
/* the threaded stepping forces (forces already zeroed, statuses never frozen) */
int gf_forces_threaded(gf_nlist *nl, const gf_sys *s, const gf_params *p, int friction, int store);
void gf_work_free(struct gf_work *w);

/* distance from grain centre to wall w, measured into the box */
GF_INLINE double gf_wall_gap(const double *x, const double *wp, int w) {
    switch (w) {
        case 0: return x[0] - wp[0];
        case 1: return wp[1] - x[0];
        case 2: return x[1] - wp[2];
        default: return wp[3] - x[1];
    }
}

GF_INLINE int gf_sliding_status(double ft) { return ft > 0.0 ? GF_SLIDING_POS : GF_SLIDING_NEG; }

/* What the pair force reads and writes, loaded once per force evaluation and
 * passed by value: the stores to the int8 statuses may alias anything, so
 * pointers read from the structures inside the loop would be reloaded after
 * every one of them. */
typedef struct {
    const double *x, *v, *r, *om;
    const int32_t *pi, *pj;
    double *xi, *fn, *ft;
    int8_t *st;
    double kn, kt, gn, gt, mu, dt;
} gf_pairs;

GF_INLINE gf_pairs gf_pairs_of(gf_nlist *nl, const gf_sys *s, const gf_params *p) {
    gf_pairs q = {s->pos, s->vel, s->radius, s->omega, nl->pi, nl->pj, nl->xi, nl->fn, nl->ft, nl->status,
                  p->kn, p->kt, p->gamma_n, p->gamma_t, p->mu, p->dt};
    return q;
}

/* Listed pair k at the current positions and velocities: updates its spring
 * and status (and its stored forces with `store`), and returns 1 with
 * c = (fx, fy, lever r_i F_t, lever r_j F_t) when the pair carries a force
 * (grain i receives (fx, fy) and torque -c[2], grain j (-fx, -fy) and -c[3]),
 * 0 when it carries none (nothing is to be added, not even zeros: -0 + 0 is
 * +0). *ev_old is the old status when the status changed, else -1. */
GF_INLINE int gf_pair_force(const gf_pairs q, int k, const int freeze, const int friction, const int store,
                            double c[4], int *ev_old, int *ev_new) {
    const double *x = q.x, *v = q.v, *r = q.r, *om = q.om;
    const double kn = q.kn, kt = q.kt, gn = q.gn, gt = q.gt, mu = q.mu, dt = q.dt;
    double *XI = q.xi;
    int8_t *ST = q.st;
    const int i = q.pi[k], j = q.pj[k];
    const double dx = x[2 * i] - x[2 * j], dy = x[2 * i + 1] - x[2 * j + 1];
    const double R = r[i] + r[j];
    const double d2 = dx * dx + dy * dy;
    const int old = ST[k];
    *ev_old = -1;
    if (d2 >= R * R && !(freeze && old != GF_OPEN)) {
        if (old != GF_OPEN) {
            *ev_old = old; *ev_new = GF_OPEN;
            ST[k] = GF_OPEN; XI[k] = 0.0; q.fn[k] = 0.0; q.ft[k] = 0.0;
        }
        return 0;
    }
    if (freeze && old == GF_OPEN) return 0;
    const double X = sqrt(d2), inv = 1.0 / X;
    const double nx = dx * inv, ny = dy * inv; /* t = (-ny, nx) */
    const double lever = X / R;
    const double vx = v[2 * i] - v[2 * j], vy = v[2 * i + 1] - v[2 * j + 1];
    const double vn = nx * vx + ny * vy;
    const double vt = -ny * vx + nx * vy - lever * (r[i] * om[i] + r[j] * om[j]);
    double fn = kn * (R - X) - gn * vn;
    if (fn < 0.0) fn = 0.0;
    double ft = 0.0, xi = XI[k];
    int st;
    if (freeze) {
        st = old;
        if (old == GF_STICKING) { xi += vt * dt; ft = -kt * xi - gt * vt; }
        else if (old == GF_SLIDING_POS) { ft = mu * fn; xi = -(ft + gt * vt) / kt; }
        else if (old == GF_SLIDING_NEG) { ft = -mu * fn; xi = -(ft + gt * vt) / kt; }
        else xi = 0.0;
    } else if (friction) {
        xi += vt * dt;
        ft = -kt * xi - gt * vt;
        const double cap = mu * fn;
        if (fabs(ft) > cap) {
            ft = ft > 0.0 ? cap : -cap;
            xi = -(ft + gt * vt) / kt; /* the spring stays on the Coulomb cone */
            st = gf_sliding_status(ft);
        } else {
            st = GF_STICKING;
        }
    } else {
        xi = 0.0;
        st = GF_FRICTIONLESS;
    }
    if (st != old) {
        *ev_old = old; *ev_new = st;
        ST[k] = (int8_t)st;
    }
    XI[k] = xi;
    if (store) { q.fn[k] = fn; q.ft[k] = ft; } /* only read back after a run */
    c[0] = fn * nx - ft * ny;
    c[1] = fn * ny + ft * nx;
    c[2] = lever * r[i] * ft;
    c[3] = lever * r[j] * ft;
    return 1;
}

/* The grain-wall contacts (in list order, after every pair), the walls' total
 * forces and the global damping: added to the grains' forces and torques. */
GF_INLINE int gf_wall_and_damping_forces(gf_nlist *nl, const gf_sys *s, const gf_params *p, const int freeze,
                                         const int store) {
    const int n = s->n;
    const double *x = s->pos, *v = s->vel, *r = s->radius, *om = s->omega;
    double *f = s->force, *tq = s->torque;
    const double kn = p->kn, gn = p->gamma_n;
    const int rec = p->record_events && !freeze;
    const int64_t step = *s->step;
    const double time = *s->time;
    double wf[4] = {0.0, 0.0, 0.0, 0.0};
    const double *wp = s->wall_pos, *wv = s->wall_vel;
    const int nw = nl->n_wall;
    for (int k = 0; k < nw; k++) {
        const int i = nl->wg[k], w = nl->ww[k], old = nl->wstatus[k];
        const double delta = r[i] - gf_wall_gap(x + 2 * i, wp, w);
        if ((delta <= 0.0 && !(freeze && old != GF_OPEN)) || (freeze && old == GF_OPEN)) {
            if (old != GF_OPEN && !freeze) {
                if (rec && gf_push_event(nl, step, time, i, -(w + 1), old, GF_OPEN)) return -1;
                nl->wstatus[k] = GF_OPEN;
            }
            nl->wfn[k] = 0.0;
            continue;
        }
        /* inward normal of wall w, and the rate of closing of the gap */
        const int axis = w >> 1;
        const double sgn = (w & 1) ? -1.0 : 1.0;
        const double vn = sgn * (v[2 * i + axis] - wv[w]);
        double fn = kn * delta - gn * vn;
        if (fn < 0.0) fn = 0.0;
        if (old != GF_FRICTIONLESS && !freeze) {
            if (rec && gf_push_event(nl, step, time, i, -(w + 1), old, GF_FRICTIONLESS)) return -1;
            nl->wstatus[k] = GF_FRICTIONLESS;
        }
        if (store) nl->wfn[k] = fn;
        f[2 * i + axis] += sgn * fn;
        wf[w] -= sgn * fn;
    }
    for (int w = 0; w < 4; w++) {
        const double sgn = (w & 1) ? -1.0 : 1.0;
        s->wall_force[w] = wf[w] + sgn * gf_wall_applied_force(p, w, time);
    }

    if (p->damping_mode == GF_DAMP_CENTRE_OF_MASS) {
        double px = 0.0, py = 0.0, mt = 0.0;
        for (int i = 0; i < n; i++) { px += s->mass[i] * v[2 * i]; py += s->mass[i] * v[2 * i + 1]; mt += s->mass[i]; }
        const double ux = px / mt, uy = py / mt, c = p->damping_rate;
        for (int i = 0; i < n; i++) { f[2 * i] -= c * s->mass[i] * ux; f[2 * i + 1] -= c * s->mass[i] * uy; }
    } else if (p->damping_mode == GF_DAMP_GRAINS) {
        const double c = p->damping_rate;
        for (int i = 0; i < n; i++) {
            f[2 * i] -= c * s->mass[i] * v[2 * i];
            f[2 * i + 1] -= c * s->mass[i] * v[2 * i + 1];
            tq[i] -= c * s->inertia[i] * om[i];
        }
    }
    return 0;
}

#endif
