/* ShovelDrive physics: two inverter chains, two drive trains and the shovel front end with the
 * material it digs (docs/fmu.md). Every parameter is read by name through the generated value
 * references (P(name), DRV(w, name)); nothing depends on the order of the variable table.
 *
 * Mechanism: the generalised coordinates of Eq. 10, q = (theta, r). Each motor is rigidly tied
 * to the mechanism through its gear and drum or pinion, its speed a linear function of q_dot:
 *   w_h = a_h(q) . q_dot,  a_h = (i_h / r_d) (r sin(varpi), -cos(varpi))   (w_h = i_h v_r / r_d)
 *   w_c = a_c . q_dot,     a_c = i_c (kappa, 1 / r_p)                        (w_c = i_c (r_dot / r_p + kappa theta_dot))
 * The gear delivers T_out = eta_k T_g - T_f to the load (motor side), T_g = T_e - J w_dot the
 * torque the motor shaft passes on, eta_k the forward efficiency when the motor drives the load
 * and 1 / eta_back when the load drives the motor, T_f Coulomb + viscous friction. So the whole
 * machine is a 2-DOF system whose mass matrix holds the reflected motor inertias:
 *   (diag(I, M) + sum_k eta_k J_k a_k a_k^T) q_ddot
 *      = sum_k a_k (eta_k (T_k - J_k adot_k . q_dot) - T_f,k) - [I' r_dot theta_dot + G + F_t (L_d + r),
 *                                                                -I' theta_dot^2 / 2 - M g cos(theta) + F_n]
 * which is Eq. 10 with F_h = i_h T_out,h / r_d and F_c = i_c T_out,c / r_p, plus the moment
 * kappa r_p F_c of the rack force about O that Eq. 10 leaves out. The load is a uniform rod on
 * the dipper from r + s0 L_d to r + s1 L_d (s0 = 0, s1 = 1: Eq. 10's m_d = m_0 + rho V). The
 * motor torques are held over each internal step (the inverter's sampling) and the mechanism is
 * integrated with classical Runge-Kutta 4.
 */
#include <math.h>
#include <string.h>
#include "model.h"

#define TWO_PI 6.283185307179586
#define RPM (TWO_PI / 60.0)
#define DEG (M_PI / 180.0)

#define P(name) (m->r[R_##name])
/* a parameter of drive w by name: hoist_<name> or crowd_<name> */
#define DRV(w, name) ((w) == HOIST ? m->r[R_hoist_##name] : m->r[R_crowd_##name])
#define DRV_I(w, name) ((w) == HOIST ? m->i[I_hoist_##name] : m->i[I_crowd_##name])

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
    m->n_boulders = 0;
    memset(m->x, 0, sizeof m->x);
    memset(m->d, 0, sizeof m->d);
    m->braked = 1;
    m->geometry_fault = 0;
    m->sticky = 0;
    m->ao_primed = 0;
    m->comm_dt = 0.0;
}

/* Pose of the front end for (theta, r): docs/geometry.md. */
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

static double field_sum(const ModelData *m, double y) {
    double g = 0.0;
    for (int n = 0; n < N_FIELD; ++n) g += m->field_w[n] * sin(m->field_k[n] * y + m->field_phase[n]);
    return g;
}

/* The field, interpolated linearly in its 1 mm table (error below 0.3 % of A for the shortest,
 * 40 mm wavelength; a convex combination, so still |g| <= 1), or summed outside the table. */
static double field(const ModelData *m, double y) {
    double u = (y - m->field_y0) / FIELD_DY;
    if (!(u >= 0.0 && u < FIELD_TABLE - 1)) return field_sum(m, y);
    int j = (int)u;
    double f = u - j;
    return m->field_tab[j] + f * (m->field_tab[j + 1] - m->field_tab[j]);
}

/* tanh, exactly +-1 where the double tanh rounds to it (|x| > 19.5), without computing it */
static double tanh_fast(double x) { return x > 19.5 ? 1.0 : (x < -19.5 ? -1.0 : tanh(x)); }

/* x^n for x in [0, 1]: repeated products for whole n (the rig's 6), pow otherwise */
static double power_of(double x, double n) {
    if (n == floor(n) && n <= 16.0) {
        double r = 1.0;
        for (int k = 0; k < (int)n; ++k) r *= x;
        return r;
    }
    return pow(x, n);
}

/* Extra resistance of the boulders, in units of the material's: sum of smooth bumps
 * (1 - d^2/R^2)^2 inside each boulder's radius. For a seeded (buried) boulder d is its distance
 * from the teeth: the lip strikes it. A boulder the scan shows sits on the face, above the PRS
 * surface the plant cuts to, so the teeth pass beneath it; it is in the slice being cut, which
 * has to be sheared round it and broken out with it: d is its distance from the nearest point of
 * that slice at the teeth's y (from the teeth at z_lo up to the surface at z_hi). */
static double boulders(const ModelData *m, double y, double z_lo, double z_hi, int *inside) {
    double s = 0.0;
    for (int n = 0; n < m->n_boulders; ++n) {
        double R = m->boulder_r[n], bz = m->boulder_z[n];
        double zc = n < m->n_seeded_boulders ? z_lo : (bz < z_lo ? z_lo : (bz > z_hi ? z_hi : bz));
        double dy = y - m->boulder_y[n], dz = zc - bz, q = (dy * dy + dz * dz) / (R * R);
        if (q < 1.0) { s += (1.0 - q) * (1.0 - q); *inside = 1; }
    }
    return s;
}

/* Mass distribution of the front end: I(r), I'(r), the moment factor of gravity
 * S = sum m x_cg (G = g sin(theta) S, PE = -g cos(theta) S), and per kg of load
 * dI/dm and the load's centre. */
typedef struct { double I, dI, M, S, m_load, dI_dm, c_load; } Masses;

