/* crazympc: the Riccati recursion behind cmpc_qp_riccati.c (cmpc_riccati.h says what). */
#include <math.h>
#include <string.h>

#include "cmpc_riccati.h"

/* y += A x and y += A' x: the problem header's straight-line products over A's structural nonzeros
   (generate.a_products; the RK4 step's A has 100 of 169), or dense ones. */
#ifndef CMPC_A_NNZ
static void cmpc_a_mul(const cmpc_real *A, const cmpc_real *x, cmpc_real *y) {
  for (int j = 0; j < CMPC_NX; ++j)
    for (int i = 0; i < CMPC_NX; ++i) y[i] += A[i + j * CMPC_NX] * x[j];
}
static void cmpc_at_mul(const cmpc_real *A, const cmpc_real *x, cmpc_real *y) {
  for (int j = 0; j < CMPC_NX; ++j)
    for (int i = 0; i < CMPC_NX; ++i) y[j] += A[i + j * CMPC_NX] * x[i];
}
#endif

/* y = A x + y0 (y0 may be NULL: zero) + B u. */
static void cmpc_ax_bu(const cmpc_real *A, const cmpc_real *B, const cmpc_real *x, const cmpc_real *u,
                       const cmpc_real *y0, cmpc_real *y) {
  for (int i = 0; i < CMPC_NX; ++i) {
    cmpc_real v = y0 ? y0[i] : 0;
    for (int l = 0; l < CMPC_NU; ++l) v += B[i + l * CMPC_NX] * u[l];
    y[i] = v;
  }
  cmpc_a_mul(A, x, y);
}

/* Cholesky factor (lower, column-major, in place) of an NU x NU matrix; 0, or -1 if not PD. */
static int cmpc_chol_nu(cmpc_real *R) {
  for (int j = 0; j < CMPC_NU; ++j) {
    cmpc_real d = R[j + j * CMPC_NU];
    for (int k = 0; k < j; ++k) d -= R[j + k * CMPC_NU] * R[j + k * CMPC_NU];
    if (!(d > 0)) return -1;
    d = sqrt(d);
    R[j + j * CMPC_NU] = d;
    for (int i = j + 1; i < CMPC_NU; ++i) {
      cmpc_real v = R[i + j * CMPC_NU];
      for (int k = 0; k < j; ++k) v -= R[i + k * CMPC_NU] * R[j + k * CMPC_NU];
      R[i + j * CMPC_NU] = v / d;
    }
    for (int i = 0; i < j; ++i) R[i + j * CMPC_NU] = 0;
  }
  return 0;
}

/* v <- Rbar^-1 v with Rbar = L L'. */
static void cmpc_chol_solve_nu(const cmpc_real *L, cmpc_real *v) {
  for (int i = 0; i < CMPC_NU; ++i) {
    cmpc_real t = v[i];
    for (int k = 0; k < i; ++k) t -= L[i + k * CMPC_NU] * v[k];
    v[i] = t / L[i + i * CMPC_NU];
  }
  for (int i = CMPC_NU - 1; i >= 0; --i) {
    cmpc_real t = v[i];
    for (int k = i + 1; k < CMPC_NU; ++k) t -= L[k + i * CMPC_NU] * v[k];
    v[i] = t / L[i + i * CMPC_NU];
  }
}

