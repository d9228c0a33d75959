/*
 * The C kernel of pneumrac_ros.core: the plant's control period and the force law.
 *
 * advance() runs the physics substeps of one control period of core.plant.Plant:
 * spool step, orifice area, the Heun substep of chambers and piston with stiction and
 * end stops, and the analog velocity filter. force_step() is one step of
 * core.smc.ForceController (Eq. 13-17). Each function below mirrors the Python
 * function or method named in its comment, operation for operation and in the same
 * order, so that both give the same doubles: the Python code is the reference, tests
 * compare the two bit for bit (test/test_core_kernel.py). Build with floating-point contraction off
 * (-ffp-contract=off: no fused multiply-add) and without -ffast-math; the maths
 * functions (exp, pow, sin, sqrt) are the C library's, which Python's math module
 * and float ** call too.
 *
 * The constants arrive as a bytes object of doubles in the order of CONSTANTS or
 * FORCE_CONSTANTS (built by pneumrac_ros/core/_kernel.py, which checks that its lists
 * and these agree).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* gas.FlowModel */
typedef struct {
    double cf, cr, c1, c2, sqrt_t, e1, e2, r_lin, lin;
} Flow;

/* The plant's constants; keep in the order of the names in CONSTANTS below. */
typedef struct {
    double h, substeps;
    double p11, p12, p21, p22, g1, g2;                   /* SpoolDynamics */
    double amax, db;                                     /* spool_to_area */
    Flow flow;                                           /* FlowModel */
    double ps, patm, rt, gamma;                          /* PneumaticModel */
    double aa, ab, ar, half, va0, vb0;                   /* Cylinder */
    double g_cos, moving_mass, payload_mass, payload_time;
    double fc_pos, fc_neg, fs, inv_vs2, fv;              /* StribeckFriction */
    double clamped;
    double mains60, mains180, w60, w180, ph60, ph180;    /* SensorModel.signal */
    double vel_w, vel_dt, vel_alpha;                     /* FirstOrderDifferentiator */
    /* realism (Plant._derive, SensorModel): 0.0 / 1.0 flags and their values */
    double paths, exponent, leak, gain_pos, gain_neg, drop_per_flow2;   /* spool_to_paths */
    double lugre, sigma0, sigma1;                        /* LuGreFriction */
    double pos_cal, pos_gain, pos_off;                   /* SensorModel.signal */
} Constants;

#define CONSTANT_NAMES \
    "h", "substeps", \
    "p11", "p12", "p21", "p22", "g1", "g2", \
    "amax", "db", \
    "cf", "cr", "c1", "c2", "sqrt_t", "e1", "e2", "r_lin", "lin", \
    "ps", "patm", "rt", "gamma", \
    "aa", "ab", "ar", "half", "va0", "vb0", \
    "g_cos", "moving_mass", "payload_mass", "payload_time", \
    "fc_pos", "fc_neg", "fs", "inv_vs2", "fv", \
    "clamped", \
    "mains60", "mains180", "w60", "w180", "ph60", "ph180", \
    "vel_w", "vel_dt", "vel_alpha", \
    "paths", "exponent", "leak", "gain_pos", "gain_neg", "drop_per_flow2", \
    "lugre", "sigma0", "sigma1", \
    "pos_cal", "pos_gain", "pos_off"

/* The force controller's constants; keep in the order of FORCE_CONSTANTS below. */
typedef struct {
    Flow flow;                                           /* its own FlowModel */
    double ps, patm, rt, gamma;                          /* PneumaticModel */
    double aa, ab, dead_a, dead_b, stroke;               /* Cylinder */
    double aa2, ab2;                                     /* area_a ** 2, area_b ** 2 (Python's pow) */
    double kappa, phi, amax, db;
    double null_offset, amax_neg;                        /* the valve's null (V), -u's full area */
} ForceConstants;

#define FORCE_CONSTANT_NAMES \
    "cf", "cr", "c1", "c2", "sqrt_t", "e1", "e2", "r_lin", "lin", \
    "ps", "patm", "rt", "gamma", \
    "aa", "ab", "dead_a", "dead_b", "stroke", \
    "aa2", "ab2", \
    "kappa", "phi", "amax", "db", \
    "null_offset", "amax_neg"

typedef struct {
    double x, v, acc, pa, pb, f_friction;
    int stuck;
    double y, yd;              /* spool */
    double z, x_prev, velocity; /* analog velocity filter */
    double ps_valve;           /* supply pressure at the valve (Plant.ps_valve) */
    double bristle;            /* LuGre deflection (Plant.z) */
} State;

