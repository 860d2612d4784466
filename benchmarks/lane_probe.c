/* The proposals of mpigran's kernels, W grains at a time, in plain C.
 *
 * A reference for benchmarks/lane_probe.py, which compiles this file into a
 * shared library and calls lanes() on the frozen pile of bench_parts.py. The
 * code is lane_probe.lanes line by line (every lane runs the list scan, the
 * pivots, the fall and the roll with selects, and keeps its outcome at the
 * end): the same operations in the same order as moves.propose, so the same
 * outcomes and end points bit for bit (the driver compares them). The lane
 * state lives in local arrays of W entries, so that the compiler can keep
 * each in a vector register: what a redesign of the kernels in vector lanes
 * could reach at best.
 */
#include <math.h>
#include <stdint.h>

#define W 8

enum { FLOOR = 0, SUPPORTED = 1, BLOCKED = 2, FALL = 3, ROLL = 4, OUT = 5 };

typedef struct {
    double Lx, two_r, four_r2, c2, reach2, eps, r, delta, R, xh, sin_theta, cos_theta;
} geo;

void lanes(const geo *g, long hole, const double *restrict x, const double *restrict y,
             const int32_t *restrict nl, long K, const int32_t *restrict nn,
             const int64_t *restrict order, long count, int64_t *restrict code,
             double *restrict ox, double *restrict oy) {
    const double half = 0.5 * g->Lx, Lx = g->Lx, two_r = g->two_r, four_r2 = g->four_r2;
    const double c2 = g->c2, reach2 = g->reach2, lo = two_r - 0.5 * g->eps;
    const int open_hole = (hole != 0) & (g->R > 0.0);
    double edx[16][W], edy[16][W], ed2[16][W];
    int64_t em[16][W];
    int eok[16][W];
    double px[W], py[W], bL[W], bR[W], yf[W], s[W], tdx[W], tdy[W], ux[W], uy[W];
    double Dn[W], Dn2[W], umx[W], umy[W], rt2[W], bphi[W], hvx[W], hvy[W], hL2[W], hcr[W];
    int64_t pn[W], kn[W], iL[W], iR[W], below[W], hitf[W], it[W], hit[W];
    int toh[W], blk[W];
    for (long base = 0; base < count; base += W) {
        long kmax = 0;
        for (int j = 0; j < W; j++) {
            int64_t n = order[base + j];
            pn[j] = n;
            px[j] = x[n];
            py[j] = y[n];
            kn[j] = nn[n];
            kmax = kn[j] > kmax ? kn[j] : kmax;
        }
        for (long k = 0; k < kmax; k++) {
            for (int j = 0; j < W; j++) {
                int ok = k < kn[j];
                int64_t m = ok ? nl[pn[j] * K + k] : pn[j];
                double dx = x[m] - px[j];
                dx = dx > half ? dx - Lx : dx;
                dx = dx <= -half ? dx + Lx : dx;
                double dy = y[m] - py[j];
                double d2 = dx * dx + dy * dy;
                edx[k][j] = dx;
                edy[k][j] = dy;
                ed2[k][j] = d2;
                em[k][j] = m;
                eok[k][j] = ok & (d2 <= reach2);
            }
        }
        for (int j = 0; j < W; j++) {
            bL[j] = -INFINITY;
            bR[j] = INFINITY;
            iL[j] = -1;
            iR[j] = -1;
            below[j] = -1;
        }
        for (long k = 0; k < kmax; k++) {
            for (int j = 0; j < W; j++) {
                double dx = edx[k][j];
                int low = eok[k][j] & (ed2[k][j] <= c2) & (edy[k][j] < 0.0);
                int isL = low & (dx < 0.0) & (dx > bL[j]);
                int isR = low & (dx > 0.0) & (dx < bR[j]);
                bL[j] = isL ? dx : bL[j];
                iL[j] = isL ? k : iL[j];
                bR[j] = isR ? dx : bR[j];
                iR[j] = isR ? k : iR[j];
                below[j] = (low & (dx == 0.0)) ? k : below[j];
            }
        }
        for (int j = 0; j < W; j++) {
            double xm = px[j] - g->xh;
            xm = xm > half ? xm - Lx : xm;
            xm = xm <= -half ? xm + Lx : xm;
            int inside = open_hole & (fabs(xm) < g->R);
            double yn = py[j] - g->delta;
            yf[j] = (!inside & (yn <= g->r)) ? g->r : yn;
            hitf[j] = -1;
        }
        for (long k = 0; k < kmax; k++) {
            for (int j = 0; j < W; j++) {
                double dy = edy[k][j], dx = edx[k][j];
                double yc = py[j] + dy + sqrt(four_r2 - dx * dx);
                int take = eok[k][j] & (dy < 0.0) & (fabs(dx) < two_r) & (yc > yf[j]);
                yf[j] = take ? yc : yf[j];
                hitf[j] = take ? k : hitf[j];
            }
        }
        for (int j = 0; j < W; j++) {
            int left = iL[j] >= 0;
            int64_t t = left ? iL[j] : (iR[j] > 0 ? iR[j] : 0);
            it[j] = t;
            double sj = left ? -1.0 : 1.0;
            s[j] = sj;
            double tx = edx[t][j], ty = edy[t][j], d2 = ed2[t][j];
            tdx[j] = tx;
            tdy[j] = ty;
            double d = sqrt(d2);
            int shrt = d < lo;
            double kk = lo / d;
            double uxj = shrt ? -tx * kk : -tx;
            double uyj = shrt ? -ty * kk : -ty;
            d = shrt ? lo : d;
            d2 = shrt ? lo * lo : d2;
            ux[j] = uxj;
            uy[j] = uyj;
            Dn[j] = d;
            Dn2[j] = d2;
            int th = uyj <= g->sin_theta * d;
            toh[j] = th;
            double sa = sj * g->sin_theta;
            umx[j] = th ? -sj * d : uxj * g->cos_theta - uyj * sa;
            umy[j] = th ? 0.0 : uxj * sa + uyj * g->cos_theta;
            rt2[j] = (d + two_r) * (d + two_r);
            blk[j] = 0;
            bphi[j] = INFINITY;
            hit[j] = -1;
            hvx[j] = 0.0;
            hvy[j] = 0.0;
            hL2[j] = 0.0;
            hcr[j] = 0.0;
        }
        for (long k = 0; k < kmax; k++) {
            for (int j = 0; j < W; j++) {
                int live = eok[k][j] & (k != it[j]);
                double mdx = edx[k][j], mdy = edy[k][j];
                double vx = mdx - tdx[j], vy = mdy - tdy[j];
                double sj = s[j];
                int contact = ed2[k][j] <= c2;
                blk[j] |= live & contact & (sj * (mdx * uy[j] - mdy * ux[j]) < 0.0);
                double L2 = vx * vx + vy * vy;
                double cr = ux[j] * vy - uy[j] * vx;
                double c = 0.5 * (Dn2[j] + L2 - four_r2);
                double crm = umx[j] * vy - umy[j] * vx;
                int beyond = (sj * crm > 0.0) & (umx[j] * vx + umy[j] * vy < c);
                double inv = 1.0 / (Dn[j] * sqrt(L2));
                double kappa = c * inv;
                kappa = kappa > 1.0 ? 1.0 : kappa;
                double sin_b = sqrt((1.0 - kappa) * (1.0 + kappa));
                double phi = fabs(cr) * inv * kappa - (ux[j] * vx + uy[j] * vy) * inv * sin_b;
                int better = live & !contact & (L2 <= rt2[j]) & (sj * cr > 0.0) & !beyond
                             & (phi < bphi[j]);
                bphi[j] = better ? phi : bphi[j];
                hit[j] = better ? k : hit[j];
                hvx[j] = better ? vx : hvx[j];
                hvy[j] = better ? vy : hvy[j];
                hL2[j] = better ? L2 : hL2[j];
                hcr[j] = better ? cr : hcr[j];
            }
        }
        for (int j = 0; j < W; j++) {
            double L = sqrt(hL2[j]);
            double a = 0.5 * (Dn2[j] - four_r2 + hL2[j]) / L;
            double h2 = Dn2[j] - a * a;
            double h = h2 > 0.0 ? sqrt(h2) : 0.0;
            double sg = hcr[j] < 0.0 ? 1.0 : -1.0;
            double fx = (a * hvx[j] - sg * h * hvy[j]) / L;
            double fy = (a * hvy[j] + sg * h * hvx[j]) / L;
            int got = hit[j] >= 0;
            double xr = px[j] + tdx[j] + (got ? fx : umx[j]);
            double yr = py[j] + tdy[j] + (got ? fy : umy[j]);
            yr = (!got & toh[j]) ? y[em[it[j]][j]] : yr;
            double xm = xr - g->xh;
            xm = xm > half ? xm - Lx : xm;
            xm = xm <= -half ? xm + Lx : xm;
            int out_r = (yr <= g->r) & open_hole & (fabs(xm) < g->R);
            xm = px[j] - g->xh;
            xm = xm > half ? xm - Lx : xm;
            xm = xm <= -half ? xm + Lx : xm;
            int inside = open_hole & (fabs(xm) < g->R);
            int out_f = inside & (hitf[j] < 0) & (yf[j] <= g->r);
            int floor_ = !inside & (py[j] - g->r <= g->eps);
            int nopiv = (iL[j] < 0) & (iR[j] < 0);
            int64_t c_roll = blk[j] ? BLOCKED : (out_r ? OUT : ROLL);
            int64_t c_fall = below[j] >= 0 ? BLOCKED : (out_f ? OUT : FALL);
            int64_t cj = nopiv ? c_fall : c_roll;
            cj = ((iL[j] >= 0) & (iR[j] >= 0)) ? SUPPORTED : cj;
            cj = floor_ ? FLOOR : cj;
            int moving = (cj == ROLL) | (cj == FALL) | (cj == OUT);
            double xe = (moving & !nopiv) ? xr : px[j];
            double ye = nopiv ? yf[j] : yr;
            ye = moving ? ye : py[j];
            code[base + j] = cj;
            ox[base + j] = xe;
            oy[base + j] = ye;
        }
    }
}

