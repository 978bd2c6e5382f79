/* Full condensing (thesis sec. 2.4.1) and an unconstrained Riccati solve of the
 * multiple-shooting QP, for nmpc_gym.nmpc (loaded with ctypes by condensing.py).
 *
 * Compiled once per problem dimension with  -DNX=.. -DNU=.. -DNG=.. -DNGE=..
 * (compile-time sizes let gcc unroll and vectorise the small products); the
 * horizon N is a run-time argument. Same arithmetic as NumpyCondenser:
 *
 *   backward (Lyapunov)  P_N = H_e, p_N = g_e,  y = P c + p,
 *       K_k = B^T P A + S,  kc_k = B^T y + r,  D_k = R + B^T P B,
 *       P <- Q + A^T P A,   p <- q + A^T y;
 *   forward  T_0 = [I 0 ...],  T_{k+1} = A_k T_k (+ c_k in the constant column,
 *       B_k in the columns of du_k);   rows_k = [K_k kc_k] [T_k; e],
 *   Huu = rows (symmetrised, D_k on the diagonal), Hux, gu, and the constraint rows
 *   G_k = C_k^x T_k (+ C_k^u, + v_k), G_N = C_e T_N (+ v_e).
 *
 * All stage blocks are column-major, exactly as the CasADi buffers hold them.
 */
#include <math.h>
#include <string.h>

#ifndef NX
#error "compile with -DNX=<nx> -DNU=<nu> -DNG=<ng> -DNGE=<ng_e>"
#endif

#define NW (NX + NU)
#define LD (((NX) + 3) / 4 * 4) /* padded column length of the T blocks */
#define NV (LD / 4)                 /* 4-double vectors per padded column */
#define NUP (((NU) + 3) / 4 * 4)
#define NVU (NUP / 4)
#define NGP (NG > 0 ? NG : 1)

/* GCC/clang vector extension: 4 doubles, unaligned loads and stores allowed. */
typedef double v4d __attribute__((vector_size(32), aligned(8)));
#define NGEP (NGE > 0 ? NGE : 1)
#define NGMAX (NGP > NGEP ? NGP : NGEP)

typedef struct {
    /* inputs (CasADi prep buffers) */
    const double *M;   /* nx x N(nw+1) */
    const double *H;   /* nw x N nw */
    const double *g;   /* nw x N */
    const double *C;   /* ng x N nw */
    const double *v;   /* ng x N */
    const double *He;  /* nx x nx */
    const double *ge;  /* nx */
    const double *Ce;  /* nge x nx */
    const double *ve;  /* nge */
    /* condensed outputs */
    double *Hqp;       /* Huu at Hqp[i*ldh + j] */
    double *Hux;       /* nU x nx, row-major */
    double *gu;        /* nU */
    double *Aqp;       /* Gu of the kept rows at Aqp[r*lda + j] */
    double *Gx;        /* nrA x nx, row-major */
    double *gc;        /* nrA */
    /* Riccati gains */
    double *K;         /* N x nu x nx (row-major per stage) */
    double *kff;       /* N x nu */
    double *work;      /* see work_size() */
    long N, ldh, lda, skip;
    /* optional row penalties of riccati() (NULL: none), N NG + NGE values each:
     * 0.5 w_i (r_i - b_i)^2 + q_i (r_i - b_i) on the linearised row r_i */
    const double *wr, *qr, *br;
    /* optional fixed inputs of riccati() (NULL: none), N NU values: NaN = free, else
     * du_k[i] is fixed to the value (an active input bound); gop (N NU (NW+1), written
     * by riccati when ufix is set) and mu (N NU, written by forward when not NULL):
     * the gradient of the cost-to-go w.r.t. du_k, mu_k = Sb dx_k + Rb du_k + rb */
    const double *ufix;
    double *gop, *mu;
    /* optional input penalties of riccati() (NULL: none), N NU values each:
     * 0.5 wu_i du_i^2 + qu_i du_i (the barrier model of the input bounds in ipm()) */
    const double *wu, *qu;
    /* optional stores of riccati() (NULL: none) for riccati_vec(): the cost-to-go
     * Hessians P_{k+1} (N NX NX) and the Cholesky factors of R + B^T P B (N NU NU) */
    double *Ps, *Ls;
} cond_args;

long work_size(long N) {
    long nzt = NX + 1 + N * NU;
    return 2 * LD * nzt + N * (NU * NX + NU + NU * NU) + 4 * NX * NX + 4 * NX + 64;
}

long dims(long *out) {
    out[0] = NX; out[1] = NU; out[2] = NG; out[3] = NGE;
    return 0;
}

/* P A, P B, y = P c + p for the stage block M (A | B | c), P column-major. */
static inline void stage_products(const double *restrict P, const double *restrict p,
                                  const double *restrict Mk, double *restrict PA,
                                  double *restrict PB, double *restrict y) {
    v4d Pp[NX * NV];
    double *pp = (double *)Pp;
    for (int l = 0; l < NX; ++l)
        for (int i = 0; i < LD; ++i) pp[i + l * LD] = i < NX ? P[i + l * NX] : 0.0;
    for (int j = 0; j < NW + 1; ++j) {
        v4d acc[NV];
        for (int v = 0; v < NV; ++v) acc[v] = (v4d){0.0, 0.0, 0.0, 0.0};
        for (int l = 0; l < NX; ++l) {
            const double a = Mk[l + j * NX];
            for (int v = 0; v < NV; ++v) acc[v] += Pp[l * NV + v] * a;
        }
        const double *ac = (const double *)acc;
        double *dst = j < NX ? PA + j * NX : (j < NW ? PB + (j - NX) * NX : y);
        for (int i = 0; i < NX; ++i) dst[i] = ac[i] + (j == NW ? p[i] : 0.0);
    }
}

/* out (NX x n) = base + L R with L given padded (LD x NX, vectors), R (NX x n), all
 * column-major with leading dimension NX (base may be NULL). */
static inline void mm_x(int n, double *restrict out, const double *restrict base, int ldb,
                        const v4d *restrict Lp, const double *restrict R) {
    for (int j = 0; j < n; ++j) {
        v4d acc[NV];
        for (int v = 0; v < NV; ++v) acc[v] = (v4d){0.0, 0.0, 0.0, 0.0};
        for (int l = 0; l < NX; ++l) {
            const double r = R[l + j * NX];
            for (int v = 0; v < NV; ++v) acc[v] += Lp[l * NV + v] * r;
        }
        const double *ac = (const double *)acc;
        for (int i = 0; i < NX; ++i) out[i + j * NX] = ac[i] + (base ? base[i + j * ldb] : 0.0);
    }
}

/* the same with NU output rows: out (NU x n, ld NU) = base (ld ldb) + L R, L padded NUP x NX */
static inline void mm_u(int n, double *restrict out, const double *restrict base, int ldb,
                        const v4d *restrict Lp, const double *restrict R) {
    for (int j = 0; j < n; ++j) {
        v4d acc[NVU];
        for (int v = 0; v < NVU; ++v) acc[v] = (v4d){0.0, 0.0, 0.0, 0.0};
        for (int l = 0; l < NX; ++l) {
            const double r = R[l + j * NX];
            for (int v = 0; v < NVU; ++v) acc[v] += Lp[l * NVU + v] * r;
        }
        const double *ac = (const double *)acc;
        for (int i = 0; i < NU; ++i) out[i + j * NU] = ac[i] + base[i + j * ldb];
    }
}

/* padded transposes of A (LD x NX) and B (NUP x NX) of the stage block */
static inline void transposes_padded(const double *restrict Mk, v4d *restrict Atp, v4d *restrict Btp) {
    double *at = (double *)Atp, *bt = (double *)Btp;
    for (int l = 0; l < NX; ++l) {
        for (int i = 0; i < LD; ++i) at[i + l * LD] = i < NX ? Mk[l + i * NX] : 0.0;
        for (int i = 0; i < NUP; ++i) bt[i + l * NUP] = i < NU ? Mk[l + (NX + i) * NX] : 0.0;
    }
}

static int all_finite(const double *x, long n) {
    double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    long i = 0;
    for (; i + 8 <= n; i += 8)
        for (int j = 0; j < 8; ++j) acc[j] += x[i + j] - x[i + j];
    for (; i < n; ++i) acc[0] += x[i] - x[i];
    double s = 0.0;
    for (int j = 0; j < 8; ++j) s += acc[j];
    return s == 0.0;
}

