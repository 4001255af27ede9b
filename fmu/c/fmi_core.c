/* The FMI logic shared by the FMI 2.0 and 3.0 shims of ShovelDrive (fmi_core.h). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include "fmi_core.h"

static void vlog(ModelData *m, int status, const char *category, const char *fmt, va_list ap) {
    if (!m->emit) return;
    if (status < ST_ERROR && !m->logging_on) return;  /* errors are always reported */
    char buf[1024];
    vsnprintf(buf, sizeof buf, fmt, ap);
    m->emit(m, status, category, buf);
}

void model_log(ModelData *m, int is_error, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(m, is_error ? ST_ERROR : ST_OK, is_error ? "logStatusError" : "logEvents", fmt, ap);
    va_end(ap);
}

void core_log_error(ModelData *m, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(m, ST_ERROR, "logStatusError", fmt, ap);
    va_end(ap);
}

int core_allowed(ModelData *m, const char *fn, int mask) {
    if (!m) return 0;
    if (m->state & mask) return 1;
    core_log_error(m, "%s: not allowed in the current state (bad call sequence)", fn);
    return 0;
}

int core_unsupported(ModelData *m, const char *fn) {
    if (m) core_log_error(m, "%s is not supported by ShovelDrive", fn);
    return ST_ERROR;
}

void core_instantiated(ModelData *m, int logging_on) {
    m->logging_on = logging_on != 0;
    model_reset(m);
    m->state = S_INSTANTIATED;
}

int core_set_logging(ModelData *m, const char *fn, int on) {
    if (!core_allowed(m, fn, S_ANY_LIVE)) return ST_ERROR;
    m->logging_on = on != 0;
    return ST_OK;
}

int core_start_time(ModelData *m, const char *fn, double start_time) {
    if (start_time != 0.0) {
        core_log_error(m, "%s: startTime must be 0 (got %g)", fn, start_time);
        return ST_ERROR;
    }
    return ST_OK;
}

int core_enter_init(ModelData *m, const char *fn) {
    if (!core_allowed(m, fn, S_INSTANTIATED)) return ST_ERROR;
    m->state = S_INIT;
    return ST_OK;
}

int core_exit_init(ModelData *m, const char *fn) {
    if (!core_allowed(m, fn, S_INIT)) return ST_ERROR;
    if (model_initialize(m) != 0) {
        core_log_error(m, "%s: invalid parameters, see the messages above", fn);
        m->state = S_ERROR;
        return ST_ERROR;
    }
    m->state = S_STEP;
    return ST_OK;
}

int core_terminate(ModelData *m, const char *fn) {
    if (!core_allowed(m, fn, S_STEP | S_ERROR)) return ST_ERROR;
    m->state = S_TERMINATED;
    return ST_OK;
}

int core_reset(ModelData *m, const char *fn) {
    if (!core_allowed(m, fn, S_ANY_LIVE)) return ST_ERROR;
    model_reset(m);
    m->state = S_INSTANTIATED;
    return ST_OK;
}

double core_time(const ModelData *m) { return (double)m->n_steps * m->dt; }

/* May variable `name` of causality `causality` be set now? Parameters are fixed: before the end
 * of initialisation only; inputs also while stepping. Outputs never. */
static int settable(ModelData *m, const char *fn, const char *name, unsigned char causality) {
    if (causality == 2) { core_log_error(m, "%s: %s is an output and cannot be set", fn, name); return 0; }
    if (causality == 0 && !(m->state & (S_INSTANTIATED | S_INIT))) {
        core_log_error(m, "%s: parameter %s is fixed and can only be set before initialisation ends", fn, name);
        return 0;
    }
    return 1;
}

static int unknown(ModelData *m, const char *fn, unsigned vr) {
    core_log_error(m, "%s: unknown value reference %u", fn, vr);
    return ST_ERROR;
}

int core_get_real(ModelData *m, const char *fn, const unsigned *vr, size_t n, double *v, unsigned time_vr) {
    if (!core_allowed(m, fn, GET_ALLOWED)) return ST_ERROR;
    if (n > 0 && (!vr || !v)) return ST_ERROR;
    if (m->state == S_INIT) model_prepare(m);  /* initial values of the calculated outputs */
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] == time_vr) { v[k] = core_time(m); continue; }
        if (vr[k] >= N_R) return unknown(m, fn, vr[k]);
        v[k] = m->r[vr[k]];
    }
    return ST_OK;
}

int core_set_real(ModelData *m, const char *fn, const unsigned *vr, size_t n, const double *v) {
    if (!core_allowed(m, fn, SET_ALLOWED)) return ST_ERROR;
    if (n > 0 && (!vr || !v)) return ST_ERROR;
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] >= N_R) return unknown(m, fn, vr[k]);
        if (!settable(m, fn, R_NAME[vr[k]], R_CAUSALITY[vr[k]])) return ST_ERROR;
        m->r[vr[k]] = v[k];
    }
    return ST_OK;
}

int core_get_int(ModelData *m, const char *fn, const unsigned *vr, size_t n, int *v, unsigned base) {
    if (!core_allowed(m, fn, GET_ALLOWED)) return ST_ERROR;
    if (n > 0 && (!vr || !v)) return ST_ERROR;
    if (m->state == S_INIT) model_prepare(m);
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] < base || vr[k] - base >= N_I) return unknown(m, fn, vr[k]);
        v[k] = m->i[vr[k] - base];
    }
    return ST_OK;
}

int core_set_int(ModelData *m, const char *fn, const unsigned *vr, size_t n, const int *v, unsigned base) {
    if (!core_allowed(m, fn, SET_ALLOWED)) return ST_ERROR;
    if (n > 0 && (!vr || !v)) return ST_ERROR;
    for (size_t k = 0; k < n; ++k) {
        if (vr[k] < base || vr[k] - base >= N_I) return unknown(m, fn, vr[k]);
        unsigned j = vr[k] - base;
        if (!settable(m, fn, I_NAME[j], I_CAUSALITY[j])) return ST_ERROR;
        m->i[j] = v[k];
    }
    return ST_OK;
}

int core_bool_index(ModelData *m, const char *fn, unsigned vr, unsigned base, int for_set) {
    if (vr < base || vr - base >= N_B) { unknown(m, fn, vr); return -1; }
    unsigned j = vr - base;
    if (for_set && !settable(m, fn, B_NAME[j], B_CAUSALITY[j])) return -1;
    return (int)j;
}

int core_do_step(ModelData *m, const char *fn, double t, double h) {
    if (!core_allowed(m, fn, S_STEP)) return ST_ERROR;
    double now = core_time(m);
    if (!(fabs(t - now) <= 1e-9 * (1.0 + fabs(now)))) {
        core_log_error(m, "%s: communication point %.12g s does not match the FMU's time %.12g s", fn, t, now);
        return ST_ERROR;
    }
    double n = h / m->dt, n_round = floor(n + 0.5);
    if (!(h > 0.0) || n_round < 1.0 || fabs(n - n_round) > 1e-6 || n_round > 1e9) {
        core_log_error(m, "%s: communication step %.12g s is not a positive multiple of the internal step %.12g s",
                       fn, h, m->dt);
        return ST_ERROR;
    }
    m->sticky = 0;
    m->comm_dt = n_round * m->dt;
    model_step(m, (int)n_round);
    model_outputs(m, 1);
    return ST_OK;
}