/* What the valve offers the chambers over a substep: the signed area of the paper's
 * valve, or (Constants.paths) the four metering areas of valve.spool_to_paths with the
 * supply pressure at the valve. */
typedef struct {
    double area;
    double p[4];
    double ps;
} Opening;

/* Python's max(a, b) and min(a, b) on two floats: the first unless the second is
 * strictly larger (smaller). */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

/* FlowModel.psi_forward */
static double psi_forward(const Flow *f, double pu, double pd)
{
    double r, scale;
    if (pu <= 0.0)
        return 0.0;
    r = pd / pu;
    if (r <= f->cr)
        return f->cf * f->c1 * pu / f->sqrt_t;
    scale = f->c2 * f->cf * pu / f->sqrt_t;
    if (r >= f->r_lin)
        return scale * f->lin * (1.0 - r);
    return scale * pow(r, f->e1) * sqrt(1.0 - pow(r, f->e2));
}

/* FlowModel.psi */
static double psi(const Flow *f, double pu, double pd)
{
    if (pd <= pu)
        return psi_forward(f, pu, py_max(pd, 0.0));
    return -psi_forward(f, pd, py_max(pu, 0.0));
}

/* PneumaticModel.branch_psi */
static void branch_psi(const Flow *f, double ps, double patm, int positive, double pa, double pb,
                       double *psi_a, double *psi_b)
{
    if (positive) {
        *psi_a = psi(f, ps, pa);
        *psi_b = psi(f, pb, patm);
    } else {
        *psi_a = psi(f, pa, patm);
        *psi_b = psi(f, ps, pb);
    }
}

/* PneumaticModel.mass_flows, or PneumaticModel.path_mass_flows with the realistic valve */
static void mass_flows(const Constants *k, const Opening *o, double pa, double pb,
                       double *ma, double *mb)
{
    double psi_a, psi_b, area = o->area;
    if (k->paths != 0.0) {
        *ma = o->p[0] * psi(&k->flow, o->ps, pa) - o->p[1] * psi(&k->flow, pa, k->patm);
        *mb = o->p[2] * psi(&k->flow, o->ps, pb) - o->p[3] * psi(&k->flow, pb, k->patm);
        return;
    }
    if (area == 0.0) {
        *ma = 0.0;
        *mb = 0.0;
        return;
    }
    branch_psi(&k->flow, k->ps, k->patm, area > 0.0, pa, pb, &psi_a, &psi_b);
    *ma = area * psi_a;
    *mb = -area * psi_b;
}

/* Plant._pressure_rates (Cylinder.volumes) */
static void pressure_rates(const Constants *k, double x, double v, double pa, double pb,
                           const Opening *area, double *dpa, double *dpb)
{
    double va = k->va0 + k->aa * x;
    double vb = k->vb0 - k->ab * x;
    double ma, mb;
    mass_flows(k, area, pa, pb, &ma, &mb);
    *dpa = k->gamma / va * (k->rt * ma - pa * k->aa * v);
    *dpb = k->gamma / vb * (k->rt * mb + pb * k->ab * v);
}

/* Plant._pressures_at_rest */
static void pressures_at_rest(const Constants *k, double x, double pa, double pb,
                              const Opening *area, double h, double *pa_new, double *pb_new)
{
    double dpa, dpb, pa2, pb2, dpa2, dpb2;
    pressure_rates(k, x, 0.0, pa, pb, area, &dpa, &dpb);
    pa2 = pa + h * dpa;
    pb2 = pb + h * dpb;
    pressure_rates(k, x, 0.0, pa2, pb2, area, &dpa2, &dpb2);
    *pa_new = py_max(pa + 0.5 * h * (dpa + dpa2), 0.0);
    *pb_new = py_max(pb + 0.5 * h * (dpb + dpb2), 0.0);
}

/* Cylinder.force */
static inline double cylinder_force(const Constants *k, double pa, double pb)
{
    return pa * k->aa - pb * k->ab - k->patm * k->ar;
}

/* StribeckFriction.sliding */
static double sliding(const Constants *k, double v, double direction)
{
    double fc = direction > 0 ? k->fc_pos : k->fc_neg;
    return direction * (fc + k->fs * exp(-v * v * k->inv_vs2)) + k->fv * v;
}

