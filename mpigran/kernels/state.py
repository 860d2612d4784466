"""The plain-array state of one bin, as the kernels see it.

Two named tuples travel through every kernel: ``Geometry`` holds the
constants of a scene (never changed by a kernel) and ``BinState`` holds the
arrays of one replica (changed in place). Named tuples of scalars and arrays
compile in Numba's nopython mode, cache on disk, and stay plain Python under
``NUMBA_DISABLE_JIT=1``.
"""

import operator
from collections import namedtuple

import numpy as np

# Outcome of one move attempt (``moves.propose``). Codes below FALL leave the
# grain where it is.
FLOOR = 0  #: resting on the floor outside the hole: stable
SUPPORTED = 1  #: a support on each side: stable
BLOCKED = 2  #: its only move runs into a grain it already touches
FALL = 3  #: falls straight down
ROLL = 4  #: rolls over its pivot
OUT = 5  #: leaves the bin through the hole

# Slots of the integer counter array ``BinState.ctr``.
C_NEXT = 0  #: length of the next-step list ``nxt``
C_HEAP = 1  #: number of grains waiting in this step's key buckets
C_STEP = 2  #: id of the current (or last finished) time step
C_AV = 3  #: id of the current avalanche
C_HOLE = 4  #: 1 once the hole is open
C_INSTEP = 5  #: 1 while a time step is running
C_WAKE = 6  #: 1 when moves wake their neighbours (0 while building the pile)
C_TRACK = 7  #: 1 when displacements are tracked for the Δs observable
C_MARK = 8  #: 1 when moves set the ``moved`` flag (after the initial pile)
C_TOUCHED = 9  #: grains in ``touched`` (moved in this avalanche)
C_RHO = 10  #: outflow of the current avalanche
C_MOVES = 11  #: moves of the current avalanche
C_ATTEMPTS = 12  #: move attempts of the current avalanche
C_STEPS = 13  #: time steps with at least one move in the current avalanche
C_NOUT = 14  #: distinct grains that left the bin in the current avalanche
C_DEBUG = 15  #: 1 to check the invariants after every move
C_DEPOSIT_RHO = 16  #: outflow while redepositing (grains that fell through the hole)
C_NBUCKET = 17  #: number of key buckets of the current step (a power of two)
C_BUCKET = 18  #: bucket of the grain being visited
N_CTR = 19

Geometry = namedtuple(
    "Geometry",
    [
        "N",  # number of grains
        "r",  # grain radius
        "eps",  # contact tolerance
        "delta",  # largest fall (and arc length of a roll) in one move
        "Lx",  # period in x
        "Ly",  # height of the grid
        "R",  # half-width of the hole (0: no hole)
        "xh",  # centre of the hole, Lx/2
        "two_r",  # 2r
        "four_r2",  # (2r)^2
        "contact2",  # (2r + eps)^2: squared distance of a contact
        "min2",  # (2r - eps)^2: no pair may come closer
        "reach2",  # reach^2
        "dep_reach2",  # the same for an unlimited roll (deposition)
        "theta",  # delta / 2r, the largest roll angle in one move (<= pi/2)
        "cos_theta",
        "sin_theta",
        "cx",  # cell width (Lx / ncx)
        "cy",  # cell height
        "inv_cx",
        "inv_cy",
        "ncx",  # cells across
        "ncy",  # cells up
        "P",  # cells of padding on every side of the grid (see make_state)
        "reach",  # 2r + eps + the longest move: neighbours a move can touch
        "dep_reach",  # the same for an unlimited roll (deposition)
        "contact",  # 2r + eps
        "list_reach",  # reach + skin: the radius of a grain's neighbour list
        "list_reach2",  # list_reach^2
        "half_skin",  # a grain's list is rebuilt once its path since the last exceeds this
        "list_cap",  # entries a neighbour list can hold (state.list_capacity)
        "max_rho",  # outflow at which an avalanche is cut off (censored)
        "max_steps",  # time steps at which an avalanche is cut off (censored)
    ],
)