int condense(cond_args *a) {
    const long N = a->N;
    const long nU = N * NU;
    const long nzt = NX + 1 + nU;
    double *w = a->work;
    double *T0 = w; w += LD * nzt;
    double *T1 = w; w += LD * nzt;
    double *Kx = w; w += N * NU * NX;   /* col-major nu x nx per stage */
    double *kc = w; w += N * NU;
    double *D = w; w += N * NU * NU;    /* col-major */
    double *P = w; w += NX * NX;
    double *Pn = w; w += NX * NX;
    double *PA = w; w += NX * NX;
    double *PB = w; w += NX * NU + NX;
    double *p = w; w += NX;
    double *pn = w; w += NX;
    double *y = w; w += NX;

    /* ---- backward Lyapunov recursion ---- */
    memcpy(P, a->He, sizeof(double) * NX * NX);
    memcpy(p, a->ge, sizeof(double) * NX);
    for (long k = N - 1; k >= 0; --k) {
        const double *Mk = a->M + k * NX * (NW + 1);
        const double *Hk = a->H + k * NW * NW;
        const double *gk = a->g + k * NW;
        stage_products(P, p, Mk, PA, PB, y);
        double *K = Kx + k * NU * NX, *kk = kc + k * NU, *Dk = D + k * NU * NU;
        v4d Atp[NX * NV], Btp[NX * NVU];
        transposes_padded(Mk, Atp, Btp);
        mm_u(NX, K, Hk + NX, NW, Btp, PA);                 /* S + B^T P A */
        mm_u(1, kk, gk + NX, NW, Btp, y);                  /* r + B^T y */
        mm_u(NU, Dk, Hk + NX + NX * NW, NW, Btp, PB);      /* R + B^T P B */
        if (k == 0) break; /* P_0 is not needed */
        mm_x(NX, Pn, Hk, NW, Atp, PA);                     /* Q + A^T P A */
        mm_x(1, pn, gk, NW, Atp, y);                       /* q + A^T y */
        double *t = P; P = Pn; Pn = t;
        t = p; p = pn; pn = t;
    }

    /* ---- forward recursion of T, Hessian and constraint rows ---- */
    double *T = T0, *Tn = T1;
    for (int c = 0; c <= NX; ++c)
        for (int i = 0; i < LD; ++i) T[i + c * LD] = (i == c) ? 1.0 : 0.0;
    v4d Apv[NX * NV];
    double *Ap = (double *)Apv;
    for (int i = 0; i < LD * NX; ++i) Ap[i] = 0.0;
    double *Hqp = a->Hqp;
    const long ldh = a->ldh, lda = a->lda, skip = a->skip;
    for (long k = 0; k <= N; ++k) {
        const long pk = NX + 1 + k * NU; /* nonzero columns of T_k */
        if (k < N) {
            /* Hessian rows of du_k */
            const double *K = Kx + k * NU * NX, *kk = kc + k * NU, *Dk = D + k * NU * NU;
            v4d Kp[NX * NVU];
            double *kp = (double *)Kp;
            for (int l = 0; l < NX; ++l)
                for (int i = 0; i < NUP; ++i) kp[i + l * NUP] = i < NU ? K[i + l * NU] : 0.0;
            for (long c = 0; c < pk; ++c) {
                v4d ov[NVU];
                for (int v = 0; v < NVU; ++v) ov[v] = (v4d){0.0, 0.0, 0.0, 0.0};
                const double *Tc = T + c * LD;
                for (int l = 0; l < NX; ++l) {
                    const double t = Tc[l];
                    for (int v = 0; v < NVU; ++v) ov[v] += Kp[l * NVU + v] * t;
                }
                const double *out = (const double *)ov;
                const long r0 = k * NU;
                if (c > NX) {
                    const long cu = c - NX - 1;
                    for (int i = 0; i < NU; ++i) {
                        Hqp[(r0 + i) * ldh + cu] = out[i];
                        Hqp[cu * ldh + r0 + i] = out[i];
                    }
                } else if (c < NX) {
                    for (int i = 0; i < NU; ++i) a->Hux[(r0 + i) * NX + c] = out[i];
                } else {
                    for (int i = 0; i < NU; ++i) a->gu[r0 + i] = out[i] + kk[i];
                }
            }
            for (int i = 0; i < NU; ++i)
                for (int j = 0; j < NU; ++j) {
                    Hqp[(k * NU + i) * ldh + k * NU + j] = Dk[i + j * NU];
                }
        }
        /* constraint rows of stage k (terminal rows at k = N) */
        const int ng = k < N ? NG : NGE;
        if (ng > 0) {
            const double *Ck = k < N ? a->C + k * NG * NW : a->Ce;
            const double *vk = k < N ? a->v + k * NG : a->ve;
            const long rbase = k * NG;
            for (long c = 0; c < pk; ++c) {
                double out[NGP > NGEP ? NGP : NGEP];
                for (int i = 0; i < ng; ++i) out[i] = 0.0;
                const double *Tc = T + c * LD;
                for (int l = 0; l < NX; ++l) {
                    const double t = Tc[l];
                    for (int i = 0; i < ng; ++i) out[i] += Ck[i + l * ng] * t;
                }
                for (int i = 0; i < ng; ++i) {
                    const long r = rbase + i;
                    if (r < skip) continue;
                    const long ra = r - skip;
                    if (c < NX) a->Gx[ra * NX + c] = out[i];
                    else if (c == NX) a->gc[ra] = out[i] + vk[i];
                    else a->Aqp[ra * lda + (c - NX - 1)] = out[i];
                }
            }
            if (k < N) {
                for (int i = 0; i < ng; ++i) {
                    const long r = rbase + i;
                    if (r < skip) continue;
                    for (int j = 0; j < NU; ++j) {
                        const double cu = Ck[i + (NX + j) * ng];
                        a->Aqp[(r - skip) * lda + k * NU + j] = cu;
                    }
                }
            }
        }
        if (k == N) break;
        /* T_{k+1} = A_k T_k, + c_k, + B_k */
        const double *Mk = a->M + k * NX * (NW + 1);
        for (int l = 0; l < NX; ++l)
            for (int i = 0; i < NX; ++i) Ap[i + l * LD] = Mk[i + l * NX];
        const v4d *Av = (const v4d *)Ap;
        long c = 0;
        for (; c + 1 < pk; c += 2) {
            v4d o0[NV], o1[NV];
            for (int v = 0; v < NV; ++v) { o0[v] = (v4d){0.0, 0.0, 0.0, 0.0}; o1[v] = o0[v]; }
            const double *t0 = T + c * LD, *t1 = T + (c + 1) * LD;
            for (int l = 0; l < NX; ++l) {
                const double s0 = t0[l], s1 = t1[l];
                for (int v = 0; v < NV; ++v) { o0[v] += Av[l * NV + v] * s0; o1[v] += Av[l * NV + v] * s1; }
            }
            v4d *d0 = (v4d *)(Tn + c * LD), *d1 = (v4d *)(Tn + (c + 1) * LD);
            for (int v = 0; v < NV; ++v) { d0[v] = o0[v]; d1[v] = o1[v]; }
        }
        for (; c < pk; ++c) {
            v4d o0[NV];
            for (int v = 0; v < NV; ++v) o0[v] = (v4d){0.0, 0.0, 0.0, 0.0};
            const double *t0 = T + c * LD;
            for (int l = 0; l < NX; ++l) {
                const double s0 = t0[l];
                for (int v = 0; v < NV; ++v) o0[v] += Av[l * NV + v] * s0;
            }
            v4d *d0 = (v4d *)(Tn + c * LD);
            for (int v = 0; v < NV; ++v) d0[v] = o0[v];
        }
        for (int i = 0; i < NX; ++i) Tn[i + NX * LD] += Mk[i + NW * NX];
        for (int j = 0; j < NU; ++j) {
            for (int i = 0; i < NX; ++i) Tn[i + (pk + j) * LD] = Mk[i + (NX + j) * NX];
            for (int i = NX; i < LD; ++i) Tn[i + (pk + j) * LD] = 0.0;
        }
        double *t = T; T = Tn; Tn = t;
    }
    /* all outputs finite? (x - x is NaN exactly for inf / NaN; independent lanes) */
    const long nrA = N * NG + NGE - skip;
    int bad = !all_finite(a->gu, nU) || !all_finite(a->Hux, nU * NX);
    for (long i = 0; i < nU && !bad; ++i) bad = !all_finite(Hqp + i * ldh, nU);
    if (nrA > 0) {
        bad = bad || !all_finite(a->Gx, nrA * NX) || !all_finite(a->gc, nrA);
        for (long i = 0; i < nrA && !bad; ++i) bad = !all_finite(a->Aqp + i * lda, nU);
    }
    return bad;
}