/* Plant.mass_at */
static double mass_at(const Constants *k, double t)
{
    double extra = t >= k->payload_time - 1e-12 ? k->payload_mass : 0.0;
    return k->moving_mass + extra;
}

/* LuGreFriction.force: the friction force at velocity v and deflection z */
static double lugre_force(const Constants *k, double v, double z)
{
    double e = exp(-v * v * k->inv_vs2);
    double g = (v > 0.0 ? k->fc_pos : k->fc_neg) + k->fs * e;
    double zd = v - k->sigma0 * fabs(v) * z / g;
    return k->sigma0 * z + k->sigma1 * e * zd + k->fv * v;
}

/* LuGreFriction.transition */
static double lugre_transition(const Constants *k, double z, double v, double h)
{
    double g, a, zss;
    if (v == 0.0)
        return z;
    g = (v > 0.0 ? k->fc_pos : k->fc_neg) + k->fs * exp(-v * v * k->inv_vs2);
    a = k->sigma0 * fabs(v) / g;
    zss = copysign(g, v) / k->sigma0;
    return zss + (z - zss) * exp(-a * h);
}

/* Plant._substep (Karnopp stiction, or LuGre) */
static void substep(const Constants *k, State *s, double t, double h, const Opening *area)
{
    double m = mass_at(k, t);
    double pa = s->pa, pb = s->pb, x = s->x, v = s->v, z = s->bristle;
    double mg = m * k->g_cos;
    double f_app, direction, ff1, inv_m, a1, a2, dpa, dpb, dpa2, dpb2, x2, v2, pa2, pb2;
    double f_app2, ff2, x_new, v_new;
    int lugre = k->lugre != 0.0;
    if (k->clamped != 0.0) {
        pressures_at_rest(k, x, pa, pb, area, h, &s->pa, &s->pb);
        s->f_friction = cylinder_force(k, s->pa, s->pb) + mg;
        s->acc = 0.0;
        return;
    }
    f_app = cylinder_force(k, pa, pb) + mg;
    if (lugre) {
        direction = 0.0;
        ff1 = lugre_force(k, v, z);
    } else {
        if (s->stuck) {
            if (f_app > k->fc_pos + k->fs)
                direction = 1.0;
            else if (f_app < -(k->fc_neg + k->fs))
                direction = -1.0;
            else
                direction = 0.0;
        } else {
            direction = v > 0.0 ? 1.0 : -1.0;
        }
        if (direction == 0.0) {
            pressures_at_rest(k, x, pa, pb, area, h, &s->pa, &s->pb);
            s->f_friction = f_app;
            s->acc = 0.0;
            s->v = 0.0;
            return;
        }
        ff1 = sliding(k, v, direction);
    }
    inv_m = 1.0 / m;
    a1 = (f_app - ff1) * inv_m;
    pressure_rates(k, x, v, pa, pb, area, &dpa, &dpb);
    x2 = x + h * v;
    v2 = v + h * a1;
    pa2 = pa + h * dpa;
    pb2 = pb + h * dpb;
    f_app2 = cylinder_force(k, pa2, pb2) + mg;
    if (lugre)
        ff2 = lugre_force(k, v2, lugre_transition(k, z, v, h));
    else
        ff2 = sliding(k, v2, direction);
    a2 = (f_app2 - ff2) * inv_m;
    pressure_rates(k, x2, v2, pa2, pb2, area, &dpa2, &dpb2);
    x_new = x + 0.5 * h * (v + v2);
    v_new = v + 0.5 * h * (a1 + a2);
    s->pa = py_max(pa + 0.5 * h * (dpa + dpa2), 0.0);
    s->pb = py_max(pb + 0.5 * h * (dpb + dpb2), 0.0);
    s->acc = 0.5 * (a1 + a2);
    s->f_friction = ff2;
    s->stuck = 0;
    if (lugre) {
        s->bristle = lugre_transition(k, z, 0.5 * (v + v2), h);
    } else if (v_new * direction <= 0.0) {
        v_new = 0.0;
        s->stuck = 1;
    }
    if (x_new >= k->half) {
        x_new = k->half;
        if (v_new > 0.0) {
            v_new = 0.0;
            s->stuck = 1;
        }
    } else if (x_new <= -k->half) {
        x_new = -k->half;
        if (v_new < 0.0) {
            v_new = 0.0;
            s->stuck = 1;
        }
    }
    s->x = x_new;
    s->v = v_new;
}