BinState = namedtuple(
    "BinState",
    [
        "x",  # float64[N] centre x in [0, Lx)
        "y",  # float64[N] centre y
        "gid",  # int32[ncx + 2P, ncy + 2P] grain in a (padded) cell, -1 if empty
        "moved",  # uint8[N] 1 if the grain ever moved since the initial pile
        "sk",  # float64[N] schedule: the key of each grain
        "si",  # int64[4, N + 1] schedule: S_KEYSTEP, S_NEXTSTEP, S_NXT, S_LINK rows
        #       (column N: a spare grain for the writes of schedule.wake that do not apply)
        "head",  # int64[2, B + 1] schedule: row 0 the first grain of each key bucket,
        #         -1 if none (entry B: the spare bucket of those writes); row 1 the
        #         buckets that hold a grain, bit b % 64 of entry b // 64 for bucket b
        "perm",  # int32[N] visiting order of a full sweep, drawn afresh each step
        "tf",  # float64[2, N] tracking: position at the first move of this avalanche
        "ti",  # int64[4, N] tracking: T_FIRST, T_OUT, T_TOUCHED, T_WIND rows
        "nl",  # int32[N, list_cap] neighbour lists: the grains within list_reach of
        # each grain at its last rebuild and every grain within reach now,
        # in increasing order (kernels/lists.py)
        "nn",  # int32[N] length of each list
        "npath",  # float64[N] |dx| + |dy| summed over the moves since the last rebuild
        "nbi",  # int32[M] neighbour buffer: grain
        "ndx",  # float64[M] minimum-image x offset neighbour - point
        "ndy",  # float64[M]
        "nd2",  # float64[M] squared distance
        "ctr",  # int64[N_CTR] counters (C_* above)
        "fl",  # float64[5] F_KCUR: the key of the grain being visited; F_PCG64; F_KPUSH;
        #       F_REDO, F_CUT
        # the batch of 8 grains whose moves are proposed at once (kernels/lanes.py):
        "ldx",  # float64[8 list_cap] each lane's neighbours: x offset, entry k of lane j
        #        at k * 8 + j
        "ldy",  # float64[8 list_cap]
        "ld2",  # float64[8 list_cap] squared distance
        "lnb",  # int64[8 list_cap] the neighbour
        "lok",  # int64[list_cap] bit j of entry k: lane j's k-th neighbour within reach
        "bg",  # int64[8] the grains of the batch, in key order
        "bk",  # float64[8] their keys
    ],
)

# rows of BinState.si
S_KEYSTEP = 0  #: step in which the grain's key ``sk`` was drawn
S_NEXTSTEP = 1  #: step for which the grain is on the next-step list
S_NXT = 2  #: the next-step list (grains)
S_LINK = 3  #: next grain in the same key bucket, -1 at the end
# rows of BinState.ti (and tf: x0, y0)
T_FIRST = 0  #: avalanche of the grain's last first-move record
T_OUT = 1  #: avalanche in which the grain last left the bin
T_TOUCHED = 2  #: list of grains that moved in this avalanche
#: net crossings of the periodic seam since the grain's first move of this
#: avalanche (+1 for each crossing at x = Lx to the right): its unwrapped x
#: is ``x + T_WIND * Lx``
T_WIND = 3

F_KCUR = 0
F_PCG64 = 1  #: 1.0 if the bin's generator is numpy's PCG64 (drawn inline, pcg64.py)
#: the smallest key given to a grain woken in this batch (``dynamics.run_active``)
F_KPUSH = 2
#: counts of ``dynamics.run_active`` since the bin was made (for tests and
#: benchmarks): the proposals of a batch made again alone, since a move before
#: them came near; the batches cut short (their rest put back)
F_REDO = 3
F_CUT = 4
#: grains in a batch of ``dynamics.run_active`` (the lanes of ``vec8``)
LANES = 8

#: Index type of the hot loops: unsigned, so Numba emits no negative-index
#: wraparound code.
uintp = np.uintp


#: The smallest ``eps``, in units in the last place of the largest
#: coordinate (``np.spacing(max(Lx, Ly))``): an end point is rounded by a
#: few such units, and the roll's arm is held at ``2r - eps/2`` or more
#: (``moves.propose``), so every pair stays ``2r - eps`` apart.
EPS_ULPS = 16


