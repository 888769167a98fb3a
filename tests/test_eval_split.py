"""The episode split never leaks: no test episode contributes a frame to any fit."""

import numpy as np
import pytest

from lerobot_psg.evaluation.probe_eval import probe_one
from lerobot_psg.evaluation.split import kfold_episodes, split_episodes, subsample_episodes


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("n", [2, 3, 10, 37])
def test_split_is_disjoint_covering_and_seeded(seed, n):
    ids = np.arange(n) * 3 + 1  # non-contiguous ids
    train, test = split_episodes(np.repeat(ids, 4), 0.2, seed)
    assert len(train) and len(test)
    assert not set(train) & set(test)
    assert sorted({*train, *test}) == ids.tolist()
    again = split_episodes(ids, 0.2, seed)
    assert train.tolist() == again[0].tolist() and test.tolist() == again[1].tolist()


def test_split_needs_two_episodes():
    with pytest.raises(ValueError, match="at least 2 episodes"):
        split_episodes([0, 0, 0], 0.2, 0)


def test_cross_validation_folds_and_subsamples_stay_inside_the_training_episodes():
    train, test = split_episodes(np.arange(20), 0.25, 0)
    for tr, va in kfold_episodes(train, 5, 0):
        assert not set(tr) & set(va)
        assert set(tr) | set(va) == set(train)
        assert not set(va) & set(test)
    sub = subsample_episodes(train, 0.25, seed=1)
    assert set(sub) <= set(train) and len(sub) == 4


def test_probe_cannot_memorize_held_out_episodes():
    """Features identify the episode, the target is a random constant per episode. Any leak of a test episode
    into the fit would let the probe predict it (R^2 ~ 1); without a leak nothing generalizes (R^2 <= ~0)."""
    rng = np.random.default_rng(0)
    n_ep, length = 40, 25
    groups = np.repeat(np.arange(n_ep), length)
    codes = rng.normal(size=(n_ep, 64))
    z = codes[groups] + 0.01 * rng.normal(size=(len(groups), 64))
    y = rng.normal(size=(n_ep, 1))[groups]
    train, test = split_episodes(groups, 0.25, seed=0)
    res = probe_one(z, y, groups, train, test, mlp_steps=400, mlp_hidden=64, seed=0)
    assert res["n_test"] == len(test) * length and res["n_train"] == len(train) * length
    assert res["linear"]["r2"] < 0.3 and res["mlp"]["r2"] < 0.3
    # The same probe on a leaking split (test episodes also in training) does memorize: the check has teeth.
    leaky = probe_one(z, y, groups, np.arange(n_ep), test, mlp_steps=400, mlp_hidden=64, seed=0)
    assert leaky["linear"]["r2"] > 0.9
