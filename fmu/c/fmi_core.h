/* The FMI logic both ShovelDrive shims share: the co-simulation state machine, get/set by value
 * reference, doStep. Each function returns an FMI status (ST_OK or ST_ERROR; FMI 2.0 and 3.0
 * number them alike); the shims only translate their version's types and names. */
#ifndef SHOVEL_FMI_CORE_H
#define SHOVEL_FMI_CORE_H

#include "model.h"

/* states of the co-simulation state machine, as bits for the call-sequence masks */
#define S_INSTANTIATED (1 << 0)
#define S_INIT         (1 << 1)
#define S_STEP         (1 << 2)
#define S_TERMINATED   (1 << 3)
#define S_ERROR        (1 << 4)
#define S_ANY_LIVE     (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define GET_ALLOWED    (S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define SET_ALLOWED    (S_INSTANTIATED | S_INIT | S_STEP)

void core_log_error(ModelData *m, const char *fmt, ...);
int core_allowed(ModelData *m, const char *fn, int mask);
void core_instantiated(ModelData *m, int logging_on);
int core_set_logging(ModelData *m, const char *fn, int on);
int core_start_time(ModelData *m, const char *fn, double start_time);
int core_enter_init(ModelData *m, const char *fn);
int core_exit_init(ModelData *m, const char *fn);
int core_terminate(ModelData *m, const char *fn);
int core_reset(ModelData *m, const char *fn);
/* value references of Integer/Boolean variables start at `base` (0 in FMI 2.0, VR3_*_BASE in 3.0);
 * time_vr (or ~0u) is FMI 3.0's independent variable */
int core_get_real(ModelData *m, const char *fn, const unsigned *vr, size_t n, double *v, unsigned time_vr);
int core_set_real(ModelData *m, const char *fn, const unsigned *vr, size_t n, const double *v);
int core_get_int(ModelData *m, const char *fn, const unsigned *vr, size_t n, int *v, unsigned base);
int core_set_int(ModelData *m, const char *fn, const unsigned *vr, size_t n, const int *v, unsigned base);
/* Booleans differ in type between the versions: the shims loop, the core checks one reference.
 * Returns the index into m->b, or -1 (logged). */
int core_bool_index(ModelData *m, const char *fn, unsigned vr, unsigned base, int for_set);
int core_do_step(ModelData *m, const char *fn, double t, double h);
double core_time(const ModelData *m);
int core_unsupported(ModelData *m, const char *fn);

#endif