/* SpoolDynamics.step */
static double spool_step(const Constants *k, State *s, double y_cmd)
{
    double y = s->y, yd = s->yd;
    double y_new = k->p11 * y + k->p12 * yd + k->g1 * y_cmd;
    double yd_new = k->p21 * y + k->p22 * yd + k->g2 * y_cmd;
    if (y_new > 1.0) {
        y_new = 1.0;
        yd_new = py_min(yd_new, 0.0);
    } else if (y_new < -1.0) {
        y_new = -1.0;
        yd_new = py_max(yd_new, 0.0);
    }
    s->y = y_new;
    s->yd = yd_new;
    return y_new;
}

/* valve.spool_to_area */
static double spool_to_area(double y, double max_area, double dead_band)
{
    double a = fabs(y), frac;
    if (a <= dead_band)
        return 0.0;
    frac = py_min((a - dead_band) / (1.0 - dead_band), 1.0);
    return copysign(frac * max_area, y);
}

/* valve.spool_to_paths */
static void spool_to_paths(const Constants *k, double y, double *paths)
{
    double a = fabs(y), frac, opening, leak = k->leak;
    if (a <= k->db) {
        paths[0] = leak;
        paths[1] = leak;
        paths[2] = leak;
        paths[3] = leak;
        return;
    }
    frac = py_min((a - k->db) / (1.0 - k->db), 1.0);
    if (y > 0.0) {
        opening = k->amax * pow(frac, k->exponent) * k->gain_pos;
        paths[0] = leak + opening;
        paths[1] = leak;
        paths[2] = leak;
        paths[3] = leak + opening;
        return;
    }
    opening = k->amax * pow(frac, k->exponent) * k->gain_neg;
    paths[0] = leak;
    paths[1] = leak + opening;
    paths[2] = leak + opening;
    paths[3] = leak;
}

/* Plant._supply_after (PneumaticModel.supply_flow) */
static void supply_after(const Constants *k, State *s, const Opening *o)
{
    double q;
    if (k->drop_per_flow2 == 0.0)
        return;
    q = o->p[0] * psi(&k->flow, s->ps_valve, s->pa) + o->p[2] * psi(&k->flow, s->ps_valve, s->pb);
    s->ps_valve = py_max(k->ps - k->drop_per_flow2 * q * fabs(q), k->patm);
}

/* SensorModel.signal */
static double pot_signal(const Constants *k, double x, double t)
{
    if (k->pos_cal != 0.0)
        x = x * k->pos_gain + k->pos_off;
    if (k->mains60 == 0.0 && k->mains180 == 0.0)
        return x;
    return (x + k->mains60 * sin(k->w60 * t + k->ph60)
            + k->mains180 * sin(k->w180 * t + k->ph180));
}

/* SensorModel.analog (FirstOrderDifferentiator.update) */
static void analog(const Constants *k, State *s, double x, double t)
{
    double u = pot_signal(k, x, t);
    double lag = (u - s->x_prev) / (k->vel_w * k->vel_dt);
    s->z = u - lag + (s->z - s->x_prev + lag) * k->vel_alpha;
    s->x_prev = u;
    s->velocity = k->vel_w * (u - s->z);
}

/* Plant._advance_python */
static void advance_state(const Constants *k, State *s, double y_cmd, long long k0,
                          double early, long long split)
{
    long long n = (long long)k->substeps, i;
    double h = k->h, t, y;
    Opening o;
    o.area = 0.0;
    o.p[0] = o.p[1] = o.p[2] = o.p[3] = 0.0;
    for (i = 0; i < n; i++) {
        t = (double)(k0 * n + i) * h;
        y = spool_step(k, s, i < split ? early : y_cmd);
        if (k->paths != 0.0)
            spool_to_paths(k, y, o.p);
        else
            o.area = spool_to_area(y, k->amax, k->db);
        o.ps = s->ps_valve;
        substep(k, s, t, h, &o);
        if (k->paths != 0.0)
            supply_after(k, s, &o);
        analog(k, s, s->x, t + h);
    }
}

/* saturation.sat */
static inline double sat(double z)
{
    return z < -1.0 ? -1.0 : z > 1.0 ? 1.0 : z;
}

/* ForceController.equivalent_control (Cylinder.volumes): 0 and *ok = 0 where Python
 * returns None */
