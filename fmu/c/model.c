/* ShovelDrive physics: two inverter chains and the shovel front end (docs/fmu.md).
 *
 * Mechanism: the generalised coordinates of Eq. 10, q = (theta, r). Each motor is rigidly tied
 * to the mechanism through its gear and drum or pinion, its speed a linear function of q_dot:
 *   w_h = a_h(q) . q_dot,  a_h = (i_h / r_d) (r sin(varpi), -cos(varpi))   (w_h = i_h v_r / r_d)
 *   w_c = a_c . q_dot,     a_c = i_c (kappa, 1 / r_p)                        (w_c = i_c (r_dot / r_p + kappa theta_dot))
 * so the whole machine is a 2-DOF system whose mass matrix holds the reflected motor inertias:
 *   (diag(I, M) + sum_k eta_k J_k a_k a_k^T) q_ddot
 *      = sum_k eta_k a_k (T_k - J_k adot_k . q_dot) - [I' r_dot theta_dot + G + F_t (L_d + r),
 *                                                       -I' theta_dot^2 / 2 - M g cos(theta) + F_n]
 * which is Eq. 10 with F_h = eta_h i_h T_shaft_h / r_d and F_c = eta_c i_c T_shaft_c / r_p, plus
 * the moment kappa r_p F_c of the rack force about O that Eq. 10 leaves out (virtual work of the
 * pinion torque; zero when kappa = 0). The motor torques are held over each internal step (the
 * inverter's sampling) and the mechanism is integrated with classical Runge-Kutta 4.
 */
#include <math.h>
#include <string.h>
#include "model.h"

#define TWO_PI 6.283185307179586
#define RPM (TWO_PI / 60.0)

#define P(name) (m->r[R_##name])

