/*
 * Batch closed-loop rollouts (docs/conventions.md sections 2 and 9) around three
 * CasADi-generated functions, which this file is appended to in one translation unit
 * by gflqr_cas/engine.py:
 *
 *   cl_first, cl_rest: (x, xstar, ctrl, plant, mem) -> (tau, mem_next, ok, aux), the law
 *                      (cold solve at step 0, warm-started afterwards);
 *   cl_plant:          (x, tau, plant) -> x_next, one RK4 step.
 *
 * This is the C statement of the run that gflqr_cas/loop.py states in Python
 * (ClosedLoop.control, DelayLine, Settler, finish); tests/test_loop.py pins the two
 * to each other bit for bit. A later step whose law fails (ok == 0: for GF-LQR, the
 * warm-started Riccati solve missed its residual tolerance because Q jumped) is redone
 * with cl_first, the cold solve; only when that fails too does the run end as
 * GF_CARE_FAILED. The torque applied over a step is the one computed `delay` steps
 * earlier (tau0 before that). A sample within tol of the target opens a window, one
 * outside closes it; the run settles when a window's entry sample (at most max_steps)
 * is followed by `hold` more samples in the band (hold == 0: the first sample in the
 * band), with Ts at the entry and the cost over the steps before it. With a noise array
 * (n_runs x max_run x nx; NULL for none) the law sees the measurement x + noise[k] at
 * step k while the stop rule judges the true state x. No global state:
 * every call works on its own buffers, so concurrent calls from threads are independent.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define GF_SETTLED 0
#define GF_TIMEOUT 1
#define GF_NONFINITE 2
#define GF_CARE_FAILED 3
#define GF_NO_MEMORY 4

/* Columns of one result row. */
#define GF_COL_STATUS 0
#define GF_COL_STEPS 1
#define GF_COL_TS 2
#define GF_COL_COST 3
#define GF_COL_IAC 4 /* then nu IAC columns, nu torque-variance columns, cold solves,
                        the smoothed cost */

/* The settings of a run, filled once from a ClosedLoop (engine.py: _Settings). */
typedef struct {
  double dt, t_max, tol;
  long max_steps, delay, hold;
  const double *tau_max; /* nu */
  const double *tau0;    /* nu: applied over the first `delay` steps */
} gf_settings;

int gf_sizes(casadi_int *out) {
  /* nx, nu, nctrl, nplant, nmem, naux: read from the generated sparsities. */
  out[0] = cl_first_sparsity_in(0)[0];
  out[1] = cl_first_sparsity_out(0)[0];
  out[2] = cl_first_sparsity_in(2)[0];
  out[3] = cl_first_sparsity_in(3)[0];
  out[4] = cl_first_sparsity_in(4)[0];
  out[5] = cl_first_sparsity_out(3)[0];
  return 0;
}

/* Columns of a result row: the Python side checks this before it allocates rows, so
 * a library built from another version of this file cannot write past them. */
int gf_columns(void) {
  casadi_int sz[6];
  gf_sizes(sz);
  return (int)(GF_COL_IAC + 2 * sz[1] + 2);
}

static casadi_int gf_max(casadi_int a, casadi_int b) { return a > b ? a : b; }

