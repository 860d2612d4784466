"""Many avalanches in one kernel call, with their measurements."""

from ..config import kernel
from .dynamics import HALTED, avalanche
from .observe import add_displacements
from .state import C_ATTEMPTS, C_MOVES, C_RHO, C_STEPS, C_TRACK


@kernel
def run_avalanches(st, g, rng, scheme, track, rho, moves, attempts, steps, censored,
                   edges, ds_counts, ds_zeros, ds_under, ds_over, halt):
    """Run ``len(rho)`` avalanches and record each; return how many were
    recorded (fewer if ``halt`` was set: the avalanche in progress is then
    left unrecorded and unfinished).

    Parameters
    ----------
    scheme : int
        How a time step visits the grains (``dynamics.ACTIVE``, ``SWEEP``,
        ``SINGLE``).
    track : bool
        Measure the displacements (Δs, |Δx|, |Δy|) into ``ds_*``.
    rho, moves, attempts, steps : int64 arrays
        Filled with each avalanche's outflow, moves, move attempts and time
        steps (with at least one move).
    censored : uint8 array
        1 where an avalanche was cut off by ``max_rho`` or ``max_steps``.
    edges, ds_counts, ds_zeros, ds_under, ds_over
        Displacement histograms (see ``observe.add_displacements``),
        accumulated in place.
    halt : uint8 array of one entry
        Read at the start of every time step (``dynamics.run_active``).
    """
    st.ctr[C_TRACK] = 1 if track else 0
    for a in range(rho.shape[0]):
        c = avalanche(st, g, rng, scheme, halt)
        if c == HALTED:
            st.ctr[C_TRACK] = 0
            return a
        rho[a] = st.ctr[C_RHO]
        moves[a] = st.ctr[C_MOVES]
        attempts[a] = st.ctr[C_ATTEMPTS]
        steps[a] = st.ctr[C_STEPS]
        censored[a] = 1 if c != 0 else 0
        if track:
            add_displacements(st, g, edges, ds_counts, ds_zeros, ds_under, ds_over)
    st.ctr[C_TRACK] = 0
    return rho.shape[0]