static double clamp(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* splitmix64: a small seeded generator kept in the instance (no global state) */
static uint64_t next_u64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
static double next_uniform(uint64_t *s) { return ((next_u64(s) >> 11) + 0.5) * (1.0 / 9007199254740992.0); }
static double next_gauss(uint64_t *s) {
    double u1 = next_uniform(s), u2 = next_uniform(s);
    return sqrt(-2.0 * log(u1)) * cos(TWO_PI * u2);
}

void model_reset(ModelData *m) {
    memcpy(m->r, R_START, sizeof m->r);
    memcpy(m->i, I_START, sizeof m->i);
    memcpy(m->b, B_START, sizeof m->b);
    m->n_steps = 0;
    m->k = 0;
    memset(m->x, 0, sizeof m->x);
    memset(m->d, 0, sizeof m->d);
    m->braked = 1;
    m->geometry_fault = 0;
    m->sticky = 0;
}

/* Pose of the front end for (theta, r): notes/shovel-model.md, "Geometry and kinematics". */
static void geometry(const ModelData *m, double th, double r, Geometry *g) {
    double s = sin(th), c = cos(th), rh = P(sheave_radius_m);
    g->er_y = s; g->er_z = -c; g->et_y = c; g->et_z = s;
    g->E_y = m->O_y + r * s; g->E_z = m->O_z - r * c;
    g->D_y = m->O_y + (r + P(L_d_m)) * s; g->D_z = m->O_z - (r + P(L_d_m)) * c;
    double by = m->B_y - g->E_y, bz = m->B_z - g->E_z;
    g->rho = sqrt(by * by + bz * bz);
    g->ok = g->rho > 1.001 * rh && r > 0.02 && r < P(L_h_m) - 0.02;
    if (g->rho <= rh) { g->sw = g->cw = 0.0; g->u_y = g->u_z = 0.0; g->l_free = 0.0; g->rope_length = 0.0; g->ok = 0; return; }
    by /= g->rho; bz /= g->rho;
    /* The rope runs over the top of the sheave and down its front: the tangent point lies
     * clockwise (towards +y) of the line E -> B, by the angle asin(r_h / rho). */
    double sa = rh / g->rho, ca = sqrt(1.0 - sa * sa);
    g->u_y = ca * by + sa * bz;
    g->u_z = -sa * by + ca * bz;
    g->l_free = g->rho * ca;
    g->rope_length = 0.0;  /* rope_length() fills it for the outputs; the dynamics do not need it */
    g->sw = g->u_y * g->et_y + g->u_z * g->et_z;
    g->cw = -(g->u_y * g->er_y + g->u_z * g->er_z);
    if (g->sw < 0.02) g->ok = 0;
}

/* Free length plus the arc wrapped on the sheave from the reference point phi_ref. */
static double rope_length(const ModelData *m, const Geometry *g) {
    double ty = g->E_y + g->l_free * g->u_y - m->B_y, tz = g->E_z + g->l_free * g->u_z - m->B_z;
    double wrap = fmod(m->phi_ref - atan2(tz, ty), TWO_PI);
    if (wrap < 0) wrap += TWO_PI;
    return g->l_free + P(sheave_radius_m) * wrap;
}

static double surface_height(const ModelData *m, double y) {
    int k = m->k;
    double w = (y - P(surface_y_c_m)) / P(surface_y_s_m), f = 0.0;
    for (int j = k - 1; j >= 0; --j) f = f * w + m->prof[j];
    return f;
}

static double field(const ModelData *m, double y) {
    double g = 0.0;
    for (int n = 0; n < N_FIELD; ++n) g += m->field_w[n] * sin(m->field_k[n] * y + m->field_phase[n]);
    return g;
}

/* Right-hand side of the mechanism for motor torques Te; fills mc. Returns 0 if the pose is valid. */
static int mechanism(const ModelData *m, const double *x, const double Te[2], Mechanism *mc, double *dx) {
    double th = x[0], r = x[1], thd = x[2], rd = x[3];
    Geometry *g = &mc->g;
    geometry(m, th, r, g);
    if (!g->ok || !isfinite(th + r + thd + rd)) return -1;
    double mh = P(m_h_kg), Lh = P(L_h_m), Ld = P(L_d_m), grav = P(gravity_m_s2);
    double md = P(m_0_kg) + P(density_kg_m3) * x[4];  /* m_d = m_0 + rho V; dm/dt terms neglected */
    double M = mh + md;
    double I = mh * (r * r - Lh * r + Lh * Lh / 3.0) + md * (r * r + Ld * r + Ld * Ld / 3.0);
    double dI = 2.0 * M * r - (mh * Lh - md * Ld);
    double sin_th = g->er_y, cos_th = -g->er_z;  /* e_r = (sin theta, -cos theta) */
    double G = grav * sin_th * (mh * (r - Lh / 2.0) + md * (r + Ld / 2.0));

    /* digging resistance: F_t along -e_theta, F_n along -e_r (the handle frame of Eq. 10) */
    double vy = rd * g->er_y + (r + Ld) * thd * g->et_y;
    double vz = rd * g->er_z + (r + Ld) * thd * g->et_z;
    double h = 0.0, Ft = 0.0;
    if (m->k > 0) {
        h = surface_height(m, g->D_y) - g->D_z;
        if (h < 0.0) h = 0.0;
    }
    if (h > 0.0) {
        double K1 = P(K1_Pa);
        if (m->b[B_resistance_field_enabled]) K1 *= 1.0 + P(resistance_field_amplitude) * field(m, g->D_y);
        Ft = K1 * P(dipper_width_m) * h * tanh(sqrt(vy * vy + vz * vz) / P(v_smooth_m_s));
    }
    double Fn = P(psi) * Ft;

    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    double kh = dh->i / dh->radius;
    mc->a_h[0] = kh * r * g->sw; mc->a_h[1] = -kh * g->cw;
    mc->a_c[0] = dc->i * dc->kappa; mc->a_c[1] = dc->i / dc->radius;
    mc->w_h = mc->a_h[0] * thd + mc->a_h[1] * rd;
    mc->w_c = mc->a_c[0] * thd + mc->a_c[1] * rd;
    /* d(a_h)/dt . q_dot from d(v_r)/dt = u_dot.E_dot + u.E_ddot; u turns at -(E_dot.n)/l_free */
    double Ey = rd * g->er_y + r * thd * g->et_y, Ez = rd * g->er_z + r * thd * g->et_z;
    double En = -g->u_z * Ey + g->u_y * Ez;
    mc->adot_qd_h = kh * (g->cw * r * thd * thd + 2.0 * g->sw * rd * thd - En * En / g->l_free);

    double Jh = dh->eta * dh->J, Jc = dc->eta * dc->J;
    double M11 = I + Jh * mc->a_h[0] * mc->a_h[0] + Jc * mc->a_c[0] * mc->a_c[0];
    double M12 = Jh * mc->a_h[0] * mc->a_h[1] + Jc * mc->a_c[0] * mc->a_c[1];
    double M22 = M + Jh * mc->a_h[1] * mc->a_h[1] + Jc * mc->a_c[1] * mc->a_c[1];
    double Th = Te[HOIST] - dh->J * mc->adot_qd_h;
    double b1 = dh->eta * mc->a_h[0] * Th + dc->eta * mc->a_c[0] * Te[CROWD] - (dI * rd * thd + G + Ft * (Ld + r));
    double b2 = dh->eta * mc->a_h[1] * Th + dc->eta * mc->a_c[1] * Te[CROWD] - (-0.5 * dI * thd * thd - M * grav * cos_th + Fn);
    double det = M11 * M22 - M12 * M12;
    mc->qdd[0] = (b1 * M22 - b2 * M12) / det;
    mc->qdd[1] = (M11 * b2 - M12 * b1) / det;
    mc->I = I; mc->dI = dI; mc->M = M; mc->m_d = md;
    mc->h = h; mc->F_t = Ft; mc->F_n = Fn; mc->vy_teeth = vy;
    if (dx) {
        dx[0] = thd; dx[1] = rd; dx[2] = mc->qdd[0]; dx[3] = mc->qdd[1];
        dx[4] = (h > 0.0 && vy > 0.0) ? P(dipper_width_m) * h * vy : 0.0;  /* 2-D Eq. 11 */
        dx[5] = Te[HOIST] * mc->w_h;
        dx[6] = Te[CROWD] * mc->w_c;
        dx[7] = Ft * (r + Ld) * thd + Fn * rd;
    }
    return isfinite(mc->qdd[0] + mc->qdd[1]) ? 0 : -1;
}

/* Motor speeds (rad/s) at state x: what the inverters' speed loops measure. */
static int motor_speeds(const ModelData *m, const double *x, double *w_h, double *w_c) {
    Geometry g;
    geometry(m, x[0], x[1], &g);
    if (!g.ok) return -1;
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    *w_h = dh->i / dh->radius * (x[1] * g.sw * x[2] - g.cw * x[3]);
    *w_c = dc->i * (dc->kappa * x[2] + x[3] / dc->radius);
    return 0;
}

/* Motor torques that hold the front end at rest (q_dot = q_ddot = 0, so F_t = 0). */
static int holding_torques(const ModelData *m, double T[2], Mechanism *mc) {
    double zero[2] = {0.0, 0.0}, xs[NX];
    memcpy(xs, m->x, sizeof xs);
    xs[2] = xs[3] = 0.0;
    if (mechanism(m, xs, zero, mc, NULL) != 0) return -1;
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    double r = xs[1], th = xs[0], mh = P(m_h_kg), Lh = P(L_h_m), Ld = P(L_d_m), grav = P(gravity_m_s2);
    double G = grav * sin(th) * (mh * (r - Lh / 2.0) + mc->m_d * (r + Ld / 2.0));
    double b1 = G, b2 = -mc->M * grav * cos(th) + mc->F_n;
    double A11 = dh->eta * mc->a_h[0], A12 = dc->eta * mc->a_c[0];
    double A21 = dh->eta * mc->a_h[1], A22 = dc->eta * mc->a_c[1];
    double det = A11 * A22 - A12 * A21;
    if (fabs(det) < 1e-12) return -1;
    T[HOIST] = (b1 * A22 - A12 * b2) / det;
    T[CROWD] = (A11 * b2 - A21 * b1) / det;
    return 0;
}

void model_prepare(ModelData *m) {
    double ab = P(boom_angle_deg) * M_PI / 180.0;
    m->dt = P(internal_step_s);
    m->O_y = P(boom_foot_y_m) + P(L_m1_m) * cos(ab);
    m->O_z = P(H_m);
    m->B_y = m->O_y + P(L_m2_m) * cos(ab);
    m->B_z = m->O_z + P(L_m2_m) * sin(ab);
    m->phi_ref = ab + M_PI / 2.0;  /* where the rope from the drum, along the boom, meets the sheave */

    int k = m->i[I_surface_k];
    if (k < 0) k = 0;
    if (k > MAX_K) k = MAX_K;  /* rejected at initialisation; clamped for outputs read before it */
    m->k = k;
    double u0 = (P(plane_x_m) - P(surface_x_c_m)) / P(surface_x_s_m);
    for (int j = 0; j < MAX_K; ++j) {
        double c = 0.0;
        for (int i = k - 1; i >= 0; --i) c = c * u0 + m->r[R_surface_beta_00 + i * MAX_K + j];
        m->prof[j] = j < k ? c : 0.0;
    }

    /* Random field on K1: a sum of N_FIELD sinusoids in the teeth's y with wavelengths from
     * 0.04 m to 0.6 m, random phases and weights; the weights sum to 1 so |field| <= 1. */
    uint64_t s = (uint64_t)m->i[I_resistance_field_seed] * 0x2545F4914F6CDD1Dull + 1u;
    double wsum = 0.0;
    for (int n = 0; n < N_FIELD; ++n) {
        double lambda = 0.04 * pow(15.0, n / (double)(N_FIELD - 1));
        m->field_k[n] = TWO_PI / lambda;
        m->field_phase[n] = TWO_PI * next_uniform(&s);
        m->field_w[n] = 0.5 + 0.5 * next_uniform(&s);
        wsum += m->field_w[n];
    }
    for (int n = 0; n < N_FIELD; ++n) m->field_w[n] /= wsum;
    m->noise_rng = (uint64_t)m->i[I_noise_seed] * 0x9E3779B97F4A7C15ull + 7u;

    for (int w = 0; w < 2; ++w) {
        Drive *d = &m->d[w];
        int o = w == HOIST ? 0 : R_crowd_rated_power_W - R_hoist_rated_power_W;  /* same layout per drive */
        const double *p = &m->r[R_hoist_rated_power_W + o];
        double power = p[0], TN = p[1], overload = p[2];
        d->i = p[3]; d->eta = p[4]; d->radius = p[5]; d->J = p[6];
        double wc = p[7], ramp = p[8], lag = p[9], filt = p[10];
        d->kappa = p[11];
        /* Speed PI on the motor-side inertia including the empty front end reflected through
         * the gear as a point mass (m_h + m_0) (r / i)^2 / eta; the motor's own J dominates. */
        double Jtot = d->J + (P(m_h_kg) + P(m_0_kg)) * (d->radius / d->i) * (d->radius / d->i) / d->eta;
        d->kp = Jtot * wc;
        d->ki = Jtot * wc * wc / 4.0;
        d->T_max = overload * TN;
        d->P_max = overload * power;
        d->a_lag = 1.0 - exp(-m->dt / lag);
        d->a_filt = filt > 0.0 ? 1.0 - exp(-m->dt / filt) : 1.0;
        d->ramp_rad_s2 = ramp * RPM;
        d->full_scale_rad_s = (w == HOIST ? P(hoist_full_scale_rpm) : P(crowd_full_scale_rpm)) * RPM;
        d->filt_mA = m->b[B_signal_4_20mA] ? 4.0 : 0.0;
        d->ref_rad_s = d->x_i = d->T_ref = d->T_e = 0.0;
        d->wire_break = 0;
    }

    /* start pose from the teeth position: the inverse kinematics of the notes */
    double dy = P(start_teeth_y_m) - m->O_y, dz = P(start_teeth_z_m) - m->O_z;
    double R = sqrt(dy * dy + dz * dz);
    memset(m->x, 0, sizeof m->x);
    m->x[0] = atan2(dy, -dz);
    m->x[1] = R - P(L_d_m);
    m->n_steps = 0;
    m->braked = 1;
    m->prev_active = 0;
    m->geometry_fault = 0;
    m->sticky = 0;
    model_outputs(m, 0);
}

static int check_range(ModelData *m, model_log_fn log, const char *name, double v, double lo, double hi, int open) {
    int bad = !isfinite(v) || ((open & 1) ? v <= lo : v < lo) || ((open & 2) ? v >= hi : v > hi);
    if (bad && log) {
        if (isfinite(hi) && isfinite(lo))
            log(m, 1, "parameter %s = %g is invalid: it must lie in %c%g, %g%c", name, v, (open & 1) ? '(' : '[', lo, hi,
                (open & 2) ? ')' : ']');
        else if (isfinite(lo))
            log(m, 1, "parameter %s = %g is invalid: it must be %s %g", name, v, (open & 1) ? ">" : ">=", lo);
        else
            log(m, 1, "parameter %s = %g is invalid: it must be a finite number", name, v);
    }
    return bad;
}

int model_initialize(ModelData *m, model_log_fn log) {
    int bad = 0;
    m->log = log;
    for (int v = 0; v < N_R; ++v)
        if (R_CAUSALITY[v] == 0) bad += check_range(m, log, R_NAME[v], m->r[v], R_LO[v], R_HI[v], R_OPEN[v]);
    for (int v = 0; v < N_I; ++v)
        if (I_CAUSALITY[v] == 0) bad += check_range(m, log, I_NAME[v], m->i[v], I_LO[v], I_HI[v], I_OPEN[v]);
    for (int v = 0; v < N_R; ++v)
        if (R_CAUSALITY[v] == 1 && !isfinite(m->r[v])) { log(m, 1, "input %s is not a finite number", R_NAME[v]); ++bad; }
    if (!(P(ne43_fault_low_mA) < P(ne43_valid_low_mA) && P(ne43_valid_low_mA) <= 4.0 &&
          P(ne43_valid_high_mA) >= 20.0 && P(ne43_fault_high_mA) > P(ne43_valid_high_mA))) {
        log(m, 1, "parameters ne43_*: need ne43_fault_low_mA < ne43_valid_low_mA <= 4 and 20 <= ne43_valid_high_mA < ne43_fault_high_mA");
        ++bad;
    }
    if (P(deadband_rpm) >= P(hoist_full_scale_rpm) || P(deadband_rpm) >= P(crowd_full_scale_rpm)) {
        log(m, 1, "parameter deadband_rpm = %g must be below both full-scale speeds", P(deadband_rpm));
        ++bad;
    }
    if (bad) return bad;
    model_prepare(m);
    Geometry g;
    geometry(m, m->x[0], m->x[1], &g);
    if (!g.ok) {
        log(m, 1, "start pose teeth (y, z) = (%g, %g) m is out of reach: handle extension r = %g m must lie in (0.02, L_h_m - 0.02) "
            "and the rope must clear the sheave", P(start_teeth_y_m), P(start_teeth_z_m), m->x[1]);
        return 1;
    }
    Mechanism mc;
    double T[2];
    if (holding_torques(m, T, &mc) != 0) {
        log(m, 1, "start pose teeth (y, z) = (%g, %g) m: the drives cannot hold the front end there", P(start_teeth_y_m), P(start_teeth_z_m));
        return 1;
    }
    return 0;
}

/* One inverter's analog input: NE43 check, scaling, smoothing, deadband. Returns the command, rad/s. */
static double analog_command(ModelData *m, int w, double mA, unsigned wb_bit, unsigned db_bit) {
    Drive *d = &m->d[w];
    double zero = 0.0;
    if (m->b[B_signal_4_20mA]) {
        zero = 4.0;
        if (!(mA >= P(ne43_fault_low_mA) && mA <= P(ne43_fault_high_mA)) && !d->wire_break) {
            d->wire_break = 1;
            if (m->log) m->log(m, 0, "t = %.3f s: %s reference %g mA outside %g..%g mA (NAMUR NE43): wire break, brakes applied",
                               (double)m->n_steps * m->dt, w == HOIST ? "hoist" : "crowd", mA, P(ne43_fault_low_mA), P(ne43_fault_high_mA));
        }
        mA = clamp(mA, P(ne43_valid_low_mA), P(ne43_valid_high_mA));
    } else {
        mA = clamp(isfinite(mA) ? mA : 0.0, 0.0, 20.0);
    }
    if (d->wire_break) m->sticky |= wb_bit;
    d->filt_mA += d->a_filt * (mA - d->filt_mA);
    double cmd = clamp((d->filt_mA - zero) / (20.0 - zero), 0.0, 1.0) * d->full_scale_rad_s;
    if (cmd < P(deadband_rpm) * RPM) {  /* [P] commands below 50 rpm do not move the motor */
        if (cmd > 1e-9) m->sticky |= db_bit;
        cmd = 0.0;
    }
    return cmd;
}

/* Ramp, speed PI with anti-windup, torque and power limit, current-loop lag. */
static void inverter(ModelData *m, int w, double cmd, double speed, unsigned tq_bit, unsigned pw_bit) {
    Drive *d = &m->d[w];
    double step = d->ramp_rad_s2 * m->dt;
    d->ref_rad_s += clamp(cmd - d->ref_rad_s, -step, step);
    double e = d->ref_rad_s - speed;
    double lim = d->T_max;
    int power_limited = 0;
    if (fabs(speed) * lim > d->P_max) { lim = d->P_max / fabs(speed); power_limited = 1; }
    double u = d->kp * e + d->x_i;
    int sat = u > lim ? 1 : (u < -lim ? -1 : 0);
    d->T_ref = sat ? sat * lim : u;
    if (sat == 0 || sat * e < 0) d->x_i += d->ki * e * m->dt;  /* conditional integration */
    d->x_i = clamp(d->x_i, -lim, lim);
    if (sat) m->sticky |= power_limited ? pw_bit : tq_bit;
    d->T_e += d->a_lag * (d->T_ref - d->T_e);
    d->T_e = clamp(d->T_e, -lim, lim);  /* the limits act on the current itself, not only its reference */
}

/* The motion left the modelled envelope: stop there with the brakes. */
static void geometry_fault(ModelData *m) {
    if (!m->geometry_fault && m->log)
        m->log(m, 0, "t = %.3f s: the motion leaves the modelled envelope at r = %.4f m, theta = %.4f rad: brakes applied",
               (double)m->n_steps * m->dt, m->x[1], m->x[0]);
    m->geometry_fault = 1;
    m->braked = 1;
    m->x[2] = m->x[3] = 0.0;
}

int model_step(ModelData *m, int n_sub) {
    double dt = m->dt, w_h = 0.0, w_c = 0.0;
    int have_speeds = 0;  /* w_h, w_c belong to m->x (measured at the end of the previous substep) */
    for (int s = 0; s < n_sub; ++s, ++m->n_steps) {
        int enable = m->b[B_enable] != 0;
        double cmd_h = analog_command(m, HOIST, m->r[R_hoist_setpoint_mA], ST_HOIST_WIRE_BREAK, ST_HOIST_DEADBAND);
        double cmd_c = analog_command(m, CROWD, m->r[R_crowd_setpoint_mA], ST_CROWD_WIRE_BREAK, ST_CROWD_DEADBAND);
        if (!enable) {  /* fault reset by removing enable */
            m->d[HOIST].wire_break = m->d[CROWD].wire_break = 0;
            m->geometry_fault = 0;
        }
        int active = enable && !m->d[HOIST].wire_break && !m->d[CROWD].wire_break && !m->geometry_fault;
        if (!active) {
            /* brakes applied: motors held at zero speed, inverters off */
            m->braked = 1;
            m->x[2] = m->x[3] = 0.0;
            for (int w = 0; w < 2; ++w) m->d[w].ref_rad_s = m->d[w].x_i = m->d[w].T_ref = m->d[w].T_e = 0.0;
            have_speeds = 0;
            continue;
        }
        Mechanism mc;
        if (m->braked) {
            /* brake release with torque proving: the integrators start at the holding torque,
             * so the front end does not sag when the brakes open */
            double T[2];
            if (holding_torques(m, T, &mc) != 0) { geometry_fault(m); continue; }
            for (int w = 0; w < 2; ++w) m->d[w].x_i = m->d[w].T_ref = m->d[w].T_e = T[w];
            m->braked = 0;
        }
        double k1[NX], k2[NX], k3[NX], k4[NX], xs[NX];
        if (!have_speeds && motor_speeds(m, m->x, &w_h, &w_c) != 0) { geometry_fault(m); continue; }
        inverter(m, HOIST, cmd_h, w_h, ST_HOIST_TORQUE_LIMIT, ST_HOIST_POWER_LIMIT);
        inverter(m, CROWD, cmd_c, w_c, ST_CROWD_TORQUE_LIMIT, ST_CROWD_POWER_LIMIT);
        double Te[2] = {m->d[HOIST].T_e, m->d[CROWD].T_e};
        Mechanism tmp;
        int bad = mechanism(m, m->x, Te, &mc, k1);
        if (!bad) {
            double Fh = m->d[HOIST].eta * m->d[HOIST].i / m->d[HOIST].radius *
                        (Te[HOIST] - m->d[HOIST].J * (mc.a_h[0] * mc.qdd[0] + mc.a_h[1] * mc.qdd[1] + mc.adot_qd_h));
            if (Fh < 0.0) m->sticky |= ST_SLACK_ROPE;
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + 0.5 * dt * k1[j];
            bad = mechanism(m, xs, Te, &tmp, k2);
        }
        if (!bad) {
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + 0.5 * dt * k2[j];
            bad = mechanism(m, xs, Te, &tmp, k3);
        }
        if (!bad) {
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + dt * k3[j];
            bad = mechanism(m, xs, Te, &tmp, k4);
        }
        if (bad) { geometry_fault(m); have_speeds = 0; continue; }
        for (int j = 0; j < NX; ++j) m->x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        /* The new pose must be valid too: the outputs (and the next substep) evaluate the
         * mechanism there, which fills nothing outside the envelope. */
        have_speeds = motor_speeds(m, m->x, &w_h, &w_c) == 0;
        if (!have_speeds) geometry_fault(m);
    }
    return 0;
}

void model_outputs(ModelData *m, int with_noise) {
    Mechanism mc;
    double Fh, Fc, Th, Tc;
    double *r = m->r;
    if (m->braked) {
        double T[2] = {0.0, 0.0};
        if (holding_torques(m, T, &mc) != 0) { T[0] = T[1] = 0.0; geometry(m, m->x[0], m->x[1], &mc.g); }
        Fh = m->d[HOIST].eta * m->d[HOIST].i * T[HOIST] / m->d[HOIST].radius;
        Fc = m->d[CROWD].eta * m->d[CROWD].i * T[CROWD] / m->d[CROWD].radius;
        Th = Tc = 0.0;  /* the brakes hold the load, the motors carry no torque */
        mc.w_h = mc.w_c = 0.0;
        mc.F_t = mc.F_n = 0.0;
        if (m->k > 0) { double h = surface_height(m, mc.g.D_y) - mc.g.D_z; mc.h = h > 0 ? h : 0.0; } else mc.h = 0.0;
    } else {
        double Te[2] = {m->d[HOIST].T_e, m->d[CROWD].T_e};
        mechanism(m, m->x, Te, &mc, NULL);
        const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
        Th = Te[HOIST]; Tc = Te[CROWD];
        Fh = dh->eta * dh->i / dh->radius * (Th - dh->J * (mc.a_h[0] * mc.qdd[0] + mc.a_h[1] * mc.qdd[1] + mc.adot_qd_h));
        Fc = dc->eta * dc->i / dc->radius * (Tc - dc->J * (mc.a_c[0] * mc.qdd[0] + mc.a_c[1] * mc.qdd[1]));
    }
    const Geometry *g = &mc.g;
    double th = m->x[0], rr = m->x[1], thd = m->x[2], rd = m->x[3];
    double nh = 0.0, nc = 0.0, nfh = 0.0, nfc = 0.0;
    if (with_noise) {
        if (P(sensor_noise_rpm) > 0.0) { nh = P(sensor_noise_rpm) * next_gauss(&m->noise_rng); nc = P(sensor_noise_rpm) * next_gauss(&m->noise_rng); }
        if (P(sensor_noise_N) > 0.0) { nfh = P(sensor_noise_N) * next_gauss(&m->noise_rng); nfc = P(sensor_noise_N) * next_gauss(&m->noise_rng); }
    }
    r[R_hoist_speed_rpm] = mc.w_h / RPM + nh;
    r[R_crowd_speed_rpm] = mc.w_c / RPM + nc;
    r[R_hoist_force_N] = Fh + nfh;
    r[R_crowd_force_N] = Fc + nfc;
    r[R_hoist_torque_Nm] = Th;
    r[R_crowd_torque_Nm] = Tc;
    r[R_hoist_power_W] = Th * mc.w_h;
    r[R_crowd_power_W] = Tc * mc.w_c;
    r[R_rope_speed_m_s] = rr * g->sw * thd - g->cw * rd;
    r[R_handle_speed_m_s] = rd;
    r[R_teeth_y_m] = g->D_y;
    r[R_teeth_z_m] = g->D_z;
    r[R_r_m] = rr;
    r[R_theta_rad] = th;
    r[R_volume_m3] = m->x[4];
    r[R_fill_factor] = m->x[4] / P(V_n_m3);
    r[R_hoist_energy_J] = m->x[5];
    r[R_crowd_energy_J] = m->x[6];
    r[R_theta_dot_rad_s] = thd;
    r[R_rope_length_m] = g->l_free > 0.0 ? rope_length(m, g) : 0.0;
    r[R_rope_angle_rad] = atan2(g->sw, g->cw);
    r[R_cut_depth_m] = mc.h;
    r[R_tangential_resistance_N] = mc.F_t;
    r[R_normal_resistance_N] = mc.F_n;
    r[R_hoist_reference_rpm] = m->d[HOIST].ref_rad_s / RPM;
    r[R_crowd_reference_rpm] = m->d[CROWD].ref_rad_s / RPM;
    {
        double mh = P(m_h_kg), Lh = P(L_h_m), Ld = P(L_d_m), md = P(m_0_kg) + P(density_kg_m3) * m->x[4];
        double I = mh * (rr * rr - Lh * rr + Lh * Lh / 3.0) + md * (rr * rr + Ld * rr + Ld * Ld / 3.0);
        r[R_kinetic_energy_J] = 0.5 * I * thd * thd + 0.5 * (mh + md) * rd * rd;
        r[R_potential_energy_J] = -P(gravity_m_s2) * cos(th) * (mh * (rr - Lh / 2.0) + md * (rr + Ld / 2.0));
    }
    r[R_resistance_work_J] = m->x[7];
    unsigned st = m->sticky;
    if (m->b[B_enable] && !m->braked) st |= ST_ENABLED;
    if (m->braked) st |= ST_BRAKED;
    if (Fh < 0.0) st |= ST_SLACK_ROPE;
    if (m->d[HOIST].wire_break) st |= ST_HOIST_WIRE_BREAK;
    if (m->d[CROWD].wire_break) st |= ST_CROWD_WIRE_BREAK;
    if (mc.h > 0.0) st |= ST_CUTTING;
    if (m->geometry_fault) st |= ST_GEOMETRY_FAULT;
    m->i[I_status_word] = (int)st;
}
