/* The wheeled inverted pendulum (WIP): equations of motion, ground forces,
 * lateral slip and sensor outputs. docs/plant-model.md states the equations
 * this file implements; documentation/index.html (in the FMU) describes its
 * interface; tests/reference_model.py re-derives it independently from a
 * constrained Lagrangian.
 *
 * Coordinates: world X east, Y north; heading frame x forward, y left, z up.
 * Speeds v (forward), v_lat (left) are the axle midpoint's, in the heading frame.
 * alpha > 0: centre of mass ahead of the axle. Wheel angles phi are relative to
 * the body (what a motor encoder sees). */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define V(name) (m->v[VR_##name])

/* The parameter combinations the equations use. */
typedef struct {
    double m, l, I2, Mw, r, b, g, h;
    double m11;  /* forward inertia incl. wheel spin, m + Mc + 2 Mw + 2 Iw / r^2 */
    double mt;   /* translating mass, m + Mc + 2 Mw */
    double dI;   /* I1 + m l^2 - I3: how much the yaw inertia grows with tilt */
    double Ith0; /* yaw inertia upright */
    double J;    /* body pitch inertia about the axle, I2 + m l^2 */
    double k;    /* 1 if the motors' reaction torque acts on the body pitch */
} Params;

static Params params(const Model *m) {
    Params p;
    p.m = V(m_body);
    p.l = V(l_com);
    p.I2 = V(I_body_pitch);
    p.Mw = V(m_wheel);
    p.r = V(r_wheel);
    p.b = 0.5 * V(track);
    p.g = V(g);
    p.h = V(imu_height);
    p.m11 = p.m + V(m_chassis) + 2 * p.Mw + 2 * V(I_wheel) / (p.r * p.r);
    p.mt = p.m + V(m_chassis) + 2 * p.Mw;
    p.dI = V(I_body_roll) + p.m * p.l * p.l - V(I_body_yaw);
    p.Ith0 = V(I_body_yaw) + V(I_chassis_yaw) + 2 * V(I_wheel_diam) +
             2 * (p.Mw + V(I_wheel) / (p.r * p.r)) * p.b * p.b;
    p.J = p.I2 + p.m * p.l * p.l;
    p.k = V(reaction_torque) != 0.0 ? 1.0 : 0.0;
    return p;
}

void model_reset(Model *m) {
    for (int vr = 0; vr < N_VARIABLES; vr++) m->v[vr] = VARIABLES[vr].start;
    m->contact = CONTACT_STICK;
    m->slip_dir = 0;
}

const char *model_check_parameters(const Model *m, char *buf, size_t len) {
    for (int vr = 1; vr < N_VARIABLES; vr++) {
        VariableKind kind = VARIABLES[vr].kind;
        if ((kind == KIND_PARAMETER_FIXED || kind == KIND_PARAMETER_TUNABLE) && !isfinite(m->v[vr])) {
            snprintf(buf, len, "parameter %s = %g is not a finite number", VARIABLES[vr].name, m->v[vr]);
            return buf;
        }
    }
    static const ValueReference non_negative[] = {
        VR_I_body_pitch, VR_I_body_roll, VR_I_body_yaw, VR_m_chassis, VR_I_chassis_yaw, VR_m_wheel,
        VR_I_wheel, VR_I_wheel_diam, VR_l_com, VR_g, VR_mu_static, VR_mu_kinetic, VR_b_bearing};
    for (size_t i = 0; i < sizeof non_negative / sizeof non_negative[0]; i++) {
        ValueReference vr = non_negative[i];
        if (m->v[vr] < 0) {
            snprintf(buf, len, "parameter %s = %g must not be negative", VARIABLES[vr].name, m->v[vr]);
            return buf;
        }
    }
    static const ValueReference positive[] = {VR_m_body, VR_r_wheel, VR_track, VR_alpha_fall, VR_rk4_step};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        ValueReference vr = positive[i];
        if (!(m->v[vr] > 0)) {
            snprintf(buf, len, "parameter %s = %g must be positive", VARIABLES[vr].name, m->v[vr]);
            return buf;
        }
    }
    Params p = params(m);
    /* The mass matrix must be positive definite at every tilt. */
    if (!(p.m11 * p.J - p.m * p.m * p.l * p.l > 0)) {
        snprintf(buf, len, "m_body, l_com, I_body_pitch and the wheel masses give a singular pitch/forward mass matrix");
        return buf;
    }
    if (!(p.Ith0 > 0 && p.Ith0 + p.dI > 0)) {
        snprintf(buf, len, "the yaw inertia is zero at some tilt: give I_body_yaw, I_body_roll, I_wheel or I_wheel_diam a positive value");
        return buf;
    }
    if (V(mu_kinetic) > V(mu_static)) {
        /* Kinetic friction above static would hold a sliding wheel harder than a sticking one:
         * the stick/slip switch would have no consistent state. */
        snprintf(buf, len, "mu_kinetic = %g must not exceed mu_static = %g", V(mu_kinetic), V(mu_static));
        return buf;
    }
    if (!(V(rk4_step) <= 1.0)) {
        snprintf(buf, len, "parameter rk4_step = %g s is longer than 1 s", V(rk4_step));
        return buf;
    }
    return NULL;
}

/* Solve A x = y for a small dense system by Gaussian elimination with partial
 * pivoting (A and y are overwritten). */
static void solve(int n, double A[4][4], double y[4], double x[4]) {
    for (int c = 0; c < n; c++) {
        int piv = c;
        for (int r = c + 1; r < n; r++)
            if (fabs(A[r][c]) > fabs(A[piv][c])) piv = r;
        if (piv != c) {
            for (int j = 0; j < n; j++) {
                double t = A[c][j]; A[c][j] = A[piv][j]; A[piv][j] = t;
            }
            double t = y[c]; y[c] = y[piv]; y[piv] = t;
        }
        for (int r = c + 1; r < n; r++) {
            double f = A[r][c] / A[c][c];
            for (int j = c; j < n; j++) A[r][j] -= f * A[c][j];
            y[r] -= f * y[c];
        }
    }
    for (int r = n - 1; r >= 0; r--) {
        double s = y[r];
        for (int j = r + 1; j < n; j++) s -= A[r][j] * x[j];
        x[r] = s / A[r][r];
    }
}

/* Accelerations [v', v_lat', omega', alpha''] and the ground forces for the
 * current contact mode. */
typedef struct {
    double dv, dv_lat, domega, ddalpha, F_lat, F_normal;
} Dynamics;

/* Sliding sideways under kinetic friction -mu N (mu = mu_k slip_dir), with N
 * depending on alpha'': the system stays linear in the accelerations. f_v,
 * f_w, f_a are the generalised forces of the forward, yaw and pitch rows. */
static Dynamics slide(const Model *m, const Params *p, double mu, double f_v, double f_w, double f_a) {
    const double a = V(alpha), s = sin(a), c = cos(a);
    const double v = V(v), vl = V(v_lat), w = V(omega), da = V(alpha_dot);
    const double ml = p->m * p->l;
    double A[4][4] = {
        {p->m11, 0, 0, ml * c},
        {0, p->mt, ml * s, -mu * ml * s},
        {0, ml * s, p->Ith0 + p->dI * s * s, 0},
        {ml * c, 0, 0, p->J},
    };
    double y[4] = {
        f_v + p->mt * vl * w,
        -mu * (p->mt * p->g - ml * c * da * da) + V(F_dist_lat) - p->mt * v * w - 2 * ml * c * da * w,
        f_w,
        f_a + ml * c * vl * w,
    };
    double x[4];
    solve(4, A, y, x);
    Dynamics d = {x[0], x[1], x[2], x[3], 0, 0};
    d.F_normal = p->mt * p->g - ml * (s * d.ddalpha + c * da * da);
    d.F_lat = -mu * d.F_normal;
    return d;
}

static Dynamics dynamics(const Model *m, const Params *p) {
    const double a = V(alpha), s = sin(a), c = cos(a);
    const double v = V(v), w = V(omega), da = V(alpha_dot);
    const double ml = p->m * p->l;
    const double Ith = p->Ith0 + p->dI * s * s;

    /* Bearing friction acts between wheel and body like a motor torque, always
     * with its reaction on the body. */
    const double bL = -V(b_bearing) * V(phi_dot_L), bR = -V(b_bearing) * V(phi_dot_R);
    const double tau_sum = V(tau_L) + V(tau_R), bearing_sum = bL + bR;
    const double tau_diff = V(tau_R) - V(tau_L) + bR - bL;

    /* Generalised forces and velocity terms (the right-hand side of M z' = f). */
    const double f_v = (tau_sum + bearing_sum) / p->r + V(F_dist_L) + V(F_dist_R) + ml * s * (da * da + w * w);
    const double f_w = p->b / p->r * tau_diff + p->b * (V(F_dist_R) - V(F_dist_L)) - ml * s * v * w -
                       2 * p->dI * s * c * da * w;
    const double f_a = -p->k * tau_sum - bearing_sum + V(tau_dist_pitch) + ml * p->g * s +
                       p->dI * s * c * w * w;

    Dynamics d;
    if (m->contact == CONTACT_STICK) {
        /* omega decouples; [v, alpha] is a 2x2 system. */
        const double det = p->m11 * p->J - ml * c * ml * c;
        d.dv = (p->J * f_v - ml * c * f_a) / det;
        d.ddalpha = (p->m11 * f_a - ml * c * f_v) / det;
        d.domega = f_w / Ith;
        d.dv_lat = 0;
        d.F_lat = p->mt * v * w + ml * (s * d.domega + 2 * c * da * w) - V(F_dist_lat);
        d.F_normal = p->mt * p->g - ml * (s * d.ddalpha + c * da * da);
    } else {
        d = slide(m, p, V(mu_kinetic) * m->slip_dir, f_v, f_w, f_a);
        if (d.F_normal < 0) /* the wheels would lift: no normal force, no friction */
            d = slide(m, p, 0.0, f_v, f_w, f_a);
    }
    return d;
}

static double energy(const Model *m, const Params *p) {
    const double a = V(alpha), s = sin(a), c = cos(a);
    const double v = V(v), vl = V(v_lat), w = V(omega), da = V(alpha_dot);
    const double ml = p->m * p->l, Ith = p->Ith0 + p->dI * s * s;
    return 0.5 * (p->m11 * v * v + p->mt * vl * vl + Ith * w * w + p->J * da * da) + ml * c * v * da +
           ml * s * vl * w + ml * p->g * c;
}

void model_calculate_values(Model *m) {
    const Params p = params(m);
    const double a = V(alpha), s = sin(a), c = cos(a);
    const double v = V(v), vl = V(v_lat), w = V(omega), da = V(alpha_dot), th = V(theta);

    V(phi_dot_L) = (v - p.b * w) / p.r - da;
    V(phi_dot_R) = (v + p.b * w) / p.r - da;

    Dynamics d;
    if (V(fallen) != 0.0) {
        /* Lying on the ground: everything rests, the ground carries the weight. */
        memset(&d, 0, sizeof d);
        d.F_normal = p.mt * p.g;
    } else {
        d = dynamics(m, &p);
    }

    V(der_x) = v * cos(th) - vl * sin(th);
    V(der_y) = v * sin(th) + vl * cos(th);
    V(der_theta) = w;
    V(der_alpha) = da;
    V(der_phi_L) = V(phi_dot_L);
    V(der_phi_R) = V(phi_dot_R);
    V(der_v) = d.dv;
    V(der_v_lat) = d.dv_lat;
    V(der_omega) = d.domega;
    V(der_alpha_dot) = d.ddalpha;

    V(F_lat) = d.F_lat;
    V(F_normal) = d.F_normal;
    /* Kept finite for every importer: without a cone (no normal force, or mu_static = 0) a
     * lateral force is at the edge of it, 1, until the contact event switches to sliding. */
    const double cone = V(mu_static) * d.F_normal;
    V(friction_use) = d.F_lat == 0 ? 0 : (cone > 0 ? fabs(d.F_lat) / cone : 1);
    V(slipping) = m->contact == CONTACT_SLIP;

    V(gyro_x) = -w * s;
    V(gyro_y) = da;
    V(gyro_z) = w * c;

    /* Specific force at the IMU, h along the body axis, first in the heading
     * frame, then rotated into the body frame. */
    const double h = p.h;
    const double fx = d.dv - vl * w + h * (d.ddalpha * c - da * da * s - w * w * s);
    const double fy = d.dv_lat + v * w + h * (2 * w * da * c + d.domega * s);
    const double fz = -h * (d.ddalpha * s + da * da * c) + p.g;
    V(acc_x) = c * fx - s * fz;
    V(acc_y) = fy;
    V(acc_z) = s * fx + c * fz;

    V(energy) = energy(m, &p);

    if (V(fallen) != 0.0) {
        V(z_contact) = 1; /* no more events once on the ground */
        V(z_fall) = 1;
    } else {
        V(z_contact) = m->contact == CONTACT_STICK ? V(mu_static) * fmax(d.F_normal, 0) - fabs(d.F_lat)
                                                   : vl * m->slip_dir;
        V(z_fall) = V(alpha_fall) - fabs(a);
    }
}

void model_initialize(Model *m) {
    V(x) = V(x_0);
    V(y) = V(y_0);
    V(theta) = V(theta_0);
    V(alpha) = V(alpha_0);
    V(phi_L) = 0;
    V(phi_R) = 0;
    V(v) = V(v_0);
    V(v_lat) = 0;
    V(omega) = V(omega_0);
    V(alpha_dot) = V(alpha_dot_0);
    V(fallen) = 0;
    m->contact = CONTACT_STICK;
    m->slip_dir = 0;
    model_calculate_values(m);
    model_update_discrete_states(m);
}

void model_get_states(const Model *m, double x[N_STATES]) {
    for (int i = 0; i < N_STATES; i++) x[i] = m->v[STATE_VR[i]];
}

void model_set_states(Model *m, const double x[N_STATES]) {
    for (int i = 0; i < N_STATES; i++) m->v[STATE_VR[i]] = x[i];
}

void model_get_derivatives(const Model *m, double dx[N_STATES]) {
    for (int i = 0; i < N_STATES; i++) dx[i] = m->v[DERIVATIVE_VR[i]];
}

void model_get_event_indicators(const Model *m, double z[N_EVENT_INDICATORS]) {
    for (int i = 0; i < N_EVENT_INDICATORS; i++) z[i] = m->v[EVENT_INDICATOR_VR[i]];
}

void model_get_nominals(const Model *m, double nominals[N_STATES]) {
    (void)m;
    for (int i = 0; i < N_STATES; i++) nominals[i] = 1.0;
}

static double sign(double x) { return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0); }

