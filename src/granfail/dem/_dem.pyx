# cython: language_level=3, boundscheck=False, wraparound=False
"""Thin Cython binding of the C stepping kernel (_dem_kernel.c).

Only pointers to caller-owned arrays cross this boundary; the neighbour list
lives in C and is read back as arrays. No numpy C API is used (typed
memoryviews go through the buffer protocol), so the extension does not depend
on the numpy ABI.
"""
from libc.stdint cimport int64_t, int32_t, int8_t
from cpython.mem cimport PyMem_Malloc, PyMem_Free
import numpy as np

cdef extern from "_dem_kernel.h":
    ctypedef struct gf_params:
        double kn, kt, gamma_n, gamma_t, mu
        int friction, freeze_status, record_events
        double dt, skin
        int damping_mode
        double damping_rate
        double wall_f0[4]
        double wall_rate[4]
        double wall_t_start[4]
        double wall_t_smooth[4]
        int threads
    ctypedef struct gf_sys:
        int n
        const double *radius
        const double *mass
        const double *inertia
        double *pos
        double *vel
        double *theta
        double *omega
        double *force
        double *torque
        double *wall_pos
        double *wall_vel
        double *wall_force
        const double *wall_mass
        double *time
        int64_t *step
    ctypedef struct gf_nlist:
        int n_pairs, cap_pairs
        int32_t *pi
        int32_t *pj
        double *xi
        double *fn
        double *ft
        int8_t *status
        int n_wall, cap_wall
        int32_t *wg
        int8_t *ww
        int8_t *wstatus
        double *wfn
        int built
        int64_t n_builds
        int n_events
        int64_t *ev_step
        double *ev_time
        int32_t *ev_i
        int32_t *ev_j
        int8_t *ev_old
        int8_t *ev_new
    int gf_nlist_init(gf_nlist *nl, int n)
    void gf_nlist_free(gf_nlist *nl)
    int gf_build(gf_nlist *nl, const gf_sys *s, const gf_params *p) nogil
    int gf_forces(gf_nlist *nl, const gf_sys *s, const gf_params *p) nogil
    int64_t gf_run(gf_nlist *nl, gf_sys *s, const gf_params *p, int64_t nsteps, int max_events) nogil
    int gf_set_pair(gf_nlist *nl, int i, int j, double xi, int status, double fn, double ft)
    int gf_set_wall(gf_nlist *nl, int g, int w, int status, double fn)
    double gf_wall_applied_force(const gf_params *p, int w, double t)
    int gf_openmp()


def openmp():
    """True when the kernel was built with OpenMP."""
    return gf_openmp() == 1


cdef void fill_params(gf_params *c, object p) except *:
    c.kn = p.kn; c.kt = p.kt; c.gamma_n = p.gamma_n; c.gamma_t = p.gamma_t; c.mu = p.mu
    c.friction = 1 if p.friction else 0
    c.freeze_status = 1 if p.freeze_status else 0
    c.record_events = 1 if p.record_events else 0
    c.dt = p.dt; c.skin = p.skin
    c.damping_mode = p.damping_mode; c.damping_rate = p.damping_rate
    c.threads = p.threads
    for w in range(4):
        c.wall_f0[w] = p.wall_f0[w]
        c.wall_rate[w] = p.wall_rate[w]
        c.wall_t_start[w] = p.wall_t_start[w]
        c.wall_t_smooth[w] = p.wall_t_smooth[w]


cdef class _SysView:
    """Holds memoryviews of the state arrays while the kernel runs."""
    cdef gf_sys s
    cdef double[::1] radius, mass, inertia, theta, omega, torque, wall_pos, wall_vel, wall_force, wall_mass, time
    cdef double[:, ::1] pos, vel, force
    cdef int64_t[::1] step

    def __init__(self, st, double[:, ::1] force, double[::1] torque, double[::1] wall_force,
                 double[::1] time, int64_t[::1] step):
        self.radius = st.radius; self.mass = st.mass; self.inertia = st.inertia
        self.pos = st.pos; self.vel = st.vel; self.theta = st.theta; self.omega = st.omega
        self.wall_pos = st.wall_pos; self.wall_vel = st.wall_vel; self.wall_mass = st.wall_mass
        self.force = force; self.torque = torque; self.wall_force = wall_force
        self.time = time; self.step = step
        n = self.radius.shape[0]
        for name, a in (("mass", self.mass.shape[0]), ("inertia", self.inertia.shape[0]),
                        ("pos", self.pos.shape[0]), ("vel", self.vel.shape[0]), ("theta", self.theta.shape[0]),
                        ("omega", self.omega.shape[0]), ("force", self.force.shape[0]),
                        ("torque", self.torque.shape[0])):
            if a != n:
                raise ValueError(f"state array {name} has {a} rows, expected {n}")
        if self.pos.shape[1] != 2 or self.vel.shape[1] != 2 or self.force.shape[1] != 2:
            raise ValueError("pos, vel and force must have shape (n, 2)")
        for name, a in (("wall_pos", self.wall_pos), ("wall_vel", self.wall_vel),
                        ("wall_mass", self.wall_mass), ("wall_force", self.wall_force)):
            if a.shape[0] != 4:
                raise ValueError(f"{name} must have 4 entries")
        self.s.n = n
        self.s.radius = &self.radius[0]; self.s.mass = &self.mass[0]; self.s.inertia = &self.inertia[0]
        self.s.pos = &self.pos[0, 0]; self.s.vel = &self.vel[0, 0]
        self.s.theta = &self.theta[0]; self.s.omega = &self.omega[0]
        self.s.force = &self.force[0, 0]; self.s.torque = &self.torque[0]
        self.s.wall_pos = &self.wall_pos[0]; self.s.wall_vel = &self.wall_vel[0]
        self.s.wall_force = &self.wall_force[0]; self.s.wall_mass = &self.wall_mass[0]
        self.s.time = &self.time[0]; self.s.step = &self.step[0]