static void masses(const ModelData *m, double r, double V, Masses *ms) {
    double mh = P(m_h_kg), m0 = P(m_0_kg), Lh = P(L_h_m), Ld = P(L_d_m);
    double mL = P(density_kg_m3) * (V > 0.0 ? V : 0.0);
    double p = r + P(load_start_frac) * Ld, q = r + P(load_end_frac) * Ld;
    ms->m_load = mL;
    ms->dI_dm = (p * p + p * q + q * q) / 3.0;
    ms->c_load = 0.5 * (p + q);
    ms->M = mh + m0 + mL;
    ms->I = mh * (r * r - Lh * r + Lh * Lh / 3.0) + m0 * (r * r + Ld * r + Ld * Ld / 3.0) + mL * ms->dI_dm;
    ms->dI = mh * (2.0 * r - Lh) + m0 * (2.0 * r + Ld) + mL * (p + q);
    ms->S = mh * (r - Lh / 2.0) + m0 * (r + Ld / 2.0) + mL * ms->c_load;
}

/* Gear efficiency factor of drive d for motor power P_W = T_e w: forward when the motor drives
 * the load, 1 / eta_back when the load drives the motor, blended over +-20 W so the force stays
 * continuous through zero power. eta_back = 0: the planner's constant factor both ways. */
static double gear_factor(const Drive *d, double P_W) {
    if (d->eta_back <= 0.0) return d->eta;
    double s = 0.5 * (1.0 + tanh_fast(P_W / 20.0));
    return s * d->eta + (1.0 - s) / d->eta_back;
}

static double friction(const Drive *d, double w) {
    /* Coulomb smoothed over +-1 rad/s (10 rpm), plus viscous */
    return (d->T_coul > 0.0 ? d->T_coul * tanh_fast(w) : 0.0) + d->b_visc * w;
}

/* A disturbance input that is not a finite number counts as its neutral value, one below 0 as 0:
 * it cannot make the model invalid mid-run. */
static double disturbance(const ModelData *m, int vr, double neutral) {
    double v = m->r[vr];
    if (!isfinite(v)) return neutral;
    return v > 0.0 ? v : 0.0;
}

/* A jammed drum, gear or pinion (the inputs hoist_jam_torque_Nm, crowd_jam_torque_Nm): a load
 * torque at the motor shaft against its rotation, Coulomb-like. It is held over the internal step
 * like the friction, so its smoothing speed is wide enough for the explicit step to stay stable
 * on the motor's own inertia (dt T / (w_s J) = 0.5; the mechanism's inertia only adds to J).
 * Above the inverter's torque limit the motor stalls: it creeps at a few rad/s at most. */
static double jam_torque(const ModelData *m, int w, double speed) {
    double T = disturbance(m, w == HOIST ? R_hoist_jam_torque_Nm : R_crowd_jam_torque_Nm, 0.0);
    if (T <= 0.0) return 0.0;
    double w_s = 2.0 * T * m->dt / m->d[w].J;
    if (w_s < 1.0) w_s = 1.0;
    return T * tanh_fast(speed / w_s);
}

/* Dipper capacity: heaped while cutting (the bank closes the mouth); out of the bank it falls
 * with the handle's elevation from heaped to struck (V_n) and below that to nothing. */
static double capacity(const ModelData *m, double th, int cutting) {
    double Vn = P(V_n_m3), Vh = P(heap_factor) * Vn;
    if (cutting) return Vh;
    double el = th / DEG - 90.0, es = P(spill_elevation_deg), eh = P(heaped_elevation_deg);
    if (el >= es) return Vn + (Vh - Vn) * clamp((el - es) / (eh - es), 0.0, 1.0);
    return Vn * clamp(1.0 + (el - es) / 45.0, 0.0, 1.0);
}

/* The material's slowly varying factors, evaluated once per internal step at its start and held
 * over the Runge-Kutta stages (they change by far less than a per mille in 1 ms; the energy
 * bookkeeping stays exact because the stages use the same values): the multiplier on K1 (random
 * field, boulders, the machine law's depth and angle factors), the flow hindrance and the
 * dipper's capacity. */
typedef struct { double k_mult, hind, cap, onset, eta[2], T_f[2]; int in_boulder; } Hold;

static void material_hold(const ModelData *m, const double *x, const Geometry *gp, const double Te[2], Hold *hd) {
    Geometry g;
    if (gp) g = *gp; else geometry(m, x[X_TH], x[X_R], &g);
    /* the drive train's friction and the direction of power flow, from the motor speeds at the
     * step's start and the torques held over it (a zero-order hold, like the torques) */
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    double w[2] = {dh->i / dh->radius * (x[X_R] * g.sw * x[X_THD] - g.cw * x[X_RD]),
                   dc->i * (dc->kappa * x[X_THD] + x[X_RD] / dc->radius)};
    for (int k = 0; k < 2; ++k) {
        hd->eta[k] = gear_factor(&m->d[k], Te[k] * w[k]);
        hd->T_f[k] = friction(&m->d[k], w[k]) + jam_torque(m, k, w[k]);
    }
    double h = m->k > 0 ? surface_height(m, g.D_y) - g.D_z : 0.0;
    if (h < 0.0) h = 0.0;
    double k = 1.0;
    hd->in_boulder = 0;
    {   /* the resistance's onset with the teeth's speed, tanh(|v| / v_smooth) */
        double vr = x[X_RD], vt = (x[X_R] + P(L_d_m)) * x[X_THD];
        hd->onset = h > 0.0 ? tanh_fast(sqrt(vr * vr + vt * vt) / P(v_smooth_m_s)) : 0.0;
    }
    if (h > 0.0) {
        if (m->b[B_resistance_field_enabled]) k *= 1.0 + P(resistance_field_amplitude) * field(m, g.D_y);
        if (m->n_boulders > 0) k *= 1.0 + (P(boulder_factor) - 1.0) * boulders(m, g.D_y, g.D_z, g.D_z + h, &hd->in_boulder);
        if (m->i[I_resistance_law] != 0) {
            /* Zelenin: cutting force ~ h^1.35 (1 + 0.0075 delta), K1 the specific resistance at
             * the reference depth and cutting angle */
            double v_r = x[X_RD], v_t = (x[X_R] + P(L_d_m)) * x[X_THD];
            double delta = atan2(fabs(v_t), v_r) / DEG, c = P(resistance_angle_coeff_per_deg);
            k *= pow(h / P(resistance_reference_depth_m), P(resistance_depth_exponent) - 1.0)
                 * (1.0 + c * delta) / (1.0 + c * P(resistance_reference_angle_deg));
        }
        /* hard rock or a boulder switched on at a time (the input resistance_factor) */
        k *= disturbance(m, R_resistance_factor, 1.0);
    }
    double Vh = P(heap_factor) * P(V_n_m3), V = x[X_V] > 0.0 ? x[X_V] : 0.0, n_h = P(fill_hindrance_exponent);
    hd->hind = n_h > 0.0 ? 1.0 - power_of(clamp(V / Vh, 0.0, 1.0), n_h) : 1.0;
    hd->cap = capacity(m, x[X_TH], h > 0.0);
    hd->k_mult = k;
}

