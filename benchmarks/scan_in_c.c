/* The neighbour scan and the pivot choice of mpigran's kernels, in plain C.
 *
 * A reference for benchmarks/scan_in_c.py, which writes the frozen pile of
 * bench_parts.py into a folder, compiles this file and runs it. The code is
 * mpigran.kernels.grid.scan_cells and mpigran.kernels.moves.supports line by
 * line: the same box of cells, the same branch-free compaction, the same
 * selects, so the same neighbours and pivots (the driver compares the
 * totals printed here with the kernels').
 *
 * usage: scan_in_c FOLDER NX NY INV_CX INV_CY P NCX NCY LX REACH CONTACT2 CALLS
 * prints: "<ns per scan> <ns per scan and pivots> <neighbours> <pivot checksum>"
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static long NY, P, ncx, ncy;
static double icx, icy, Lx, reach, c2;
static const double *X, *Y;
static const int32_t *gid;
/* the buffers are not static: the compiler must make every store, as the
   kernels do (they cannot know who reads the buffers) */
int32_t nbi[256];
double ndx[256], ndy[256], nd2[256];

static inline double column_shift(size_t jx) {
    double sh = 0.0;
    if ((long)jx < P) sh = -Lx;
    if ((long)jx >= ncx + P) sh = Lx;
    return sh;
}

__attribute__((noinline)) static long scan(double px, double py) {
    double reach2 = reach * reach;
    size_t x0 = (size_t)((long)floor((px - reach) * icx - 1e-9) + P);
    size_t x1 = (size_t)((long)floor((px + reach) * icx + 1e-9) + P + 1);
    long ylo = (long)floor((py - reach) * icy - 1e-9) + P;
    long yhi = (long)floor((py + reach) * icy + 1e-9) + P + 1;
    long nrow = ncy + 2 * P;
    if (ylo < 0) ylo = 0;
    if (yhi > nrow) yhi = nrow;
    if (ylo > yhi) ylo = yhi;
    size_t cnt = 0;
    for (size_t ix = x0; ix < x1; ix++) {
        double sx = column_shift(ix) - px;
        const int32_t *gi = gid + ix * NY;
        for (long iy = ylo; iy < yhi; iy++) {
            int32_t m = gi[iy];
            /* an empty cell reads grain 0 and is not kept */
            int full = m >= 0;
            size_t mu = full ? (size_t)m : 0;
            double dx = X[mu] + sx, dy = Y[mu] - py;
            double d2 = dx * dx + dy * dy;
            nbi[cnt] = m;
            ndx[cnt] = dx;
            ndy[cnt] = dy;
            nd2[cnt] = d2;
            cnt += full & (d2 <= reach2) & (d2 > 0.0);
        }
    }
    return (long)cnt;
}

__attribute__((noinline)) static long supports(long cnt) {
    long iL = -1, iR = -1, below = -1;
    double bL = -INFINITY, bR = INFINITY;
    for (long i = 0; i < cnt; i++) {
        double dx = ndx[i];
        int low = (nd2[i] <= c2) & (ndy[i] < 0.0);
        int isL = low & (dx < 0.0) & (dx > bL);
        int isR = low & (dx > 0.0) & (dx < bR);
        bL = isL ? dx : bL;
        iL = isL ? i : iL;
        bR = isR ? dx : bR;
        iR = isR ? i : iR;
        below = (low & (dx == 0.0)) ? i : below;
    }
    return iL + iR + below;
}

static void *slurp(const char *folder, const char *name, size_t bytes) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", folder, name);
    FILE *f = fopen(path, "rb");
    void *p = malloc(bytes);
    if (!f || !p || fread(p, 1, bytes, f) != bytes) {
        fprintf(stderr, "scan_in_c: cannot read %s\n", path);
        exit(2);
    }
    fclose(f);
    return p;
}

static double seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc != 14) {
        fprintf(stderr, "usage: scan_in_c FOLDER NX NY INV_CX INV_CY P NCX NCY LX REACH "
                        "CONTACT2 CALLS N\n");
        return 2;
    }
    long NX = atol(argv[2]);
    NY = atol(argv[3]);
    icx = atof(argv[4]);
    icy = atof(argv[5]);
    P = atol(argv[6]);
    ncx = atol(argv[7]);
    ncy = atol(argv[8]);
    Lx = atof(argv[9]);
    reach = atof(argv[10]);
    c2 = atof(argv[11]);
    long calls = atol(argv[12]);
    long N = atol(argv[13]);
    X = slurp(argv[1], "x.bin", (size_t)N * sizeof(double));
    Y = slurp(argv[1], "y.bin", (size_t)N * sizeof(double));
    gid = slurp(argv[1], "gid.bin", (size_t)NX * NY * sizeof(int32_t));
    const double *q = slurp(argv[1], "points.bin", (size_t)calls * 2 * sizeof(double));
    long tot = 0, check = 0;
    double t0 = seconds();
    for (long i = 0; i < calls; i++) tot += scan(q[2 * i], q[2 * i + 1]);
    double t1 = seconds();
    for (long i = 0; i < calls; i++) check += supports(scan(q[2 * i], q[2 * i + 1]));
    double t2 = seconds();
    printf("%.3f %.3f %ld %ld\n", (t1 - t0) * 1e9 / calls, (t2 - t1) * 1e9 / calls, tot, check);
    return 0;
}