/* Unconstrained Riccati factorisation (backward sweep) of the multiple-shooting QP
 * without inequality constraints: du_k = K_k dx_k + kff_k. Returns 0, or k+1 if the
 * reduced Hessian R + B^T P B of stage k is not positive definite. */
/* Stage blocks with the row penalties of a->wr/qr/br added (Gauss-Newton form of
 * an eliminated soft-constraint slack, thesis (2.58)):
 *   H += C^T diag(w) C,  g += C^T (w (v - b) + q)
 * for the nr rows (C nr x n col-major, values v). Returns 1 if a penalty applies
 * (then Hm/gm hold the modified blocks, leading dimension n), else 0. */
static int penalised(const cond_args *a, long r0, int nr, int n, const double *Hk, int ldh,
                     const double *gk, const double *Ck, const double *vk, double *Hm,
                     double *gm) {
    if (!a->wr) return 0;
    int any = 0;
    for (int i = 0; i < nr; ++i) any |= a->wr[r0 + i] != 0.0 || a->qr[r0 + i] != 0.0;
    if (!any) return 0;
    for (int j = 0; j < n; ++j) {
        for (int i = 0; i < n; ++i) Hm[i + j * n] = Hk[i + j * ldh];
        gm[j] = gk[j];
    }
    /* the penalised rows transposed (contiguous along the stage variables), then the
     * rank-nr update H += C^T diag(w) C column by column with contiguous inner loops */
    double CT[NW * NGMAX], wv[NGMAX];
    int ni = 0;
    for (int i = 0; i < nr; ++i) {
        const double wi = a->wr[r0 + i];
        if (wi == 0.0 && a->qr[r0 + i] == 0.0) continue;
        const double e = wi * (vk[i] - a->br[r0 + i]) + a->qr[r0 + i];
        for (int j = 0; j < n; ++j) {
            const double cj = Ck[i + j * nr];
            gm[j] += cj * e;
            CT[j + ni * n] = cj;
        }
        wv[ni++] = wi;
    }
    for (int j = 0; j < n; ++j) {
        double *Hj = Hm + j * n;
        for (int q = 0; q < ni; ++q) {
            const double wc = wv[q] * CT[j + q * n];
            if (wc == 0.0) continue;
            const double *cq = CT + q * n;
            for (int l = 0; l < n; ++l) Hj[l] += wc * cq[l];
        }
    }
    return 1;
}

int riccati(cond_args *a) {
    const long N = a->N;
    double *w = a->work;
    double *P = w; w += NX * NX;
    double *Pn = w; w += NX * NX;
    double *PA = w; w += NX * NX;
    double *PB = w; w += NX * NU + NX;
    double *p = w; w += NX;
    double *pn = w; w += NX;
    double *y = w; w += NX;
    {
        double Hm[NX * NX], gm[NX];
        if (NGE > 0 && penalised(a, N * NG, NGE, NX, a->He, NX, a->ge, a->Ce, a->ve, Hm, gm)) {
            memcpy(P, Hm, sizeof(double) * NX * NX);
            memcpy(p, gm, sizeof(double) * NX);
        } else {
            memcpy(P, a->He, sizeof(double) * NX * NX);
            memcpy(p, a->ge, sizeof(double) * NX);
        }
    }
    for (long k = N - 1; k >= 0; --k) {
        const double *Mk = a->M + k * NX * (NW + 1);
        const double *Hk = a->H + k * NW * NW;
        const double *gk = a->g + k * NW;
        double Hm[NW * NW], gm[NW];
        if (NG > 0 && penalised(a, k * NG, NG, NW, Hk, NW, gk, a->C + k * NG * NW, a->v + k * NG,
                                Hm, gm)) {
            Hk = Hm;
            gk = gm;
        }
        if (a->wu) { /* input penalties on the diagonal of the uu block */
            if (Hk != Hm) {
                for (int j = 0; j < NW * NW; ++j) Hm[j] = Hk[j];
                for (int j = 0; j < NW; ++j) gm[j] = gk[j];
                Hk = Hm;
                gk = gm;
            }
            for (int i = 0; i < NU; ++i) {
                Hm[(NX + i) + (NX + i) * NW] += a->wu[k * NU + i];
                gm[NX + i] += a->qu[k * NU + i];
            }
        }
        if (a->Ps) memcpy(a->Ps + k * NX * NX, P, sizeof(double) * NX * NX);
        stage_products(P, p, Mk, PA, PB, y);
        double Rb[NU * NU], Sb[NU * NX], rb[NU]; /* column-major */
        v4d Atp[NX * NV], Btp[NX * NVU];
        transposes_padded(Mk, Atp, Btp);
        mm_u(NX, Sb, Hk + NX, NW, Btp, PA);
        mm_u(1, rb, gk + NX, NW, Btp, y);
        mm_u(NU, Rb, Hk + NX + NX * NW, NW, Btp, PB);
        /* fixed inputs: K_A = 0, kff_A = b_A; the free ones minimise with du_A fixed
         * (Rb_FF u_F = -(Sb_F dx + rb_F + Rb_FA b_A)): Rb becomes block diagonal with
         * an identity on the fixed components, and the rhs carries Rb_FA b_A. */
        int fixed[NU];
        int nfix = 0;
        const double *uf = a->ufix ? a->ufix + k * NU : 0;
        if (uf) {
            double *gk_op = a->gop + k * NU * (NW + 1);
            for (int j = 0; j < NX; ++j)
                for (int i = 0; i < NU; ++i) gk_op[i + j * NU] = Sb[i + j * NU];
            for (int j = 0; j < NU; ++j)
                for (int i = 0; i < NU; ++i) gk_op[i + (NX + j) * NU] = Rb[i + j * NU];
            for (int i = 0; i < NU; ++i) gk_op[i + NW * NU] = rb[i];
            for (int i = 0; i < NU; ++i) {
                fixed[i] = !isnan(uf[i]);
                nfix += fixed[i];
            }
            if (nfix) {
                for (int i = 0; i < NU; ++i) {
                    if (fixed[i]) continue;
                    for (int j = 0; j < NU; ++j)
                        if (fixed[j]) rb[i] += Rb[i + j * NU] * uf[j];
                }
                for (int i = 0; i < NU; ++i)
                    for (int j = 0; j < NU; ++j)
                        if ((fixed[i] || fixed[j]) && i != j) Rb[i + j * NU] = 0.0;
                for (int i = 0; i < NU; ++i) {
                    if (!fixed[i]) continue;
                    Rb[i + i * NU] = 1.0;
                    rb[i] = -uf[i];
                    for (int j = 0; j < NX; ++j) Sb[i + j * NU] = 0.0;
                }
            }
        }
        /* Cholesky Rb = L L^T (lower, in place) */
        /* pivots relative to their own diagonal entry (a barrier or kink weight of 1e12
         * on one input direction must not make the others look singular) */
        double diag0[NU];
        for (int i = 0; i < NU; ++i) diag0[i] = Rb[i + i * NU];
        for (int j = 0; j < NU; ++j) {
            double d = Rb[j + j * NU];
            for (int l = 0; l < j; ++l) d -= Rb[j + l * NU] * Rb[j + l * NU];
            if (!isfinite(d)) return (int)k + 1;
            if (!(d > 1e-12 * diag0[j])) {
                /* in the interior point (input barriers bound) a pivot lost to cancellation
                 * under barrier weights ~1e12 is regularised (an inexact Newton step, which
                 * the method tolerates); elsewhere it means not positive definite */
                if (!a->wu || !(diag0[j] > 0.0)) return (int)k + 1;
                d = 1e-12 * diag0[j];
            }
            d = sqrt(d);
            Rb[j + j * NU] = d;
            for (int i = j + 1; i < NU; ++i) {
                double s = Rb[i + j * NU];
                for (int l = 0; l < j; ++l) s -= Rb[i + l * NU] * Rb[j + l * NU];
                Rb[i + j * NU] = s / d;
            }
        }
        if (a->Ls) memcpy(a->Ls + k * NU * NU, Rb, sizeof(double) * NU * NU);
        /* K = -Rb^{-1} Sb, kff = -Rb^{-1} rb (columns of Sb, then rb) */
        double *K = a->K + k * NU * NX, *kf = a->kff + k * NU;
        double X[NU * (NX + 1)];
        for (int j = 0; j <= NX; ++j) {
            double col[NU];
            for (int i = 0; i < NU; ++i) col[i] = j < NX ? Sb[i + j * NU] : rb[i];
            for (int i = 0; i < NU; ++i) { /* forward L z = col */
                double s = col[i];
                for (int l = 0; l < i; ++l) s -= Rb[i + l * NU] * col[l];
                col[i] = s / Rb[i + i * NU];
            }
            for (int i = NU - 1; i >= 0; --i) { /* backward L^T x = z */
                double s = col[i];
                for (int l = i + 1; l < NU; ++l) s -= Rb[l + i * NU] * col[l];
                col[i] = s / Rb[i + i * NU];
            }
            for (int i = 0; i < NU; ++i) X[i + j * NU] = -col[i];
        }
        for (int i = 0; i < NU; ++i) {
            for (int j = 0; j < NX; ++j) K[i * NX + j] = X[i + j * NU]; /* row-major */
            kf[i] = X[i + NX * NU];
        }
        if (k == 0) break;
        /* P <- Q + A^T P A + Sb^T K,  p <- q + A^T y + Sb^T kff (with the original Sb:
         * also right with fixed inputs, K_A = 0, kff_A = b_A) */
        if (uf && nfix) {
            const double *gk_op = a->gop + k * NU * (NW + 1);
            for (int j = 0; j < NX; ++j)
                for (int i = 0; i < NU; ++i) Sb[i + j * NU] = gk_op[i + j * NU];
        }
        double SbT[NX * NU];
        for (int i = 0; i < NX; ++i)
            for (int l = 0; l < NU; ++l) SbT[i + l * NX] = Sb[l + i * NU];
        mm_x(NX, Pn, Hk, NW, Atp, PA);
        mm_x(1, pn, gk, NW, Atp, y);
        for (int j = 0; j <= NX; ++j) {
            double *dst = j < NX ? Pn + j * NX : pn;
            for (int l = 0; l < NU; ++l) {
                const double xl = X[l + j * NU];
                for (int i = 0; i < NX; ++i) dst[i] += SbT[i + l * NX] * xl;
            }
        }
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < j; ++i) {
                const double s = 0.5 * (Pn[i + j * NX] + Pn[j + i * NX]);
                Pn[i + j * NX] = s;
                Pn[j + i * NX] = s;
            }
        double *t = P; P = Pn; Pn = t;
        t = p; p = pn; pn = t;
    }
    return 0;
}