/* Right-hand side of the mechanism for motor torques Te and held material factors; fills mc.
 * Returns 0 if the pose is valid. */
static int mechanism(const ModelData *m, const double *x, const double Te[2], const Hold *hold, Mechanism *mc, double *dx,
                     const Geometry *pre) {
    double th = x[X_TH], r = x[X_R], thd = x[X_THD], rd = x[X_RD];
    Geometry *g = &mc->g;
    if (pre) *g = *pre; else geometry(m, th, r, g);  /* pre: the same pose, already evaluated */
    if (!g->ok || !isfinite(th + r + thd + rd)) return -1;
    double Ld = P(L_d_m), grav = P(gravity_m_s2), b = P(dipper_width_m), rho = P(density_kg_m3);
    Masses ms;
    masses(m, r, x[X_V], &ms);
    double sin_th = g->er_y, cos_th = -g->er_z;  /* e_r = (sin theta, -cos theta) */
    double G = grav * sin_th * ms.S;

    /* digging resistance: F_t along -e_theta, F_n along -e_r (the handle frame of Eq. 10) */
    double vy = rd * g->er_y + (r + Ld) * thd * g->et_y;
    double vz = rd * g->er_z + (r + Ld) * thd * g->et_z;
    double v = sqrt(vy * vy + vz * vz);
    double v_r = rd, v_t = (r + Ld) * thd;  /* teeth velocity along e_r and e_theta */
    double h = 0.0, Ft = 0.0;
    if (m->k > 0) {
        h = surface_height(m, g->D_y) - g->D_z;
        if (h < 0.0) h = 0.0;
    }
    if (h > 0.0) {
        /* the planner's law K1 b h, times the held field, boulder, depth and angle factors; the
         * machine law adds Reece's inertial term rho v^2 b h N_a of the material set in motion */
        Ft = P(K1_Pa) * hold->k_mult * b * h;
        if (m->i[I_resistance_law] != 0) Ft += rho * v * v * b * h * P(resistance_inertia_factor);
        Ft *= hold->onset;
    }
    double Fn = P(psi) * Ft;

    /* material: inflow with fill efficiency and hindrance, spill above the capacity */
    double dVs = (h > 0.0 && vy > 0.0) ? b * h * vy : 0.0;  /* 2-D Eq. 11 */
    double V = x[X_V] > 0.0 ? x[X_V] : 0.0;
    double dV_in = P(fill_efficiency) * dVs * hold->hind, dV_spill = 0.0;
    if (P(spill_time_s) > 0.0 && V > hold->cap) dV_spill = (V - hold->cap) / P(spill_time_s);
    int in_boulder = hold->in_boulder;

    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    double kh = dh->i / dh->radius;
    mc->a_h[0] = kh * r * g->sw; mc->a_h[1] = -kh * g->cw;
    mc->a_c[0] = dc->i * dc->kappa; mc->a_c[1] = dc->i / dc->radius;
    double w_h = mc->a_h[0] * thd + mc->a_h[1] * rd;
    double w_c = mc->a_c[0] * thd + mc->a_c[1] * rd;
    /* d(a_h)/dt . q_dot from d(v_r)/dt = u_dot.E_dot + u.E_ddot; u turns at -(E_dot.n)/l_free */
    double Ey = rd * g->er_y + r * thd * g->et_y, Ez = rd * g->er_z + r * thd * g->et_z;
    double En = -g->u_z * Ey + g->u_y * Ez;
    mc->adot_qd_h = kh * (g->cw * r * thd * thd + 2.0 * g->sw * rd * thd - En * En / g->l_free);

    double eh = hold->eta[HOIST], ec = hold->eta[CROWD], Tfh = hold->T_f[HOIST], Tfc = hold->T_f[CROWD];
    double Jh = eh * dh->J, Jc = ec * dc->J;
    double M11 = ms.I + Jh * mc->a_h[0] * mc->a_h[0] + Jc * mc->a_c[0] * mc->a_c[0];
    double M12 = Jh * mc->a_h[0] * mc->a_h[1] + Jc * mc->a_c[0] * mc->a_c[1];
    double M22 = ms.M + Jh * mc->a_h[1] * mc->a_h[1] + Jc * mc->a_c[1] * mc->a_c[1];
    double Qh = eh * (Te[HOIST] - dh->J * mc->adot_qd_h) - Tfh, Qc = ec * Te[CROWD] - Tfc;
    double b1 = mc->a_h[0] * Qh + mc->a_c[0] * Qc - (ms.dI * rd * thd + G + Ft * (Ld + r));
    double b2 = mc->a_h[1] * Qh + mc->a_c[1] * Qc - (-0.5 * ms.dI * thd * thd - ms.M * grav * cos_th + Fn);
    double det = M11 * M22 - M12 * M12;
    mc->qdd[0] = (b1 * M22 - b2 * M12) / det;
    mc->qdd[1] = (M11 * b2 - M12 * b1) / det;
    double wdot_h = mc->a_h[0] * mc->qdd[0] + mc->a_h[1] * mc->qdd[1] + mc->adot_qd_h;
    double wdot_c = mc->a_c[0] * mc->qdd[0] + mc->a_c[1] * mc->qdd[1];
    double Tg_h = Te[HOIST] - dh->J * wdot_h, Tg_c = Te[CROWD] - dc->J * wdot_c;
    mc->T_out[HOIST] = eh * Tg_h - Tfh;
    mc->T_out[CROWD] = ec * Tg_c - Tfc;
    mc->F_h = kh * mc->T_out[HOIST];
    mc->F_c = dc->i / dc->radius * mc->T_out[CROWD];
    mc->w[HOIST] = w_h; mc->w[CROWD] = w_c;
    mc->I = ms.I; mc->dI = ms.dI; mc->M = ms.M; mc->m_load = ms.m_load;
    mc->h = h; mc->F_t = Ft; mc->F_n = Fn; mc->vy_teeth = vy;
    mc->cut_angle_deg = dx ? 0.0 : atan2(fabs(v_t), v_r) / DEG;  /* an output only; the law uses the held angle */
    mc->dV_in = dV_in; mc->dV_spill = dV_spill; mc->in_boulder = in_boulder;
    if (dx) {
        double v_rope = r * g->sw * thd - g->cw * rd;
        double dm = rho * (dV_in - dV_spill);
        dx[X_TH] = thd; dx[X_R] = rd; dx[X_THD] = mc->qdd[0]; dx[X_RD] = mc->qdd[1];
        dx[X_V] = dV_in - dV_spill;
        dx[X_EH] = mc->F_h * v_rope;
        dx[X_EC] = mc->F_c * rd;
        dx[X_WRES] = Ft * (r + Ld) * thd + Fn * rd;
        dx[X_SH_H] = Te[HOIST] * w_h;
        dx[X_SH_C] = Te[CROWD] * w_c;
        dx[X_LOSS_H] = (Tg_h - mc->T_out[HOIST]) * w_h;
        dx[X_LOSS_C] = (Tg_c - mc->T_out[CROWD]) * w_c;
        /* the kinetic and potential energy the material has as it enters (or leaves) the dipper:
         * the terms of d(KE + PE)/dt that the mass change makes, not the drives */
        dx[X_EMAT] = dm * (0.5 * (ms.dI_dm * thd * thd + rd * rd) - grav * cos_th * ms.c_load);
        dx[X_VSWEPT] = dVs;
        dx[X_VSPILL] = dV_spill;
        dx[X_WRACK] = mc->T_out[CROWD] * w_c - mc->F_c * rd;
        dx[X_PHI_H] = w_h;
        dx[X_PHI_C] = w_c;
        /* motor losses: copper ~ torque^2 (3/4 of the rated losses), iron ~ speed (1/4) */
        for (int w = 0; w < 2; ++w) {
            const Drive *d = &m->d[w];
            double T = Te[w], ww = w == HOIST ? w_h : w_c, tq = T / d->T_N;
            dx[w == HOIST ? X_EL_H : X_EL_C] = T * ww + d->P_loss_N * (0.75 * tq * tq + 0.25 * fabs(ww) / d->w_N);
        }
    }
    return isfinite(mc->qdd[0] + mc->qdd[1]) ? 0 : -1;
}