static double equivalent_control(const ForceConstants *k, double pa, double pb, double x,
                                 double xdot, double fd_dot, int positive, int *ok)
{
    double half = 0.5 * k->stroke;
    double va = k->dead_a + k->aa * half + k->aa * x;
    double vb = k->dead_b + k->ab * half - k->ab * x;
    double psi_a, psi_b, den, num;
    branch_psi(&k->flow, k->ps, k->patm, positive, pa, pb, &psi_a, &psi_b);
    den = k->rt * (k->aa * vb * psi_a + k->ab * va * psi_b);
    if (den <= 0.0) {
        *ok = 0;
        return 0.0;
    }
    *ok = 1;
    num = va * vb * fd_dot / k->gamma + xdot * (pa * k->aa2 * vb + pb * k->ab2 * va);
    return num / den;
}

/* valve.area_to_voltage (with its max_area_neg given) */
static double area_to_voltage(double u, double max_area, double dead_band, double null_offset,
                              double max_area_neg)
{
    double frac, y, full;
    if (u == 0.0)
        return 5.0 + null_offset;
    full = u > 0.0 ? max_area : max_area_neg;
    frac = py_min(fabs(u) / full, 1.0);
    y = dead_band + (1.0 - dead_band) * frac;
    return 5.0 + null_offset + copysign(y, u) * 5.0;
}

PyDoc_STRVAR(force_step_doc,
"force_step(constants, pa, pb, x, xdot, fd, fd_dot) -> (f_act, e_f, u_eq, u, u_sat, voltage)\n\n"
"One step of ForceController (finite inputs; constants: bytes of FORCE_CONSTANTS).");

static PyObject *force_step(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    ForceConstants k;
    double in[6], f_act, e_f, robust, up, un, u_eq, u, u_sat, voltage;
    int ok, i;
    (void)module;
    if (nargs != 7) {
        PyErr_Format(PyExc_TypeError, "force_step() takes 7 arguments (%zd given)", nargs);
        return NULL;
    }
    if (!PyBytes_Check(args[0])
            || PyBytes_GET_SIZE(args[0]) != (Py_ssize_t)sizeof(ForceConstants)) {
        PyErr_SetString(PyExc_TypeError, "force_step(): constants must be bytes of "
                        "len(FORCE_CONSTANTS) doubles");
        return NULL;
    }
    memcpy(&k, PyBytes_AS_STRING(args[0]), sizeof(ForceConstants));
    for (i = 0; i < 6; i++)
        in[i] = PyFloat_AsDouble(args[i + 1]);
    if (PyErr_Occurred())
        return NULL;
    /* ForceController.step, from f_act on (pa, pb, x, xdot, fd, fd_dot = in[0..5]) */
    f_act = in[0] * k.aa - in[1] * k.ab - k.patm * (k.aa - k.ab);
    e_f = f_act - in[4];
    robust = -k.kappa * sat(e_f / k.phi);
    up = equivalent_control(&k, in[0], in[1], in[2], in[3], in[5], 1, &ok);
    if (ok && up + robust >= 0.0) {
        u_eq = up;
    } else {
        un = equivalent_control(&k, in[0], in[1], in[2], in[3], in[5], 0, &ok);
        if (ok && un + robust < 0.0)
            u_eq = un;
        else
            u_eq = -robust;
    }
    u = u_eq + robust;
    if (!isfinite(u)) {
        u_eq = 0.0;
        u = 0.0;
    }
    u_sat = py_min(py_max(u, -k.amax_neg), k.amax);
    voltage = area_to_voltage(u_sat, k.amax, k.db, k.null_offset, k.amax_neg);
    return Py_BuildValue("(dddddd)", f_act, e_f, u_eq, u, u_sat, voltage);
}

PyDoc_STRVAR(advance_doc,
"advance(constants, y_cmd, k0, x, v, acc, pa, pb, f_friction, stuck, y, yd, z, x_prev,\n"
"        velocity, early, split, ps_valve, bristle) -> the 14 state values after one\n"
"        control period (x .. velocity, ps_valve, bristle)\n\n"
"constants: bytes of the doubles named by CONSTANTS; y_cmd: the spool command held\n"
"(early over the first split substeps: a transport delay); k0: the index of the control\n"
"period; stuck is a bool, split an int, the rest floats.");

