/*
 * The arm (plant) behind the model interface (model.h): torque in, state out.
 *
 * The dynamics step is CasADi-generated C (plant.c, made per export by
 * gflqr_cas/fmu/build.py):
 *
 *   plant_rk4  (x[NX], tau[N_JOINTS], p[2 N_JOINTS])       -> x_next   one RK4 step of PLANT_DT
 *   plant_rk4h (x[NX], tau[N_JOINTS], p[2 N_JOINTS], h)    -> x_next   one RK4 step of length h
 *
 * plant_rk4 is the toolkit's own System.rk4, so a doStep of PLANT_DT is exactly
 * one step of the toolkit's closed loop. A communication step that is a whole
 * multiple of PLANT_DT takes that many plant_rk4 steps; any other length takes
 * the whole steps and one shorter plant_rk4h step for the rest. The torque input
 * is held over the communication step (zero-order hold); it is not saturated
 * here (the controller saturates).
 *
 * p = [mass scale per link, length scale per link], the toolkit's plant
 * parameters (1 = nominal arm). The initial state is a fixed parameter.
 */
#include <math.h>
#include <string.h>

#include "config.h"
#include "model.h"
#include "model_tables.h"
#include "plant.h"

#define NX (2 * N_JOINTS)
#define NP (2 * N_JOINTS)

typedef struct {
  double x[NX];         /* outputs: theta_i then dtheta_i */
  double x0[NX];        /* fixed parameters: initial state */
  double tau[N_JOINTS]; /* inputs: joint torques */
  double p[NP];         /* fixed parameters: mass and length scale factors */
  long long steps;      /* RK4 steps taken since initialisation */
  long long reserved;
} Data;

size_t model_data_size(void) { return sizeof(Data); }

typedef struct {
  casadi_int n_arg, n_res, n_iw, n_w;
} Work;

static Work work_sizes(void) {
  casadi_int a1, r1, i1, w1, a2, r2, i2, w2;
  plant_rk4_work(&a1, &r1, &i1, &w1);
  plant_rk4h_work(&a2, &r2, &i2, &w2);
  Work s;
  s.n_arg = (a1 > a2 ? a1 : a2);
  s.n_res = (r1 > r2 ? r1 : r2);
  s.n_iw = (i1 > i2 ? i1 : i2);
  s.n_w = (w1 > w2 ? w1 : w2);
  if (s.n_arg < 4) s.n_arg = 4;
  if (s.n_res < 1) s.n_res = 1;
  return s;
}

static size_t round16(size_t n) { return (n + 15u) & ~(size_t)15u; }

size_t model_work_size(void) {
  Work s = work_sizes();
  return round16((size_t)s.n_arg * sizeof(const casadi_real *)) +
         round16((size_t)s.n_res * sizeof(casadi_real *)) +
         round16((size_t)s.n_iw * sizeof(casadi_int)) +
         round16((size_t)s.n_w * sizeof(casadi_real)) + round16(2 * NX * sizeof(double));
}

VarKind model_variable(unsigned int vr, const char **name) {
  if (vr >= VR_END) return VAR_UNKNOWN;
  if (name) *name = VAR_NAMES[vr];
  if (vr == VR_TIME) return VAR_INDEPENDENT;
  if (vr >= VR_TAU && vr < VR_TAU + N_JOINTS) return VAR_INPUT;
  if (vr >= VR_X && vr < VR_X + NX) return VAR_OUTPUT;
  if (vr >= VR_P && vr < VR_P + NP) return VAR_FIXED_PARAMETER;
  if (vr >= VR_X0 && vr < VR_X0 + NX) return VAR_FIXED_PARAMETER;
  return VAR_UNKNOWN;
}

void model_setup(void *data) {
  Data *d = (Data *)data;
  memset(d, 0, sizeof *d);
  for (int i = 0; i < NP; ++i) d->p[i] = P_START[i];
  for (int i = 0; i < NX; ++i) d->x[i] = d->x0[i] = X0_START[i];
}

static double *slot(Data *d, unsigned int vr) {
  if (vr >= VR_TAU && vr < VR_TAU + N_JOINTS) return &d->tau[vr - VR_TAU];
  if (vr >= VR_X && vr < VR_X + NX) return &d->x[vr - VR_X];
  if (vr >= VR_P && vr < VR_P + NP) return &d->p[vr - VR_P];
  if (vr >= VR_X0 && vr < VR_X0 + NX) return &d->x0[vr - VR_X0];
  return NULL;
}

