/* crazympc: the whole real-time iteration step in one call (part of the glue, see ocp_sqp.h).
 *
 * cmpc_rti_step(handle, p) does what one control period of the rti backend does: read x0 and the
 * references from the NLP's parameter vector p, linearise again when the references changed since
 * the preparation, the feedback (fix x0, solve the prepared QP, full step, the bound correction of
 * the first input: cmpc_step), write the solution and the input, shift the solution by one stage
 * and prepare the next QP at the shifted point. All its memory is in the handle (allocated once by
 * cmpc_create) and in the caller's buffers bound once by cmpc_rti_bind: nothing is allocated per step.
 *
 * The shift is the controller's (crazympc.transcription.base.VectorLayout.shift of the solution,
 * loaded back as the solver loads a warm start): every stage takes its successor's states, inputs
 * and gap multipliers, the last stage keeps its own; the path-constraint multipliers go through the
 * gather CMPC_LAMC_SRC / CMPC_LAMC_FN that the Python side derives from the NLP's constraint layout
 * (a soft bound's multiplier is split by sign into its upper and lower rows and summed back; a block
 * whose successor has another shape keeps its own value), so that both paths give the same numbers.
 *
 * Defines this file needs besides the glue's: CMPC_PIDX_X0[CMPC_NX], CMPC_PIDX_XREF[(CMPC_N+1)*CMPC_NX],
 * CMPC_PIDX_UREF[CMPC_N*CMPC_NU] (where x0 and the references sit in p) and CMPC_LAMC_SRC[2*CMPC_NLAMC],
 * CMPC_LAMC_FN[2*CMPC_NLAMC] (the path multipliers' shift: source index, and 0 none, 1 the value,
 * 2 its positive part, 3 its negative part).
 */

#define CMPC_NOT_PREPARED 5

/* The stage parameters P (CMPC_N x CMPC_NP: x_ref[k], x_ref[k+1], u_ref[k]) and PN (x_ref[N]) of p. */
static void cmpc_rti_references(const double *p, double *P, double *PN) {
  for (int k = 0; k < CMPC_N; ++k) {
    double *pk = P + k * CMPC_NP;
    for (int i = 0; i < CMPC_NX; ++i) {
      pk[i] = p[CMPC_PIDX_XREF[k * CMPC_NX + i]];
      pk[CMPC_NX + i] = p[CMPC_PIDX_XREF[(k + 1) * CMPC_NX + i]];
    }
    for (int i = 0; i < CMPC_NU; ++i) pk[2 * CMPC_NX + i] = p[CMPC_PIDX_UREF[k * CMPC_NU + i]];
  }
  for (int i = 0; i < CMPC_NX; ++i) PN[i] = p[CMPC_PIDX_XREF[CMPC_N * CMPC_NX + i]];
}

/* Whether the new references differ from the prepared ones (element by element: NaN differs). */
static int cmpc_rti_references_changed(const cmpc_rti_t *r) {
  for (int i = 0; i < CMPC_N * CMPC_NP; ++i)
    if (r->Pnew[i] != r->P[i]) return 1;
  for (int i = 0; i < CMPC_NX; ++i)
    if (r->PNnew[i] != r->PN[i]) return 1;
  return 0;
}

/* One term of the path multipliers' shift: the value, its positive or its negative part. */
static double cmpc_rti_side(double v, int fn) {
  if (v != v) return v; /* NaN stays NaN (as numpy's maximum and minimum keep it) */
  if (fn == 1) return v;
  if (fn == 2) return v > 0.0 ? v : 0.0;
  if (fn == 3) return v < 0.0 ? v : 0.0;
  return 0.0;
}

/* The working point from a solution shifted by one stage (see the file's comment). */
static void cmpc_rti_shift(cmpc_rti_t *r, const double *X, const double *U, const double *LAM, const double *LAMC) {
  memcpy(r->X, X + CMPC_NX, sizeof(double) * CMPC_N * CMPC_NX);
  memcpy(r->X + CMPC_N * CMPC_NX, X + CMPC_N * CMPC_NX, sizeof(double) * CMPC_NX);
  memcpy(r->U, U + CMPC_NU, sizeof(double) * (CMPC_N - 1) * CMPC_NU);
  memcpy(r->U + (CMPC_N - 1) * CMPC_NU, U + (CMPC_N - 1) * CMPC_NU, sizeof(double) * CMPC_NU);
  memcpy(r->LAM, LAM + CMPC_NX, sizeof(double) * (CMPC_N - 1) * CMPC_NX);
  memcpy(r->LAM + (CMPC_N - 1) * CMPC_NX, LAM + (CMPC_N - 1) * CMPC_NX, sizeof(double) * CMPC_NX);
  for (int i = 0; i < CMPC_N * CMPC_NC; ++i) {
    double v = 0.0; /* summed in the order the Python side loads them (0 + first + second) */
    for (int t = 0; t < 2; ++t) {
      int j = t * CMPC_NLAMC + i;
      if (CMPC_LAMC_FN[j] != 0) v += cmpc_rti_side(LAMC[CMPC_LAMC_SRC[j]], CMPC_LAMC_FN[j]);
    }
    r->LAMC[i] = v;
  }
}

/* Prepare the QP at the working point for the working references; returns the seconds it took. */
static double cmpc_rti_prepare(cmpc_t *m) {
  cmpc_rti_t *r = &m->rti;
  double t0 = cmpc_now();
  r->linearised = cmpc_prepare(m, r->X, r->U, r->P, r->PN, r->LAM, r->LAMC) == 0;
  r->prepared = 1;
  return cmpc_now() - t0;
}

