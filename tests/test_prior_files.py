"""Prior files and dicts (method §2): a bad one is refused with one StructPriorError line naming the
problem and the fix; a good one loads back equal, with read-only float64 arrays."""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import fields, replace

import numpy as np
import pytest

from structprior import Chain, Joint, StructPriorError, StructuralPrior, build_prior
from structprior.prior import MAX_PRIOR_BYTES

ARRAYS = ("lower", "upper", "l", "r", "origins", "A", "D", "C", "S", "P", "w")
REBUILD = "; rebuild it with `structprior build`"
MAKE = "make one with `structprior build`"
URDF = "/robots/arm.urdf"
SHA = "ab" * 32
Q_REF = (0.1, -0.2, 0.3)


def make_chain(names=("j0", "j1", "j2"), urdf_path=URDF, dtype=np.float64) -> Chain:
    """A 3-joint chain with distinct ranges (1, 0.5, 1.5 rad half ranges) and a 0.6 m reach."""
    joints = tuple(
        Joint(name, "revolute", f"l{i}", f"l{i + 1}", -h, h, 1.0, 10.0)
        for i, (name, h) in enumerate(zip(names, (1.0, 0.5, 1.5)))
    )
    origins = np.array([[0, 0, 0.1], [0, 0, 0.3], [0.2, 0, 0.3], [0.2, 0, 0.4]], dtype=dtype)
    return Chain(joints, "l0", "l3", origins, q_ref=Q_REF, urdf_path=urdf_path, urdf_sha256=SHA)


@pytest.fixture(scope="module")
def prior() -> StructuralPrior:
    return build_prior(make_chain())


def json_dict(prior: StructuralPrior) -> dict:
    return json.loads(json.dumps(prior.to_dict()))


def refusal(call, *args, **kwargs) -> str:
    """The message of the StructPriorError that ``call`` raises; it must be one line."""
    with pytest.raises(StructPriorError) as info:
        call(*args, **kwargs)
    text = str(info.value)
    assert "\n" not in text
    return text


# --- what build_prior and to_dict give -------------------------------------------------------------------
def test_built_prior_records_its_source(prior):
    assert prior.source == {"urdf": URDF, "urdf_sha256": SHA, "base": "l0", "ee": "l3", "preset": "urdf",
                            "q_ref": list(Q_REF)}  # fmt: skip
    assert type(prior.source["q_ref"]) is list


def test_every_array_is_read_only_built_and_loaded(prior, tmp_path):
    prior.save(tmp_path / "p.json")
    for p in (prior, StructuralPrior.load(tmp_path / "p.json")):
        for name in ARRAYS:
            a = getattr(p, name)
            assert not a.flags.writeable, name
            with pytest.raises(ValueError):
                a.flat[0] = 7.0


def test_lengths_are_float64_even_from_a_float32_chain():
    p = build_prior(make_chain(dtype=np.float32))
    assert p.l.dtype == np.float64 and p.r.dtype == np.float64
    assert np.allclose(p.l, [0.2, 0.2, 0.1], atol=1e-6)


def test_to_dict_holds_lists_and_its_json_gives_the_same_prior(prior):
    d = prior.to_dict()
    assert d["schema"] == "structprior.prior" and d["schema_version"] == 1
    assert d["joint_names"] == ["j0", "j1", "j2"] and d["joint_types"] == ["revolute"] * 3
    assert all(type(d[k]) is list for k in ("joint_names", "joint_types", *ARRAYS))
    assert StructuralPrior.from_dict(json_dict(prior)) == prior


def _changed(prior: StructuralPrior, name: str):
    """A valid value of field ``name`` that differs from ``prior``'s."""
    if name == "joint_names":
        return ("a", "b", "c")
    if name == "joint_types":
        return ("revolute", "prismatic", "continuous")
    if name == "lower":
        return prior.lower - 0.1
    if name == "upper":
        return prior.upper + 0.1
    if name == "source":
        return {**prior.source, "base": "l1"}
    v = getattr(prior, name)
    if isinstance(v, float):
        return v * 2
    out = np.array(v)
    out.flat[-1] += 0.25  # one entry only: the rest, shape and dtype are the same
    return out


@pytest.mark.parametrize("name", [f.name for f in fields(StructuralPrior)])
def test_eq_is_false_when_any_field_differs(prior, name):
    other = replace(prior, **{name: _changed(prior, name)})
    assert not (other == prior) and not (prior == other)
    assert replace(prior) == prior


def test_eq_compares_joint_names_as_text(prior):
    """numpy would drop a trailing NUL ('j0\\0' as an array equals 'j0'): names are compared as strings."""
    other = replace(prior, joint_names=("j0\x00", "j1", "j2"))
    assert other != prior and prior != other


