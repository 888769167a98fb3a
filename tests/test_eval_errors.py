"""Bad input fails with an error that says what exists and how to fix it (in process: no CLI start-up cost)."""

import sys
from pathlib import Path

import pytest

from lerobot_psg.evaluation.dataset import DatasetArgs
from lerobot_psg.evaluation.encoders import build_encoder
from lerobot_psg.evaluation.plan_cli import PlanConfig, plan
from lerobot_psg.evaluation.probe_cli import ProbeConfig, probe
from lerobot_psg.evaluation.rollout_cli import RolloutConfig, rollout

sys.path.insert(0, str(Path(__file__).parent))
from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset  # noqa: E402


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_errors") / "ds"
    make_synthetic_dataset(root, num_episodes=3, length=12)
    return DatasetArgs(repo_id="local/synthetic_arm", root=str(root))


@pytest.mark.parametrize("kwargs,error,needle", [
    (dict(single="X=observation.nope"), KeyError, "observation.ee_pos"),  # lists the keys that exist
    (dict(probe_set="ogbench_cube"), KeyError, "observation.ee_yaw"),  # a named default the dataset lacks
    (dict(probe_set="nonsense"), ValueError, "generic"),
    (dict(single="Q=observation.state[5]"), IndexError, "valid 0..1"),
    (dict(single="Q=observation.state[x]"), ValueError, "bad indices"),
])
def test_probe_target_errors(ds, tmp_path, kwargs, error, needle):
    with pytest.raises(error, match=needle):
        probe(ProbeConfig(encoders="pixels:4", dataset=ds, output_dir=str(tmp_path), mlp_steps=5, **kwargs))


def test_unknown_camera_lists_the_cameras(ds, tmp_path):
    bad = DatasetArgs(repo_id=ds.repo_id, root=ds.root, camera_key="observation.images.wrist")
    with pytest.raises(KeyError, match="observation.images.top"):
        probe(ProbeConfig(encoders="pixels:4", dataset=bad, output_dir=str(tmp_path)))


def test_not_a_dataset_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta/info.json"):
        probe(ProbeConfig(encoders="pixels:4", dataset=DatasetArgs(root=str(tmp_path)), output_dir=str(tmp_path)))


@pytest.mark.parametrize("spec,needle", [
    ("/nonexistent/ckpt", "could not be built"),
    ("random:huge", "could not be built"),
    ("timm:vit_tiny_patch16_224@/nonexistent.safetensors", "does not exist"),
])
def test_encoder_specs_that_cannot_load(spec, needle):
    with pytest.raises(ValueError, match=needle) as info:
        build_encoder(spec)
    assert "random:<size|checkpoint>" in str(info.value)  # the message says which specs exist


def test_rollout_needs_checkpoints_and_positive_horizons(ds, tmp_path):
    with pytest.raises(ValueError, match="predictor"):
        rollout(RolloutConfig(encoders="pixels:4", dataset=ds, output_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="horizons"):
        rollout(RolloutConfig(encoders="pixels:4", dataset=ds, output_dir=str(tmp_path), horizons="0"))


def test_plan_needs_a_known_env(ds, tmp_path):
    with pytest.raises(ValueError, match="planar_arm"):
        plan(PlanConfig(encoders="pixels:4", dataset=ds, env="mars", output_dir=str(tmp_path)))
