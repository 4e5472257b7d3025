/* crazympc: the Riccati recursion behind cmpc_qp_riccati.c (cmpc_riccati.h says what). */
#include <math.h>
#include <string.h>

#include "cmpc_riccati.h"

static int cmpc_ric_finite(const cmpc_real *v, int n) {
  for (int i = 0; i < n; ++i)
    if (!(v[i] - v[i] == 0)) return 0;
  return 1;
}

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
  if (!cmpc_ric_finite(&r->K[0][0], (int)(sizeof(r->K) / sizeof(cmpc_real))) ||
      !cmpc_ric_finite(&r->Pb[0][0], (int)(sizeof(r->Pb) / sizeof(cmpc_real))))
    return -1;
  return 0;
}

void cmpc_ric_sweep(cmpc_ric_t *r, const cmpc_ocp_qp *qp, const cmpc_real *q, const cmpc_real *dx0, cmpc_real *dX,
                    cmpc_real *dU) {
  cmpc_real p[CMPC_NX], sv[CMPC_NX], rb[CMPC_NU];
  memcpy(p, q + CMPC_N * CMPC_NX, sizeof(p));
  for (int k = CMPC_N - 1; k >= 0; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    for (int i = 0; i < CMPC_NX; ++i) sv[i] = r->Pb[k][i] + p[i];
    const cmpc_real *qu = q + CMPC_NZX + k * CMPC_NU, *qx = q + k * CMPC_NX;
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real v = qu[i] + st->g[CMPC_NX + i];
      for (int l = 0; l < CMPC_NX; ++l) v += st->B[l + i * CMPC_NX] * sv[l];
      rb[i] = v;
      r->kk[k][i] = -v;
    }
    cmpc_chol_solve_nu(r->L[k], r->kk[k]);
    if (k == 0) break;
    cmpc_real as[CMPC_NX] = {0};
    cmpc_at_mul(st->A, sv, as);
    for (int j = 0; j < CMPC_NX; ++j) {
      cmpc_real v = qx[j] + st->g[j] + as[j];
      for (int l = 0; l < CMPC_NU; ++l) v += r->K[k][l + j * CMPC_NU] * rb[l];
      p[j] = v;
    }
  }
  memcpy(dX, dx0, CMPC_NX * sizeof(cmpc_real));
  for (int k = 0; k < CMPC_N; ++k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *x = dX + k * CMPC_NX;
    cmpc_real *u = dU + k * CMPC_NU, *xn = dX + (k + 1) * CMPC_NX;
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real v = r->kk[k][i];
      for (int l = 0; l < CMPC_NX; ++l) v += r->K[k][i + l * CMPC_NU] * x[l];
      u[i] = v;
    }
    cmpc_ax_bu(st->A, st->B, x, u, st->b, xn);
  }
}

void cmpc_ric_column(cmpc_ric_t *r, const cmpc_ocp_qp *qp, int var, int k0, cmpc_real sigma, int kmax, cmpc_real *c) {
  cmpc_real p[CMPC_NX], rb[CMPC_NU];
  int is_u = var >= CMPC_NZX;
  int klast = is_u ? k0 : k0 - 1; /* the last stage with a feedforward term */
  memset(p, 0, sizeof(p));
  int kstart;
  if (is_u) {
    int i = (var - CMPC_NZX) % CMPC_NU;
    for (int l = 0; l < CMPC_NU; ++l) rb[l] = 0;
    rb[i] = sigma;
    for (int l = 0; l < CMPC_NU; ++l) r->kk[k0][l] = -rb[l];
    cmpc_chol_solve_nu(r->L[k0], r->kk[k0]);
    for (int j = 0; j < CMPC_NX; ++j) p[j] = r->K[k0][i + j * CMPC_NU] * sigma;
    kstart = k0 - 1;
  } else {
    p[var - k0 * CMPC_NX] = sigma;
    kstart = k0 - 1;
  }
  for (int k = kstart; k >= 0; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real v = 0;
      for (int l = 0; l < CMPC_NX; ++l) v += st->B[l + i * CMPC_NX] * p[l];
      rb[i] = v;
      r->kk[k][i] = -v;
    }
    cmpc_chol_solve_nu(r->L[k], r->kk[k]);
    if (k == 0) break;
    cmpc_real pn[CMPC_NX];
    cmpc_real ap[CMPC_NX] = {0};
    cmpc_at_mul(st->A, p, ap);
    for (int j = 0; j < CMPC_NX; ++j) {
      cmpc_real v = ap[j];
      for (int l = 0; l < CMPC_NU; ++l) v += r->K[k][l + j * CMPC_NU] * rb[l];
      pn[j] = v;
    }
    memcpy(p, pn, sizeof(p));
  }
  cmpc_real *X = c, *U = c + CMPC_NZX;
  memset(X, 0, CMPC_NX * sizeof(cmpc_real));
  for (int k = 0; k < kmax && k < CMPC_N; ++k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *x = X + k * CMPC_NX;
    cmpc_real *u = U + k * CMPC_NU, *xn = X + (k + 1) * CMPC_NX;
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real v = k <= klast ? r->kk[k][i] : 0;
      for (int l = 0; l < CMPC_NX; ++l) v += r->K[k][i + l * CMPC_NU] * x[l];
      u[i] = v;
    }
    cmpc_ax_bu(st->A, st->B, x, u, NULL, xn);
  }
  /* An input row of stage kmax reads U[kmax]: its feedback term too. */
  if (kmax < CMPC_N) {
    const cmpc_real *x = X + kmax * CMPC_NX;
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real v = kmax <= klast ? r->kk[kmax][i] : 0;
      for (int l = 0; l < CMPC_NX; ++l) v += r->K[kmax][i + l * CMPC_NU] * x[l];
      U[kmax * CMPC_NU + i] = v;
    }
  }
}

