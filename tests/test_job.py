"""Job files: every key checked, one-line refusals, the sweep expanded."""

import pytest

from mpigran.job import JobError, parse_job

GOOD = """
[run]
seed = 7
replicas = 3
blocks = 2
[scene]
N = 600
Lx = 20.0
discard = "1.5N"
measure = 40
observe = ["rho", "phi"]
[sweep]
R = [1.0, 1.5]
delta = [0.1, 0.05]
"""


def test_sweep_is_the_product_in_key_order():
    job = parse_job(GOOD)
    assert (job.seed, job.replicas, job.blocks) == (7, 3, 2)
    got = [(s.params["R"], s.params["delta"]) for s in job.scenes]
    assert got == [(1.0, 0.1), (1.0, 0.05), (1.5, 0.1), (1.5, 0.05)]
    assert [s.index for s in job.scenes] == [0, 1, 2, 3]
    assert job.scenes[3].name == "s003_R1.5_delta0.05"
    assert job.scenes[0].discard == 900  # 1.5 * 600
    assert job.avalanches() == 4 * 3 * 40
    assert job.units()[:4] == [(0, 0), (0, 1), (0, 2), (1, 0)]


def test_zip_varies_its_lists_together_and_fastest():
    job = parse_job("[scene]\nR = 0.0\n[sweep]\ndelta = [0.1, 0.05]\n"
                    "[zip]\nN = [300, 625]\nLx = [20.0, 40.0]\n")
    got = [(s.params["delta"], s.N, s.params["Lx"]) for s in job.scenes]
    assert got == [(0.1, 300, 20.0), (0.1, 625, 40.0), (0.05, 300, 20.0), (0.05, 625, 40.0)]
    assert job.scenes[1].name == "s001_delta0.1_N625_Lx40.0"


def test_seed_of_a_replica_depends_on_seed_scene_and_replica_only():
    a = parse_job(GOOD)
    b = parse_job(GOOD.replace("replicas = 3", "replicas = 5"))
    sa = a.seed_sequence(1, 2).generate_state(4)
    sb = b.seed_sequence(1, 2).generate_state(4)
    assert (sa == sb).all()
    assert (a.seed_sequence(2, 1).generate_state(4) != sa).any()


@pytest.mark.parametrize(
    "text, words",
    [
        ("[run]\nseeed = 1", ["[run]", "seeed", "did you mean 'seed'"]),
        ("[scene]\nDelta = 0.1", ["Delta", "did you mean 'delta'"]),
        ("[scen]\nN = 1", ["scen", "did you mean 'scene'"]),
        ("[run]\nreplicas = 0", ["replicas = 0", "[1, 100000]"]),
        ("[run]\nreplicas = 2.0", ["replicas = 2.0", "integer"]),
        ("[run]\nseed = -1", ["seed = -1"]),
        ("[run]\nblocks = true", ["blocks = True"]),
        ("[scene]\nN = 0", ["N = 0"]),
        ("[scene]\nN = '600'", ["N = '600'"]),
        ("[scene]\ndelta = -0.1", ["delta = -0.1", "positive"]),
        ("[scene]\neps = 0", ["eps = 0"]),
        ("[scene]\nR = -1", ["R = -1"]),
        ("[scene]\nLx = nan", ["Lx = nan"]),
        ("[scene]\ndiscard = -3", ["discard = -3"]),
        ("[scene]\ndiscard = '2M'", ["discard = '2M'"]),
        # "kN" is a plain number then N: no underscores, spaces or nan
        ("[scene]\ndiscard = '2_0N'", ["discard = '2_0N'", "multiple of N"]),
        ("[scene]\ndiscard = ' 1N'", ["discard = ' 1N'"]),
        ("[scene]\ndiscard = 'nanN'", ["discard = 'nanN'"]),
        ("[scene]\ndiscard = 1_000_000_000_001", ["discard = 1000000000001", "10^12"]),
        # 1e30 N = 4e33 avalanches (N = 4000): more than 10^12, and no int64
        ("[scene]\ndiscard = '1e30N'", ["discard = '1e30N' is 4e+33 avalanches",
                                        "more than 10^12"]),
        ("[scene]\nmeasure = 1_000_000_000_001", ["measure = 1000000000001", "10^12"]),
        ("[scene]\nmeasure = 0", ["measure = 0"]),
        ("[scene]\nobserve = ['rho', 'rh']", ["observe"]),
        ("[scene]\nobserve = []", ["observe = []"]),
        ("[scene]\nobserve = 'rho'", ["observe = 'rho'"]),
        ("[sweep]\nR = 1.0", ["[sweep] R", "list"]),
        ("[sweep]\nR = []", ["[sweep] R", "list"]),
        ("[sweep]\nR = [1.0, -2.0]", ["[sweep] R = -2.0"]),
        ("[sweep]\nradius = [1.0]", ["radius"]),
        ("[scene]\nLx = 5.0", ["Lx = 5.0 is too small"]),
        # pi r = 2.2214 for r = 1/sqrt(2): a roll of delta / 2r beyond a quarter turn
        ("[scene]\ndelta = 2.23", ["delta = 2.23 is above pi r = 2.22144"]),
        ("[scene]\nLx = 5.0\ndelta = 1.0", ["Lx = 5.0 is too small for", "delta = 1"]),
        # cells of (2r - eps)/sqrt 2 = 1.407e-4 in 50 x 50: (50/1.407e-4 + 2)^2 = 1.26e11 > 2^28
        ("[scene]\nr = 1e-4\ndelta = 1e-4\neps = 1e-6\nLy = 50.0",
         ["cell grid", "1.26e+11 cells", "more than 2.68e+08"]),
        ("[scene]\nR = 30.0", ["R = 30.0 leaves no floor"]),
        ("[scene]\nmeasure = 3\n[run]\nblocks = 4", ["measure = 3", "blocks = 4"]),
        ("[run\nseed = 1", ["not valid TOML"]),
        ("[zip]\nN = [300, 625]\nLx = [20.0]", ["[zip]", "one length", "N: 2", "Lx: 1"]),
        ("[zip]\nN = [300, 0]", ["[zip] N = 0"]),
        ("[zip]\nR = [1.0]\n[sweep]\nR = [1.0]", ["'R' is in both [sweep] and [zip]"]),
        ("run = 3", ["'run' must be a table"]),
    ],
)
def test_bad_jobs_are_refused_in_one_line_naming_the_key(text, words):
    with pytest.raises(JobError) as err:
        parse_job(text, source="bad.toml")
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("bad.toml")
    for w in words:
        assert w in msg, (w, msg)


def test_defaults_fill_a_minimal_job():
    job = parse_job("")
    assert len(job.scenes) == 1
    s = job.scenes[0]
    assert s.params["N"] == 4000 and s.params["Lx"] == 50.0
    assert s.discard == 8000 and s.observe == ("rho",)


@pytest.mark.parametrize("discard, avalanches", [
    ("2N", 8000), ("0.5N", 2000), (".25N", 1000), ("1e-3N", 4), ("2.5e2N", 10**6),
    (10**12, 10**12),
])
def test_discard_as_a_multiple_of_N_resolves(discard, avalanches):
    # N = 4000 (the default): k N avalanches, rounded
    text = f"[scene]\ndiscard = {discard!r}\n".replace("'", '"')
    job = parse_job(text, source="ok.toml")
    assert job.scenes[0].discard == avalanches