/* Bind the caller's buffers: the solution of each step (Xs (CMPC_N+1) x CMPC_NX, Us CMPC_N x CMPC_NU,
 * LAMs CMPC_N x CMPC_NX, LAMCs CMPC_N x CMPC_NC), the input u (CMPC_NU) and stats (CMPC_RTI_STATS), and
 * the bound correction's threshold tol (0: off; see cmpc_step). */
void cmpc_rti_bind(void *handle, double tol, double *Xs, double *Us, double *LAMs, double *LAMCs, double *u,
                   double *stats) {
  cmpc_rti_t *r = &((cmpc_t *)handle)->rti;
  r->tol = tol;
  r->Xs = Xs; r->Us = Us; r->LAMs = LAMs; r->LAMCs = LAMCs; r->u = u; r->stats = stats;
  r->prepared = 0;
}

/* Forget the working point: the next step needs cmpc_rti_start. */
void cmpc_rti_reset(void *handle) { ((cmpc_t *)handle)->rti.prepared = 0; }

/* Start the iterations from a converged solution (X, U, LAM, LAMC as a solve leaves them) for the
 * parameters p: shift it and prepare the first QP. stats[13] and [14]: the preparation's seconds,
 * [18]: 1. Returns 0, or 1 when the linearisation failed (the next step then reports it). */
int cmpc_rti_start(void *handle, const double *p, const double *X, const double *U, const double *LAM,
                   const double *LAMC) {
  cmpc_t *m = (cmpc_t *)handle;
  cmpc_rti_t *r = &m->rti;
  cmpc_rti_references(p, r->P, r->PN);
  cmpc_rti_shift(r, X, U, LAM, LAMC);
  double t = cmpc_rti_prepare(m);
  r->stats[13] = t;
  r->stats[14] = t;
  r->stats[18] = 1.0;
  return !r->linearised;
}

/* The feedback part of a step: re-linearise for changed references, fix x0 and take the step
 * (cmpc_step), or report a failed linearisation as the Python path does. Returns the status; adds
 * the re-linearisation's seconds to *lin. */
static int cmpc_rti_feedback(cmpc_t *m, const double *p, double *lin) {
  cmpc_rti_t *r = &m->rti;
  double *stats = r->stats;
  cmpc_rti_references(p, r->Pnew, r->PNnew);
  for (int i = 0; i < CMPC_NX; ++i) r->x0[i] = p[CMPC_PIDX_X0[i]];
  if (cmpc_rti_references_changed(r)) { /* a time-varying reference: the QP of the current one */
    memcpy(r->P, r->Pnew, sizeof(r->P));
    memcpy(r->PN, r->PNnew, sizeof(r->PN));
    *lin += cmpc_rti_prepare(m);
    stats[17] = 1.0;
  }
  if (!r->linearised) { /* stats[2..6] keep their values, as HpipmOcpQp.step leaves them */
    stats[0] = 4.0; stats[1] = 0.0;
    stats[7] = 0.0; stats[8] = 0.0; stats[9] = cmpc_iterate_violation(r->X, r->U);
    stats[10] = 0.0; stats[11] = 0.0; stats[12] = 0.0;
    return 4;
  }
  return cmpc_step(m, r->x0, r->X, r->U, r->LAM, r->LAMC, r->tol, stats);
}

static int cmpc_rti_finite(const double *v, int n) {
  for (int i = 0; i < n; ++i)
    if (!(v[i] - v[i] == 0.0)) return 0; /* NaN and infinities */
  return 1;
}

/* One whole real-time iteration step for the NLP parameters p (x0 and the references): see the
 * file's comment. Writes the solution (solved or not: the point it left, as a failed solve reports
 * it) and, when solved with a finite solution, the input U[0]; then shifts and prepares the next QP.
 * A step that fails leaves the handle unprepared (the caller starts again from a converged solve).
 * stats: cmpc_step's [0..12], then [13] the seconds of every linearisation of the call, [14] of the
 * preparation after the input, [15] from the call's start until the input was written, [16] of the
 * whole call, [17] 1 when the changed references were linearised again, [18] 1 when prepared for the
 * next step, [19] 1 when the input was written. Returns the status (0: solved; 4: linearisation
 * failed; 5: not prepared). */
int cmpc_rti_step(void *handle, const double *p) {
  double t0 = cmpc_now();
  cmpc_t *m = (cmpc_t *)handle;
  cmpc_rti_t *r = &m->rti;
  double *stats = r->stats, lin = 0.0, prep = 0.0;
  for (int i = 13; i < CMPC_RTI_STATS; ++i) stats[i] = 0.0;
  if (!r->prepared) {
    stats[0] = CMPC_NOT_PREPARED;
    stats[1] = 0.0;
    return CMPC_NOT_PREPARED;
  }
  int status = cmpc_rti_feedback(m, p, &lin);
  memcpy(r->Xs, r->X, sizeof(r->X));
  memcpy(r->Us, r->U, sizeof(r->U));
  memcpy(r->LAMs, r->LAM, sizeof(r->LAM));
  if (CMPC_NC > 0) memcpy(r->LAMCs, r->LAMC, sizeof(double) * CMPC_N * CMPC_NC);
  int ok = status == 0 && cmpc_rti_finite(r->X, (CMPC_N + 1) * CMPC_NX) && cmpc_rti_finite(r->U, CMPC_N * CMPC_NU);
  if (ok) memcpy(r->u, r->U, sizeof(double) * CMPC_NU);
  double t_input = cmpc_now();
  r->prepared = 0;
  if (ok) {
    cmpc_rti_shift(r, r->Xs, r->Us, r->LAMs, r->LAMCs);
    prep = cmpc_rti_prepare(m);
  }
  stats[13] = lin + prep;
  stats[14] = prep;
  stats[15] = t_input - t0;
  stats[18] = r->prepared;
  stats[19] = ok;
  stats[16] = cmpc_now() - t0;
  return status;
}