static PyObject *advance(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    Constants k;
    State s;
    double y_cmd, early, vals[14];
    long long k0, split;
    int stuck, i;
    PyObject *out;
    (void)module;
    if (nargs != 19) {
        PyErr_Format(PyExc_TypeError, "advance() takes 19 arguments (%zd given)", nargs);
        return NULL;
    }
    if (!PyBytes_Check(args[0]) || PyBytes_GET_SIZE(args[0]) != (Py_ssize_t)sizeof(Constants)) {
        PyErr_SetString(PyExc_TypeError, "advance(): constants must be bytes of "
                        "len(CONSTANTS) doubles");
        return NULL;
    }
    memcpy(&k, PyBytes_AS_STRING(args[0]), sizeof(Constants));
    y_cmd = PyFloat_AsDouble(args[1]);
    k0 = PyLong_AsLongLong(args[2]);
    if (PyErr_Occurred())
        return NULL;
    s.x = PyFloat_AsDouble(args[3]);
    s.v = PyFloat_AsDouble(args[4]);
    s.acc = PyFloat_AsDouble(args[5]);
    s.pa = PyFloat_AsDouble(args[6]);
    s.pb = PyFloat_AsDouble(args[7]);
    s.f_friction = PyFloat_AsDouble(args[8]);
    stuck = PyObject_IsTrue(args[9]);
    s.y = PyFloat_AsDouble(args[10]);
    s.yd = PyFloat_AsDouble(args[11]);
    s.z = PyFloat_AsDouble(args[12]);
    s.x_prev = PyFloat_AsDouble(args[13]);
    s.velocity = PyFloat_AsDouble(args[14]);
    early = PyFloat_AsDouble(args[15]);
    split = PyLong_AsLongLong(args[16]);
    s.ps_valve = PyFloat_AsDouble(args[17]);
    s.bristle = PyFloat_AsDouble(args[18]);
    if (stuck < 0 || PyErr_Occurred())
        return NULL;
    s.stuck = stuck;
    advance_state(&k, &s, y_cmd, k0, early, split);
    out = PyTuple_New(14);
    if (out == NULL)
        return NULL;
    vals[0] = s.x; vals[1] = s.v; vals[2] = s.acc; vals[3] = s.pa; vals[4] = s.pb;
    vals[5] = s.f_friction; vals[6] = 0.0; vals[7] = s.y; vals[8] = s.yd; vals[9] = s.z;
    vals[10] = s.x_prev; vals[11] = s.velocity; vals[12] = s.ps_valve; vals[13] = s.bristle;
    for (i = 0; i < 14; i++) {
        PyObject *item = i == 6 ? PyBool_FromLong(s.stuck) : PyFloat_FromDouble(vals[i]);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, item);
    }
    return out;
}

static PyMethodDef methods[] = {
    {"advance", (PyCFunction)(void (*)(void))advance, METH_FASTCALL, advance_doc},
    {"force_step", (PyCFunction)(void (*)(void))force_step, METH_FASTCALL, force_step_doc},
    {NULL, NULL, 0, NULL},
};

/* module.<attr> = tuple of the n names; their count must match the struct's doubles */
static int add_names(PyObject *module, const char *attr, const char *const *names, Py_ssize_t n,
                     size_t struct_size)
{
    Py_ssize_t i;
    PyObject *tuple;
    if (n * (Py_ssize_t)sizeof(double) != (Py_ssize_t)struct_size) {
        PyErr_Format(PyExc_ImportError, "_ckernel: %s and its struct differ", attr);
        return -1;
    }
    tuple = PyTuple_New(n);
    if (tuple == NULL)
        return -1;
    for (i = 0; i < n; i++) {
        PyObject *name = PyUnicode_FromString(names[i]);
        if (name == NULL) {
            Py_DECREF(tuple);
            return -1;
        }
        PyTuple_SET_ITEM(tuple, i, name);
    }
    if (PyModule_AddObject(module, attr, tuple) < 0) {
        Py_DECREF(tuple);
        return -1;
    }
    return 0;
}

static int exec_module(PyObject *module)
{
    static const char *const plant[] = {CONSTANT_NAMES};
    static const char *const force[] = {FORCE_CONSTANT_NAMES};
    if (add_names(module, "CONSTANTS", plant, sizeof(plant) / sizeof(plant[0]),
                  sizeof(Constants)) < 0)
        return -1;
    return add_names(module, "FORCE_CONSTANTS", force, sizeof(force) / sizeof(force[0]),
                     sizeof(ForceConstants));
}

static PyModuleDef_Slot slots[] = {
    {Py_mod_exec, exec_module},
    {0, NULL},
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "_ckernel",
    "The plant's control period and the force law in C (see pneumrac_ros/core/_kernel.py).",
    0, methods, slots, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__ckernel(void)
{
    return PyModuleDef_Init(&moduledef);
}
