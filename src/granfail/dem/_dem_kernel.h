/* granfail stepping kernel: 2D soft disks in a biaxial box of four walls.
 *
 * Plain C on plain arrays; the Python side owns every state array and passes
 * pointers in gf_sys. The kernel owns only derived data (the neighbour list,
 * the per-pair tangential springs while a run is in progress, the event
 * buffer), in gf_nlist.
 */
#ifndef GRANFAIL_DEM_KERNEL_H
#define GRANFAIL_DEM_KERNEL_H
#include <stdint.h>

/* contact statuses (see granfail/contacts.py) */
#define GF_OPEN 0
#define GF_STICKING 1
#define GF_SLIDING_POS 2   /* sliding, tangential force along +t */
#define GF_SLIDING_NEG 3   /* sliding, tangential force along -t */
#define GF_FRICTIONLESS 4  /* closed, carries no tangential force */

#define GF_DAMP_NONE 0
#define GF_DAMP_CENTRE_OF_MASS 1
#define GF_DAMP_GRAINS 2

typedef struct {
    double kn, kt, gamma_n, gamma_t, mu;
    int friction;        /* 0: grain contacts are frictionless */
    int freeze_status;   /* 1: statuses fixed (incremental law of one branch) */
    int record_events;
    double dt, skin;
    int damping_mode;
    double damping_rate; /* global viscous damping force = -rate m v */
    /* applied inward force on wall w at time t:
       f0[w] + rate[w] * ramp(t - t_start[w]); ramp has a parabolic start of
       duration t_smooth[w], so the force is continuously differentiable. */
    double wall_f0[4], wall_rate[4], wall_t_start[4], wall_t_smooth[4];
    /* threads of the stepping path (gf_run); 1: the serial loops. Any number
       gives bitwise the same trajectory (_dem_threads.c). */
    int threads;
} gf_params;

typedef struct {
    int n;
    const double *radius, *mass, *inertia;
    double *pos, *vel;       /* n x 2, row major */
    double *theta, *omega;   /* n */
    double *force, *torque;  /* forces of the last evaluation, n x 2 and n */
    double *wall_pos, *wall_vel, *wall_force; /* 4 each */
    const double *wall_mass;
    double *time;
    int64_t *step;
} gf_sys;

typedef struct {
    int n_pairs, cap_pairs;
    int32_t *pi, *pj;
    double *xi, *fn, *ft;
    int8_t *status;
    int n_wall, cap_wall;
    int32_t *wg;
    int8_t *ww, *wstatus;
    double *wfn;
    double *ref_pos;     /* positions at the last build, n x 2 */
    double ref_wall[4];
    int n;
    int built;
    int64_t n_builds;
    /* event buffer */
    int n_events, cap_events;
    int64_t *ev_step;
    double *ev_time;
    int32_t *ev_i, *ev_j;   /* ev_j = -(w+1) for a wall contact */
    int8_t *ev_old, *ev_new;
    /* the threaded path's workspace (_dem_threads.c), NULL until first used */
    struct gf_work *work;
} gf_nlist;

int gf_nlist_init(gf_nlist *nl, int n);
void gf_nlist_free(gf_nlist *nl);
/* build the neighbour list from the current positions, keeping the springs
   and statuses of pairs that were already listed. Returns 0 or -1 (memory). */
int gf_build(gf_nlist *nl, const gf_sys *s, const gf_params *p);
/* evaluate all forces at the current positions with the current velocities
   (half-step velocities inside a step), advancing each spring by its
   tangential displacement rate times dt. */
int gf_forces(gf_nlist *nl, const gf_sys *s, const gf_params *p);
/* advance nsteps velocity-Verlet steps; stops early (after a whole step) once
   max_events events are buffered. Returns the number of steps done, or -1. */
int64_t gf_run(gf_nlist *nl, gf_sys *s, const gf_params *p, int64_t nsteps, int max_events);
/* set the spring and status of a listed pair / wall contact (restart). 0 if found. */
int gf_set_pair(gf_nlist *nl, int i, int j, double xi, int status, double fn, double ft);
int gf_set_wall(gf_nlist *nl, int g, int w, int status, double fn);
double gf_wall_applied_force(const gf_params *p, int w, double t);
/* 1 when the kernel was built with OpenMP (threads > 1 then run in parallel) */
int gf_openmp(void);

#endif
