/*
 * The trained controller behind the model interface (model.h).
 *
 * The control law itself is CasADi-generated C (law.c, made per export by
 * gflqr_cas/fmu/build.py from the same step Functions the toolkit simulates):
 *
 *   cl_first / cl_rest (x[NX], xstar[NX], ctrl[N_CTRL], mem[N_MEM], tau_max[N_JOINTS])
 *       -> (tau[N_JOINTS], mem_next[N_MEM], ok, aux[N_AUX])
 *
 * cl_first is the step after (re)initialisation (a cold Riccati solve), cl_rest
 * every later step (warm-started from mem, the last Riccati solution); a later
 * step whose warm solve fails its check is redone with cl_first, as in the
 * toolkit's own loop, and only a failed cold solve fails the step. tau is
 * the law's unsaturated torque clipped to +-tau_max, exactly as the toolkit's law
 * clips it, but with the limits as FMU parameters instead of constants.
 *
 * Sample and hold: doStep(t, h) samples the inputs (measured state, reference)
 * as they are at t, computes the torque and holds it as the output until the
 * next doStep. Before the first doStep the outputs are their start values (0).
 * A non-finite input makes doStep return Error (the run ends, see instance.h); a
 * law that reports failure (ok == 0: Riccati residual above tolerance, non-finite
 * torque) makes it return Discard. Either commits nothing: a torque is only ever
 * produced with status OK from finite inputs.
 *
 * config.h (value references, sizes) and model_tables.h (names, start values)
 * are generated per export.
 */
#include <math.h>
#include <string.h>

#include "config.h"
#include "law.h"
#include "model.h"
#include "model_tables.h"

#define NX (2 * N_JOINTS)
#define AUX_ALLOC (N_AUX > 0 ? N_AUX : 1)
#define MEM_ALLOC (N_MEM > 0 ? N_MEM : 1)

/* The whole state of an instance: plain doubles and integers, no pointers
 * (the wrapper copies it for FMU states and serialises its bytes). */
typedef struct {
  double x[NX];            /* inputs: measured theta_i then dtheta_i */
  double ref[N_JOINTS];    /* inputs: target angles */
  double tau[N_JOINTS];    /* output: held torque */
  double aux[AUX_ALLOC];   /* outputs: what the law exposes (bids, Q, unsaturated torque) */
  double tau_max[N_JOINTS];/* parameters: saturation limits */
  double ctrl[N_CTRL];     /* fixed parameters: the law's parameters (the fuzzy tree) */
  double mem[MEM_ALLOC];   /* the law's memory between steps (last Riccati solution) */
  long long started;       /* 0 until the first successful step: selects cl_first */
  long long steps;         /* successful steps since initialisation */
  long long cold_solves;   /* steps that used cl_first (step 0 and fallbacks) */
  long long reserved;
} Data;

size_t model_data_size(void) { return sizeof(Data); }

/* Scratch for one law call: CasADi's argument/result pointers and work vectors,
 * plus the candidate outputs that are only committed when the step succeeds. */
typedef struct {
  casadi_int n_arg, n_res, n_iw, n_w;
} LawWork;

static LawWork law_work(void) {
  casadi_int a1, r1, i1, w1, a2, r2, i2, w2;
  cl_first_work(&a1, &r1, &i1, &w1);
  cl_rest_work(&a2, &r2, &i2, &w2);
  LawWork s;
  s.n_arg = (a1 > a2 ? a1 : a2);
  s.n_res = (r1 > r2 ? r1 : r2);
  s.n_iw = (i1 > i2 ? i1 : i2);
  s.n_w = (w1 > w2 ? w1 : w2);
  if (s.n_arg < 5) s.n_arg = 5;
  if (s.n_res < 4) s.n_res = 4;
  return s;
}

static size_t round16(size_t n) { return (n + 15u) & ~(size_t)15u; }

#define N_SCRATCH (NX + N_JOINTS + MEM_ALLOC + AUX_ALLOC + 1)

size_t model_work_size(void) {
  LawWork s = law_work();
  return round16((size_t)s.n_arg * sizeof(const casadi_real *)) +
         round16((size_t)s.n_res * sizeof(casadi_real *)) +
         round16((size_t)s.n_iw * sizeof(casadi_int)) +
         round16((size_t)s.n_w * sizeof(casadi_real)) + round16(N_SCRATCH * sizeof(double));
}

VarKind model_variable(unsigned int vr, const char **name) {
  if (vr >= VR_END) return VAR_UNKNOWN;
  if (name) *name = VAR_NAMES[vr];
  if (vr == VR_TIME) return VAR_INDEPENDENT;
  if (vr >= VR_X && vr < VR_X + NX) return VAR_INPUT;
  if (vr >= VR_REF && vr < VR_REF + N_JOINTS) return VAR_INPUT;
  if (vr >= VR_TAU && vr < VR_TAU + N_JOINTS) return VAR_OUTPUT;
  if (vr >= VR_AUX && vr < VR_AUX + N_AUX) return VAR_OUTPUT;
#if SATURATE
  if (vr >= VR_TAU_MAX && vr < VR_TAU_MAX + N_JOINTS) return VAR_TUNABLE_PARAMETER;
#endif
  if (vr >= VR_CTRL && vr < VR_CTRL + N_CTRL) return VAR_FIXED_PARAMETER;
  return VAR_UNKNOWN;
}

void model_setup(void *data) {
  Data *d = (Data *)data;
  memset(d, 0, sizeof *d);
  for (int i = 0; i < N_JOINTS; ++i) d->tau_max[i] = TAU_MAX_START[i];
  for (int i = 0; i < N_CTRL; ++i) d->ctrl[i] = CTRL_START[i];
}