# --- from_dict: one line naming the field and the fix -------------------------------------------------------
def test_not_a_prior_dict(prior):
    want = "is not a structprior prior file (no 'schema': 'structprior.prior')"
    assert refusal(StructuralPrior.from_dict, [1, 2]) == f"prior {want}"
    assert refusal(StructuralPrior.from_dict, "x", where="x.json") == f"x.json {want}"
    d = {**json_dict(prior), "schema": "other"}
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == f"x.json {want}"
    del d["schema"]
    assert refusal(StructuralPrior.from_dict, d) == f"prior {want}"


@pytest.mark.parametrize("version", [2, "1", None])
def test_other_schema_version(prior, version):
    d = {**json_dict(prior), "schema_version": version}
    if version is None:
        del d["schema_version"]
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == (
        f"x.json has schema version {version!r}, this structprior reads version 1{REBUILD}"
    )


def test_missing_fields_are_all_listed(prior):
    d = json_dict(prior)
    for k in ("source", "P", "joint_types", "w"):
        del d[k]
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == (
        f"x.json lacks fields: joint_types, P, w, source{REBUILD}"
    )
    assert refusal(StructuralPrior.from_dict, {"schema": "structprior.prior", "schema_version": 1}).startswith(
        "prior lacks fields: joint_names, joint_types, lower, upper, l, r, origins, A, D, C, S, P, w, velocity_bound, "
    )


BAD_FIELDS = [
    ("joint_names", ["j0", 1, "j2"], "field 'joint_names' must be a list of strings, got list"),
    ("joint_names", "j0", "field 'joint_names' must be a list of strings, got str"),
    ("joint_types", {"a": 1}, "field 'joint_types' must be a list of strings, got dict"),
    ("velocity_bound", "1.5", "field 'velocity_bound' must be a number, got str"),
    ("workspace_scale", True, "field 'workspace_scale' must be a number, got bool"),
    ("cumulative_angle_scale", None, "field 'cumulative_angle_scale' must be a number, got NoneType"),
    ("velocity_bound", 10**400, "field 'velocity_bound' is too large for a float"),
    ("velocity_bound", 0, "field 'velocity_bound' must be a finite number > 0, got 0.0"),
    ("P", [["a", "b", "c"]] * 3, "field 'P' must be an array of numbers (no strings, booleans or nulls)"),
    ("l", ["0.2", "0.2", "0.1"], "field 'l' must be an array of numbers (no strings, booleans or nulls)"),
    ("r", [True, True, True], "field 'r' must be an array of numbers (no strings, booleans or nulls)"),
    ("w", [1.0, None, 1.0], "field 'w' must be an array of numbers (no strings, booleans or nulls)"),
    ("w", [1.0, [1.0], 1.0], "field 'w' is not a numeric array of the expected shape"),
    ("l", [10**400, 0.1, 0.1], "field 'l' is not a numeric array of the expected shape"),
    ("P", [[0.0] * 3] * 2, "field 'P' has shape (2, 3), expected (3, 3) for N = 3"),
    ("origins", [[0.0] * 3] * 3, "field 'origins' has shape (3, 3), expected (4, 3) for N = 3"),
    ("w", [1.0, float("nan"), 1.0], "field 'w' holds NaN or inf"),
    ("D", [[0.0, float("inf"), 0.0]] * 3, "field 'D' holds NaN or inf"),
    ("source", ["urdf"], "field 'source' must be an object (urdf, base, ee, preset, ...), got list"),
]


@pytest.mark.parametrize("key,value,problem", BAD_FIELDS)
def test_a_bad_field_is_named(prior, key, value, problem):
    d = {**json_dict(prior), key: value}
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == f"x.json: {problem}{REBUILD}"


def test_integer_arrays_load_as_float64(prior):
    d = {**json_dict(prior), "r": [57, 28, 86], "lower": [-1, -1, -2]}
    back = StructuralPrior.from_dict(d)
    assert back.r.dtype == np.float64 and back.lower.dtype == np.float64
    assert np.array_equal(back.r, [57.0, 28.0, 86.0]) and np.array_equal(back.lower, [-1.0, -1.0, -2.0])


@pytest.mark.parametrize("key", ["urdf", "urdf_sha256", "base", "ee", "preset"])
def test_each_source_text_entry_must_be_a_string(prior, key):
    d = json_dict(prior)
    d["source"][key] = 3
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == (
        f"x.json: field 'source' entry '{key}' must be a string, got int{REBUILD}"
    )


@pytest.mark.parametrize(
    "q", ["", "0.1", 3, {}, [float("nan")], [0.0, float("inf")], ["0.1"], [True], [None], [10**400]]
)
def test_q_ref_must_be_a_list_of_finite_numbers(prior, q):
    d = json_dict(prior)
    d["source"]["q_ref"] = q
    assert refusal(StructuralPrior.from_dict, d, where="x.json") == (
        f"x.json: field 'source' entry 'q_ref' must be a list of finite numbers{REBUILD}"
    )