/* Motor speeds (rad/s) at state x: what the inverters' speed loops measure. */
static int motor_speeds(const ModelData *m, const double *x, double *w_h, double *w_c, Geometry *gout) {
    Geometry g;
    geometry(m, x[X_TH], x[X_R], &g);
    if (gout) *gout = g;
    if (!g.ok) return -1;
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    *w_h = dh->i / dh->radius * (x[X_R] * g.sw * x[X_THD] - g.cw * x[X_RD]);
    *w_c = dc->i * (dc->kappa * x[X_THD] + x[X_RD] / dc->radius);
    return 0;
}

/* Motor torques that hold the front end at rest (q_dot = q_ddot = 0, so F_t = 0). */
static int holding_torques(const ModelData *m, double T[2], Mechanism *mc) {
    double zero[2] = {0.0, 0.0}, xs[NX];
    memcpy(xs, m->x, sizeof xs);
    xs[X_THD] = xs[X_RD] = 0.0;
    Hold hold;
    material_hold(m, xs, NULL, zero, &hold);
    if (mechanism(m, xs, zero, &hold, mc, NULL, NULL) != 0) return -1;
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    Masses ms;
    masses(m, xs[X_R], xs[X_V], &ms);
    double th = xs[X_TH], grav = P(gravity_m_s2);
    double b1 = grav * sin(th) * ms.S, b2 = -ms.M * grav * cos(th) + mc->F_n;
    double eh = gear_factor(dh, 0.0), ec = gear_factor(dc, 0.0);
    double A11 = eh * mc->a_h[0], A12 = ec * mc->a_c[0];
    double A21 = eh * mc->a_h[1], A22 = ec * mc->a_c[1];
    double det = A11 * A22 - A12 * A21;
    if (fabs(det) < 1e-12) return -1;
    T[HOIST] = (b1 * A22 - A12 * b2) / det;
    T[CROWD] = (A11 * b2 - A21 * b1) / det;
    return 0;
}