/* The gradient-only Riccati sweep: with the Hessians (P_{k+1}, the factors of
 * R + B^T P B and the gains K) of the last riccati() call with a->Ps/Ls set, and new
 * linear terms (a->qr, a->qu; a->wr, a->wu unchanged), only the feed-forward changes:
 *   y = P_{k+1} c + p,  rb = r + B^T y,  kff = -(R + B^T P B)^{-1} rb,
 *   p <- q + A^T y + K^T rb   (S_b^T kff = K^T rb, as K = -(R + B^T P B)^{-1} S_b),
 * O(N (nx^2 + nx nu)) instead of O(N nx^3). No fixed inputs. */
static void grad_rows(const cond_args *a, long r0, int nr, int n, const double *gk,
                      const double *Ck, const double *vk, double *gm) {
    for (int j = 0; j < n; ++j) gm[j] = gk[j];
    if (!a->wr) return;
    for (int i = 0; i < nr; ++i) {
        const double wi = a->wr[r0 + i], qi = a->qr[r0 + i];
        if (wi == 0.0 && qi == 0.0) continue;
        const double e = wi * (vk[i] - a->br[r0 + i]) + qi;
        for (int j = 0; j < n; ++j) gm[j] += Ck[i + j * nr] * e;
    }
}

int riccati_vec(cond_args *a) {
    const long N = a->N;
    double p[NX], pn[NX], y[NX];
    if (NGE > 0) grad_rows(a, N * NG, NGE, NX, a->ge, a->Ce, a->ve, p);
    else for (int i = 0; i < NX; ++i) p[i] = a->ge[i];
    for (long k = N - 1; k >= 0; --k) {
        const double *Mk = a->M + k * NX * (NW + 1);
        const double *P = a->Ps + k * NX * NX;
        const double *L = a->Ls + k * NU * NU;
        double gm[NW];
        if (NG > 0) grad_rows(a, k * NG, NG, NW, a->g + k * NW, a->C + k * NG * NW, a->v + k * NG, gm);
        else for (int j = 0; j < NW; ++j) gm[j] = a->g[k * NW + j];
        if (a->qu)
            for (int i = 0; i < NU; ++i) gm[NX + i] += a->qu[k * NU + i];
        const double *c = Mk + NW * NX;
        for (int i = 0; i < NX; ++i) y[i] = p[i];
        for (int l = 0; l < NX; ++l) {
            const double cl = c[l];
            for (int i = 0; i < NX; ++i) y[i] += P[i + l * NX] * cl;
        }
        double rb[NU], col[NU];
        for (int i = 0; i < NU; ++i) {
            double sum = gm[NX + i];
            const double *Bi = Mk + (NX + i) * NX;
            for (int l = 0; l < NX; ++l) sum += Bi[l] * y[l];
            rb[i] = sum;
            col[i] = sum;
        }
        for (int i = 0; i < NU; ++i) { /* L z = rb, L^T x = z */
            double sum = col[i];
            for (int l = 0; l < i; ++l) sum -= L[i + l * NU] * col[l];
            col[i] = sum / L[i + i * NU];
        }
        for (int i = NU - 1; i >= 0; --i) {
            double sum = col[i];
            for (int l = i + 1; l < NU; ++l) sum -= L[l + i * NU] * col[l];
            col[i] = sum / L[i + i * NU];
        }
        double *kf = a->kff + k * NU;
        for (int i = 0; i < NU; ++i) kf[i] = -col[i];
        if (k == 0) break;
        const double *K = a->K + k * NU * NX;
        for (int j = 0; j < NX; ++j) {
            double sum = gm[j];
            const double *Aj = Mk + j * NX;
            for (int l = 0; l < NX; ++l) sum += Aj[l] * y[l];
            for (int i = 0; i < NU; ++i) sum += K[i * NX + j] * rb[i];
            pn[j] = sum;
        }
        for (int j = 0; j < NX; ++j) p[j] = pn[j];
    }
    return 0;
}

/* Forward sweep dx_{k+1} = A_k dx_k + B_k du_k + c_k from dx_0. With use_gain the
 * inputs are the Riccati feedback du_k = K_k dx_k + kff_k (written to du), else du
 * is given. dx is (N+1) x nx (stage-major), du N x nu. If rows is not NULL, the
 * linearised constraint rows v_k + C_k (dx_k, du_k) and v_e + C_e dx_N are written
 * to it (N ng + ng_e values, stage-major). */