def cell_size(r, eps):
    """Largest square cell that can hold at most one grain centre.

    Two centres in one half-open square cell of side ``c`` are less than
    ``c * sqrt(2)`` apart; no two grains come closer than ``2r - eps``, so
    ``c = (2r - eps) / sqrt(2)`` keeps one grain per cell. A relative margin
    of 1e-9 absorbs the rounding of ``int(x / c)``.
    """
    return (2.0 * r - eps) / np.sqrt(2.0) * (1.0 - 1e-9)


#: Most cells a bin's grid may have (2^28: 5 GiB of grid).
MAX_CELLS = 2**28

#: The skin of the neighbour lists, in units of r: a list holds the grains
#: within ``reach + SKIN_R * r`` (kernels/lists.py).
SKIN_R = 0.3
#: Most neighbour-list entries of a bin (2^28: 1 GiB of lists).
MAX_LIST_ENTRIES = 2**28


def list_capacity(list_reach, r, eps):
    """Most grains within ``list_reach`` of a grain, none closer than
    ``2r - eps`` to another.

    The discs of radius ``rho = r - eps/2`` around those centres and around
    the grain itself are disjoint and lie within ``list_reach + rho`` of it:
    at most ``((list_reach + rho) / rho)^2 - 1`` neighbours.
    """
    rho = r - 0.5 * eps
    return int(((list_reach + rho) / rho) ** 2) - 1


def _too_narrow(Lx, r, delta, eps, reach, dep_reach):
    """The error of a period ``Lx`` not above twice the larger reach."""
    return ValueError(
        f"Lx = {Lx} is too small for r = {r:g}, delta = {delta:g}, eps = {eps:g}: it must "
        f"exceed {2.0 * max(reach, dep_reach):.6g} so that no grain meets its own "
        "periodic image")


