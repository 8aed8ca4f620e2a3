/*
 * Batch closed-loop rollouts of SPEC section 2 around two CasADi-generated step
 * functions, cl_first (step 0) and cl_rest (later steps), which this file is
 * appended to in one translation unit by gflqr_cas/engine.py.
 *
 * Step signature: (x, xstar, ctrl, plant, mem) -> (x_next, tau, mem_next, ok, aux).
 * A later step whose law fails (ok == 0: for GF-LQR, the warm-started Riccati solve
 * did not meet its residual tolerance because Q jumped) is redone with cl_first,
 * the cold solve; only when that fails too does the run end as GF_CARE_FAILED.
 * Each run stops on its own at the first step where max_k |x_k - xstar_k| <= tol,
 * or after max_steps steps. No global state: every call works on its own stack
 * buffers, so concurrent calls from several threads are independent.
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

typedef int (*gf_step_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

int gf_sizes(casadi_int *out) {
  /* nx, nu, nctrl, nplant, nmem, naux: read from the generated sparsities. */
  out[0] = cl_first_sparsity_in(0)[0];
  out[1] = cl_first_sparsity_out(1)[0];
  out[2] = cl_first_sparsity_in(2)[0];
  out[3] = cl_first_sparsity_in(3)[0];
  out[4] = cl_first_sparsity_in(4)[0];
  out[5] = cl_first_sparsity_out(4)[0];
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

int gf_rollouts(long n_runs, const double *x0, const double *xstar, const double *ctrl,
                const double *plant, const double *tau_max, double dt, double t_max,
                double tol, long max_steps, double *out, long n_traj, double *traj_x,
                double *traj_tau, double *traj_aux) {
  casadi_int sz[6];
  gf_sizes(sz);
  const casadi_int nx = sz[0], nu = sz[1], nctrl = sz[2], nplant = sz[3], nmem = sz[4],
                   naux = sz[5];
  const long ncol = gf_columns();
  casadi_int na1, nr1, ni1, nw1, na2, nr2, ni2, nw2;
  cl_first_work(&na1, &nr1, &ni1, &nw1);
  cl_rest_work(&na2, &nr2, &ni2, &nw2);
  casadi_int niw = gf_max(ni1, ni2), nw = gf_max(nw1, nw2);
  const casadi_real **arg = malloc(sizeof(casadi_real *) * (size_t)gf_max(gf_max(na1, na2), 5));
  casadi_real **res = malloc(sizeof(casadi_real *) * (size_t)gf_max(gf_max(nr1, nr2), 5));
  casadi_int *iw = malloc(sizeof(casadi_int) * (size_t)(niw + 1));
  casadi_real *w = malloc(sizeof(casadi_real) * (size_t)(nw + 1));
  /* x, x_next, mem, mem_next, tau, aux, accumulators */
  casadi_real *buf = malloc(sizeof(casadi_real) * (size_t)(2 * nx + 2 * nmem + 4 * nu + naux + 1));
  if (!arg || !res || !iw || !w || !buf) {
    free(arg); free(res); free(iw); free(w); free(buf);
    return GF_NO_MEMORY;
  }
  casadi_real *x = buf, *xn = x + nx, *mem = xn + nx, *memn = mem + nmem, *tau = memn + nmem,
              *aux = tau + nu, *iac = aux + naux, *s1 = iac + nu, *s2 = s1 + nu;
  casadi_real ok = 0.0;

  for (long r = 0; r < n_runs; ++r) {
    const double *xs = xstar + r * nx;
    double *row = out + r * ncol;
    memcpy(x, x0 + r * nx, sizeof(double) * (size_t)nx);
    memset(mem, 0, sizeof(double) * (size_t)nmem);
    for (casadi_int i = 0; i < nu; ++i) iac[i] = s1[i] = s2[i] = 0.0;
    int status = GF_TIMEOUT;
    long k = 0, cold = 0;
    double err_prev = 0.0, err_last = 0.0;
    double *tx = (r < n_traj) ? traj_x + r * (max_steps + 1) * nx : NULL;
    double *tt = (r < n_traj) ? traj_tau + r * max_steps * nu : NULL;
    double *ta = (r < n_traj) ? traj_aux + r * max_steps * naux : NULL;
    if (tx) memcpy(tx, x, sizeof(double) * (size_t)nx);
    for (k = 0; k <= max_steps; ++k) {
      int finite = 1;
      double err = 0.0;
      for (casadi_int i = 0; i < nx; ++i) {
        if (!isfinite(x[i])) finite = 0;
        double e = fabs(x[i] - xs[i]);
        if (e > err) err = e;
      }
      if (!finite) { status = GF_NONFINITE; break; }
      err_prev = err_last;
      err_last = err;
      if (err <= tol) { status = GF_SETTLED; break; }
      if (k == max_steps) break;
      arg[0] = x; arg[1] = xs; arg[2] = ctrl + r * nctrl; arg[3] = plant + r * nplant;
      arg[4] = mem;
      res[0] = xn; res[1] = tau; res[2] = memn; res[3] = &ok; res[4] = aux;
      if (k > 0) cl_rest(arg, res, iw, w, 0);
      if (k == 0 || ok == 0.0) {
        cl_first(arg, res, iw, w, 0);
        ++cold;
      }
      if (ok == 0.0) { status = GF_CARE_FAILED; break; }
      for (casadi_int i = 0; i < nu; ++i) {
        iac[i] += fabs(tau[i]);
        s1[i] += tau[i];
        s2[i] += tau[i] * tau[i];
      }
      memcpy(x, xn, sizeof(double) * (size_t)nx);
      memcpy(mem, memn, sizeof(double) * (size_t)nmem);
      if (tx) {
        memcpy(tx + (k + 1) * nx, x, sizeof(double) * (size_t)nx);
        memcpy(tt + k * nu, tau, sizeof(double) * (size_t)nu);
        memcpy(ta + k * naux, aux, sizeof(double) * (size_t)naux);
      }
    }
    long steps = k; /* steps actually run (max_steps on a timeout) */
    double ts = (status == GF_SETTLED) ? (double)steps * dt : t_max;
    double cost = ts;
    row[GF_COL_STATUS] = status;
    row[GF_COL_STEPS] = (double)steps;
    row[GF_COL_TS] = ts;
    for (casadi_int i = 0; i < nu; ++i) {
      double a = iac[i] * dt;
      row[GF_COL_IAC + i] = a;
      cost += a / tau_max[i];
      double mean = steps ? s1[i] / (double)steps : 0.0;
      double var = steps ? s2[i] / (double)steps - mean * mean : 0.0;
      row[GF_COL_IAC + nu + i] = var > 0.0 ? var : 0.0;
    }
    row[GF_COL_COST] = cost;
    row[GF_COL_IAC + 2 * nu] = (double)cold;
    /* The settling time interpolated between the last two samples of the error
     * (where it crossed tol), in place of the sampled one: J without the dt
     * quantisation, for optimisers to rank candidates by (the reported cost is J). */
    double ts_smooth = ts;
    if (status == GF_SETTLED && steps > 0 && err_prev > err_last)
      ts_smooth = ((double)(steps - 1) + (err_prev - tol) / (err_prev - err_last)) * dt;
    row[GF_COL_IAC + 2 * nu + 1] = cost - ts + ts_smooth;
  }
  free(arg); free(res); free(iw); free(w); free(buf);
  return 0;
}
