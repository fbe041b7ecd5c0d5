"""Fuzzed sweep specs: parse_spec returns a SweepSpec or raises SpecError, never another
exception, and never allocates much first (sweeps/spec.py, its limits included).

Specs are TOML built from the spec's own field names ([sweep], [grid], [run], [sweep]
limits, [grid] x_s_refine) and names it does not know, with values of every kind: huge and
tiny numbers (1e300, 5e-324, 10**30, 2**63), negative ones, nan and inf (as floats and as
strings), empty lists, nested tables, dates, text. Half of them start from a valid spec and
change a few keys, so that the checks after the first are reached too.
"""

import datetime as dt
import json
import math
import re
import tracemalloc
from dataclasses import fields

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granjam.params import RunParams
from sweeps.spec import GRID_INFO, REFINE_INFO, SWEEP_KEYS, SpecError, SpecLimits, SweepSpec, parse_spec

#: the most memory one parse may take: RunParams of the largest accepted N (10^6
#: particles) is about 50 MB; the refused specs of the issue asked for 7.45 GiB and 753 GiB
PEAK_BYTES = 160 * 2**20

RUN_KEYS = [f.name for f in fields(RunParams)]
LIMIT_KEYS = [f.name for f in fields(SpecLimits)]
KNOWN = {"sweep": list(SWEEP_KEYS), "grid": list(GRID_INFO), "run": RUN_KEYS}

BASE = {
    "sweep": {"name": "fuzz", "store": "never.zarr", "checkpoint_interval_s": 60.0},
    "grid": {"delta": [0.5, 0.73], "x_s": [0.1, 0.3], "seeds": 2},
    "run": {"n": 100, "phi_step": 0.01, "rate_load": 1e-2, "rate_compress": 1e-2},
}

# ----------------------------------------------------------------------------- TOML from Python values

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    return key if _BARE.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a basic string (TOML has no surrogate-pair escapes)
    if isinstance(value, (dt.datetime, dt.date, dt.time)):
        return value.isoformat()
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


def toml_text(document: dict) -> str:
    """Top-level keys whose values are not tables first, then one [table] per dict value."""
    plain = [f"{toml_key(k)} = {toml_value(v)}\n" for k, v in document.items() if not isinstance(v, dict)]
    tables = [f"[{toml_key(k)}]\n" + "".join(f"{toml_key(key)} = {toml_value(v)}\n" for key, v in body.items())
              for k, body in document.items() if isinstance(body, dict)]
    return "".join(plain) + "\n".join(tables)


# ----------------------------------------------------------------------------- values of every kind

HUGE_INTS = [0, 1, -1, 2, 3, 10**6, 10**6 + 1, 10**9, 10**18, 2**63 - 1, 2**63, 10**30, -(10**30), 10**300]
ODD_FLOATS = [0.0, -0.0, 0.5, 0.73, 1.0, -1.0, 1e-12, 1e-300, 5e-324, 1e300, -1e300, math.nan, math.inf, -math.inf]
ODD_TEXT = ["", "nan", "inf", "-1", "1e300", "dynamic", "quasistatic", "quasistatic_unload", "0.5", "\x7f", "é"]
#: text TOML can hold (no lone surrogates: invalid TOML, which test_any_text_parses_or_is_a_spec_error covers)
toml_text_values = st.text(alphabet=st.characters(exclude_categories=("Cs",)), max_size=6)

scalars = st.one_of(
    st.integers(), st.sampled_from(HUGE_INTS),
    st.floats(), st.sampled_from(ODD_FLOATS),
    toml_text_values, st.sampled_from(ODD_TEXT),
    st.booleans(),
    st.dates(), st.times(), st.datetimes(),
)
key_names = st.one_of(st.sampled_from(RUN_KEYS + LIMIT_KEYS + list(REFINE_INFO) + list(SWEEP_KEYS) + list(GRID_INFO)),
                      toml_text_values.filter(bool))
values = st.recursive(
    scalars,
    lambda children: st.one_of(st.lists(children, max_size=3), st.dictionaries(key_names, children, max_size=3)),
    max_leaves=6,
)


