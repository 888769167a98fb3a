"""Probes recover what is linearly (or nonlinearly) present and report ~0 where nothing is."""

import numpy as np
import pytest

from lerobot_psg.evaluation.metrics import pearson_r, r2_score
from lerobot_psg.evaluation.probe_eval import probe_one
from lerobot_psg.evaluation.probes import MLPProbe, RidgeProbe
from lerobot_psg.evaluation.split import split_episodes
from lerobot_psg.evaluation.targets import Target, pair_positions, pair_target_values, parse_targets


def _episodes(n_episodes=20, length=30):
    return np.repeat(np.arange(n_episodes), length)


def test_planted_linear_signal_is_recovered():
    rng = np.random.default_rng(0)
    groups = _episodes()
    z = rng.normal(size=(len(groups), 32))
    y = z @ rng.normal(size=(32, 3)) + 0.01 * rng.normal(size=(len(groups), 3))
    train, test = split_episodes(groups, 0.25, seed=0)
    res = probe_one(z, y, groups, train, test, mlp_steps=800, mlp_hidden=128, seed=0)
    assert res["linear"]["r"] > 0.99 and res["linear"]["r2"] > 0.98
    assert res["mlp"]["r"] > 0.9


def test_noise_target_gives_r_near_zero():
    rng = np.random.default_rng(1)
    groups = _episodes()
    z = rng.normal(size=(len(groups), 32))
    y = rng.normal(size=(len(groups), 2))
    train, test = split_episodes(groups, 0.25, seed=0)
    res = probe_one(z, y, groups, train, test, mlp_steps=300, mlp_hidden=64, seed=0)
    assert abs(res["linear"]["r"]) < 0.15
    assert abs(res["mlp"]["r"]) < 0.15
    assert res["linear"]["r2"] < 0.05


def test_mlp_probe_recovers_a_nonlinear_signal_the_linear_probe_misses():
    rng = np.random.default_rng(2)
    z = rng.uniform(-2, 2, size=(1500, 2))
    y = (z[:, :1] ** 2 + z[:, 1:] ** 2)  # even function: no linear correlation
    groups = np.repeat(np.arange(30), 50)
    train, test = split_episodes(groups, 0.2, seed=0)
    res = probe_one(z, y, groups, train, test, mlp_steps=1500, mlp_hidden=64, seed=0)
    assert abs(res["linear"]["r"]) < 0.2
    assert res["mlp"]["r"] > 0.9


def test_ridge_cross_validation_prefers_strong_regularization_on_noise():
    rng = np.random.default_rng(3)
    groups = _episodes(10, 20)
    z, y = rng.normal(size=(len(groups), 150)), rng.normal(size=(len(groups), 1))
    probe = RidgeProbe().fit(z, y, groups)
    assert probe.alpha_ >= 100.0
    clean = RidgeProbe().fit(z, z[:, :1] * 2.0, groups)
    assert clean.alpha_ <= 1.0


def test_metrics_on_known_values():
    t = np.linspace(0, 1, 50)[:, None]
    assert pearson_r(2 * t + 1, t) == pytest.approx(1.0)
    assert pearson_r(-t, t) == pytest.approx(-1.0)
    assert r2_score(t, t) == pytest.approx(1.0)
    # A constant target dimension is left out of the mean instead of poisoning it with NaN.
    both = np.concatenate([t, np.ones_like(t)], axis=1)
    assert pearson_r(both, both) == pytest.approx(1.0)
    assert np.isnan(pearson_r(t, np.ones_like(t)))


def test_mlp_probe_is_reproducible_with_a_seed():
    rng = np.random.default_rng(4)
    z, y = rng.normal(size=(200, 8)), rng.normal(size=(200, 1))
    a = MLPProbe(hidden=16, steps=50, seed=7).fit(z, y).predict(z)
    b = MLPProbe(hidden=16, steps=50, seed=7).fit(z, y).predict(z)
    np.testing.assert_array_equal(a, b)