int gf_rollouts(const gf_settings *s, long n_runs, const double *x0, const double *xstar,
                const double *ctrl, const double *plant, const double *noise, double *out,
                long n_traj, double *traj_x, double *traj_tau, double *traj_aux) {
  casadi_int sz[6];
  gf_sizes(sz);
  const casadi_int nx = sz[0], nu = sz[1], nctrl = sz[2], nplant = sz[3], nmem = sz[4],
                   naux = sz[5];
  const long ncol = gf_columns();
  const long max_run = s->max_steps + s->hold, delay = s->delay;
  casadi_int na1, nr1, ni1, nw1, na2, nr2, ni2, nw2, na3, nr3, ni3, nw3;
  cl_first_work(&na1, &nr1, &ni1, &nw1);
  cl_rest_work(&na2, &nr2, &ni2, &nw2);
  cl_plant_work(&na3, &nr3, &ni3, &nw3);
  casadi_int narg = gf_max(gf_max(gf_max(na1, na2), na3), 5);
  casadi_int nres = gf_max(gf_max(gf_max(nr1, nr2), nr3), 4);
  casadi_int niw = gf_max(gf_max(ni1, ni2), ni3), nw = gf_max(gf_max(nw1, nw2), nw3);
  const casadi_real **arg = malloc(sizeof(casadi_real *) * (size_t)narg);
  casadi_real **res = malloc(sizeof(casadi_real *) * (size_t)nres);
  casadi_int *iw = malloc(sizeof(casadi_int) * (size_t)(niw + 1));
  casadi_real *w = malloc(sizeof(casadi_real) * (size_t)(nw + 1));
  /* x, x_next, mem, mem_next, tau, aux, 3 running sums, 3 sums at the window entry,
   * the delay line, the measured state */
  casadi_real *buf = malloc(sizeof(casadi_real) *
                            (size_t)(3 * nx + 2 * nmem + (7 + delay) * nu + naux + 1));
  if (!arg || !res || !iw || !w || !buf) {
    free(arg); free(res); free(iw); free(w); free(buf);
    return GF_NO_MEMORY;
  }
  casadi_real *x = buf, *xn = x + nx, *mem = xn + nx, *memn = mem + nmem, *tau = memn + nmem,
              *aux = tau + nu, *iac = aux + naux, *s1 = iac + nu, *s2 = s1 + nu,
              *e_iac = s2 + nu, *e_s1 = e_iac + nu, *e_s2 = e_s1 + nu, *ring = e_s2 + nu,
              *xm = ring + delay * nu;
  casadi_real ok = 0.0;

  for (long r = 0; r < n_runs; ++r) {
    const double *xs = xstar + r * nx, *pr = plant + r * nplant;
    const double *nz = noise ? noise + r * max_run * nx : NULL;
    double *row = out + r * ncol;
    memcpy(x, x0 + r * nx, sizeof(double) * (size_t)nx);
    memset(mem, 0, sizeof(double) * (size_t)nmem);
    for (casadi_int i = 0; i < nu; ++i) iac[i] = s1[i] = s2[i] = 0.0;
    for (long d = 0; d < delay; ++d) memcpy(ring + d * nu, s->tau0, sizeof(double) * (size_t)nu);
    int status = GF_TIMEOUT;
    long k = 0, cold = 0, entry = -1;
    double err_last = 0.0, err_before = 0.0, err_entry = 0.0;
    double *tx = (r < n_traj) ? traj_x + r * (max_run + 1) * nx : NULL;
    double *tt = (r < n_traj) ? traj_tau + r * max_run * nu : NULL;
    double *ta = (r < n_traj) ? traj_aux + r * max_run * naux : NULL;
    if (tx) memcpy(tx, x, sizeof(double) * (size_t)nx);
    for (k = 0;; ++k) {
      /* The stop rule (loop.Settler.observe). */
      int finite = 1;
      double err = 0.0;
      for (casadi_int i = 0; i < nx; ++i) {
        if (!isfinite(x[i])) finite = 0;
        double e = fabs(x[i] - xs[i]);
        if (e > err) err = e;
      }
      if (!finite) { status = GF_NONFINITE; break; }
      if (err <= s->tol) {
        if (entry < 0) {
          entry = k;
          err_before = err_last;
          err_entry = err;
          memcpy(e_iac, iac, sizeof(double) * (size_t)nu);
          memcpy(e_s1, s1, sizeof(double) * (size_t)nu);
          memcpy(e_s2, s2, sizeof(double) * (size_t)nu);
        }
        if (k - entry >= s->hold) { status = GF_SETTLED; break; }
      } else {
        entry = -1;
      }
      err_last = err;
      if (entry < 0 && k >= s->max_steps) break;
      /* The law, warm then cold (loop.ClosedLoop.control), on the measured state. */
      if (nz) {
        for (casadi_int i = 0; i < nx; ++i) xm[i] = x[i] + nz[k * nx + i];
        arg[0] = xm;
      } else {
        arg[0] = x;
      }
      arg[1] = xs; arg[2] = ctrl + r * nctrl; arg[3] = pr; arg[4] = mem;
      res[0] = tau; res[1] = memn; res[2] = &ok; res[3] = aux;
      if (k > 0) cl_rest(arg, res, iw, w, 0);
      if (k == 0 || ok == 0.0) {
        cl_first(arg, res, iw, w, 0);
        ++cold;
      }
      if (ok == 0.0) { status = GF_CARE_FAILED; break; }
      /* The applied torque (loop.DelayLine): swap tau with the oldest in flight. */
      if (delay > 0) {
        double *slot = ring + (k % delay) * nu;
        for (casadi_int i = 0; i < nu; ++i) {
          double t = slot[i];
          slot[i] = tau[i];
          tau[i] = t;
        }
      }
      for (casadi_int i = 0; i < nu; ++i) {
        iac[i] += fabs(tau[i]);
        s1[i] += tau[i];
        s2[i] += tau[i] * tau[i];
      }
      arg[0] = x; arg[1] = tau; arg[2] = pr;
      res[0] = xn;
      cl_plant(arg, res, iw, w, 0);
      memcpy(x, xn, sizeof(double) * (size_t)nx);
      memcpy(mem, memn, sizeof(double) * (size_t)nmem);
      if (tx) {
        memcpy(tx + (k + 1) * nx, x, sizeof(double) * (size_t)nx);
        memcpy(tt + k * nu, tau, sizeof(double) * (size_t)nu);
        memcpy(ta + k * naux, aux, sizeof(double) * (size_t)naux);
      }
    }
    /* The cost (loop.finish): over the steps before Ts, or every step of a failure. */
    const int settled = status == GF_SETTLED;
    const long steps = k, n = settled ? entry : steps;
    const double *c0 = settled ? e_iac : iac, *c1 = settled ? e_s1 : s1,
                 *c2 = settled ? e_s2 : s2;
    double ts = settled ? (double)entry * s->dt : s->t_max;
    double cost = ts;
    row[GF_COL_STATUS] = status;
    row[GF_COL_STEPS] = (double)steps;
    row[GF_COL_TS] = ts;
    for (casadi_int i = 0; i < nu; ++i) {
      double a = c0[i] * s->dt;
      row[GF_COL_IAC + i] = a;
      cost += a / s->tau_max[i];
      double mean = n ? c1[i] / (double)n : 0.0;
      double var = n ? c2[i] / (double)n - mean * mean : 0.0;
      row[GF_COL_IAC + nu + i] = var > 0.0 ? var : 0.0;
    }
    row[GF_COL_COST] = cost;
    row[GF_COL_IAC + 2 * nu] = (double)cold;
    /* The settling time interpolated between the entry sample and the one before
     * (where the error crossed tol), in place of the sampled one: J without the dt
     * quantisation, for optimisers to rank candidates by (the reported cost is J). */
    double ts_smooth = ts;
    if (settled && entry > 0 && err_before > err_entry)
      ts_smooth = ((double)(entry - 1) + (err_before - s->tol) / (err_before - err_entry)) * s->dt;
    row[GF_COL_IAC + 2 * nu + 1] = cost - ts + ts_smooth;
  }
  free(arg); free(res); free(iw); free(w); free(buf);
  return 0;
}