cdef class NeighbourList:
    """The kernel's neighbour list, springs and event buffer for one packing."""
    cdef gf_nlist nl
    cdef int n

    def __cinit__(self, int n):
        if n < 1:
            raise ValueError("n must be >= 1")
        if gf_nlist_init(&self.nl, n) != 0:
            raise MemoryError()
        self.n = n

    def __dealloc__(self):
        gf_nlist_free(&self.nl)

    @property
    def n_builds(self):
        return self.nl.n_builds

    def build(self, _SysView sv, p):
        cdef gf_params c
        fill_params(&c, p)
        if gf_build(&self.nl, &sv.s, &c) != 0:
            raise MemoryError("neighbour list build failed")

    def forces(self, _SysView sv, p):
        cdef gf_params c
        fill_params(&c, p)
        if not self.nl.built and gf_build(&self.nl, &sv.s, &c) != 0:
            raise MemoryError("neighbour list build failed")
        if gf_forces(&self.nl, &sv.s, &c) != 0:
            raise MemoryError("event buffer allocation failed")

    def run(self, _SysView sv, p, int64_t nsteps, int max_events):
        cdef gf_params c
        cdef int64_t done
        fill_params(&c, p)
        with nogil:
            done = gf_run(&self.nl, &sv.s, &c, nsteps, max_events)
        if done < 0:
            raise MemoryError("kernel allocation failed")
        return done

    def set_pairs(self, int32_t[::1] i, int32_t[::1] j, double[::1] xi, int8_t[::1] status,
                  double[::1] fn, double[::1] ft):
        cdef Py_ssize_t k
        for k in range(i.shape[0]):
            if gf_set_pair(&self.nl, i[k], j[k], xi[k], status[k], fn[k], ft[k]) != 0:
                raise ValueError(f"contact ({i[k]}, {j[k]}) is not within the neighbour cut-off")

    def set_walls(self, int32_t[::1] g, int8_t[::1] w, int8_t[::1] status, double[::1] fn):
        cdef Py_ssize_t k
        for k in range(g.shape[0]):
            if gf_set_wall(&self.nl, g[k], w[k], status[k], fn[k]) != 0:
                raise ValueError(f"wall contact ({g[k]}, wall {w[k]}) is not within the neighbour cut-off")

    def pairs(self):
        """All listed pairs: (i, j, xi, status, fn, ft), sorted by (i, j)."""
        m = self.nl.n_pairs
        out_i = np.empty(m, np.int32); out_j = np.empty(m, np.int32)
        out_xi = np.empty(m); out_fn = np.empty(m); out_ft = np.empty(m)
        out_st = np.empty(m, np.int8)
        cdef int32_t[::1] vi = out_i, vj = out_j
        cdef double[::1] vxi = out_xi, vfn = out_fn, vft = out_ft
        cdef int8_t[::1] vst = out_st
        cdef Py_ssize_t k
        for k in range(m):
            vi[k] = self.nl.pi[k]; vj[k] = self.nl.pj[k]; vxi[k] = self.nl.xi[k]
            vfn[k] = self.nl.fn[k]; vft[k] = self.nl.ft[k]; vst[k] = self.nl.status[k]
        return out_i, out_j, out_xi, out_st, out_fn, out_ft

    def walls(self):
        """All listed grain-wall candidates: (grain, wall, status, fn)."""
        m = self.nl.n_wall
        out_g = np.empty(m, np.int32); out_w = np.empty(m, np.int8); out_s = np.empty(m, np.int8)
        out_f = np.empty(m)
        cdef int32_t[::1] vg = out_g
        cdef int8_t[::1] vw = out_w, vs = out_s
        cdef double[::1] vf = out_f
        cdef Py_ssize_t k
        for k in range(m):
            vg[k] = self.nl.wg[k]; vw[k] = self.nl.ww[k]; vs[k] = self.nl.wstatus[k]; vf[k] = self.nl.wfn[k]
        return out_g, out_w, out_s, out_f

    def drain_events(self):
        """Return and clear the buffered events: (step, time, i, j, old, new)."""
        m = self.nl.n_events
        st = np.empty(m, np.int64); tm = np.empty(m); ei = np.empty(m, np.int32); ej = np.empty(m, np.int32)
        eo = np.empty(m, np.int8); en = np.empty(m, np.int8)
        cdef int64_t[::1] vst = st
        cdef double[::1] vtm = tm
        cdef int32_t[::1] vi = ei, vj = ej
        cdef int8_t[::1] vo = eo, vn = en
        cdef Py_ssize_t k
        for k in range(m):
            vst[k] = self.nl.ev_step[k]; vtm[k] = self.nl.ev_time[k]; vi[k] = self.nl.ev_i[k]
            vj[k] = self.nl.ev_j[k]; vo[k] = self.nl.ev_old[k]; vn[k] = self.nl.ev_new[k]
        self.nl.n_events = 0
        return st, tm, ei, ej, eo, en


def wall_applied_force(p, int w, double t):
    cdef gf_params c
    fill_params(&c, p)
    return gf_wall_applied_force(&c, w, t)