int cmpc_ric_factor(cmpc_ric_t *r, const cmpc_ocp_qp *qp) {
  static cmpc_real P[CMPC_NX * CMPC_NX], PA[CMPC_NX * CMPC_NX], PB[CMPC_NX * CMPC_NU], S[CMPC_NU * CMPC_NX];
  memcpy(P, qp->HN, sizeof(P));
  for (int k = CMPC_N - 1; k >= 0; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *H = st->H, *A = st->A, *B = st->B;
    cmpc_real *L = r->L[k], *K = r->K[k];
    /* PA = P A, PB = P B (P symmetric, column-major). */
    for (int i = 0; i < CMPC_NX; ++i) { /* row i of P A = (A' P[:, i])' (P symmetric) */
      cmpc_real row[CMPC_NX] = {0};
      cmpc_at_mul(A, P + i * CMPC_NX, row);
      for (int j = 0; j < CMPC_NX; ++j) PA[i + j * CMPC_NX] = row[j];
    }
    for (int j = 0; j < CMPC_NU; ++j)
      for (int i = 0; i < CMPC_NX; ++i) {
        cmpc_real v = 0;
        for (int l = 0; l < CMPC_NX; ++l) v += P[i + l * CMPC_NX] * B[l + j * CMPC_NX];
        PB[i + j * CMPC_NX] = v;
      }
    /* Rbar = Huu + B' P B, S = Hux + B' P A. */
    for (int j = 0; j < CMPC_NU; ++j)
      for (int i = 0; i < CMPC_NU; ++i) {
        cmpc_real v = H[(CMPC_NX + i) + (CMPC_NX + j) * CMPC_NZ];
        for (int l = 0; l < CMPC_NX; ++l) v += B[l + i * CMPC_NX] * PB[l + j * CMPC_NX];
        L[i + j * CMPC_NU] = v;
      }
    for (int j = 0; j < CMPC_NX; ++j)
      for (int i = 0; i < CMPC_NU; ++i) {
        cmpc_real v = H[(CMPC_NX + i) + j * CMPC_NZ];
        for (int l = 0; l < CMPC_NX; ++l) v += B[l + i * CMPC_NX] * PA[l + j * CMPC_NX];
        S[i + j * CMPC_NU] = v;
      }
    if (cmpc_chol_nu(L) != 0) return -1;
    /* K = -Rbar^-1 S, column by column. */
    for (int j = 0; j < CMPC_NX; ++j) {
      cmpc_real *kj = K + j * CMPC_NU;
      for (int i = 0; i < CMPC_NU; ++i) kj[i] = -S[i + j * CMPC_NU];
      cmpc_chol_solve_nu(L, kj);
    }
    /* P_{k+1} b_k, then P_k = Hxx + A' P A + S' K (symmetric: the lower triangle, mirrored). */
    for (int i = 0; i < CMPC_NX; ++i) {
      cmpc_real v = 0;
      for (int l = 0; l < CMPC_NX; ++l) v += P[i + l * CMPC_NX] * st->b[l];
      r->Pb[k][i] = v;
    }
    if (k == 0) break;
    for (int j = 0; j < CMPC_NX; ++j) {
      cmpc_real apa[CMPC_NX] = {0}; /* column j of A' P A */
      cmpc_at_mul(A, PA + j * CMPC_NX, apa);
      for (int i = j; i < CMPC_NX; ++i) {
        cmpc_real v = H[i + j * CMPC_NZ] + apa[i];
        for (int l = 0; l < CMPC_NU; ++l) v += S[l + i * CMPC_NU] * K[l + j * CMPC_NU];
        P[i + j * CMPC_NX] = v;
        P[j + i * CMPC_NX] = v;
      }
    }
  }
  if (!cmpc_finite(&r->K[0][0], (int)(sizeof(r->K) / sizeof(cmpc_real))) ||
      !cmpc_finite(&r->Pb[0][0], (int)(sizeof(r->Pb) / sizeof(cmpc_real))))
    return -1;
  return 0;
}

/* One stage of a backward sweep: the value function's gradient s at stage k + 1 (with P_{k+1} b_k when
 * b is in play) and the stage's gradient (gx, gu; NULL: zero) give the feedforward term
 * kk_k = -Rbar_k^-1 (gu + B's) and, for k > 0, the gradient at stage k, p = gx + A's + K_k'(gu + B's). */
static void cmpc_back_stage(cmpc_ric_t *r, const cmpc_qp_stage *st, int k, const cmpc_real *s, const cmpc_real *gx,
                            const cmpc_real *gu, cmpc_real *p) {
  cmpc_real rb[CMPC_NU];
  for (int i = 0; i < CMPC_NU; ++i) {
    cmpc_real v = gu ? gu[i] : 0;
    for (int l = 0; l < CMPC_NX; ++l) v += st->B[l + i * CMPC_NX] * s[l];
    rb[i] = v;
    r->kk[k][i] = -v;
  }
  cmpc_chol_solve_nu(r->L[k], r->kk[k]);
  if (k == 0) return;
  cmpc_real as[CMPC_NX] = {0};
  cmpc_at_mul(st->A, s, as);
  for (int j = 0; j < CMPC_NX; ++j) {
    cmpc_real v = (gx ? gx[j] : 0) + as[j];
    for (int l = 0; l < CMPC_NU; ++l) v += r->K[k][l + j * CMPC_NU] * rb[l];
    p[j] = v;
  }
}