int forward(cond_args *a, const double *dx0, double *dx, double *du, double *rows, int use_gain) {
    const long N = a->N;
    for (int i = 0; i < NX; ++i) dx[i] = dx0[i];
    for (long k = 0; k < N; ++k) {
        const double *Mk = a->M + k * NX * (NW + 1);
        const double *x = dx + k * NX;
        double *u = du + k * NU;
        if (use_gain) {
            const double *K = a->K + k * NU * NX, *kf = a->kff + k * NU;
            for (int i = 0; i < NU; ++i) {
                double s = kf[i];
                for (int l = 0; l < NX; ++l) s += K[i * NX + l] * x[l];
                u[i] = s;
            }
        }
        if (a->mu) {
            const double *G = a->gop + k * NU * (NW + 1);
            double *m = a->mu + k * NU;
            for (int i = 0; i < NU; ++i) {
                double s = G[i + NW * NU];
                for (int l = 0; l < NX; ++l) s += G[i + l * NU] * x[l];
                for (int l = 0; l < NU; ++l) s += G[i + (NX + l) * NU] * u[l];
                m[i] = s;
            }
        }
        double o[NX];
        for (int i = 0; i < NX; ++i) o[i] = Mk[i + NW * NX];
        for (int l = 0; l < NX; ++l) {
            const double s = x[l];
            for (int i = 0; i < NX; ++i) o[i] += Mk[i + l * NX] * s;
        }
        for (int j = 0; j < NU; ++j) {
            const double s = u[j];
            for (int i = 0; i < NX; ++i) o[i] += Mk[i + (NX + j) * NX] * s;
        }
        for (int i = 0; i < NX; ++i) dx[(k + 1) * NX + i] = o[i];
#if NG > 0
        if (rows) {
            const double *Ck = a->C + k * NG * NW;
            double r[NG];
            for (int i = 0; i < NG; ++i) r[i] = a->v[k * NG + i];
            for (int l = 0; l < NW; ++l) {
                const double s = l < NX ? x[l] : u[l - NX];
                for (int i = 0; i < NG; ++i) r[i] += Ck[i + l * NG] * s;
            }
            for (int i = 0; i < NG; ++i) rows[k * NG + i] = r[i];
        }
#endif
    }
#if NGE > 0
    if (rows) {
        const double *x = dx + N * NX;
        for (int i = 0; i < NGE; ++i) {
            double r = a->ve[i];
            for (int l = 0; l < NX; ++l) r += a->Ce[i + l * NGE] * x[l];
            rows[N * NG + i] = r;
        }
    }
#endif
    return 0;
}

/* The unconstrained Riccati shortcut of one RTI in one call: forward sweep with the
 * gains from dx0, then the check that the step meets every input bound
 * (lbu - U <= du <= ubu - U) and every constraint row from row `skip` on
 * (lg <= rows <= ug), all to `tol`, and that dx is finite. Returns 0 if the
 * unconstrained step is the QP's solution, 1 otherwise (NaN fails the checks). */
int shortcut(cond_args *a, const double *dx0, double *dx, double *du, double *rows,
             const double *lbu, const double *ubu, const double *U, const double *lg,
             const double *ug, double tol) {
    forward(a, dx0, dx, du, rows, 1);
    const long N = a->N;
    const long nU = N * NU;
    for (long i = 0; i < nU; ++i) {
        const double d = du[i], u = U[i];
        if (!(d >= lbu[i] - u - tol && d <= ubu[i] - u + tol)) return 1;
    }
    if (rows) {
        const long nr = N * NG + NGE;
        for (long r = a->skip; r < nr; ++r)
            if (!(rows[r] >= lg[r] - tol && rows[r] <= ug[r] + tol)) return 1;
    }
    return all_finite(dx, (N + 1) * NX) ? 0 : 1;
}

/* The Riccati active-set solve of the QP (nmpc_gym RTISolver._riccati_active_set, which
 * documents the method). Every soft side j (signed violation s = r - ug or lg - r,
 * penalty z s + Z s^2 / 2 for s > 0) is in one of three states:
 *   0 inactive (s <= 0, multiplier 0),
 *   1 penalised (s > 0: the slack eliminated, H += Z C^T C, g += C^T (Z (r - b) + z)),
 *   2 at its kink (s = 0 with multiplier lambda in [0, z]: the row held as an equality
 *     by the quadratic penalty W s^2 / 2, W = KINK_W z, so lambda = W s and the
 *     residual s = lambda / W <= 1 / KINK_W);
 * inputs beyond a bound are fixed at it and released when the cost-to-go gradient mu
 * pulls them inside. After each sweep: inactive -> kink (z > 0) or penalised (z = 0)
 * when s > tol; kink -> inactive when lambda < 0, -> penalised when lambda > z;
 * penalised -> kink (z > 0) or inactive when s < -tol. Arrays:
 *   ns2 soft sides: row (absolute row index), up (1 upper / 0 lower side), Z, z, laid
 *     out as the lower sides of ns2/2 rows, then their upper sides (of one row at most
 *     one side is active: the more violated one);
 *   lbd, ubd: N nu step bounds (lbu - U, ubu - U); lg, ug: bounds of all rows;
 *   hard: nh indices of the rows that must hold without slack;
 *   fix (N nu: -1 / 0 / 1 lower / free / upper) and act (ns2: 0 / 1 / 2 inactive /
 *     penalised / kink): the sets, in (with *warm) and out (the final sets);
 *   s (ns2 out: the slacks).
 * a->wr/qr/br/ufix/gop/mu must be bound (non-NULL). Returns the sweeps used (> 0) on
 * success, 0 if not applicable (both sides of a row active, a hard row violated, not
 * settled within max_iter sweeps, a non-PD reduced Hessian, non-finite values). */
#define KINK_W 1e4
#define KINK_EPS 1e-6
#define KINK_REFINE 2
int active_set(cond_args *a, const double *dx0, double *dx, double *du, double *rows,
               long ns2, const long *row, const int *up, const double *Z, const double *z,
               const double *lbd, const double *ubd, const double *lg, const double *ug,
               long nh, const long *hard, int *fix, int *act, double *s, const int *warm,
               int max_iter, double tol) {
    const long N = a->N;
    const long nU = N * NU;
    const long nr = N * NG + NGE;
    double *wr = (double *)a->wr, *qr = (double *)a->qr, *br = (double *)a->br;
    double *ufix = (double *)a->ufix;
    /* start: with *warm the sets in fix/act (the caller's guess: the previous sampling
     * instant's sets, shifted), else the unconstrained step in du/rows (from
     * shortcut()): violated inputs fixed, violated sides at their kink (or penalised if
     * they have no linear part) */
    if (!*warm) {
        for (long i = 0; i < nU; ++i)
            fix[i] = du[i] < lbd[i] - tol ? -1 : (du[i] > ubd[i] + tol ? 1 : 0);
        for (long j = 0; j < ns2; ++j) {
            const double r = rows[row[j]];
            const double v = up[j] ? r - ug[row[j]] : lg[row[j]] - r;
            act[j] = v > tol ? (z[j] > 0.0 ? 2 : 1) : 0;
        }
    }
    int sweeps = 0, settled = 0;
    while (sweeps < max_iter) {
        for (long r = 0; r < nr; ++r) wr[r] = qr[r] = 0.0;
        for (long j = 0; j < ns2; ++j) {
            if (!act[j]) continue;
            const long r = row[j];
            if (wr[r] != 0.0 || qr[r] != 0.0) return 0; /* both sides of one row */
            if (act[j] == 2) {
                wr[r] = KINK_W * z[j];
                qr[r] = 0.0;
            } else {
                wr[r] = Z[j];
                qr[r] = up[j] ? z[j] : -z[j];
            }
            br[r] = up[j] ? ug[r] : lg[r];
        }
        for (long i = 0; i < nU; ++i) ufix[i] = fix[i] < 0 ? lbd[i] : (fix[i] > 0 ? ubd[i] : NAN);
        if (riccati(a) != 0) return 0;
        forward(a, dx0, dx, du, rows, 1);
        ++sweeps;
        int changed = 0;
        for (long j = 0; j < ns2; ++j) {
            const double r = rows[row[j]];
            const double v = up[j] ? r - ug[row[j]] : lg[row[j]] - r;
            s[j] = v;
            int aj = act[j];
            if (aj == 0) {
                if (v > tol) aj = z[j] > 0.0 ? 2 : 1;
            } else if (aj == 1) {
                if (v < -tol) aj = z[j] > 0.0 ? 2 : 0;
            } else {
                const double lam = KINK_W * v; /* lambda / z */
                if (lam < -KINK_EPS) aj = 0;
                else if (lam > 1.0 + KINK_EPS) aj = 1;
            }
            if (aj != act[j]) changed = 1;
            act[j] = aj;
        }
        /* the sides are [lower sides of ns2/2 rows, their upper sides]: at most one side
         * of a row is active (lb < ub: both cannot be violated); keep the more violated */
        for (long j = 0, h = ns2 / 2; j < h; ++j)
            if (act[j] && act[j + h]) {
                if (s[j] >= s[j + h]) act[j + h] = 0;
                else act[j] = 0;
            }
        /* inputs: release wrong-signed multipliers, fix new violations */
        for (long i = 0; i < nU; ++i) {
            const double m = a->mu[i];
            int f = fix[i];
            if (f > 0 && m > tol) f = 0;
            else if (f < 0 && m < -tol) f = 0;
            else if (f == 0 && du[i] < lbd[i] - tol) f = -1;
            else if (f == 0 && du[i] > ubd[i] + tol) f = 1;
            if (f != fix[i]) { fix[i] = f; changed = 1; }
        }
        if (!changed) { settled = 1; break; }
    }
    if (!settled) return 0;
    /* augmented-Lagrangian refinement of the kinks: the penalty W s^2 / 2 leaves the
     * residual s = lambda / W; with the force f = W (r - b) + q of the last sweep as the
     * linear term q, each sweep divides the residual by ~W. Then every set is checked
     * again (the rows moved by <= 1 / KINK_W): any change and the path does not apply. */
    int nk = 0;
    for (long j = 0; j < ns2; ++j) nk += act[j] == 2;
    for (int rep = 0; nk && rep < KINK_REFINE; ++rep) {
        for (long j = 0; j < ns2; ++j) {
            if (act[j] != 2) continue;
            const long r = row[j];
            qr[r] += wr[r] * (rows[r] - br[r]);
        }
        if (riccati(a) != 0) return 0;
        forward(a, dx0, dx, du, rows, 1);
        ++sweeps;
    }
    if (nk) {
        for (long j = 0; j < ns2; ++j) {
            const double r = rows[row[j]];
            const double v = up[j] ? r - ug[row[j]] : lg[row[j]] - r;
            s[j] = v;
            if (act[j] == 0 && v > tol) return 0;
            if (act[j] == 1 && v < -tol) return 0;
            if (act[j] == 2) {
                const long rr = row[j];
                const double f = wr[rr] * (rows[rr] - br[rr]) + qr[rr]; /* d cost / d r */
                const double lam = (up[j] ? f : -f) / z[j];
                if (lam < -KINK_EPS || lam > 1.0 + KINK_EPS) return 0;
            }
        }
        for (long i = 0; i < nU; ++i) {
            const double m = a->mu[i];
            if ((fix[i] > 0 && m > tol) || (fix[i] < 0 && m < -tol)) return 0;
            if (fix[i] == 0 && (du[i] < lbd[i] - tol || du[i] > ubd[i] + tol)) return 0;
        }
    }
    for (long i = 0; i < nU; ++i) {
        if (fix[i] < 0) du[i] = lbd[i];      /* exact bound values (round-off) */
        else if (fix[i] > 0) du[i] = ubd[i];
        if (!(du[i] >= lbd[i] - tol && du[i] <= ubd[i] + tol)) return 0;
    }
    for (long h = 0; h < nh; ++h) {
        const long r = hard[h];
        if (!(rows[r] >= lg[r] - tol && rows[r] <= ug[r] + tol)) return 0;
    }
    if (!all_finite(dx, (N + 1) * NX) || !all_finite(du, nU)) return 0;
    for (long j = 0; j < ns2; ++j) s[j] = act[j] && s[j] > 0.0 ? s[j] : 0.0;
    return sweeps;
}