def make_geometry(N, Lx, Ly, r, R, delta, eps, max_rho=None, max_steps=None):
    """Build the constants of a scene and check that they are consistent.

    Parameters
    ----------
    N : int
        Number of grains.
    Lx, Ly : float
        Period in x and height of the bin (grid cells).
    r : float
        Grain radius.
    R : float
        Half-width of the hole (0: no hole).
    delta : float
        Largest fall in one move; a roll moves an arc of at most ``delta``.
    eps : float
        Contact tolerance: grains touch when their distance is within ``eps``
        of ``2r``.
    max_rho, max_steps : int, optional
        An avalanche longer than this is cut off and reported as censored.
        Defaults: ``100 N`` grains and ``10**6`` steps.

    Returns
    -------
    Geometry
    """
    try:
        N = operator.index(N) if not isinstance(N, float) or not N.is_integer() else int(N)
    except TypeError:
        raise ValueError(f"N must be an integer, got {N!r}") from None
    if N < 1:
        raise ValueError(f"N must be at least 1, got {N}")
    if not r > 0:
        raise ValueError(f"r must be positive, got {r}")
    if not eps > 0:
        raise ValueError(f"eps must be positive, got {eps}")
    if not eps < 0.1 * r:
        raise ValueError(f"eps must be below r/10 = {0.1 * r:g}, got {eps}")
    if not delta > 0:
        raise ValueError(f"delta must be positive, got {delta}")
    if delta > np.pi * r * (1.0 + 1e-12):
        raise ValueError(f"delta = {delta:g} is above pi r = {np.pi * r:.6g}: a roll turns "
                         "delta / 2r, at most a quarter turn")
    if not R >= 0:
        raise ValueError(f"R must be >= 0, got {R}")
    two_r = 2.0 * r
    c = cell_size(r, eps)
    theta = min(delta / two_r, np.pi / 2)
    # The longest move: a fall of delta, or a roll's chord 2 Dn sin(theta/2)
    # about a pivot at a distance Dn of up to 2r + eps, which is longer than
    # delta when theta^2 < 12 eps / r (delta below 0.006 at eps = 1e-6).
    # Every grain within contact of the end point lies within 2r + eps of
    # it, so within the reach of the start; a margin (below) covers the
    # rounding of the coordinates.
    step = max(delta, 2.0 * (two_r + eps) * np.sin(0.5 * theta))
    reach = two_r + eps + step * (1.0 + 1e-9)
    # A roll during deposition travels at most a quarter circle around its
    # pivot: a chord of (2r + eps) * sqrt(2).
    dep_reach = two_r + eps + (two_r + eps) * np.sqrt(2.0) + eps
    # The periodic neighbourhood must not wrap onto itself, and a grain must
    # have one image within reach: Lx > 2 * reach.
    if not Lx > 2.0 * max(reach, dep_reach):
        raise _too_narrow(Lx, r, delta, eps, reach, dep_reach)
    if not (np.isfinite(Lx) and np.isfinite(Ly) and Ly > 0):
        raise ValueError(f"Lx = {Lx} and Ly = {Ly} must be finite and positive")
    ulp = float(np.spacing(max(Lx, Ly, 1.0)))
    if not delta >= EPS_ULPS * ulp:
        raise ValueError(
            f"delta = {delta:g} is within the rounding of coordinates up to "
            f"{'Lx' if Lx >= Ly else 'Ly'} = {max(Lx, Ly):g}: it must be at least "
            f"{EPS_ULPS} units in their last place, {EPS_ULPS * ulp:.3g}, for a move to "
            "change a coordinate")
    if not eps >= EPS_ULPS * ulp:
        raise ValueError(
            f"eps = {eps:g} is within the rounding of coordinates up to "
            f"{'Lx' if Lx >= Ly else 'Ly'} = {max(Lx, Ly):g}: it must "
            f"be at least {EPS_ULPS} units in their last place, {EPS_ULPS * ulp:.3g}, for a "
            "contact to be told from rounding")
    # the grid: about 20 bytes a cell (its grain and centre)
    cells = (Lx / c + 2.0) * (Ly / c + 2.0)
    if not cells <= MAX_CELLS:
        raise ValueError(
            f"the cell grid of Lx = {Lx:g} by Ly = {Ly:g} in cells of {c:.3g} (r = {r:g}) would "
            f"have {cells:.3g} cells, more than {MAX_CELLS:.3g} ({MAX_CELLS * 20 / 2**30:.0f} "
            "GiB): make r larger or the bin smaller")
    # the rounding margin: four units in the last place of the largest
    # coordinate, small for every grid that fits
    reach += 4.0 * np.spacing(max(Lx, Ly, 1.0))
    if not Lx > 2.0 * max(reach, dep_reach):
        raise _too_narrow(Lx, r, delta, eps, reach, dep_reach)
    # The neighbour lists: a skin of SKIN_R * r, or less in a bin so narrow
    # that the lists' radius would come within a quarter period of Lx / 2 (a
    # pair has one minimum image within it, and a list no grain twice).
    skin = min(SKIN_R * r, 0.5 * (0.5 * Lx - reach))
    list_reach = reach + skin
    list_cap = list_capacity(list_reach, r, eps)
    if not N * list_cap <= MAX_LIST_ENTRIES:
        raise ValueError(
            f"the neighbour lists of N = {N} grains, {list_cap} entries each (r = {r:g}, "
            f"delta = {delta:g}), would hold {N * list_cap:.3g} entries, more than "
            f"{MAX_LIST_ENTRIES:.3g} ({MAX_LIST_ENTRIES * 4 / 2**30:.0f} GiB): make N or "
            "delta / r smaller")
    ncx = int(np.ceil(Lx / c))
    cx = Lx / ncx
    cy = c
    ncy = int(np.ceil(Ly / cy))
    # No pile of N discs fits below Ly if it would be denser than the
    # hexagonal packing, pi / sqrt(12): the discs of radius r - eps/2, their
    # centres below Ly (grid.place), lie in a strip of height Ly + r above
    # the floor, and that strip and its mirror image tile the plane (Thue's
    # bound holds for every packing).
    r_hard = r - 0.5 * eps
    n_max = Lx * (Ly + r) / (2.0 * np.sqrt(3.0) * r_hard * r_hard)
    if N > n_max:
        raise ValueError(
            f"N = {N} grains cannot fit below Ly = {Ly:g} in Lx = {Lx:g}: even the densest "
            f"packing holds at most {int(n_max)}; make Ly larger or leave it to its default")
    # padding: every neighbourhood a scan reads lies inside the padded grid
    P = int(np.ceil(max(list_reach, dep_reach) / min(cx, cy))) + 1
    if P > ncx:
        raise ValueError(f"Lx = {Lx} is too small for the neighbour search")
    if R > 0 and R + two_r >= Lx / 2:
        raise ValueError(f"R = {R} leaves no floor beside the hole in Lx = {Lx}")
    if max_rho is None:
        max_rho = 100 * N
    if max_steps is None:
        max_steps = 10**6
    for name, v in (("max_rho", max_rho), ("max_steps", max_steps)):
        if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    return Geometry(
        N=N,
        r=float(r),
        eps=float(eps),
        delta=float(delta),
        Lx=float(Lx),
        Ly=float(Ly),
        R=float(R),
        xh=float(Lx) / 2.0,
        two_r=two_r,
        four_r2=two_r * two_r,
        contact2=(two_r + eps) ** 2,
        min2=(two_r - eps) ** 2,
        reach2=reach * reach,
        dep_reach2=dep_reach * dep_reach,
        theta=float(theta),
        cos_theta=float(np.cos(theta)),
        sin_theta=float(np.sin(theta)),
        cx=float(cx),
        cy=float(cy),
        inv_cx=1.0 / cx,
        inv_cy=1.0 / cy,
        ncx=ncx,
        ncy=ncy,
        P=P,
        reach=float(reach),
        dep_reach=float(dep_reach),
        contact=two_r + eps,
        list_reach=float(list_reach),
        list_reach2=float(list_reach * list_reach),
        half_skin=float(0.5 * skin),
        list_cap=int(list_cap),
        max_rho=int(max_rho),
        max_steps=int(max_steps),
    )


