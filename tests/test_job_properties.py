"""Property-based tests of job files: any value of any key is either taken
as written or refused with one line that names the key (hypothesis)."""

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpigran.job import _RUN, _SCENE, JobError, parse_job

# the keys whose value would only allocate a huge grid at run time, not at
# parse time, are still fine to parse: a job is checked without running it
SCENE_KEYS = sorted(_SCENE)
RUN_KEYS = sorted(_RUN)

BASE = "[scene]\nN = 300\nLx = 20.0\nmeasure = 100\n"


def toml(v):
    """A value as TOML text."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v + '"'
    return "[" + ", ".join(toml(x) for x in v) + "]"


scalars = st.one_of(
    st.integers(min_value=-10**15, max_value=10**15),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-14, max_value=1e3),
    st.booleans(),
    st.text(alphabet="abcdefNRrho0123456789", max_size=6),
)
values = st.one_of(scalars, st.lists(scalars, max_size=3))


def _same(a, b):
    if isinstance(a, float) or isinstance(b, float):
        return float(a) == float(b)
    return a == b


def check(text, table, key, value):
    try:
        job = parse_job(text, source="h.toml")
    except JobError as err:
        msg = str(err)
        assert "\n" not in msg and msg.startswith("h.toml"), msg
        assert key in msg, msg
        return None
    return job


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(key=st.sampled_from(SCENE_KEYS), value=values)
def test_a_scene_value_is_taken_as_written_or_refused_naming_the_key(key, value):
    text = BASE.replace(f"{key} = ", "#") + f"{key} = {toml(value)}\n"
    job = check(text, "scene", key, value)
    if job is not None:
        got = job.scenes[0].params[key]
        if key == "observe":
            assert list(got) == value
        else:
            assert _same(got, value), (got, value)


@settings(max_examples=200, deadline=None)
@given(key=st.sampled_from(RUN_KEYS), value=values)
def test_a_run_value_is_taken_as_written_or_refused_naming_the_key(key, value):
    text = f"[run]\nreplicas = 4\n{key} = {toml(value)}\n" if key != "replicas" else \
        f"[run]\n{key} = {toml(value)}\n"
    job = check(BASE + text, "run", key, value)
    if job is not None and key in ("seed", "replicas", "blocks"):
        assert getattr(job, key) == value
    if job is not None and key == "target_error":
        assert job.target_error == value


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from([k for k in SCENE_KEYS if k != "observe"]),
       vals=st.lists(scalars, min_size=1, max_size=4))
def test_a_sweep_is_the_list_of_scenes_or_refused_naming_the_key(key, vals):
    text = BASE.replace(f"{key} = ", "#") + f"[sweep]\n{key} = {toml(vals)}\n"
    job = check(text, "sweep", key, vals)
    if job is not None:
        assert len(job.scenes) == len(vals)
        for s, v in zip(job.scenes, vals, strict=True):
            assert _same(s.params[key], v)
            assert s.name.startswith(f"s{s.index:03d}_{key}")


@pytest.mark.parametrize("key", SCENE_KEYS)
def test_every_scene_key_refuses_a_string(key):
    if key == "discard":
        value = "xN"
    else:
        value = "abc"
    with pytest.raises(JobError, match=key):
        parse_job(BASE.replace(f"{key} = ", "#") + f'{key} = "{value}"\n', source="h.toml")