/* ---------------------------------------------------------------------------------
 * Primal-dual interior-point solve of the multiple-shooting QP (2.58) with Riccati
 * sweeps (Mehrotra predictor-corrector; the structure-exploiting IPM of HPIPM, here
 * for one QP per sampling instant, O(N) per iteration).
 *
 * Inequalities (m "sides", each g_j(w) >= 0 with g linear in the step w = (dx, du)):
 *   row sides j < nsd: g = r - lg[row] (lower) or ug[row] - r (upper), r the linearised
 *     row; soft sides (soft[j]) have a slack s >= 0 in g + s >= 0 with the penalty
 *     z s + Z s^2 / 2 (the L1 / L2 soft constraints of (2.58));
 *   input sides: g = du - lbd or ubd - du (N nu each; infinite bounds are skipped).
 * Each side has t = g + s >= 0 with multiplier lam, each slack s its multiplier nu.
 * One Newton step eliminates t, lam, s, nu side by side: the side becomes the
 * quadratic model W g^2 / 2 + qh g of the stage cost (rows: the row penalties
 * wr, qr of riccati(), inputs: wu, qu), with
 *   hard: W = lam / t,  dlam0 = (rc1 - lam rp) / t;
 *   soft: D = Z + lam / t + nu / s,  e = (-rs + rc1 / t - lam rp / t + rc2 / s) / D,
 *         (a pure-L2 side, z = 0, has a free slack: no nu, the nu / s and rc2 terms drop;
 *         s >= 0 is redundant there, since s < 0 only costs more),
 *         W = (lam / t) (Z + nu / s) / D,  dlam0 = (rc1 - lam rp) / t - lam e / t;
 *   qh = -W g - lam - dlam0        (rp = g + s - t, rs = z + Z s - lam - nu,
 *                                   rc1 = sigma mu - t lam (- corrector), rc2 likewise),
 * one Riccati sweep + one forward sweep give the Newton target w+, and
 *   dg = g(w+) - g(w),  ds = e - lam dg / (t D),  dt = dg + ds + rp,
 *   dlam = (rc1 - lam dt) / t,  dnu = (rc2 - nu ds) / s.
 * The QP's equations are linear, so the step w <- w + alpha (w+ - w) scales every
 * linear residual by (1 - alpha). Converged when mu < tol (relative to the largest L1
 * penalty) and |rp|, |rs| and the dual residual factor prod(1 - alpha) are below IPM_RES.
 *
 * In/out: dx, du, rows hold the iterate (in: any start, e.g. the shortcut's step; out:
 * the QP's solution), slack (nsd) the slacks. Returns the iterations (> 0) or 0 (not
 * converged within max_iter even to IPM_ACCEPT, a non-PD reduced Hessian, non-finite
 * values); p->inexact says the iterate met only IPM_ACCEPT.
 */
typedef struct {
    long nsd;                  /* row sides */
    const long *row;           /* their absolute rows */
    const int *up, *soft;      /* upper side?, soft? */
    const double *Z, *z;       /* soft penalties (per side) */
    const double *lbd, *ubd;   /* N nu step bounds */
    const double *lg, *ug;     /* bounds of all rows */
    double *wu, *qu;           /* N nu work (input penalties) */
    double *work;              /* ipm_work_size() doubles */
    double *slack;             /* nsd out */
    long max_iter;
    double tol;
    double mu_out;             /* out: final mu */
    long start_zero;           /* start from the zero step (else from dx, du, rows) */
    /* optional out (NULL: not written): the active sets of the solution in the layout of
     * active_set(): fix (N nu) -1 / 0 / 1, act (the first nact sides) 0 / 1 / 2
     * (a side or bound is active where t < lam, a slack positive where s > nu) */
    int *fix, *act;
    long nact;
    double *Ps, *Ls;           /* N NX NX, N NU NU work: the factors of the predictor */
    long inexact;              /* out: 1 if the iterate was accepted at IPM_ACCEPT */
} ipm_args;

#define IPM_RES 1e-9
#define IPM_ACCEPT 1e-8
#define IPM_RES_ACCEPT 1e-6

long ipm_work_size(long N, long nsd) {
    const long m = nsd + 2 * N * NU;
    return 20 * m + (N + 1) * NX + N * NU + N * NG + NGE + 8;
}

static void ipm_g(const cond_args *a, const ipm_args *p, const double *du, const double *rows,
                  double *g) {
    const long nU = a->N * NU;
    for (long j = 0; j < p->nsd; ++j) {
        const long r = p->row[j];
        g[j] = p->up[j] ? p->ug[r] - rows[r] : rows[r] - p->lg[r];
    }
    for (long i = 0; i < nU; ++i) {
        g[p->nsd + 2 * i] = du[i] - p->lbd[i];
        g[p->nsd + 2 * i + 1] = p->ubd[i] - du[i];
    }
}

/* min / max without libm's NaN handling (inlined: fmin/fmax are calls here) */
static inline double dmin(double x, double y) { return y < x ? y : x; }
static inline double dmax(double x, double y) { return y > x ? y : x; }

