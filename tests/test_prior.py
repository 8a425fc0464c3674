"""method §2 prior: entries against values computed by hand from the formulas, and JSON round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest

import robots
from structprior import StructPriorError, StructuralPrior, build_prior, extract_chain

L = [132.9, 87.8, 151.4, 90.6, 122.3, 141.1, 80.4]  # the paper's mm
R = [170, 120, 170, 120, 170, 120, 175]


@pytest.fixture(scope="module")
def paper() -> StructuralPrior:
    return build_prior(extract_chain(robots.get("iiwa").urdf), preset="paper")


def test_paper_distance_entries(paper):
    dmax = sum(L[:6])  # D_17: the whole path joint 1 → joint 7
    assert paper.D[0, 2] == pytest.approx((L[0] + L[1]) / dmax, abs=1e-12)
    assert paper.D[1, 5] == pytest.approx((L[1] + L[2] + L[3] + L[4]) / dmax, abs=1e-12)
    assert paper.D[6, 0] == pytest.approx(1.0, abs=1e-12)
    assert paper.D[5, 6] == pytest.approx(L[5] / dmax, abs=1e-12)
    assert np.all(np.diag(paper.D) == 0)


def test_paper_coupling_symmetry_and_P(paper):
    rmax2 = 175.0**2
    assert paper.C[0, 6] == pytest.approx(170 * 175 / rmax2, abs=1e-12)
    assert paper.C[1, 3] == pytest.approx(120 * 120 / rmax2, abs=1e-12)
    assert paper.C[2, 2] == 0.0
    # large = {170, 175}: joints 1,3,5,7; small = {120}: joints 2,4,6
    assert paper.S[0, 2] == 0.1 and paper.S[0, 6] == 0.1 and paper.S[1, 5] == 0.1
    assert paper.S[0, 1] == 0.0 and paper.S[3, 3] == 0.0
    dmax = sum(L[:6])
    p13 = 170 * 170 / rmax2 - (L[0] + L[1]) / dmax + 0.1
    p26 = 120 * 120 / rmax2 - (L[1] + L[2] + L[3] + L[4]) / dmax + 0.1
    p12 = 170 * 120 / rmax2 - L[0] / dmax
    assert paper.P[0, 2] == pytest.approx(p13, abs=1e-12)
    assert paper.P[1, 5] == pytest.approx(p26, abs=1e-12)
    assert paper.P[1, 0] == pytest.approx(p12, abs=1e-12)


def test_paper_weights_and_adjacency(paper):
    assert paper.w[1] == pytest.approx(0.6)
    assert paper.w[0] == pytest.approx(0.6 + 0.6 * (170 - 120) / (175 - 120))
    assert paper.w[6] == pytest.approx(1.2)
    assert np.allclose(paper.A[0], [0.5, 0.5, 0, 0, 0, 0, 0])
    assert np.allclose(paper.A[3], [0, 0, 1 / 3, 1 / 3, 1 / 3, 0, 0])
    assert np.allclose(paper.A.sum(axis=1), 1.0)
    assert paper.velocity_bound == 1.5 and paper.workspace_scale == 1.2


def test_iiwa_urdf_ranges_and_gaps():
    chain = extract_chain(robots.get("iiwa").urdf)
    assert np.allclose(chain.ranges_deg, R, atol=1e-6)
    # method §1: joint origins at q = 0 lie 202.5, 204.5, 215.5, 184.5, 215.5, 81.0 mm apart
    assert np.allclose(chain.link_lengths[:6] * 1000, [202.5, 204.5, 215.5, 184.5, 215.5, 81.0], atol=1e-9)


def test_ur5_has_no_symmetry_term_and_unit_weights():
    spec = robots.get("ur5")
    prior = build_prior(extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    assert prior.n == 6
    assert np.all(prior.S == 0) and np.all(prior.w == 1.0)
    assert np.allclose(prior.P, prior.C - prior.D)


def test_panda_categories_alternate():
    spec = robots.get("panda")
    prior = build_prior(extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    # 166° joints (1,3,5,7) vs the rest (101°, 86°, 108°): joint 6's 108.0025° lies just above its
    # own value rounded to 1e-6, and must still fall with the small ranges
    large = np.array([1, 0, 1, 0, 1, 0, 1])
    assert np.array_equal(prior.S > 0, (large[:, None] == large[None, :]) & ~np.eye(7, dtype=bool))


def test_json_round_trip_is_exact(paper, tmp_path):
    path = tmp_path / "p.json"
    paper.save(path)
    back = StructuralPrior.load(path)
    assert back == paper
    for key in ("A", "D", "C", "S", "P", "w", "l", "r", "origins"):
        assert np.array_equal(getattr(back, key), getattr(paper, key))
    assert back.source == paper.source and back.source["urdf_sha256"]


def test_other_schema_version_and_bad_shapes_are_clear_errors(paper, tmp_path):
    d = paper.to_dict()
    d["schema_version"] = 99
    (tmp_path / "v.json").write_text(json.dumps(d))
    with pytest.raises(StructPriorError, match="schema version 99"):
        StructuralPrior.load(tmp_path / "v.json")
    d = paper.to_dict()
    d["P"] = d["P"][:-1]
    (tmp_path / "s.json").write_text(json.dumps(d))
    with pytest.raises(StructPriorError, match="'P' has shape"):
        StructuralPrior.load(tmp_path / "s.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(StructPriorError, match="not valid JSON"):
        StructuralPrior.load(tmp_path / "x.json")


def test_prior_matrices_are_read_only(paper):
    with pytest.raises(ValueError):
        paper.P[0, 0] = 1.0


@pytest.mark.parametrize(
    "change,word",
    [
        ({"velocity_bound": float("nan")}, "velocity_bound"),
        ({"velocity_bound": -1.0}, "velocity_bound"),
        ({"joint_names": ("a", "a", "b", "c", "d", "e", "f")}, "twice"),
        ({"joint_types": ("revolute",) * 6 + ("banana",)}, "joint_types"),
        ({"source": ["not", "a", "dict"]}, "source"),
        ({"P": np.full((7, 7), np.inf)}, "'P'"),
    ],
)
def test_build_and_load_refuse_the_same(paper, tmp_path, change, word):
    """One check (check_prior) runs on every construction: what build would write, load refuses too."""
    from dataclasses import replace

    with pytest.raises(StructPriorError, match=word):
        replace(paper, **change)
    d = paper.to_dict()
    d.update(
        {
            k: v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple) else v
            for k, v in change.items()
        }
    )
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(StructPriorError, match=word):
        StructuralPrior.load(tmp_path / "bad.json")


def test_hostile_json_is_one_line(paper, tmp_path):
    p = tmp_path / "p.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(StructPriorError, match="nested too deeply"):
        StructuralPrior.load(p)
    p.write_text(paper.to_json().replace('"velocity_bound": 1.5', '"velocity_bound": 1' + "0" * 5000))
    with pytest.raises(StructPriorError, match="4300 digits"):
        StructuralPrior.load(p)
    with pytest.raises(StructPriorError, match="is a directory"):
        StructuralPrior.load(tmp_path)


def test_single_joint_chain_says_so(tmp_path):
    from tests.conftest import urdf_text

    (tmp_path / "one.urdf").write_text(urdf_text([("j1", "revolute", "base", "a", "0 0 0.3")]))
    with pytest.raises(StructPriorError, match="one actuated joint"):
        build_prior(extract_chain(tmp_path / "one.urdf"))