ModelStatus model_get(const void *data, unsigned int vr, double *value, const ModelLogger *logger) {
  double *p = slot((Data *)data, vr);
  if (!p) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "unknown value reference %u", vr);
    return MODEL_ERROR;
  }
  *value = *p;
  return MODEL_OK;
}

ModelStatus model_set(void *data, unsigned int vr, double value, const ModelLogger *logger) {
  Data *d = (Data *)data;
  double *p = slot(d, vr);
  if (!p) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "unknown value reference %u", vr);
    return MODEL_ERROR;
  }
  if (vr >= VR_P && vr < VR_P + NP && !(value > 0.0 && isfinite(value))) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "%s must be a positive finite scale factor, got %g",
               VAR_NAMES[vr], value);
    return MODEL_ERROR;
  }
  if (vr >= VR_X0 && vr < VR_X0 + NX) {
    if (!isfinite(value)) {
      model_logf(logger, MODEL_ERROR, LOG_ERROR, "%s must be finite, got %g", VAR_NAMES[vr], value);
      return MODEL_ERROR;
    }
    /* Fixed, so only set before the end of initialisation: the state follows it. */
    d->x[vr - VR_X0] = value;
  }
  *p = value;
  return MODEL_OK;
}

ModelStatus model_initialize(void *data, const ModelLogger *logger) {
  (void)logger;
  Data *d = (Data *)data;
  memcpy(d->x, d->x0, sizeof d->x);
  d->steps = 0;
  return MODEL_OK;
}

ModelStatus model_do_step(void *data, void *work, double t, double h, const ModelLogger *logger) {
  Data *d = (Data *)data;
  for (int i = 0; i < N_JOINTS; ++i) {
    if (!isfinite(d->tau[i])) {
      /* The run ends with Error and this one message (instance.h says why not Discard). */
      model_logf(logger, MODEL_ERROR, LOG_ERROR,
                 "input %s = %g is not finite at t = %.17g: the state is not advanced, the run "
                 "ends here (reset or free the instance)",
                 VAR_NAMES[VR_TAU + i], d->tau[i], t);
      return MODEL_ERROR;
    }
  }
  Work s = work_sizes();
  unsigned char *p = (unsigned char *)work;
  const casadi_real **arg = (const casadi_real **)p;
  p += round16((size_t)s.n_arg * sizeof(const casadi_real *));
  casadi_real **res = (casadi_real **)p;
  p += round16((size_t)s.n_res * sizeof(casadi_real *));
  casadi_int *iw = (casadi_int *)p;
  p += round16((size_t)s.n_iw * sizeof(casadi_int));
  casadi_real *w = (casadi_real *)p;
  p += round16((size_t)s.n_w * sizeof(casadi_real));
  double *x = (double *)p;
  double *xn = x + NX;

  /* Whole steps of the toolkit's dt (within rounding of h), then the remainder. */
  long long n = (long long)floor(h / PLANT_DT + 0.5);
  double rest = 0.0;
  if (n < 1 || fabs(h - (double)n * PLANT_DT) > 1e-9 * h) {
    n = (long long)floor(h / PLANT_DT);
    rest = h - (double)n * PLANT_DT;
  }
  memcpy(x, d->x, sizeof d->x);
  arg[1] = d->tau;
  arg[2] = d->p;
  res[0] = xn;
  for (long long k = 0; k < n; ++k) {
    arg[0] = x;
    if (plant_rk4(arg, res, iw, w, 0) != 0) {
      model_logf(logger, MODEL_ERROR, LOG_ERROR, "the generated RK4 step failed at t = %.17g", t);
      return MODEL_ERROR;
    }
    memcpy(x, xn, sizeof(double) * NX);
  }
  if (rest > 0.0) {
    arg[0] = x;
    arg[3] = &rest;
    if (plant_rk4h(arg, res, iw, w, 0) != 0) {
      model_logf(logger, MODEL_ERROR, LOG_ERROR, "the generated RK4 step failed at t = %.17g", t);
      return MODEL_ERROR;
    }
    memcpy(x, xn, sizeof(double) * NX);
  }
  for (int i = 0; i < NX; ++i) {
    if (!isfinite(x[i])) {
      model_logf(logger, MODEL_DISCARD, LOG_DISCARD,
                 "the state became non-finite (%s) in the step from t = %.17g: not committed",
                 VAR_NAMES[VR_X + i], t);
      return MODEL_DISCARD;
    }
  }
  memcpy(d->x, x, sizeof d->x);
  d->steps += n + (rest > 0.0 ? 1 : 0);
  return MODEL_OK;
}