@pytest.mark.parametrize("source", [{}, {"q_ref": [1, 2.5]}, {"base": "b", "extra": 5}])
def test_source_entries_are_optional(prior, source):
    back = StructuralPrior.from_dict({**json_dict(prior), "source": source})
    assert back.source == source and back == replace(prior, source=source)


# --- direct construction runs the same check ----------------------------------------------------------------
@pytest.mark.parametrize("value", [[[0.5] * 3] * 3, np.ones((3, 3), dtype=bool), np.full((3, 3), "1")])
def test_a_matrix_that_is_no_numeric_array_is_refused(prior, value):
    assert refusal(replace, prior, A=value) == "field 'A' must be a numeric array"


# --- load: the path in every message ------------------------------------------------------------------------
def test_load_names_the_path(prior, tmp_path):
    path = tmp_path / "bad.prior.json"
    path.write_text(json.dumps({**prior.to_dict(), "schema": "nope"}))
    assert refusal(StructuralPrior.load, path) == (
        f"{path} is not a structprior prior file (no 'schema': 'structprior.prior')"
    )
    path.write_text(prior.to_json().replace('"velocity_bound": 1.5', '"velocity_bound": -1.5'))
    assert refusal(StructuralPrior.load, str(path)) == (
        f"{path}: field 'velocity_bound' must be a finite number > 0, got -1.5{REBUILD}"
    )


def test_load_refuses_what_is_not_a_regular_file(tmp_path):
    missing = tmp_path / "none.json"
    assert refusal(StructuralPrior.load, missing) == f"prior file not found: {missing} ({MAKE})"
    assert refusal(StructuralPrior.load, tmp_path) == (
        f"{tmp_path} is a directory, not a prior file; give the path of a file ({MAKE})"
    )
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert (
        refusal(StructuralPrior.load, fifo)
        == f"{fifo} is a named pipe, not a prior file; give a path to a regular file"
    )


def test_load_refuses_a_file_over_the_size_limit(tmp_path):
    big = tmp_path / "big.json"
    with open(big, "wb") as fh:
        fh.truncate(MAX_PRIOR_BYTES + 1)  # sparse: no disk used, nothing read
    assert refusal(StructuralPrior.load, big) == (
        f"{big} is larger than {MAX_PRIOR_BYTES // 2**20} MiB; refusing to read it as a prior file"
    )


def test_load_refuses_bad_text(prior, tmp_path):
    path = tmp_path / "p.json"
    path.write_bytes(b'{"schema": "\xff"}')
    assert refusal(StructuralPrior.load, path) == f"{path} is not UTF-8 text (invalid start byte); {MAKE}"
    path.write_text('{"schema": ')
    assert re.fullmatch(
        re.escape(f"{path} is not valid JSON (Expecting value: line 1 column 12 (char 11)); {MAKE}"),
        refusal(StructuralPrior.load, path),
    )
    path.write_text(prior.to_json().replace('"velocity_bound": 1.5', '"velocity_bound": 1' + "0" * 5000))
    assert refusal(StructuralPrior.load, path) == (
        f"{path} holds an integer with more than 4300 digits, which no prior field needs; "
        "make the file with `structprior build`"
    )


# --- build_prior's argument checks ---------------------------------------------------------------------------
def test_unknown_preset():
    assert refusal(build_prior, make_chain(), "ikea") == "unknown preset 'ikea'; known: urdf, paper"


@pytest.mark.parametrize(
    "vb,ws",
    [(-1.0, 1.0), (0.0, 1.0), (math.nan, 1.0), (math.inf, 1.0), (1.0, 0.0), (1.0, -2.0), (1.0, math.inf),
     (1.0, math.nan), (-1.0, -1.0), (10**400, 1.0)],
)  # fmt: skip
def test_scales_must_be_finite_and_positive(vb, ws):
    assert refusal(build_prior, make_chain(), velocity_bound=vb, workspace_scale=ws) == (
        f"velocity bound ({vb}) and workspace scale ({ws}) must be positive"
    )


def test_default_scales():
    p = build_prior(make_chain())
    assert p.velocity_bound == 1.5 and p.workspace_scale == pytest.approx(0.6, abs=1e-12)
    assert p.cumulative_angle_scale == 3.0


@pytest.mark.parametrize("urdf_path,shown", [("", "this chain"), (URDF, URDF)])
def test_an_unusable_chain_names_itself(urdf_path, shown):
    chain = make_chain(names=("j0", "j1", "j0"), urdf_path=urdf_path)
    assert refusal(build_prior, chain) == (
        f"the prior of {shown} would be unusable: field 'joint_names' lists joint 'j0' twice; "
        "joint names must be unique"
    )