static void prepare_drive(ModelData *m, int w) {
    Drive *d = &m->d[w];
    d->i = DRV(w, gear_ratio);
    d->eta = DRV(w, efficiency);
    d->eta_back = DRV(w, backdriven_efficiency);
    d->radius = DRV(w, radius_m);
    d->J = DRV(w, inertia_kgm2);
    d->kappa = DRV(w, theta_coupling);
    d->T_N = DRV(w, rated_torque_Nm);
    d->w_N = DRV(w, rated_power_W) / d->T_N;
    d->P_loss_N = DRV(w, rated_power_W) * (1.0 / DRV(w, motor_efficiency) - 1.0);
    d->T_coul = DRV(w, coulomb_friction_Nm);
    d->b_visc = DRV(w, viscous_friction_Nms);
    double wc = DRV(w, speed_loop_bandwidth_rad_s), filt = DRV(w, analog_filter_s);
    /* Speed PI on the motor-side inertia including the empty front end reflected through
     * the gear as a point mass (m_h + m_0) (r / i)^2 / eta; the motor's own J dominates. */
    double Jtot = d->J + (P(m_h_kg) + P(m_0_kg)) * (d->radius / d->i) * (d->radius / d->i) / d->eta;
    d->kp = Jtot * wc;
    d->ki = Jtot * wc * wc / 4.0;
    d->T_max = DRV(w, overload) * d->T_N;
    d->P_max = DRV(w, power_limit_W) > 0.0 ? DRV(w, power_limit_W) : DRV(w, overload) * DRV(w, rated_power_W);
    d->a_lag = 1.0 - exp(-m->dt / DRV(w, current_lag_s));
    d->a_filt = filt > 0.0 ? 1.0 - exp(-m->dt / filt) : 1.0;
    d->ramp_rad_s2 = DRV(w, ramp_rpm_s) * RPM;
    d->full_scale_rad_s = (w == HOIST ? P(hoist_full_scale_rpm) : P(crowd_full_scale_rpm)) * RPM;
    int ppr = DRV_I(w, encoder_ppr);
    d->enc_counts_per_rad = ppr > 0 ? 4.0 * ppr / TWO_PI : 0.0;
    d->enc_prev = 0.0;
    d->filt_mA = m->b[B_signal_4_20mA] ? 4.0 : 0.0;
    d->ref_rad_s = d->x_i = d->T_ref = d->T_e = 0.0;
    d->wire_break = 0;
}

void model_prepare(ModelData *m) {
    double ab = P(boom_angle_deg) * DEG;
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
    m->field_y0 = P(start_teeth_y_m) - 1.0;
    for (int j = 0; j < FIELD_TABLE; ++j) m->field_tab[j] = field_sum(m, m->field_y0 + j * FIELD_DY);

    /* Boulders in the dig plane: y uniform in [boulder_y_min_m, boulder_y_max_m], centres from
     * one radius to boulder_depth_m below the surface (seeded). */
    uint64_t sb = (uint64_t)m->i[I_boulder_seed] * 0xD1B54A32D192ED03ull + 5u;
    int nb = m->i[I_boulder_count];
    m->n_boulders = m->k > 0 ? (nb < 0 ? 0 : (nb > MAX_SEEDED_BOULDERS ? MAX_SEEDED_BOULDERS : nb)) : 0;
    for (int n = 0; n < m->n_boulders; ++n) {
        m->boulder_r[n] = P(boulder_radius_m);
        double y = P(boulder_y_min_m) + (P(boulder_y_max_m) - P(boulder_y_min_m)) * next_uniform(&sb);
        double depth = P(boulder_radius_m) + (P(boulder_depth_m) - P(boulder_radius_m)) * next_uniform(&sb);
        m->boulder_y[n] = y;
        m->boulder_z[n] = surface_height(m, y) - (depth > 0.0 ? depth : 0.0);
    }
    m->n_seeded_boulders = m->n_boulders;
    /* and the boulders the scan shows (radius 0: boulder_radius_m) */
    int ns = m->k > 0 ? m->i[I_scan_boulder_count] : 0;
    static const int scan_y[] = R_SCAN_BOULDER_Y_VRS, scan_z[] = R_SCAN_BOULDER_Z_VRS, scan_r[] = R_SCAN_BOULDER_RADIUS_VRS;
    for (int n = 0; n < ns && n < MAX_SCAN_BOULDERS; ++n, ++m->n_boulders) {
        m->boulder_y[m->n_boulders] = m->r[scan_y[n]];
        m->boulder_z[m->n_boulders] = m->r[scan_z[n]];
        m->boulder_r[m->n_boulders] = m->r[scan_r[n]] > 0.0 ? m->r[scan_r[n]] : P(boulder_radius_m);
    }
    /* what the plant has, as outputs (fixed from here on) */
    static const int out_y[] = R_BOULDER_Y_VRS, out_z[] = R_BOULDER_Z_VRS, out_r[] = R_BOULDER_RADIUS_VRS;
    for (int n = 0; n < MAX_BOULDERS; ++n) {
        int has = n < m->n_boulders;
        m->r[out_y[n]] = has ? m->boulder_y[n] : 0.0;
        m->r[out_z[n]] = has ? m->boulder_z[n] : 0.0;
        m->r[out_r[n]] = has ? m->boulder_r[n] : 0.0;
    }
    m->i[I_boulder_total] = m->n_boulders;
    m->i[I_boulder_seeded] = m->n_seeded_boulders;
    m->noise_rng = (uint64_t)m->i[I_noise_seed] * 0x9E3779B97F4A7C15ull + 7u;

    prepare_drive(m, HOIST);
    prepare_drive(m, CROWD);
    int nd = (int)floor(P(analog_output_delay_s) / m->dt + 0.5);
    m->ao_delay = nd < 0 ? 0 : (nd >= AO_DELAY_MAX ? AO_DELAY_MAX - 1 : nd);
    m->ao_head = 0;
    m->ao_primed = 0;

    /* start pose from the teeth position: docs/geometry.md */
    double dy = P(start_teeth_y_m) - m->O_y, dz = P(start_teeth_z_m) - m->O_z;
    double R = sqrt(dy * dy + dz * dz);
    memset(m->x, 0, sizeof m->x);
    m->x[X_TH] = atan2(dy, -dz);
    m->x[X_R] = R - P(L_d_m);
    m->n_steps = 0;
    m->comm_dt = 0.0;
    m->braked = 1;
    m->prev_active = 0;
    m->geometry_fault = 0;
    m->sticky = 0;
    model_outputs(m, 0);
}