static double *slot(Data *d, unsigned int vr) {
  if (vr >= VR_X && vr < VR_X + NX) return &d->x[vr - VR_X];
  if (vr >= VR_REF && vr < VR_REF + N_JOINTS) return &d->ref[vr - VR_REF];
  if (vr >= VR_TAU && vr < VR_TAU + N_JOINTS) return &d->tau[vr - VR_TAU];
  if (vr >= VR_AUX && vr < VR_AUX + N_AUX) return &d->aux[vr - VR_AUX];
#if SATURATE
  if (vr >= VR_TAU_MAX && vr < VR_TAU_MAX + N_JOINTS) return &d->tau_max[vr - VR_TAU_MAX];
#endif
  if (vr >= VR_CTRL && vr < VR_CTRL + N_CTRL) return &d->ctrl[vr - VR_CTRL];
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
#if SATURATE
  /* +inf is allowed: it switches saturation off for that joint. */
  if (vr >= VR_TAU_MAX && vr < VR_TAU_MAX + N_JOINTS && !(value > 0.0)) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "%s must be positive (N.m), got %g", VAR_NAMES[vr], value);
    return MODEL_ERROR;
  }
#endif
  if (vr >= VR_CTRL && vr < VR_CTRL + N_CTRL && !isfinite(value)) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "%s must be finite, got %g", VAR_NAMES[vr], value);
    return MODEL_ERROR;
  }
  /* Inputs accept any value here: a non-finite one is refused by the step that would use it,
   * so that a stale finite value can never be used in its place. */
  *p = value;
  return MODEL_OK;
}

ModelStatus model_initialize(void *data, const ModelLogger *logger) {
  (void)logger;
  Data *d = (Data *)data;
  /* Initialisation ends with a fresh law: the next step is a cold solve. */
  d->started = 0;
  d->steps = 0;
  d->cold_solves = 0;
  memset(d->mem, 0, sizeof d->mem);
  return MODEL_OK;
}

/* A non-finite input ends the run with Error and this one message (instance.h says why
 * not Discard); the wrapper then keeps quiet. */
static ModelStatus non_finite(const ModelLogger *logger, unsigned int vr, double value, double t) {
  model_logf(logger, MODEL_ERROR, LOG_ERROR,
             "input %s = %g is not finite at t = %.17g: no torque computed, the run ends here "
             "(outputs keep their last values; reset or free the instance)",
             VAR_NAMES[vr], value, t);
  return MODEL_ERROR;
}

ModelStatus model_do_step(void *data, void *work, double t, double h, const ModelLogger *logger) {
  (void)h;
  Data *d = (Data *)data;
  for (int i = 0; i < NX; ++i) {
    if (!isfinite(d->x[i])) {
      return non_finite(logger, VR_X + i, d->x[i], t);
    }
  }
  for (int i = 0; i < N_JOINTS; ++i) {
    if (!isfinite(d->ref[i])) {
      return non_finite(logger, VR_REF + i, d->ref[i], t);
    }
  }
  int d_cold = 0;
  LawWork s = law_work();
  unsigned char *p = (unsigned char *)work;
  const casadi_real **arg = (const casadi_real **)p;
  p += round16((size_t)s.n_arg * sizeof(const casadi_real *));
  casadi_real **res = (casadi_real **)p;
  p += round16((size_t)s.n_res * sizeof(casadi_real *));
  casadi_int *iw = (casadi_int *)p;
  p += round16((size_t)s.n_iw * sizeof(casadi_int));
  casadi_real *w = (casadi_real *)p;
  p += round16((size_t)s.n_w * sizeof(casadi_real));
  double *xstar = (double *)p;
  double *tau = xstar + NX;
  double *mem = tau + N_JOINTS;
  double *aux = mem + MEM_ALLOC;
  double *ok = aux + AUX_ALLOC;

  /* The targets are at rest: x* = [theta_ref, 0]. */
  for (int i = 0; i < N_JOINTS; ++i) {
    xstar[i] = d->ref[i];
    xstar[N_JOINTS + i] = 0.0;
  }
  arg[0] = d->x;
  arg[1] = xstar;
  arg[2] = d->ctrl;
  arg[3] = d->mem;
  arg[4] = d->tau_max;
  res[0] = tau;
  res[1] = mem;
  res[2] = ok;
  res[3] = aux;
  *ok = 0.0;
  int rc = 0;
  if (d->started) rc = cl_rest(arg, res, iw, w, 0);
  /* Step 0, or a warm-started solve that failed its check (Q jumped): solve cold,
   * exactly as the toolkit's loop does (rollout.simulate, csrc/rollout.c). */
  if (rc == 0 && (!d->started || *ok == 0.0 || *ok != *ok)) {
    rc = cl_first(arg, res, iw, w, 0);
    d_cold = 1;
  }
  if (rc != 0) {
    model_logf(logger, MODEL_ERROR, LOG_ERROR, "the generated control law returned %d at t = %.17g", rc, t);
    return MODEL_ERROR;
  }
  int good = (*ok != 0.0) && (*ok == *ok);
  for (int i = 0; i < N_JOINTS; ++i) good = good && isfinite(tau[i]);
  if (!good) {
    model_logf(logger, MODEL_DISCARD, LOG_DISCARD,
               "the control law failed at t = %.17g (Riccati residual above its tolerance or a "
               "non-finite torque): no torque computed, outputs keep their last values",
               t);
    return MODEL_DISCARD;
  }
  memcpy(d->tau, tau, sizeof d->tau);
  if (N_AUX > 0) memcpy(d->aux, aux, sizeof(double) * (size_t)N_AUX);
  if (N_MEM > 0) memcpy(d->mem, mem, sizeof(double) * (size_t)N_MEM);
  d->started = 1;
  d->steps += 1;
  d->cold_solves += d_cold;
  return MODEL_OK;
}
