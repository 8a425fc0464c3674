"""The task module's small contracts, pinned exactly: every refusal's wording (a user reads it and
acts on it), the field conversions and range boundaries, the array helpers' dtype/shape, the
reference's clip and the named-task lookup. Each test is one a plausible edit would break
(issue 32: these were the surviving mutants of envs/task.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from envs import task as T
from structprior.errors import StructPriorError


def refusal(fn, *args, **kw) -> str:
    with pytest.raises(StructPriorError) as e:
        fn(*args, **kw)
    return str(e.value)


# --- field checks ----------------------------------------------------------------------------
def test_integer_fields_take_integral_floats_as_int():
    cfg = T.TaskConfig(episode_steps=100.0, physics_steps=np.float64(5.0))
    assert cfg.episode_steps == 100 and type(cfg.episode_steps) is int
    assert cfg.physics_steps == 5 and type(cfg.physics_steps) is int
    assert (
        T._check_field("x", np.int64(7), "int", 1, 10) == 7
        and type(T._check_field("x", np.int64(7), "int", 1, 10)) is int
    )


@pytest.mark.parametrize("bad", [100.5, math.inf, math.nan, True, "100", 0, 10**7 + 1])
def test_integer_field_refusal_names_field_and_range(bad):
    msg = refusal(T.TaskConfig, episode_steps=bad)
    assert msg == f"task field episode_steps must be an integer in [1, 10000000], got {bad!r}"


def test_integer_range_is_closed_at_both_ends():
    assert T.TaskConfig(episode_steps=1).episode_steps == 1
    assert T.TaskConfig(episode_steps=10**7).episode_steps == 10**7


def test_bool_field_accepts_bools_only():
    assert T.TaskConfig(terminate_on_success=np.bool_(True)).terminate_on_success is True
    for bad in (1, 0.0, "yes"):
        assert refusal(T.TaskConfig, terminate_on_success=bad) == (
            f"task field terminate_on_success must be true or false, got {bad!r}"
        )


def test_real_field_messages_state_each_range_kind():
    # positive, no upper bound: "> low"
    assert refusal(T.TaskConfig, success_threshold=0.0) == (
        "task field success_threshold must be a finite number > 0, got 0.0"
    )
    # real, closed lower bound: "≥ low"
    assert refusal(T.TaskConfig, init_noise_std=-0.1) == (
        "task field init_noise_std must be a finite number ≥ 0, got -0.1"
    )
    # real, unbounded: no range, no trailing space
    assert refusal(T.TaskConfig, w_goal=math.inf) == "task field w_goal must be a finite number, got inf"
    # positive with an upper bound: half-open interval, and the bound itself is allowed
    assert refusal(T.TaskConfig, time_step=2.0) == "task field time_step must be a finite number in (0, 1], got 2.0"
    assert T.TaskConfig(time_step=1.0).time_step == 1.0
    # a closed interval for a bounded "real" kind
    assert T._check_field("f", 1.0, "real", 0.0, 1.0) == 1.0
    assert (
        refusal(T._check_field, "f", -0.5, "real", 0.0, 2.0)
        == "task field f must be a finite number in [0, 2], got -0.5"
    )
    assert (
        refusal(T._check_field, "f", 2.5, "real", 0.0, 2.0) == "task field f must be a finite number in [0, 2], got 2.5"
    )


def test_real_fields_refuse_bools_and_store_plain_floats():
    assert "got True" in refusal(T.TaskConfig, w_goal=True)
    cfg = T.TaskConfig(w_goal=np.float32(0.5), gravity=-9)
    assert type(cfg.w_goal) is float and type(cfg.gravity) is float
    assert T.TaskConfig(init_noise_std=0.0).init_noise_std == 0.0  # closed lower bound allowed


def test_show_truncates_long_values_to_80_characters():
    s = T._show("x" * 500)
    assert len(s) <= 80 and s.startswith("'xxx")
    assert T._show(1.5) == "1.5"


# --- names and configure ------------------------------------------------------------------------
def test_unknown_names_are_listed_sorted_with_plural():
    known = ", ".join(sorted(f for f in T.TaskConfig.__dataclass_fields__))
    assert refusal(T._check_names, {"zeta": 1}) == f"unknown task field zeta; known: {known}"
    assert refusal(T._check_names, {"zeta": 1, "alpha": 2, "gravity": 3}) == (
        f"unknown task fields alpha, zeta; known: {known}"
    )
    T._check_names({"gravity": 1.0})  # known: no error


def test_variant_is_checked_with_the_known_list():
    assert refusal(T.TaskConfig, variant="circle") == "unknown task variant 'circle'; known: paper, tracking"
    assert refusal(T.TaskConfig, variant=3) == "unknown task variant 3; known: paper, tracking"
    assert refusal(replace, T.TaskConfig(), variant="x").startswith("unknown task variant 'x'")


def test_from_dict_refuses_non_mappings_and_unknown_fields():
    assert refusal(T.TaskConfig.from_dict, [1, 2]) == "a task config must be a mapping of fields, got list"
    assert refusal(T.TaskConfig.from_dict, {"bogus": 1}).startswith("unknown task field bogus;")
    cfg = T.TaskConfig.from_dict(T.TASKS["tracking"].to_dict())
    assert cfg == T.TASKS["tracking"]


def test_configure_forms():
    base = T.make_task("tracking")
    assert T.configure(base, {}) is base  # no overrides: the same object, no copy
    assert T.configure(None, {}) == T.TaskConfig()
    assert T.configure(base.to_dict(), {}) == base  # a config.json dict
    assert T.configure(None, {}, task="tracking") == base
    changed = T.configure(base, {"episode_steps": 50})
    assert changed.episode_steps == 50 and changed.variant == "tracking" and base.episode_steps == 200
    assert refusal(T.configure, base, {}, task="paper") == (
        "give the task by name (task=...) or as config=..., not both"
    )
    assert refusal(T.configure, 3, {}) == "config must be a TaskConfig, a dict of its fields or None, got int"
    assert refusal(T.configure, None, {"variant": "tracking"}) == (
        "variant='tracking' alone changes the observation but not the reward; name the whole task instead: "
        "task='tracking' (train, evaluate, --set: use --task NAME)"
    )
    assert refusal(T.configure, None, {"nope": 1}).startswith("unknown task field nope;")


def test_make_task_default_and_unknown():
    assert T.make_task() == T.TaskConfig() == T.TASKS["paper"]
    assert T.make_task("paper", episode_steps=10).episode_steps == 10
    assert refusal(T.make_task, "circle") == "unknown task 'circle'; known: paper, tracking"
    assert refusal(T.make_task, None) == "unknown task None; known: paper, tracking"


# --- array helpers ------------------------------------------------------------------------------
def test_column_matches_dtype_device_and_batch_shape():
    like = torch.zeros(2, 4, 3, dtype=torch.float64)
    c = T.column(torch.arange(8).reshape(2, 4), like)
    assert c.shape == (2, 4, 1) and c.dtype == torch.float64 and c.device == like.device
    assert c[1, 2, 0].item() == 6.0
    n = T.column(np.array([1, 2]), np.zeros((2, 3), dtype=np.float32))
    assert n.shape == (2, 1) and n.dtype == np.float32
    assert T.column(5, np.zeros(3)).shape == (1,)


def test_reference_point_clips_both_ends_for_scalars_and_arrays():
    p0, g = np.zeros(3), np.array([2.0, 0.0, -2.0])
    np.testing.assert_allclose(T.reference_point(p0, g, 50, 100), [1.0, 0.0, -1.0])
    np.testing.assert_allclose(T.reference_point(p0, g, -10, 100), p0)  # before the start: p0
    np.testing.assert_allclose(T.reference_point(p0, g, 500, 100), g)  # after T: the goal
    ts = np.array([[-5.0], [25.0], [300.0]])
    out = T.reference_point(p0, g, ts, 100)
    np.testing.assert_allclose(out, [[0, 0, 0], [0.5, 0, -0.5], [2, 0, -2]])
    tt = torch.tensor([[-5.0], [25.0], [300.0]], dtype=torch.float64)
    out_t = T.reference_point(torch.zeros(3, 3, dtype=torch.float64), torch.tensor(g).expand(3, 3), tt, 100)
    np.testing.assert_allclose(out_t.numpy(), out)


def test_reward_smoothness_uses_the_default_action_bound_of_one():
    cfg = replace(T.TaskConfig(), w_goal=0.0, w_track=0.0, w_success=0.0, w_smooth=1.0)
    p = np.zeros(3)
    a, a_prev = np.array([1.0, -1.0]), np.array([0.0, 0.0])
    r, parts = T.reward(cfg, p, p, p, a, a_prev)
    assert parts["r_smooth"] == pytest.approx(-1.0) and r == pytest.approx(-1.0)
    r2, _ = T.reward(cfg, p, p, p, a, a_prev, a_max=2.0)
    assert r2 == pytest.approx(-0.25)


def test_unreachable_box_message_formats_the_box():
    cfg = replace(T.TaskConfig(), max_target_tries=300)
    with pytest.raises(ValueError) as e:
        T.sample_targets(
            cfg, 1, lambda m: np.zeros((m, 2)), lambda q: np.zeros((len(q), 3)), np.ones(3), 2 * np.ones(3), np.zeros(3)
        )
    assert str(e.value) == (
        "target box (1, 1, 1)–(2, 2, 2) is unreachable: none of 300 in-limits configurations lands inside it "
        "≥ 0.1 m from home; choose a box in the workspace"
    )
    assert T._fmt([0.12345, 10, -3]) == "(0.123, 10, -3)"


def test_unknown_names_are_capped_at_200_characters():
    msg = refusal(T._check_names, {"k" * 300: 1})
    shown = msg.removeprefix("unknown task field ").split(";")[0]
    assert shown == "k" * 199 + "…"
    assert refusal(T._check_names, {"k" * 200: 1}).startswith(f"unknown task field {'k' * 200};")


def test_layout_carries_units_and_meanings():
    layout = T.observation_layout(T.make_task("tracking"), 7)
    assert [f.unit for f in layout.fields] == ["rad", "rad/s", "m", "m", "1", "cm", "rad/s"]
    assert all(f.meaning == T.FIELDS[f.name].meaning for f in layout.fields)


def test_task_functions_take_any_batch_shape():
    """(B, E, 3) batches: every reduction is over the last axis, so a 3-D batch is E arms B times."""
    g = torch.Generator().manual_seed(0)
    p_ee, p_ref, goal = (torch.randn(2, 4, 3, generator=g, dtype=torch.float64) for _ in range(3))
    cfg = T.make_task("tracking")
    a, a_prev = torch.randn(2, 4, 7, dtype=torch.float64), torch.zeros(2, 4, 7, dtype=torch.float64)
    r, parts = T.reward(cfg, p_ee, p_ref, goal, a, a_prev, 1.5)
    assert r.shape == (2, 4)
    for b in range(2):
        rb, pb = T.reward(cfg, p_ee[b], p_ref[b], goal[b], a[b], a_prev[b], 1.5)
        torch.testing.assert_close(r[b], rb)
        torch.testing.assert_close(parts["distance"][b], (p_ee[b] - goal[b]).norm(dim=-1))
    box_low, box_high = -torch.ones(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    ok = T.target_ok(cfg, p_ee, box_low, box_high, torch.zeros(3, dtype=torch.float64))
    assert ok.shape == (2, 4)
    for b in range(2):
        assert torch.equal(ok[b], T.target_ok(cfg, p_ee[b], box_low, box_high, torch.zeros(3, dtype=torch.float64)))
    snap = T.Snapshot(
        torch.zeros(2, 4, 7), torch.zeros(2, 4, 7), p_ee.float(), goal.float(), p_ee.float(), torch.zeros(2, 4), None
    )
    obs = T.observe(T.make_task("paper"), snap)
    assert obs.shape == (2, 4, 20) and torch.equal(obs[..., 14:17], p_ee.float())