static int check_range(ModelData *m, const char *name, double v, double lo, double hi, int open) {
    int bad = !isfinite(v) || ((open & 1) ? v <= lo : v < lo) || ((open & 2) ? v >= hi : v > hi);
    if (bad) {
        if (isfinite(hi) && isfinite(lo))
            model_log(m, 1, "parameter %s = %g is invalid: it must lie in %c%g, %g%c", name, v, (open & 1) ? '(' : '[', lo, hi,
                      (open & 2) ? ')' : ']');
        else if (isfinite(lo))
            model_log(m, 1, "parameter %s = %g is invalid: it must be %s %g", name, v, (open & 1) ? ">" : ">=", lo);
        else
            model_log(m, 1, "parameter %s = %g is invalid: it must be a finite number", name, v);
    }
    return bad;
}

int model_initialize(ModelData *m) {
    int bad = 0;
    for (int v = 0; v < N_R; ++v)
        if (R_CAUSALITY[v] == 0) bad += check_range(m, R_NAME[v], m->r[v], R_LO[v], R_HI[v], R_OPEN[v]);
    for (int v = 0; v < N_I; ++v)
        if (I_CAUSALITY[v] == 0) bad += check_range(m, I_NAME[v], m->i[v], I_LO[v], I_HI[v], I_OPEN[v]);
    for (int v = 0; v < N_R; ++v)
        if (R_CAUSALITY[v] == 1 && !isfinite(m->r[v])) { model_log(m, 1, "input %s is not a finite number", R_NAME[v]); ++bad; }
    if (!(P(ne43_fault_low_mA) < P(ne43_valid_low_mA) && P(ne43_valid_low_mA) <= 4.0 &&
          P(ne43_valid_high_mA) >= 20.0 && P(ne43_fault_high_mA) > P(ne43_valid_high_mA))) {
        model_log(m, 1, "parameters ne43_*: need ne43_fault_low_mA < ne43_valid_low_mA <= 4 and 20 <= ne43_valid_high_mA < ne43_fault_high_mA");
        ++bad;
    }
    if (P(deadband_rpm) >= P(hoist_full_scale_rpm) || P(deadband_rpm) >= P(crowd_full_scale_rpm)) {
        model_log(m, 1, "parameter deadband_rpm = %g must be below both full-scale speeds", P(deadband_rpm));
        ++bad;
    }
    if (!(P(load_start_frac) < P(load_end_frac))) {
        model_log(m, 1, "parameters load_start_frac = %g, load_end_frac = %g: the start must be below the end",
                  P(load_start_frac), P(load_end_frac));
        ++bad;
    }
    if (!(P(spill_elevation_deg) < P(heaped_elevation_deg))) {
        model_log(m, 1, "parameters spill_elevation_deg = %g, heaped_elevation_deg = %g: the spill elevation must be below",
                  P(spill_elevation_deg), P(heaped_elevation_deg));
        ++bad;
    }
    if (P(analog_output_delay_s) / P(internal_step_s) > AO_DELAY_MAX - 1) {
        model_log(m, 1, "parameter analog_output_delay_s = %g is more than %d internal steps of %g s",
                  P(analog_output_delay_s), AO_DELAY_MAX - 1, P(internal_step_s));
        ++bad;
    }
    if (bad) return bad;
    model_prepare(m);
    Geometry g;
    geometry(m, m->x[X_TH], m->x[X_R], &g);
    if (!g.ok) {
        model_log(m, 1, "start pose teeth (y, z) = (%g, %g) m is out of reach: handle extension r = %g m must lie in (0.02, L_h_m - 0.02) "
                  "and the rope must clear the sheave", P(start_teeth_y_m), P(start_teeth_z_m), m->x[X_R]);
        return 1;
    }
    Mechanism mc;
    double T[2];
    if (holding_torques(m, T, &mc) != 0) {
        model_log(m, 1, "start pose teeth (y, z) = (%g, %g) m: the drives cannot hold the front end there", P(start_teeth_y_m), P(start_teeth_z_m));
        return 1;
    }
    return 0;
}

/* The PLC analog outputs' update delay: the references reach the inverters ao_delay internal
 * steps late (a delay line per drive). */
static void delayed_references(ModelData *m, double mA[2]) {
    double in[2] = {m->r[R_hoist_setpoint_mA], m->r[R_crowd_setpoint_mA]};
    if (!m->ao_primed) {  /* before the first step the outputs held the first reference */
        for (int w = 0; w < 2; ++w)
            for (int j = 0; j < AO_DELAY_MAX; ++j) m->ao_buf[w][j] = in[w];
        m->ao_primed = 1;
    }
    int out = (m->ao_head - m->ao_delay + AO_DELAY_MAX) % AO_DELAY_MAX;
    for (int w = 0; w < 2; ++w) {
        m->ao_buf[w][m->ao_head] = in[w];
        mA[w] = m->ao_buf[w][out];
    }
    m->ao_head = (m->ao_head + 1) % AO_DELAY_MAX;
}

/* One inverter's analog input: NE43 check, ADC quantisation, smoothing, scaling, deadband.
 * Returns the command, rad/s. */