#ifdef __AVX512F__
#include <immintrin.h>

/* The same lanes written with AVX-512 intrinsics: one register of 8 lanes
 * for each quantity, masks for the selects, gathers for the neighbours'
 * coordinates. The same operations in the same order (no fused multiply-add),
 * so the same results bit for bit. */
void lanes_avx512(const geo *g, long hole, const double *restrict x,
                  const double *restrict y, const int32_t *restrict nl, long K,
                  const int32_t *restrict nn, const int64_t *restrict order, long count,
                  int64_t *restrict code, double *restrict ox, double *restrict oy) {
    const __m512d half = _mm512_set1_pd(0.5 * g->Lx), mhalf = _mm512_set1_pd(-0.5 * g->Lx);
    const __m512d Lx = _mm512_set1_pd(g->Lx), two_r = _mm512_set1_pd(g->two_r);
    const __m512d four_r2 = _mm512_set1_pd(g->four_r2), c2 = _mm512_set1_pd(g->c2);
    const __m512d reach2 = _mm512_set1_pd(g->reach2);
    const double los = g->two_r - 0.5 * g->eps;
    const __m512d lo = _mm512_set1_pd(los), lo2 = _mm512_set1_pd(los * los);
    const __m512d rr = _mm512_set1_pd(g->r), eps = _mm512_set1_pd(g->eps);
    const __m512d delta = _mm512_set1_pd(g->delta), R = _mm512_set1_pd(g->R);
    const __m512d xh = _mm512_set1_pd(g->xh), sint = _mm512_set1_pd(g->sin_theta);
    const __m512d cost = _mm512_set1_pd(g->cos_theta);
    const __m512d zero = _mm512_setzero_pd(), one = _mm512_set1_pd(1.0);
    const __m512d mone = _mm512_set1_pd(-1.0), p5 = _mm512_set1_pd(0.5);
    const __m512d inf = _mm512_set1_pd(INFINITY), ninf = _mm512_set1_pd(-INFINITY);
    const __m512i m1 = _mm512_set1_epi64(-1), i0 = _mm512_setzero_si512();
    const __mmask8 open_hole = ((hole != 0) & (g->R > 0.0)) ? 0xff : 0;
    const __m512i Kv = _mm512_set1_epi64(K);
    __m512d edx[16], edy[16], ed2[16];
    __m512i em[16];
    __mmask8 eok[16];
#define LT(a, b) _mm512_cmp_pd_mask(a, b, _CMP_LT_OQ)
#define LE(a, b) _mm512_cmp_pd_mask(a, b, _CMP_LE_OQ)
#define GT(a, b) _mm512_cmp_pd_mask(a, b, _CMP_GT_OQ)
#define SEL(m, a, b) _mm512_mask_mov_pd(b, m, a)   /* m ? a : b */
#define SELI(m, a, b) _mm512_mask_mov_epi64(b, m, a)
#define ADD _mm512_add_pd
#define SUB _mm512_sub_pd
#define MUL _mm512_mul_pd
    for (long base = 0; base < count; base += W) {
        __m512i n = _mm512_loadu_si512(order + base);
        __m512d px = _mm512_i64gather_pd(n, x, 8), py = _mm512_i64gather_pd(n, y, 8);
        __m512i kn = _mm512_cvtepi32_epi64(_mm512_i64gather_epi32(n, nn, 4));
        long kmax = _mm512_reduce_max_epi64(kn);
        __m512i row = _mm512_mullo_epi64(n, Kv);
        __m256i n32 = _mm512_cvtepi64_epi32(n);
        for (long k = 0; k < kmax; k++) {
            __m512i kk = _mm512_set1_epi64(k);
            __mmask8 ok = _mm512_cmpgt_epi64_mask(kn, kk);
            __m256i m32 = _mm512_mask_i64gather_epi32(n32, ok, _mm512_add_epi64(row, kk), nl, 4);
            __m512i m = _mm512_cvtepi32_epi64(m32);
            __m512d dx = SUB(_mm512_i64gather_pd(m, x, 8), px);
            dx = _mm512_mask_sub_pd(dx, GT(dx, half), dx, Lx);
            dx = _mm512_mask_add_pd(dx, LE(dx, mhalf), dx, Lx);
            __m512d dy = SUB(_mm512_i64gather_pd(m, y, 8), py);
            __m512d d2 = ADD(MUL(dx, dx), MUL(dy, dy));
            edx[k] = dx;
            edy[k] = dy;
            ed2[k] = d2;
            em[k] = m;
            eok[k] = ok & LE(d2, reach2);
        }
        /* the pivots */
        __m512d bL = ninf, bR = inf;
        __m512i iL = m1, iR = m1, below = m1;
        for (long k = 0; k < kmax; k++) {
            __m512i kk = _mm512_set1_epi64(k);
            __m512d dx = edx[k];
            __mmask8 low = eok[k] & LE(ed2[k], c2) & LT(edy[k], zero);
            __mmask8 isL = low & LT(dx, zero) & GT(dx, bL);
            __mmask8 isR = low & GT(dx, zero) & LT(dx, bR);
            bL = SEL(isL, dx, bL);
            iL = SELI(isL, kk, iL);
            bR = SEL(isR, dx, bR);
            iR = SELI(isR, kk, iR);
            below = SELI(low & _mm512_cmp_pd_mask(dx, zero, _CMP_EQ_OQ), kk, below);
        }
        /* the fall */
        __m512d xm = SUB(px, xh);
        xm = _mm512_mask_sub_pd(xm, GT(xm, half), xm, Lx);
        xm = _mm512_mask_add_pd(xm, LE(xm, mhalf), xm, Lx);
        __mmask8 inside = open_hole & LT(_mm512_abs_pd(xm), R);
        __m512d yf = SUB(py, delta);
        yf = SEL((~inside) & LE(yf, rr), rr, yf);
        __m512i hitf = m1;
        for (long k = 0; k < kmax; k++) {
            __m512d dy = edy[k], dx = edx[k];
            __m512d yc = ADD(ADD(py, dy), _mm512_sqrt_pd(SUB(four_r2, MUL(dx, dx))));
            __mmask8 take = eok[k] & LT(dy, zero) & LT(_mm512_abs_pd(dx), two_r) & GT(yc, yf);
            yf = SEL(take, yc, yf);
            hitf = SELI(take, _mm512_set1_epi64(k), hitf);
        }
        /* the roll: pivot and arm */
        __mmask8 left = _mm512_cmpge_epi64_mask(iL, i0);
        __m512i it = SELI(left, iL, _mm512_max_epi64(iR, i0));
        __m512d s = SEL(left, mone, one);
        __m512d tdx = zero, tdy = zero, td2 = zero;
        __m512i tm = i0;
        for (long k = 0; k < kmax; k++) {
            __mmask8 e = _mm512_cmpeq_epi64_mask(it, _mm512_set1_epi64(k));
            tdx = SEL(e, edx[k], tdx);
            tdy = SEL(e, edy[k], tdy);
            td2 = SEL(e, ed2[k], td2);
            tm = SELI(e, em[k], tm);
        }
        __m512d d = _mm512_sqrt_pd(td2);
        __mmask8 shrt = LT(d, lo);
        __m512d kq = _mm512_div_pd(lo, d);
        __m512d mtx = SUB(zero, tdx), mty = SUB(zero, tdy);
        __m512d ux = SEL(shrt, MUL(mtx, kq), mtx);
        __m512d uy = SEL(shrt, MUL(mty, kq), mty);
        __m512d Dn = SEL(shrt, lo, d);
        __m512d Dn2 = SEL(shrt, lo2, td2);
        __mmask8 toh = LE(uy, MUL(sint, Dn));
        __m512d sa = MUL(s, sint);
        __m512d umx = SEL(toh, MUL(SUB(zero, s), Dn), SUB(MUL(ux, cost), MUL(uy, sa)));
        __m512d umy = SEL(toh, zero, ADD(MUL(ux, sa), MUL(uy, cost)));
        __m512d rt2 = MUL(ADD(Dn, two_r), ADD(Dn, two_r));
        __mmask8 blk = 0;
        __m512d bphi = inf, hvx = zero, hvy = zero, hL2 = zero, hcr = zero;
        __m512i hit = m1;
        /* the roll: first contact */
        for (long k = 0; k < kmax; k++) {
            __m512i kk = _mm512_set1_epi64(k);
            __mmask8 live = eok[k] & _mm512_cmpneq_epi64_mask(it, kk);
            __m512d mdx = edx[k], mdy = edy[k];
            __m512d vx = SUB(mdx, tdx), vy = SUB(mdy, tdy);
            __mmask8 contact = LE(ed2[k], c2);
            blk |= live & contact & LT(MUL(s, SUB(MUL(mdx, uy), MUL(mdy, ux))), zero);
            __m512d L2 = ADD(MUL(vx, vx), MUL(vy, vy));
            __m512d cr = SUB(MUL(ux, vy), MUL(uy, vx));
            __m512d c = MUL(p5, SUB(ADD(Dn2, L2), four_r2));
            __m512d crm = SUB(MUL(umx, vy), MUL(umy, vx));
            __mmask8 beyond = GT(MUL(s, crm), zero) & LT(ADD(MUL(umx, vx), MUL(umy, vy)), c);
            __m512d inv = _mm512_div_pd(one, MUL(Dn, _mm512_sqrt_pd(L2)));
            __m512d kappa = MUL(c, inv);
            kappa = SEL(GT(kappa, one), one, kappa);
            __m512d sin_b = _mm512_sqrt_pd(MUL(SUB(one, kappa), ADD(one, kappa)));
            __m512d phi = SUB(MUL(MUL(_mm512_abs_pd(cr), inv), kappa),
                              MUL(MUL(ADD(MUL(ux, vx), MUL(uy, vy)), inv), sin_b));
            __mmask8 better = live & ~contact & LE(L2, rt2) & GT(MUL(s, cr), zero) & ~beyond
                              & LT(phi, bphi);
            bphi = SEL(better, phi, bphi);
            hit = SELI(better, kk, hit);
            hvx = SEL(better, vx, hvx);
            hvy = SEL(better, vy, hvy);
            hL2 = SEL(better, L2, hL2);
            hcr = SEL(better, cr, hcr);
        }
        /* the end point and the outcome */
        __m512d L = _mm512_sqrt_pd(hL2);
        __m512d a = _mm512_div_pd(MUL(p5, ADD(SUB(Dn2, four_r2), hL2)), L);
        __m512d h2 = SUB(Dn2, MUL(a, a));
        __m512d h = SEL(GT(h2, zero), _mm512_sqrt_pd(h2), zero);
        __m512d sg = SEL(LT(hcr, zero), one, mone);
        __m512d fx = _mm512_div_pd(SUB(MUL(a, hvx), MUL(MUL(sg, h), hvy)), L);
        __m512d fy = _mm512_div_pd(ADD(MUL(a, hvy), MUL(MUL(sg, h), hvx)), L);
        __mmask8 got = _mm512_cmpge_epi64_mask(hit, i0);
        __m512d xr = ADD(ADD(px, tdx), SEL(got, fx, umx));
        __m512d yr = ADD(ADD(py, tdy), SEL(got, fy, umy));
        yr = _mm512_mask_i64gather_pd(yr, (~got) & toh, tm, y, 8);
        xm = SUB(xr, xh);
        xm = _mm512_mask_sub_pd(xm, GT(xm, half), xm, Lx);
        xm = _mm512_mask_add_pd(xm, LE(xm, mhalf), xm, Lx);
        __mmask8 out_r = LE(yr, rr) & open_hole & LT(_mm512_abs_pd(xm), R);
        __mmask8 out_f = inside & _mm512_cmplt_epi64_mask(hitf, i0) & LE(yf, rr);
        __mmask8 floor_ = (~inside) & LE(SUB(py, rr), eps);
        __mmask8 hasL = _mm512_cmpge_epi64_mask(iL, i0), hasR = _mm512_cmpge_epi64_mask(iR, i0);
        __mmask8 nopiv = (~hasL) & (~hasR);
        __m512i c_roll = SELI(blk, _mm512_set1_epi64(BLOCKED),
                              SELI(out_r, _mm512_set1_epi64(OUT), _mm512_set1_epi64(ROLL)));
        __m512i c_fall = SELI(_mm512_cmpge_epi64_mask(below, i0), _mm512_set1_epi64(BLOCKED),
                              SELI(out_f, _mm512_set1_epi64(OUT), _mm512_set1_epi64(FALL)));
        __m512i cj = SELI(nopiv, c_fall, c_roll);
        cj = SELI(hasL & hasR, _mm512_set1_epi64(SUPPORTED), cj);
        cj = SELI(floor_, _mm512_set1_epi64(FLOOR), cj);
        __mmask8 moving = _mm512_cmpge_epi64_mask(cj, _mm512_set1_epi64(FALL))
                          & _mm512_cmpneq_epi64_mask(cj, _mm512_set1_epi64(BLOCKED));
        __m512d xe = SEL(moving & ~nopiv, xr, px);
        __m512d ye = SEL(nopiv, yf, yr);
        ye = SEL(moving, ye, py);
        _mm512_storeu_si512(code + base, cj);
        _mm512_storeu_pd(ox + base, xe);
        _mm512_storeu_pd(oy + base, ye);
    }
}
#endif