bool model_update_discrete_states(Model *m) {
    bool states_changed = false;
    if (V(fallen) != 0.0) return false;
    model_calculate_values(m);

    if (fabs(V(alpha)) >= V(alpha_fall)) {
        /* The body hits the ground and stays there: an inelastic contact that
         * also stops the wheels (the robot lies on its side of the axle). */
        V(alpha) = sign(V(alpha)) * V(alpha_fall);
        V(v) = V(v_lat) = V(omega) = V(alpha_dot) = 0;
        V(fallen) = 1;
        m->contact = CONTACT_STICK;
        m->slip_dir = 0;
        model_calculate_values(m);
        return true;
    }

    if (m->contact == CONTACT_STICK) {
        if (V(z_contact) < 0) {
            /* The required lateral force left the friction cone: the wheels
             * slide opposite to the force the ground can no longer supply. */
            m->contact = CONTACT_SLIP;
            m->slip_dir = V(F_lat) > 0 ? -1 : 1;
        }
    } else if (V(v_lat) * m->slip_dir <= 0 && V(der_v_lat) * m->slip_dir <= 0) {
        /* The slide has stopped (or just reversed within the last step): grip
         * again if the cone now holds; otherwise slide on, against the new
         * direction of motion, without touching the lateral speed. */
        const double v_lat = V(v_lat);
        const int old_dir = m->slip_dir;
        V(v_lat) = 0;
        m->contact = CONTACT_STICK;
        model_calculate_values(m);
        if (V(z_contact) < 0) {
            V(v_lat) = v_lat;
            m->contact = CONTACT_SLIP;
            m->slip_dir = v_lat * old_dir < 0 ? (int)sign(v_lat) : (V(F_lat) > 0 ? -1 : 1);
        } else {
            m->slip_dir = 0;
            states_changed = v_lat != 0;
        }
    }
    model_calculate_values(m);
    return states_changed;
}

/* One RK4 step of length h with the contact mode held. */
static void rk4_step(Model *m, double h) {
    double x0[N_STATES], k[4][N_STATES], x[N_STATES];
    static const double stage[4] = {0.0, 0.5, 0.5, 1.0};
    model_get_states(m, x0);
    for (int j = 0; j < 4; j++) {
        for (int i = 0; i < N_STATES; i++) x[i] = x0[i] + (j ? stage[j] * h * k[j - 1][i] : 0.0);
        model_set_states(m, x);
        model_calculate_values(m);
        model_get_derivatives(m, k[j]);
    }
    for (int i = 0; i < N_STATES; i++) x[i] = x0[i] + h / 6.0 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]);
    model_set_states(m, x);
    model_calculate_values(m);
}

void model_do_step(Model *m, double h) {
    /* The guard absorbs rounding in h (libcosim passes steps off by an ulp). */
    const double substeps = fmin(fmax(ceil(h / V(rk4_step) - 1e-9), 1.0), 1e9);
    const long n = (long)substeps;
    const double dt = h / (double)n;
    for (long i = 0; i < n; i++) {
        if (V(fallen) != 0.0) break;
        rk4_step(m, dt);
        model_update_discrete_states(m);
    }
}