static double analog_command(ModelData *m, int w, double mA, unsigned wb_bit, unsigned db_bit) {
    Drive *d = &m->d[w];
    double zero = 0.0;
    if (m->b[B_signal_4_20mA]) {
        zero = 4.0;
        if (!(mA >= P(ne43_fault_low_mA) && mA <= P(ne43_fault_high_mA)) && !d->wire_break) {
            d->wire_break = 1;
            model_log(m, 0, "t = %.3f s: %s reference %g mA outside %g..%g mA (NAMUR NE43): wire break, brakes applied",
                      (double)m->n_steps * m->dt, w == HOIST ? "hoist" : "crowd", mA, P(ne43_fault_low_mA), P(ne43_fault_high_mA));
        }
        mA = clamp(mA, P(ne43_valid_low_mA), P(ne43_valid_high_mA));
    } else {
        mA = clamp(isfinite(mA) ? mA : 0.0, 0.0, 20.0);
    }
    if (d->wire_break) m->sticky |= wb_bit;
    int bits = m->i[I_inverter_adc_bits];
    if (bits > 0) {  /* the ADC's steps over 0-20 mA */
        double q = 20.0 / (double)(1u << bits);
        mA = floor(mA / q + 0.5) * q;
    }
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
    if (!m->geometry_fault)
        model_log(m, 0, "t = %.3f s: the motion leaves the modelled envelope at r = %.4f m, theta = %.4f rad: brakes applied",
                  (double)m->n_steps * m->dt, m->x[X_R], m->x[X_TH]);
    m->geometry_fault = 1;
    m->braked = 1;
    m->x[X_THD] = m->x[X_RD] = 0.0;
}