def test_target_specs_parse_and_reject_garbage():
    single = parse_targets("JointPos=observation.state[0:3]; EE=observation.ee_pos ;Grip=observation.state[6,13]")
    assert single == [Target("JointPos", "observation.state", (0, 1, 2)), Target("EE", "observation.ee_pos"),
                      Target("Grip", "observation.state", (6, 13))]
    assert parse_targets("Dq=d:observation.state[0:2]")[0].delta
    with pytest.raises(ValueError, match="cannot parse"):
        parse_targets("no equals sign")
    with pytest.raises(ValueError, match="bad indices"):
        parse_targets("X=observation.state[a:b]")
    with pytest.raises(ValueError, match="angle multiple"):
        parse_targets("X=cs0:observation.ee_yaw")


def test_an_angle_target_modulo_a_half_turn_gives_the_same_values_to_yaw_and_yaw_plus_pi():
    yaw = np.array([[0.3], [0.3 + np.pi], [0.3 + np.pi / 2], [-2.0]])

    class Table:
        def column(self, key):
            assert key == "observation.ee_yaw"
            return yaw

    (half_turn,) = parse_targets("Rot=cs2:observation.ee_yaw")
    assert half_turn.angle_multiple == 2 and not half_turn.delta
    v = half_turn.values(Table())
    assert v.shape == (4, 2)
    np.testing.assert_allclose(v[0], v[1], atol=1e-6)  # a half turn apart: the same image, the same target
    np.testing.assert_allclose(v[2], -v[0], atol=1e-6)  # a quarter turn apart: opposite
    np.testing.assert_allclose(v[3], [np.cos(-4.0), np.sin(-4.0)], atol=1e-6)
    plain = Target("Yaw", "observation.ee_yaw").values(Table())
    assert not np.allclose(plain[0], plain[1])


def test_pair_positions_never_cross_episodes_and_pair_targets_line_up():
    episode = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    pos = pair_positions(episode, 2)
    assert pos.tolist() == [0, 5, 6]

    class Table:
        def column(self, key):
            return np.arange(9, dtype=float)[:, None]

    chunk = pair_target_values(Target("A", "action"), Table(), pos, 2)
    assert chunk.tolist() == [[0, 1], [5, 6], [6, 7]]
    delta = pair_target_values(Target("D", "action", None, True), Table(), pos, 2)
    assert delta.ravel().tolist() == [2, 2, 2]


def test_recorded_datasets_get_the_named_default_groups():
    from pathlib import Path

    from lerobot_psg.evaluation.dataset import FrameTable
    from lerobot_psg.evaluation.targets import resolve_targets
    from lerobot_psg.sim.features import PAIR_TARGETS, PROBE_TARGETS, dataset_features

    for env in ("aloha_transfer_cube", "ogbench_cube"):
        feats = {k: {**v, "shape": list(v["shape"])}
                 for k, v in dataset_features(env, (8, 8), ("top",), env_state=True).items()}
        table = FrameTable(root=Path(f"/data/{env}"), features=feats, stats={}, camera_key="observation.images.top",
                           episode=np.zeros(1, int), frame_index=np.zeros(1, int))
        single, pair, name = resolve_targets(table, f"local/{env}", "auto", None, None)
        assert name == env
        assert [t.name for t in single] == list(PROBE_TARGETS[env])
        assert [t.name for t in pair] == list(PAIR_TARGETS[env])
        # Recorded without --env_state, the object pose target is skipped, and nothing else.
        table.features = {k: v for k, v in feats.items() if k != "observation.environment_state"}
        single, _, _ = resolve_targets(table, f"local/{env}", "auto", None, None)
        expected = [n for n, (key, *_) in PROBE_TARGETS[env].items() if key != "observation.environment_state"]
        assert [t.name for t in single] == expected
    # Any other dataset: generic groups from its own keys.
    table.root, feats = Path("/data/other"), {"observation.state": {"dtype": "float32", "shape": [3]},
                                              "action": {"dtype": "float32", "shape": [3]}}
    table.features = feats
    single, pair, name = resolve_targets(table, "someone/other", "auto", None, None)
    assert name == "generic" and [t.key for t in single] == ["observation.state"]
    assert [t.name for t in pair] == ["Action", "StateChange"]