int ipm(cond_args *a, ipm_args *p, const double *dx0, double *dx, double *du, double *rows) {
    const long N = a->N, nU = N * NU, nsd = p->nsd, m = nsd + 2 * nU;
    const long nr = N * NG + NGE, ndx = (N + 1) * NX;
    double *w = p->work;
    double *t = w; w += m;
    double *lam = w; w += m;
    double *s = w; w += m;
    double *nu = w; w += m;
    double *g = w; w += m;
    double *gn = w; w += m;
    double *dt = w; w += m;
    double *dl = w; w += m;
    double *ds = w; w += m;
    double *dn = w; w += m;
    double *ee = w; w += m;
    double *Di = w; w += m;   /* 1 / D (soft sides) */
    double *r1 = w; w += m;
    double *r2 = w; w += m;
    double *ti = w; w += m;   /* 1 / t */
    double *si = w; w += m;   /* 1 / s (sides with a slack bound) */
    double *lt = w; w += m;   /* lam / t */
    double *rpv = w; w += m;  /* rp = g + s - t */
    double *rsv = w; w += m;  /* rs = z + Z s - lam - nu (soft sides) */
    double *Wn = w; w += m;   /* (Z + nu / s) / D (soft sides) */
    double *dx_c = w; w += ndx;
    double *du_c = w; w += nU;
    double *rw_c = w; w += nr;
    double *wr = (double *)a->wr, *qr = (double *)a->qr, *br = (double *)a->br;
    double *wu = p->wu, *qu = p->qu;
    const double *Zs = p->Z, *zs = p->z;
    /* the active sides (finite bound) and their kind: 0 hard, 1 soft with the slack bound
     * s >= 0 (an L1 part), 2 soft with a free slack (pure L2) */
    long nact = 0;
    long act_buf[m > 0 ? m : 1];
    signed char kind[m > 0 ? m : 1];
    double zmax = 1.0; /* the multipliers' scale: the largest L1 penalty */
    for (long j = 0; j < nsd; ++j)
        if (p->soft[j]) zmax = dmax(zmax, zs[j]);
    /* start: the zero step (the shifted previous solution) with the inputs inside their
     * bounds; t, s from g, multipliers 1 (soft: the penalty halves) */
    if (p->start_zero) {
        for (long i = 0; i < nU; ++i) {
            const double lo = p->lbd[i], hi = p->ubd[i];
            double v = 0.0;
            if (isfinite(lo) && isfinite(hi))
                v = dmin(dmax(v, lo + 0.01 * (hi - lo)), hi - 0.01 * (hi - lo));
            du[i] = v;
        }
        forward(a, dx0, dx, du, rows, 0);
    }
    ipm_g(a, p, du, rows, g);
    for (long j = 0; j < m; ++j) {
        t[j] = lam[j] = s[j] = nu[j] = 0.0;
        if (!isfinite(g[j])) { kind[j] = -1; continue; }
        act_buf[nact++] = j;
        const int sj = j < nsd && p->soft[j];
        if (sj && zs[j] == 0.0) { /* pure L2: the slack needs no bound (s < 0 costs more) */
            kind[j] = 2;
            s[j] = dmax(-g[j], 0.0) + 1.0;
            t[j] = g[j] + s[j];
            lam[j] = 1.0;
        } else if (sj) {
            kind[j] = 1;
            s[j] = dmax(-g[j], 0.0) + 1.0;
            t[j] = g[j] + s[j];
            if (t[j] < 1.0) { s[j] += 1.0 - t[j]; t[j] = 1.0; }
            lam[j] = nu[j] = 0.5 * zs[j] + 1.0;
        } else {
            kind[j] = 0;
            t[j] = dmax(g[j], 1.0);
            lam[j] = 1.0;
        }
    }
    if (nact == 0) return 0;
    const long *act = act_buf;
    for (long r = 0; r < nr; ++r) br[r] = 0.0;
    double rho_d = 1.0, mu = 0.0;
    long it;
    for (it = 0; it < p->max_iter; ++it) {
        /* residuals, convergence, and the per-iteration side quantities (the same for the
         * predictor and the corrector) */
        mu = 0.0;
        double rpmax = 0.0, rsmax = 0.0;
        for (long q = 0; q < nact; ++q) {
            const long j = act[q];
            const double tinv = 1.0 / t[j];
            ti[j] = tinv;
            lt[j] = lam[j] * tinv;
            const double rp = g[j] + s[j] - t[j];
            rpv[j] = rp;
            rpmax = dmax(rpmax, fabs(rp));
            mu += t[j] * lam[j];
            if (kind[j] > 0) {
                const double rs = zs[j] + Zs[j] * s[j] - lam[j] - nu[j];
                rsv[j] = rs;
                rsmax = dmax(rsmax, fabs(rs));
                double ns = 0.0;
                if (kind[j] == 1) {
                    si[j] = 1.0 / s[j];
                    ns = nu[j] * si[j];
                    mu += s[j] * nu[j];
                } else {
                    si[j] = 0.0;
                }
                const double dinv = 1.0 / (Zs[j] + lt[j] + ns);
                Di[j] = dinv;
                Wn[j] = (Zs[j] + ns) * dinv;
            }
        }
        mu /= (double)nact;
        /* complementarity to tol (relative to the multipliers' scale: it bounds how far a
         * weakly active side stays from its bound, mu / lambda), the linear residuals
         * (which the full steps near the end zero) to IPM_RES */
        if (it > 0 && mu < p->tol * zmax && rpmax < IPM_RES && rsmax < IPM_RES * zmax &&
            rho_d < IPM_RES)
            break;
        memcpy(dx_c, dx, sizeof(double) * ndx);
        memcpy(du_c, du, sizeof(double) * nU);
        memcpy(rw_c, rows, sizeof(double) * nr);
        double sigma_mu = 0.0;
        for (int pass = 0; pass < 2; ++pass) {
            /* assemble the sides' quadratic models */
            for (long r = 0; r < nr; ++r) wr[r] = qr[r] = 0.0;
            for (long i = 0; i < nU; ++i) wu[i] = qu[i] = 0.0;
            for (long q = 0; q < nact; ++q) {
                const long j = act[q];
                double rc1 = sigma_mu - t[j] * lam[j], rc2 = 0.0;
                if (pass == 1) rc1 -= dt[j] * dl[j];
                const double rp = rpv[j];
                double W, dl0;
                if (kind[j] > 0) {
                    if (kind[j] == 1) {
                        rc2 = sigma_mu - s[j] * nu[j];
                        if (pass == 1) rc2 -= ds[j] * dn[j];
                    }
                    const double e =
                        (-rsv[j] + rc1 * ti[j] - lt[j] * rp + rc2 * si[j]) * Di[j];
                    W = lt[j] * Wn[j];
                    dl0 = (rc1 - lam[j] * rp) * ti[j] - lt[j] * e;
                    ee[j] = e;
                } else {
                    W = lt[j];
                    dl0 = (rc1 - lam[j] * rp) * ti[j];
                }
                const double qh = -W * g[j] - lam[j] - dl0;
                if (j < nsd) {
                    const long r = p->row[j];
                    wr[r] += W;
                    qr[r] += p->up[j] ? -W * p->ug[r] - qh : -W * p->lg[r] + qh;
                } else {
                    const long i = (j - nsd) >> 1;
                    wu[i] += W;
                    qu[i] += ((j - nsd) & 1) ? -W * p->ubd[i] - qh : -W * p->lbd[i] + qh;
                }
                r1[j] = rc1; /* for the recovery of the side steps below */
                r2[j] = rc2;
            }
            a->wu = wu; a->qu = qu;
            a->Ps = p->Ps; a->Ls = p->Ls;
            /* predictor: factorise (the factors kept); corrector: the gradient sweep */
            const int rc = pass == 0 ? riccati(a) : riccati_vec(a);
            a->Ps = a->Ls = 0;
            a->wu = a->qu = 0;
            if (rc != 0) return 0;
            forward(a, dx0, dx, du, rows, 1);
            ipm_g(a, p, du, rows, gn);
            /* recover the side steps */
            double amax = 1.0;
            for (long q = 0; q < nact; ++q) {
                const long j = act[q];
                const double rc1 = r1[j];
                const double dg = gn[j] - g[j];
                double dsj = 0.0, dnj = 0.0;
                if (kind[j] > 0) {
                    dsj = ee[j] - lt[j] * dg * Di[j];
                    if (kind[j] == 1) {
                        dnj = (r2[j] - nu[j] * dsj) * si[j];
                        if (dsj < 0.0) amax = dmin(amax, -s[j] / dsj);
                        if (dnj < 0.0) amax = dmin(amax, -nu[j] / dnj);
                    }
                }
                const double dtj = dg + dsj + rpv[j];
                const double dlj = (rc1 - lam[j] * dtj) * ti[j];
                dt[j] = dtj; dl[j] = dlj; ds[j] = dsj; dn[j] = dnj;
                if (dtj < 0.0) amax = dmin(amax, -t[j] / dtj);
                if (dlj < 0.0) amax = dmin(amax, -lam[j] / dlj);
            }
            if (pass == 0) { /* Mehrotra's centring from the affine step */
                double mua = 0.0;
                for (long q = 0; q < nact; ++q) {
                    const long j = act[q];
                    mua += (t[j] + amax * dt[j]) * (lam[j] + amax * dl[j]);
                    if (kind[j] == 1) mua += (s[j] + amax * ds[j]) * (nu[j] + amax * dn[j]);
                }
                mua /= (double)nact;
                const double sg = mua / mu;
                sigma_mu = sg * sg * sg * mu;
                continue;
            }
            /* the step */
            const double alpha = dmin(1.0, 0.995 * amax);
            for (long i = 0; i < ndx; ++i) dx[i] = dx_c[i] + alpha * (dx[i] - dx_c[i]);
            for (long i = 0; i < nU; ++i) du[i] = du_c[i] + alpha * (du[i] - du_c[i]);
            for (long r = 0; r < nr; ++r) rows[r] = rw_c[r] + alpha * (rows[r] - rw_c[r]);
            for (long q = 0; q < nact; ++q) {
                const long j = act[q];
                g[j] += alpha * (gn[j] - g[j]);
                t[j] += alpha * dt[j];
                lam[j] += alpha * dl[j];
                if (kind[j] > 0) {
                    s[j] += alpha * ds[j];
                    nu[j] += alpha * dn[j];
                }
            }
            rho_d *= 1.0 - alpha;
        }
    }
    p->inexact = 0;
    if (it >= p->max_iter) {
        /* not converged to tol within max_iter: a nearly converged iterate (complementarity
         * below IPM_ACCEPT, linear residuals below IPM_RES_ACCEPT) is returned rather than
         * leaving the step to the dense QP (seconds at N = 50 for the last digits) */
        mu = 0.0;
        double rpmax = 0.0;
        for (long q = 0; q < nact; ++q) {
            const long j = act[q];
            mu += t[j] * lam[j] + (kind[j] == 1 ? s[j] * nu[j] : 0.0);
            rpmax = dmax(rpmax, fabs(g[j] + s[j] - t[j]));
        }
        mu /= (double)nact;
        p->mu_out = mu;
        if (!(mu < IPM_ACCEPT * zmax && rpmax < IPM_RES_ACCEPT && rho_d < IPM_RES_ACCEPT))
            return 0;
        p->inexact = 1;
    } else {
        p->mu_out = mu;
    }
    if (!all_finite(dx, ndx) || !all_finite(du, nU)) return 0;
    for (long j = 0; j < nsd; ++j) p->slack[j] = p->soft[j] ? dmax(s[j], 0.0) : 0.0;
    /* (a pure-L2 side's free slack is negative where the row holds: its slack is 0) */
    if (p->fix)
        for (long i = 0; i < nU; ++i) {
            const long jl = nsd + 2 * i, ju = jl + 1;
            p->fix[i] = kind[jl] >= 0 && t[jl] < lam[jl] ? -1
                      : (kind[ju] >= 0 && t[ju] < lam[ju] ? 1 : 0);
        }
    if (p->act)
        for (long j = 0; j < p->nact && j < nsd; ++j) {
            if (kind[j] < 0) { p->act[j] = 0; continue; }
            if (kind[j] > 0 && (kind[j] == 1 ? s[j] > nu[j] : t[j] < lam[j] && s[j] > 0.0))
                p->act[j] = 1;
            else if (t[j] < lam[j] && zs[j] > 0.0) p->act[j] = 2;
            else p->act[j] = t[j] < lam[j] ? 1 : 0;
        }
    return (int)it + 1;
}