/* One stage of a forward sweep: u = K_k x + ff (ff NULL: zero) and, with xn, xn = A x + B u + b (b NULL:
 * zero). */
static void cmpc_fwd_stage(const cmpc_ric_t *r, const cmpc_qp_stage *st, int k, const cmpc_real *x,
                           const cmpc_real *ff, const cmpc_real *b, cmpc_real *u, cmpc_real *xn) {
  for (int i = 0; i < CMPC_NU; ++i) {
    cmpc_real v = ff ? ff[i] : 0;
    for (int l = 0; l < CMPC_NX; ++l) v += r->K[k][i + l * CMPC_NU] * x[l];
    u[i] = v;
  }
  if (xn) cmpc_ax_bu(st->A, st->B, x, u, b, xn);
}

void cmpc_ric_sweep(cmpc_ric_t *r, const cmpc_ocp_qp *qp, const cmpc_real *q, const cmpc_real *dx0, cmpc_real *dX,
                    cmpc_real *dU) {
  cmpc_real p[CMPC_NX], sv[CMPC_NX], gz[CMPC_NZ];
  memcpy(p, q + CMPC_N * CMPC_NX, sizeof(p));
  for (int k = CMPC_N - 1; k >= 0; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    for (int i = 0; i < CMPC_NX; ++i) {
      sv[i] = r->Pb[k][i] + p[i];
      gz[i] = q[k * CMPC_NX + i] + st->g[i];
    }
    for (int i = 0; i < CMPC_NU; ++i) gz[CMPC_NX + i] = q[CMPC_NZX + k * CMPC_NU + i] + st->g[CMPC_NX + i];
    cmpc_back_stage(r, st, k, sv, gz, gz + CMPC_NX, p);
  }
  memcpy(dX, dx0, CMPC_NX * sizeof(cmpc_real));
  for (int k = 0; k < CMPC_N; ++k)
    cmpc_fwd_stage(r, &qp->stage[k], k, dX + k * CMPC_NX, r->kk[k], qp->stage[k].b, dU + k * CMPC_NU,
                   dX + (k + 1) * CMPC_NX);
}

void cmpc_ric_column(cmpc_ric_t *r, const cmpc_ocp_qp *qp, int var, int k0, cmpc_real sigma, int kmax, cmpc_real *c) {
  cmpc_real p[CMPC_NX] = {0}, pn[CMPC_NX];
  int is_u = var >= CMPC_NZX;
  int klast = is_u ? k0 : k0 - 1; /* the last stage with a feedforward term */
  if (is_u) { /* the unit gradient on u_k0: stage k0 with nothing after it */
    cmpc_real gu[CMPC_NU] = {0}, zero[CMPC_NX] = {0};
    gu[(var - CMPC_NZX) % CMPC_NU] = sigma;
    cmpc_back_stage(r, &qp->stage[k0], k0, zero, NULL, gu, p);
  } else {
    p[var - k0 * CMPC_NX] = sigma;
  }
  for (int k = k0 - 1; k >= 0; --k) {
    cmpc_back_stage(r, &qp->stage[k], k, p, NULL, NULL, pn);
    if (k > 0) memcpy(p, pn, sizeof(p));
  }
  cmpc_real *X = c, *U = c + CMPC_NZX;
  memset(X, 0, CMPC_NX * sizeof(cmpc_real));
  /* up to stage kmax's states, and its inputs (an input row of stage kmax reads them) */
  for (int k = 0; k <= kmax && k < CMPC_N; ++k)
    cmpc_fwd_stage(r, &qp->stage[k], k, X + k * CMPC_NX, k <= klast ? r->kk[k] : NULL, NULL, U + k * CMPC_NU,
                   k < kmax ? X + (k + 1) * CMPC_NX : NULL);
}