@st.composite
def field_value(draw, table: str, key: str):
    """A value for table.key: often of the field's own kind (numbers for numbers, small lists
    for the grid axes, tables for limits and x_s_refine), else anything."""
    if draw(st.booleans()):
        return draw(values)
    if key == "limits":
        return draw(st.dictionaries(st.one_of(st.sampled_from(LIMIT_KEYS), key_names), values, max_size=3))
    if key == "x_s_refine":
        return draw(st.dictionaries(st.one_of(st.sampled_from(list(REFINE_INFO)), key_names), values, max_size=2))
    if key in ("delta", "x_s"):
        number = st.one_of(st.floats(), st.sampled_from(ODD_FLOATS), st.sampled_from(HUGE_INTS))
        return draw(st.one_of(number, st.lists(number, max_size=3)))
    if key == "seeds":
        return draw(st.one_of(st.sampled_from(HUGE_INTS), st.lists(st.sampled_from(HUGE_INTS), max_size=3)))
    return draw(st.one_of(st.sampled_from(HUGE_INTS), st.sampled_from(ODD_FLOATS), st.floats(), scalars))


@st.composite
def documents(draw) -> dict:
    """A spec as a Python document: the valid BASE with one key set to an extreme number (the
    checks after RunParams' are reached: samples, cost), BASE with a few keys changed,
    dropped or added, or tables built from scratch."""
    kind = draw(st.integers(0, 2))
    if kind == 0:
        doc = {table: dict(body) for table, body in BASE.items()}
        table, key = draw(st.sampled_from([("run", k) for k in RUN_KEYS] + [("grid", "seeds"), ("sweep", "limits")]))
        extreme = st.one_of(st.sampled_from(HUGE_INTS + ODD_FLOATS), st.floats(min_value=0.0, exclude_min=True))
        doc[table][key] = draw(st.dictionaries(st.sampled_from(LIMIT_KEYS), extreme, max_size=2) if key == "limits"
                               else extreme)
        return doc
    if kind == 1:
        doc = {table: dict(body) for table, body in BASE.items()}
        for _ in range(draw(st.integers(1, 4))):
            table = draw(st.sampled_from(["sweep", "grid", "run"]))
            key = draw(st.one_of(st.sampled_from(KNOWN[table]), key_names))
            if draw(st.integers(0, 5)) == 0:
                doc[table].pop(key, None)
            else:
                doc[table][key] = draw(field_value(table, key))
        if draw(st.integers(0, 9)) == 0:
            doc.pop(draw(st.sampled_from(["sweep", "grid", "run"])))
        if draw(st.integers(0, 9)) == 0:
            doc[draw(key_names)] = draw(values)
        return doc
    doc = {}
    tables = st.one_of(st.sampled_from(["sweep", "grid", "run"]), key_names)
    for table in draw(st.lists(tables, max_size=4, unique=True)):
        keys = st.one_of(st.sampled_from(KNOWN.get(table, RUN_KEYS)), key_names)
        keys = draw(st.lists(keys, max_size=5, unique=True))
        doc[table] = {key: draw(field_value(table, key)) for key in keys}
    return doc


def parse_measured(text: str):
    """(SweepSpec or SpecError, peak bytes allocated while parsing)."""
    tracemalloc.start()
    try:
        try:
            outcome = parse_spec(text, "fuzz.toml")
        except SpecError as err:
            outcome = err
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return outcome, peak


@settings(max_examples=300, deadline=5000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(doc=documents())
def test_a_fuzzed_spec_parses_or_is_a_spec_error_and_allocates_little(doc):
    text = toml_text(doc)
    outcome, peak = parse_measured(text)  # any other exception fails the test with its text
    assert isinstance(outcome, (SweepSpec, SpecError)), text
    assert peak < PEAK_BYTES, (peak, text)
    if isinstance(outcome, SpecError):
        message = str(outcome)
        assert message.startswith("fuzz.toml") and "\n" not in message and len(message) < 2000, message
    else:
        limits = outcome.limits
        assert len(outcome) <= limits.runs and len(outcome.seeds) <= limits.seeds
        assert outcome.run_defaults["n"] <= limits.particles


@settings(max_examples=60, deadline=5000)
@given(text=st.one_of(st.text(max_size=60), st.binary(max_size=60).map(lambda b: b.decode("latin-1"))))
def test_any_text_parses_or_is_a_spec_error(text):
    outcome, peak = parse_measured(text)
    assert isinstance(outcome, (SweepSpec, SpecError)) and peak < PEAK_BYTES