int model_step(ModelData *m, int n_sub) {
    double dt = m->dt, w_h = 0.0, w_c = 0.0;
    Geometry g0;          /* the pose of m->x, with the speeds */
    int have_speeds = 0;  /* w_h, w_c, g0 belong to m->x (measured at the end of the previous substep) */
    for (int s = 0; s < n_sub; ++s, ++m->n_steps) {
        int enable = m->b[B_enable] != 0;
        double mA[2];
        delayed_references(m, mA);
        double cmd_h = analog_command(m, HOIST, mA[HOIST], ST_HOIST_WIRE_BREAK, ST_HOIST_DEADBAND);
        double cmd_c = analog_command(m, CROWD, mA[CROWD], ST_CROWD_WIRE_BREAK, ST_CROWD_DEADBAND);
        if (!enable) {  /* fault reset by removing enable */
            m->d[HOIST].wire_break = m->d[CROWD].wire_break = 0;
            m->geometry_fault = 0;
        }
        int active = enable && !m->d[HOIST].wire_break && !m->d[CROWD].wire_break && !m->geometry_fault;
        if (!active) {
            /* brakes applied: motors held at zero speed, inverters off */
            m->braked = 1;
            m->x[X_THD] = m->x[X_RD] = 0.0;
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
        if (!have_speeds && motor_speeds(m, m->x, &w_h, &w_c, &g0) != 0) { geometry_fault(m); continue; }
        inverter(m, HOIST, cmd_h, w_h, ST_HOIST_TORQUE_LIMIT, ST_HOIST_POWER_LIMIT);
        inverter(m, CROWD, cmd_c, w_c, ST_CROWD_TORQUE_LIMIT, ST_CROWD_POWER_LIMIT);
        double Te[2] = {m->d[HOIST].T_e, m->d[CROWD].T_e};
        Mechanism tmp;
        Hold hold;
        material_hold(m, m->x, &g0, Te, &hold);
        int bad = mechanism(m, m->x, Te, &hold, &mc, k1, &g0);
        if (!bad) {
            if (mc.F_h < 0.0) m->sticky |= ST_SLACK_ROPE;
            if (mc.dV_spill > 0.0) m->sticky |= ST_SPILLING;
            if (mc.in_boulder) m->sticky |= ST_BOULDER;
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + 0.5 * dt * k1[j];
            bad = mechanism(m, xs, Te, &hold, &tmp, k2, NULL);
        }
        if (!bad) {
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + 0.5 * dt * k2[j];
            bad = mechanism(m, xs, Te, &hold, &tmp, k3, NULL);
        }
        if (!bad) {
            for (int j = 0; j < NX; ++j) xs[j] = m->x[j] + dt * k3[j];
            bad = mechanism(m, xs, Te, &hold, &tmp, k4, NULL);
        }
        if (bad) { geometry_fault(m); have_speeds = 0; continue; }
        for (int j = 0; j < NX; ++j) m->x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        /* The new pose must be valid too: the outputs (and the next substep) evaluate the
         * mechanism there, which fills nothing outside the envelope. */
        have_speeds = motor_speeds(m, m->x, &w_h, &w_c, &g0) == 0;
        if (!have_speeds) geometry_fault(m);
    }
    return 0;
}

/* The speed the bench reads: the encoder's count difference over the last communication step
 * (x4 decoding), or the exact motor speed without an encoder. Advances the encoder. */
static double measured_speed(ModelData *m, int w, double exact_rad_s, int advance) {
    Drive *d = &m->d[w];
    if (d->enc_counts_per_rad <= 0.0 || m->comm_dt <= 0.0) return exact_rad_s;
    double counts = floor(m->x[w == HOIST ? X_PHI_H : X_PHI_C] * d->enc_counts_per_rad);
    double speed = (counts - d->enc_prev) / d->enc_counts_per_rad / m->comm_dt;
    if (advance) d->enc_prev = counts;
    return speed;
}

void model_outputs(ModelData *m, int with_noise) {
    Mechanism mc;
    double Fh, Fc, Th, Tc, Fh_est, Fc_est;
    double *r = m->r;
    const Drive *dh = &m->d[HOIST], *dc = &m->d[CROWD];
    if (m->braked) {
        double T[2] = {0.0, 0.0};
        if (holding_torques(m, T, &mc) != 0) { T[0] = T[1] = 0.0; geometry(m, m->x[X_TH], m->x[X_R], &mc.g); }
        Fh = gear_factor(dh, 0.0) * dh->i * T[HOIST] / dh->radius;
        Fc = gear_factor(dc, 0.0) * dc->i * T[CROWD] / dc->radius;
        Th = Tc = 0.0;  /* the brakes hold the load, the motors carry no torque */
        Fh_est = Fh; Fc_est = Fc;  /* a braked inverter estimates nothing: the bench reads the hold */
        mc.w[HOIST] = mc.w[CROWD] = 0.0;
        mc.F_t = mc.F_n = 0.0;
        mc.cut_angle_deg = 0.0;
        if (m->k > 0) { double h = surface_height(m, mc.g.D_y) - mc.g.D_z; mc.h = h > 0 ? h : 0.0; } else mc.h = 0.0;
    } else {
        double Te[2] = {dh->T_e, dc->T_e};
        Hold hold;
        material_hold(m, m->x, NULL, Te, &hold);
        mechanism(m, m->x, Te, &hold, &mc, NULL, NULL);
        Th = Te[HOIST]; Tc = Te[CROWD];
        Fh = mc.F_h;
        Fc = mc.F_c;
        /* the inverter's torque estimate through the nominal gear: no friction, no inertia */
        Fh_est = dh->eta * dh->i / dh->radius * Th;
        Fc_est = dc->eta * dc->i / dc->radius * Tc;
    }
    const Geometry *g = &mc.g;
    double th = m->x[X_TH], rr = m->x[X_R], thd = m->x[X_THD], rd = m->x[X_RD];
    double nh = 0.0, nc = 0.0, nfh = 0.0, nfc = 0.0;
    if (with_noise) {
        if (P(sensor_noise_rpm) > 0.0) { nh = P(sensor_noise_rpm) * next_gauss(&m->noise_rng); nc = P(sensor_noise_rpm) * next_gauss(&m->noise_rng); }
        if (P(sensor_noise_N) > 0.0) { nfh = P(sensor_noise_N) * next_gauss(&m->noise_rng); nfc = P(sensor_noise_N) * next_gauss(&m->noise_rng); }
    }
    int torque_based = m->i[I_force_measurement] == 1;
    r[R_hoist_speed_rpm] = measured_speed(m, HOIST, mc.w[HOIST], with_noise) / RPM + nh;
    r[R_crowd_speed_rpm] = measured_speed(m, CROWD, mc.w[CROWD], with_noise) / RPM + nc;
    r[R_hoist_force_N] = (torque_based ? Fh_est : Fh) + nfh;
    r[R_crowd_force_N] = (torque_based ? Fc_est : Fc) + nfc;
    r[R_hoist_load_cell_N] = Fh;
    r[R_crowd_load_cell_N] = Fc;
    r[R_hoist_torque_Nm] = Th;
    r[R_crowd_torque_Nm] = Tc;
    r[R_hoist_power_W] = Th * mc.w[HOIST];
    r[R_crowd_power_W] = Tc * mc.w[CROWD];
    r[R_rope_speed_m_s] = rr * g->sw * thd - g->cw * rd;
    r[R_handle_speed_m_s] = rd;
    r[R_teeth_y_m] = g->D_y;
    r[R_teeth_z_m] = g->D_z;
    r[R_r_m] = rr;
    r[R_theta_rad] = th;
    r[R_volume_m3] = m->x[X_V];
    r[R_fill_factor] = m->x[X_V] / P(V_n_m3);
    r[R_hoist_energy_J] = m->x[X_EH];
    r[R_crowd_energy_J] = m->x[X_EC];
    r[R_theta_dot_rad_s] = thd;
    r[R_rope_length_m] = g->l_free > 0.0 ? rope_length(m, g) : 0.0;
    r[R_rope_angle_rad] = atan2(g->sw, g->cw);
    r[R_cut_depth_m] = mc.h;
    r[R_tangential_resistance_N] = mc.F_t;
    r[R_normal_resistance_N] = mc.F_n;
    r[R_hoist_reference_rpm] = dh->ref_rad_s / RPM;
    r[R_crowd_reference_rpm] = dc->ref_rad_s / RPM;
    {
        Masses ms;
        masses(m, rr, m->x[X_V], &ms);
        r[R_kinetic_energy_J] = 0.5 * ms.I * thd * thd + 0.5 * ms.M * rd * rd;
        r[R_potential_energy_J] = -P(gravity_m_s2) * cos(th) * ms.S;
        r[R_load_mass_kg] = ms.m_load;
    }
    r[R_resistance_work_J] = m->x[X_WRES];
    r[R_hoist_shaft_energy_J] = m->x[X_SH_H];
    r[R_crowd_shaft_energy_J] = m->x[X_SH_C];
    r[R_hoist_electrical_energy_J] = m->x[X_EL_H];
    r[R_crowd_electrical_energy_J] = m->x[X_EL_C];
    r[R_hoist_gear_loss_J] = m->x[X_LOSS_H];
    r[R_crowd_gear_loss_J] = m->x[X_LOSS_C];
    r[R_crowd_rack_moment_work_J] = m->x[X_WRACK];
    r[R_motor_kinetic_energy_J] = 0.5 * (dh->J * mc.w[HOIST] * mc.w[HOIST] + dc->J * mc.w[CROWD] * mc.w[CROWD]);
    r[R_material_energy_J] = m->x[X_EMAT];
    r[R_swept_volume_m3] = m->x[X_VSWEPT];
    r[R_spilled_volume_m3] = m->x[X_VSPILL];
    r[R_cutting_angle_deg] = mc.cut_angle_deg;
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