/* ---------------------------------------------------------------------------------
 * One RTI step in one call (issue 9, item 2): preparation + shortcut + step + shift.
 *
 * The CasADi-generated preparation function (the compiled stage functions of
 * nmpc_gym.nmpc.stages, called through its C entry point) writes the stage blocks the
 * cond_args point at; then the unconstrained Riccati sweep, the shortcut's forward sweep
 * and checks (shortcut() above), the full step X += dx (X_0 = x0 exactly), U += du,
 * the result (x, u before the shift, u0 clipped to stage 0's bounds, cost) and the
 * shift X_k <- X_{k+1}, U_k <- U_{k+1} (last node repeated). Exactly the arithmetic of
 * RTISolver.prepare + feedback on the shortcut path.
 */
#include <time.h>

typedef int (*casadi_fn)(const double **arg, double **res, long long *iw, double *w, int mem);

typedef struct {
    casadi_fn prep;            /* the generated function and its work arrays */
    const double **arg;
    double **res;
    long long *iw;
    double *w;
    long mem;
    const double *x0;          /* nx */
    double *X, *U;             /* the iterate: nx (N+1) and nu N, stage after stage */
    double *dx0, *dx, *du, *rows;
    const double *lbu, *ubu, *lg, *ug;
    const double *cost, *cost_e; /* N stage costs, the terminal cost */
    double *out;               /* (N+1) nx states, N nu inputs, nu u0, 1 cost */
    double *times;             /* prep_us, qp_us */
    double tol;
    long shift;
} step_args;

/* numpy's pairwise summation (np.sum of a contiguous float64 array), so the cost is
 * bit-identical to the Python path's self._cost.sum(). */
static double pairwise_sum(const double *a, long n) {
    if (n < 8) {
        double r = 0.0;
        for (long i = 0; i < n; ++i) r += a[i];
        return r;
    }
    if (n <= 128) {
        double r[8];
        for (int j = 0; j < 8; ++j) r[j] = a[j];
        long i = 8;
        for (; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; ++j) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += a[i];
        return res;
    }
    long n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
}

static double now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e6 + ts.tv_nsec * 1e-3;
}

/* Returns 0: the step is done (out, X, U written); 1: x0 not finite (nothing done);
 * 2: preparation done, a reduced Hessian not positive definite (condense and solve the
 * QP); 3: preparation and Riccati done, the unconstrained step violates a bound or row
 * (dx0, dx, du, rows hold it: try the active set, then the QP); 4: the preparation
 * function failed. */
int rti_step(cond_args *a, step_args *s) {
    const long N = a->N;
    if (!all_finite(s->x0, NX)) return 1;
    const double t0 = now_us();
    if (s->prep(s->arg, s->res, s->iw, s->w, (int)s->mem) != 0) return 4;
    const int ric = riccati(a);
    const double t1 = now_us();
    s->times[0] = t1 - t0;
    s->times[1] = 0.0;
    if (ric != 0) return 2;
    for (int i = 0; i < NX; ++i) s->dx0[i] = s->x0[i] - s->X[i];
    const int miss = shortcut(a, s->dx0, s->dx, s->du, s->rows, s->lbu, s->ubu, s->U, s->lg,
                              s->ug, s->tol);
    s->times[1] = now_us() - t1;
    if (miss) return 3;
    const long nX = (N + 1) * NX, nU = N * NU;
    double *X = s->X, *U = s->U, *out = s->out;
    for (long i = 0; i < nX; ++i) X[i] += s->dx[i];
    for (int i = 0; i < NX; ++i) X[i] = s->x0[i]; /* exact after the embedding step */
    for (long i = 0; i < nU; ++i) U[i] += s->du[i];
    memcpy(out, X, nX * sizeof(double));
    memcpy(out + nX, U, nU * sizeof(double));
    for (int i = 0; i < NU; ++i) {
        const double u = U[i] > s->lbu[i] ? U[i] : s->lbu[i];
        out[nX + nU + i] = u < s->ubu[i] ? u : s->ubu[i];
    }
    out[nX + nU + NU] = pairwise_sum(s->cost, N) + s->cost_e[0];
    if (s->shift) {
        memmove(X, X + NX, N * NX * sizeof(double));
        if (N > 1) memmove(U, U + NU, (N - 1) * NU * sizeof(double));
    }
    return 0;
}