def max_buckets(N):
    """Key buckets allocated for ``N`` grains: the power of two >= 2N."""
    return 1 << int(2 * N - 1).bit_length()


def _heads(B):
    """The key buckets (``BinState.head``) of ``B`` buckets, all empty."""
    head = np.full((2, B + 1), -1, dtype=np.int64)
    head[1] = 0
    return head


def make_state(g):
    """Allocate the arrays of one empty bin for the geometry ``g``."""
    N = g.N
    M = (2 * g.P + 2) ** 2
    si = np.full((4, N + 1), -1, dtype=np.int64)
    si[S_NXT] = 0
    ti = np.full((4, N), -1, dtype=np.int64)
    ti[T_TOUCHED] = 0
    return BinState(
        x=np.zeros(N),
        y=np.zeros(N),
        gid=np.full((g.ncx + 2 * g.P, g.ncy + 2 * g.P), -1, dtype=np.int32),
        moved=np.zeros(N, dtype=np.uint8),
        sk=np.zeros(N),
        si=si,
        head=_heads(max_buckets(N)),
        perm=np.arange(N, dtype=np.int32),
        tf=np.zeros((2, N)),
        ti=ti,
        nl=np.repeat(np.arange(N, dtype=np.int32)[:, None], g.list_cap, axis=1),
        nn=np.zeros(N, dtype=np.int32),
        npath=np.zeros(N),
        nbi=np.zeros(M, dtype=np.int32),
        ndx=np.zeros(M),
        ndy=np.zeros(M),
        nd2=np.zeros(M),
        ctr=np.zeros(N_CTR, dtype=np.int64),
        fl=np.zeros(5),
        ldx=np.zeros(LANES * g.list_cap),
        ldy=np.zeros(LANES * g.list_cap),
        ld2=np.zeros(LANES * g.list_cap),
        lnb=np.zeros(LANES * g.list_cap, dtype=np.int64),
        lok=np.zeros(g.list_cap, dtype=np.int64),
        bg=np.zeros(LANES, dtype=np.int64),
        bk=np.zeros(LANES),
    )
