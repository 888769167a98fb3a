"""The bad-input matrix (issue 11, section 4): every bad input a user can give the pretraining command, the psg_jepa
policy (training and select_action), the evaluation commands, lerobot-psg-encode and the recorder gets its own
message that names the problem and the fix. The error is raised by the plugin itself (`raised_by_the_plugin`: the
innermost frame is in lerobot_psg, no chained torch/safetensors/huggingface traceback is printed above it), nothing
is left half-written, and select_action never returns NaN.

Everything runs in process (the CLIs' messages are the exceptions' messages; the CLIs themselves are called in
process where they print): a lerobot-train subprocess costs 10-20 s here.

Cases covered elsewhere, so that the matrix reads complete in one place (file::test):

pretraining (lerobot-train --policy.type=psg_world_model, through LeRobot's make_policy)
  no observation.state; unknown --policy.camera_key; joint_indices out of range
      test_pretrain.py::test_missing_state_names_available_keys, ::test_unknown_camera_lists_the_cameras,
      ::test_joint_indices_out_of_range
  every episode shorter than a window          test_pretrain.py::test_episodes_shorter_than_a_window
  unknown variant / model_size, num_frames < 2  test_pretrain.py::test_unknown_variant_and_size; printed by the
      real CLI despite draccus: ::test_config_errors_reach_the_cli_user
  NaN in a training batch (names the term)     test_pretrain.py::test_non_finite_loss_stops_and_names_the_term
  select_action / lerobot-eval on it           test_pretrain.py::test_world_model_does_not_act
  loader: an 'act' checkpoint, a folder without the files, weights of another size, a Hub id not cached
      test_pretrain.py::test_loader_refuses_other_checkpoint_types,
      ::test_hub_repo_id_resolves_offline_from_the_cache_layout
psg_jepa, building and training
  encoder of other channels / camera / embed_dim  test_policy_unit.py::test_error_encoder_channels_do_not_fit,
      ::test_error_encoder_camera_not_among_the_policy_cameras, ::test_error_latent_size_does_not_fit
  a psg_jepa checkpoint as --policy.encoder_path  test_policy_unit.py::test_error_not_a_world_model_checkpoint
  encoder_path: no such folder, Hub id not cached  test_policy_unit.py::test_error_encoder_path_that_cannot_be_opened
  dataset lacks a declared camera / state      test_policy_unit.py::test_error_dataset_lacks_a_declared_feature
  env_state=input without the key; no input at all
      test_policy_unit.py::test_a_state_only_policy_has_no_encoder_and_needs_its_inputs
  n_action_steps > chunk_size; ensembling with n_action_steps > 1; unknown readout.type
      test_policy_unit.py::test_error_bad_chunk_settings,
      ::test_temporal_ensembling_averages_every_prediction_for_a_step, ::test_an_unknown_visual_readout_is_refused
  reload with weights of other blocks          test_policy_unit.py::test_reload_refuses_weights_that_do_not_fit
  --policy.path + another --policy.encoder_path
      test_policy_unit.py::test_a_new_encoder_path_on_a_policy_checkpoint_is_refused,
      test_policy_cli.py::test_a_new_encoder_path_on_a_policy_checkpoint_stops_lerobot_train
  unknown task string                          test_policy_unit.py::test_task_conditioning
  encoded dataset: wrong readout, preload on an image dataset, preload without freeze_encoder
      test_encoded_dataset.py::test_lerobot_train_on_an_encoded_dataset_writes_an_image_policy,
      test_policy_unit.py::test_preloading_an_encoder_that_trains_is_refused
psg_jepa, select_action
  NaN / inf state or image at a query          test_policy_unit.py::test_a_non_finite_state_never_becomes_an_action
  camera or state missing from the observation  test_policy_unit.py::test_error_missing_camera_at_eval,
      test_policy_cli.py::test_eval_names_the_missing_camera (lerobot-eval)
  wrong channel count at the encoder           test_world_model.py::test_encoder_rejects_wrong_channel_count_with_fix
evaluation commands (lerobot-psg-probe / -rollout / -plan)
  unknown target key, probe set or index       test_eval_errors.py::test_probe_target_errors
  unknown camera; not a dataset root           test_eval_errors.py::test_unknown_camera_lists_the_cameras,
      ::test_not_a_dataset_root
  --encoders: no such folder, random:huge, missing timm weights
      test_eval_errors.py::test_encoder_specs_that_cannot_load
  rollout without a predictor or horizon 0; unknown --env
      test_eval_errors.py::test_rollout_needs_checkpoints_and_positive_horizons, ::test_plan_needs_a_known_env
  a dataset of one episode                     test_eval_split.py::test_split_needs_two_episodes
  scoring on the encoder's training episodes
      test_eval_cli.py::test_evaluations_refuse_to_score_encoders_on_their_training_episodes
  one "error:" line, no traceback (real CLI)
      test_eval_cli.py::test_probe_cli_explains_a_bad_target_without_a_traceback
lerobot-psg-encode
  existing --output_root; unknown camera
      test_encoded_dataset.py::test_encode_refuses_an_existing_output_and_an_unknown_camera
recorder (lerobot-psg-record)
  existing --root; unknown env or camera       test_sim_record.py::test_refuses_existing_root_and_lists_valid_names
  a crashed episode is never written           test_sim_record.py::test_crashed_episode_is_never_written
  --env_state for an env without object poses  test_sim_record.py::test_the_object_pose_is_recorded_only_when_asked
"""

import json
import logging
import shutil
import sys
import traceback
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from safetensors.torch import save_file
from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset
from torch.utils.data import default_collate

from lerobot_psg.errors import CheckpointError, CheckpointNotFoundError, PSGConfigError

REPO = "local/synthetic_arm"
CAM = "observation.images.top"
H, W = 24, 32  # the synthetic datasets' frames


def raised_by_the_plugin(excinfo) -> str:
    """The message, after checking that the plugin raised it itself: what a CLI user sees last is this exception,
    not one from inside torch, safetensors or huggingface_hub, and no such traceback is chained above it."""
    e = excinfo.value
    where = traceback.extract_tb(e.__traceback__)[-1].filename
    assert "lerobot_psg" in where, f"{type(e).__name__} raised at {where}: {e}"
    cause = e.__cause__ if e.__cause__ is not None else (None if e.__suppress_context__ else e.__context__)
    assert cause is None or "lerobot_psg" in type(cause).__module__, f"a {type(cause)} traceback is printed first"
    return str(e)


def meta(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(REPO, root=root)


def make(config, root):
    """What lerobot-train does with a config and a dataset (and lerobot-eval with --policy.path)."""
    from lerobot.policies.factory import make_policy

    return make_policy(config, ds_meta=meta(root))


def wm_config(**kwargs):
    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    defaults = {"model_size": "tiny", "frameskip": 2, "sigreg_num_proj": 16, "device": "cpu"}
    return PSGWorldModelConfig(**(defaults | kwargs))


def jepa_config(**kwargs):
    from lerobot_psg.policy.configuration_psg_jepa import HeadSpec, PSGJEPAConfig

    return PSGJEPAConfig(**({"model_size": "tiny", "head": HeadSpec(hidden_dim=32), "chunk_size": 4,
                             "n_action_steps": 4, "device": "cpu"} | kwargs))


def with_non_finite(src: Path, dst: Path, key: str, row: int, value=float("nan")) -> Path:
    """A copy of a dataset whose `key` holds `value` at global frame `row` (as a faulty sensor would record it)."""
    shutil.copytree(src, dst)
    f = next((dst / "data").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(f)
    i = table.schema.get_field_index(key)
    col = table.column(i).combine_chunks()
    values = col.flatten().to_numpy().copy()
    values[row * col.type.list_size] = value
    fixed = pa.FixedSizeListArray.from_arrays(pa.array(values, type=col.type.value_type), col.type.list_size)
    pq.write_table(table.set_column(i, table.schema.field(i), fixed), f)
    return dst


def batch_of(policy, root, indices):
    """A training batch as lerobot-train builds it: the dataset's windows, collated, through the preprocessor."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    m = meta(root)
    ds = LeRobotDataset(REPO, root=root, delta_timestamps=resolve_delta_timestamps(policy.config, m))
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=m.stats)
    return pre(default_collate([ds[i] for i in indices]))


# --- fixtures: tiny data and checkpoints, all written in process ------------------------------------------------------
@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Datasets: clean (3 x 12 frames), NaN in observation.state at frame 5, one-frame episodes, no episodes."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tmp = tmp_path_factory.mktemp("bad_inputs")
    make_synthetic_dataset(tmp / "clean", num_episodes=3, length=12)
    with_non_finite(tmp / "clean", tmp / "nan_state", "observation.state", row=5)
    make_synthetic_dataset(tmp / "one_frame", num_episodes=3, length=1)
    features = meta(tmp / "clean").features
    own = {k: f for k, f in features.items() if k.startswith(("observation", "action"))}  # not LeRobot's columns
    empty = LeRobotDataset.create(repo_id=REPO, fps=10, root=tmp / "empty", use_videos=False, features=own)
    empty.finalize()
    return SimpleNamespace(tmp=tmp, clean=tmp / "clean", nan_state=tmp / "nan_state", one_frame=tmp / "one_frame",
                           empty=tmp / "empty")


@pytest.fixture(scope="module")
def ckpts(data):
    """A psg_world_model checkpoint (as lerobot-train lays it out), a psg_jepa policy on its encoder, an ACT
    checkpoint, and damaged or mismatched copies of them."""
    from lerobot.policies.act.configuration_act import ACTConfig

    tmp = data.tmp / "ckpts"
    wm = tmp / "wm"
    make(wm_config(), data.clean).save_pretrained(wm / "pretrained_model")
    policy = tmp / "policy"
    make(jepa_config(encoder_path=str(wm)), data.clean).save_pretrained(policy)
    act = tmp / "act"
    ACTConfig(device="cpu").save_pretrained(act)
    save_file({"model.backbone.weight": torch.zeros(2)}, act / "model.safetensors")

    def copy(src, name, file=None, damage=None, edit=None):
        dst = tmp / name
        shutil.copytree(src, dst)
        target = dst / file if file else None
        if damage == "cut_header":
            target.write_bytes(target.read_bytes()[:1000])
        elif damage == "cut_data":  # the header intact, the tensors short: an interrupted copy or download
            raw = target.read_bytes()
            target.write_bytes(raw[: int(len(raw) * 0.9)])
        elif damage == "garbage":
            target.write_bytes(b"<html>404: not a safetensors file</html>")
        elif damage == "empty":
            target.write_bytes(b"")
        if edit:
            cfg = json.loads(target.read_text())
            cfg.update(edit)
            target.write_text(json.dumps(cfg))
        return dst

    damaged = {}
    for kind in ("cut_header", "cut_data", "garbage", "empty"):
        damaged[f"wm_{kind}"] = copy(wm, f"wm_{kind}", "pretrained_model/model.safetensors", kind)
        damaged[f"policy_{kind}"] = copy(policy, f"policy_{kind}", "model.safetensors", kind)
    cut_config = copy(wm, "wm_cut_config")
    raw = (cut_config / "pretrained_model/config.json").read_text()
    (cut_config / "pretrained_model/config.json").write_text(raw[: len(raw) // 2])
    return SimpleNamespace(
        wm=wm, policy=policy, act=act, damaged=damaged, cut_config=cut_config,
        wm_other_size=copy(wm, "wm_other_size", "pretrained_model/config.json", edit={"embed_dim": 48}),
        wm_newer_variant=copy(wm, "wm_newer_variant", "pretrained_model/config.json", edit={"variant": "psg_v2"}),
        policy_other_size=copy(policy, "policy_other_size", "config.json", edit={"head": {"hidden_dim": 48}}))


# --- checkpoints: damaged files, for every consumer -------------------------------------------------------------------
DAMAGE = ["cut_header", "cut_data", "garbage", "empty"]


def consumers(ckpts):
    """Every place a user names a checkpoint: --policy.encoder_path, --encoders= of the evaluation commands,
    --policy.path / from_pretrained of both policy types."""
    from lerobot_psg.evaluation.encoders import build_encoder
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy
    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    return {
        "encoder_path": lambda wm, pol, data: make(jepa_config(encoder_path=str(wm)), data.clean),
        "--encoders": lambda wm, pol, data: build_encoder(f"psg={wm}"),
        "psg_jepa --policy.path": lambda wm, pol, data: PSGJEPAPolicy.from_pretrained(pol),
        "psg_world_model --policy.path": lambda wm, pol, data: PSGWorldModelPolicy.from_pretrained(
            wm / "pretrained_model"),
    }


@pytest.mark.parametrize("damage", DAMAGE)
@pytest.mark.parametrize("consumer", ["encoder_path", "--encoders", "psg_jepa --policy.path",
                                      "psg_world_model --policy.path"])
def test_a_damaged_model_safetensors_is_named_with_the_fix(ckpts, data, consumer, damage):
    call = consumers(ckpts)[consumer]
    with pytest.raises(CheckpointError if consumer != "--encoders" else ValueError) as info:
        call(ckpts.damaged[f"wm_{damage}"], ckpts.damaged[f"policy_{damage}"], data)
    message = raised_by_the_plugin(info)
    assert "model.safetensors cannot be read" in message and "truncated or corrupted" in message
    assert "Take another checkpoint" in message


@pytest.mark.parametrize("consumer", ["encoder_path", "--encoders"])
def test_a_truncated_config_json_is_named(ckpts, data, consumer):
    with pytest.raises((PSGConfigError, ValueError)) as info:
        consumers(ckpts)[consumer](ckpts.cut_config, None, data)
    assert "config.json is not valid JSON" in raised_by_the_plugin(info)


def test_a_checkpoint_without_its_weights_file(ckpts, tmp_path):
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    shutil.copytree(ckpts.policy, tmp_path / "policy")
    (tmp_path / "policy" / "model.safetensors").unlink()  # a save interrupted between the two files
    with pytest.raises(CheckpointNotFoundError) as info:
        PSGJEPAPolicy.from_pretrained(tmp_path / "policy")
    assert "model.safetensors does not exist" in raised_by_the_plugin(info)


# --- checkpoints of another type, size or variant ---------------------------------------------------------------------
def test_checkpoints_of_another_type(ckpts, data):
    from lerobot_psg.evaluation.encoders import build_encoder
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy
    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    with pytest.raises(PSGConfigError) as info:  # an ACT checkpoint as the encoder
        jepa_config(encoder_path=str(ckpts.act))
    assert "'act' checkpoint, not a psg_world_model one" in raised_by_the_plugin(info)
    with pytest.raises(ValueError) as info:
        build_encoder(str(ckpts.act))
    assert "'act' checkpoint" in raised_by_the_plugin(info)
    with pytest.raises(ValueError) as info:  # a policy given to the evaluation: it says which encoder it was on
        build_encoder(str(ckpts.policy))
    assert "'psg_jepa' checkpoint, not a psg_world_model one" in str(info.value)
    assert f"encoder was pretrained as {ckpts.wm}" in raised_by_the_plugin(info)
    with pytest.raises(CheckpointError) as info:  # a world model loaded as a policy, and the reverse
        PSGJEPAPolicy.from_pretrained(ckpts.wm / "pretrained_model")
    assert "--policy.type=psg_jepa --policy.encoder_path" in raised_by_the_plugin(info)
    with pytest.raises(CheckpointError) as info:
        PSGWorldModelPolicy.from_pretrained(ckpts.policy)
    assert "got a 'psg_jepa' config" in raised_by_the_plugin(info)


@pytest.mark.parametrize("consumer", ["encoder_path", "--encoders"])
def test_weights_of_another_size_than_their_config(ckpts, data, consumer):
    with pytest.raises(ValueError) as info:
        consumers(ckpts)[consumer](ckpts.wm_other_size, None, data)
    message = raised_by_the_plugin(info)
    assert "of another shape" in message and "keep config.json and model.safetensors of one checkpoint" in message


def test_a_policy_config_of_another_size_than_its_weights(ckpts):
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    with pytest.raises(CheckpointError) as info:
        PSGJEPAPolicy.from_pretrained(ckpts.policy_other_size)
    assert "does not fit this psg_jepa config" in raised_by_the_plugin(info)


@pytest.mark.parametrize("consumer", ["encoder_path", "--encoders"])
def test_a_checkpoint_of_a_variant_this_version_does_not_know(ckpts, data, consumer):
    with pytest.raises((PSGConfigError, ValueError)) as info:
        consumers(ckpts)[consumer](ckpts.wm_newer_variant, None, data)
    message = raised_by_the_plugin(info)
    assert "Unknown variant 'psg_v2'" in message and "another version of lerobot_psg" in message


def test_a_policy_checkpoint_on_another_robots_dataset(ckpts):
    """--policy.path=<psg_jepa checkpoint> with a dataset whose state or action has another size."""
    from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    image = {"dtype": "image", "shape": [H, W, 3], "names": ["height", "width", "channels"]}
    other = SimpleNamespace(repo_id="local/other_robot", root=None, tasks=None, stats=None,
                            features={CAM: image, "observation.state": {"shape": [7]}, "action": {"shape": [2]}})
    with pytest.raises(ValueError) as info:
        PSGJEPAPolicy(PSGJEPAConfig.from_pretrained(ckpts.policy), dataset_meta=other)
    assert "observation.state with shape (7,)" in raised_by_the_plugin(info)
    # LeRobot's make_policy takes the action feature from the dataset even for a checkpoint.
    config = PSGJEPAConfig.from_pretrained(ckpts.policy)
    config.output_features = {"action": type(config.action_feature)(type=config.action_feature.type, shape=(5,))}
    with pytest.raises(PSGConfigError) as info:
        PSGJEPAPolicy.from_pretrained(ckpts.policy, config=config)
    assert "predicts 2-dim actions, but the dataset's action has 5" in raised_by_the_plugin(info)


# --- unknown presets --------------------------------------------------------------------------------------------------
def test_unknown_presets_list_the_known_ones(ckpts, data, capsys):
    from lerobot_psg.policy.encoded_dataset import main as encode_main

    with pytest.raises(PSGConfigError) as info:
        jepa_config(model_size="huge")
    assert "Unknown model_size 'huge'. Choose one of: lewm, small, cpu, tiny" in raised_by_the_plugin(info)
    with pytest.raises(SystemExit) as code:
        encode_main([f"--encoder={ckpts.wm}", "--visual_readout=spatial", f"--dataset.repo_id={REPO}",
                     f"--dataset.root={data.clean}", f"--output_root={data.tmp / 'enc_readout'}"])
    assert code.value.code == 2 and "unknown visual_readout 'spatial'; choose one of cls, patches" in \
        capsys.readouterr().err
    assert not (data.tmp / "enc_readout").exists()


# --- a Hub id that cannot be resolved offline -------------------------------------------------------------------------
def test_a_hub_id_not_in_the_offline_cache(data, monkeypatch, capsys):
    import huggingface_hub.constants as hc

    from lerobot_psg.evaluation.encoders import build_encoder
    from lerobot_psg.policy.encoded_dataset import main as encode_main
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    monkeypatch.setattr(hc, "HF_HUB_OFFLINE", True)
    fix = "not in the local HF cache.*hf download psg/not-cached"
    with pytest.raises(ValueError, match=fix) as info:  # --encoders= of the evaluation commands
        build_encoder("psg/not-cached")
    raised_by_the_plugin(info)
    with pytest.raises(CheckpointNotFoundError, match=fix) as info:  # --policy.path=<hub id>
        PSGJEPAPolicy.from_pretrained("psg/not-cached")
    raised_by_the_plugin(info)
    with pytest.raises(CheckpointNotFoundError, match="neither a checkpoint folder nor a Hub repo id"):
        PSGJEPAPolicy.from_pretrained("/nonexistent/policy")  # a mistyped path is not sent to the Hub
    with pytest.raises(SystemExit):
        encode_main(["--encoder=psg/not-cached", f"--dataset.repo_id={REPO}", f"--dataset.root={data.clean}",
                     f"--output_root={data.tmp / 'enc_hub'}"])
    err = capsys.readouterr().err
    assert "hf download psg/not-cached" in err and "Traceback" not in err
    assert not (data.tmp / "enc_hub").exists()


# --- select_action: never a NaN action, never torch's error -----------------------------------------------------------
def policy(**kwargs):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_psg.policy.configuration_psg_jepa import HeadSpec, PSGJEPAConfig
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    inputs = {CAM: PolicyFeature(type=FeatureType.VISUAL, shape=(3, H, W)),
              "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(2,))}
    if kwargs.pop("env_state", False):
        inputs["observation.environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(3,))
        kwargs["env_state"] = "input"
    config = PSGJEPAConfig(input_features=inputs, output_features={"action": PolicyFeature(type=FeatureType.ACTION,
                                                                                            shape=(2,))},
                           **({"model_size": "tiny", "head": HeadSpec(hidden_dim=32), "device": "cpu"} | kwargs))
    torch.manual_seed(0)
    return PSGJEPAPolicy(config)


def obs(batch=1, **changes):
    o = {CAM: torch.rand(batch, 3, H, W), "observation.state": torch.randn(batch, 2),
         "observation.environment_state": torch.randn(batch, 3)}
    return o | changes


NAN = float("nan")


@pytest.mark.parametrize("mode", ["queue", "ensemble"])
@pytest.mark.parametrize("key", ["observation.state", "observation.environment_state", CAM])
@pytest.mark.parametrize("bad", [NAN, float("inf")])
def test_a_non_finite_observation_is_refused_at_every_step(mode, key, bad):
    """Also while the action comes from the queue (no query at that step) and with temporal ensembling; the refusal
    changes nothing: the next finite observation gets what it would have got."""
    kwargs = dict(chunk_size=4, n_action_steps=4) if mode == "queue" else \
        dict(chunk_size=4, n_action_steps=1, temporal_ensemble_coeff=0.01)
    p, ref = policy(env_state=True, **kwargs), policy(env_state=True, **kwargs)
    steps = [obs() for _ in range(3)]
    for o in steps[:2]:
        p.select_action(o), ref.select_action(o)
    bad_obs = {k: v.clone() for k, v in steps[2].items()}
    bad_obs[key].view(-1)[0] = bad
    with pytest.raises(ValueError, match=f"{key} holds NaN or inf .*refuses to compute actions") as info:
        p.select_action(bad_obs)
    raised_by_the_plugin(info)
    assert torch.equal(p.select_action(steps[2]), ref.select_action(steps[2]))


def test_weights_that_hold_nan_never_give_a_nan_action():
    p = policy(chunk_size=4, n_action_steps=4)
    with torch.no_grad():
        list(p.model.head.parameters())[-1].fill_(NAN)  # a diverged run or a damaged checkpoint
    with pytest.raises(FloatingPointError) as info:
        p.select_action(obs())
    assert "NaN or inf actions from finite inputs" in raised_by_the_plugin(info)
    assert len(p._action_queue) == 0


def test_a_non_finite_encoded_input_is_refused(ckpts):
    """A lerobot-psg-encode dataset's encoder outputs go straight to the head: the same check."""
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    p = PSGJEPAPolicy.from_pretrained(ckpts.policy)
    width = p.model.encoder.latent_dim
    batch = {"observation.encoded.top": torch.full((2, 2, width), NAN), "observation.state": torch.zeros(2, 2)}
    with pytest.raises(ValueError, match="observation.encoded.top holds NaN or inf") as info:
        p.predict_action_chunk(batch)
    raised_by_the_plugin(info)


@pytest.mark.parametrize("change,needle", [
    ({"observation.state": torch.zeros(1, 5)}, r"observation.state has shape \(1, 5\), but .* trained on 2 values"),
    ({"observation.state": torch.zeros(2)}, r"Add the batch dimension"),
    ({"observation.state": np.zeros((1, 2), dtype=np.float32)}, r"is a ndarray, not a torch.Tensor"),
    ({CAM: torch.rand(1, H, W, 3)}, r"has 24 channels .*trained on 3-channel frames; images must be channel-first"),
    ({CAM: torch.rand(1, 4, H, W)}, r"has 4 channels .*trained on 3-channel frames"),  # RGBA
    ({CAM: torch.rand(1, 1, H, W)}, r"has 1 channels .*trained on 3-channel frames"),  # grey
    ({CAM: torch.rand(3, H, W)}, r"expects one frame per camera, \(B, C, H, W\)"),
    ({CAM: torch.rand(1, 3, H, W) * 255}, r"float images \(observation.images.top\) must lie in \[0, 1\].*divide"),
])
def test_observations_of_the_wrong_shape_or_type(change, needle):
    """Refused before they reach the frame history: the next good observation acts as the first of the episode."""
    p, ref = policy(chunk_size=2, n_action_steps=2), policy(chunk_size=2, n_action_steps=2)
    with pytest.raises((ValueError, TypeError), match=needle) as info:
        p.select_action(obs(**change))
    raised_by_the_plugin(info)
    good = obs()
    assert torch.equal(p.select_action(good), ref.select_action(good))


def test_a_camera_that_changes_resolution_within_an_episode():
    p = policy(chunk_size=1, n_action_steps=1)
    p.select_action(obs())
    with pytest.raises(ValueError, match=r"changed from \(1, 3, 24, 32\) to \(1, 3, 48, 64\) within an episode") as i:
        p.select_action(obs(**{CAM: torch.rand(1, 3, 2 * H, 2 * W)}))
    raised_by_the_plugin(i)
    p.reset()  # a new episode may bring another resolution
    assert p.select_action(obs(**{CAM: torch.rand(1, 3, 2 * H, 2 * W)})).shape == (1, 2)


def test_other_dtypes_are_numbers_all_the_same():
    """A float64 or integer state, uint8 or float64 frames: the same actions as float32 ones, not torch's dtype
    error."""
    p = policy(chunk_size=2, n_action_steps=2)
    o = obs()
    o[CAM] = (o[CAM] * 255).round() / 255
    state = torch.tensor([[1.0, -2.0]])
    expected = p.predict_action_chunk({**o, "observation.state": state})
    for variant in ({"observation.state": state.double()}, {"observation.state": state.long()},
                    {CAM: (o[CAM] * 255).round().to(torch.uint8)}, {CAM: o[CAM].double()}):
        torch.testing.assert_close(p.predict_action_chunk({**o, "observation.state": state} | variant), expected)


# --- policy training (what lerobot-train feeds forward) ---------------------------------------------------------------
def test_training_refuses_a_dataset_frame_with_nan_and_names_it(data):
    p = make(jepa_config(), data.nan_state)
    p.train()
    batch = batch_of(p, data.nan_state, [2, 5])  # frame 5 holds the NaN
    with pytest.raises(ValueError, match=r"observation.state holds NaN or inf \(batch rows \[1\], dataset frames "
                                         r"\[5\]\).*--dataset.episodes") as info:
        p.forward(batch)
    raised_by_the_plugin(info)


def test_training_refuses_bad_targets_and_a_diverged_loss(data):
    p = make(jepa_config(), data.clean)
    p.train()
    good = batch_of(p, data.clean, [0, 7])
    bad = dict(good, action=good["action"].clone())
    bad["action"][0, 1, 0] = NAN  # the target would turn every weight into NaN at the optimizer step
    with pytest.raises(ValueError, match=r"action holds NaN or inf \(batch rows \[0\], dataset frames \[0\]\)") as i:
        p.forward(bad)
    raised_by_the_plugin(i)
    with pytest.raises(ValueError, match=r"the batch's action has shape \(2, 4, 1\), but this policy predicts") as i:
        p.forward(dict(good, action=good["action"][..., :1]))  # would broadcast silently into the L1 loss
    raised_by_the_plugin(i)
    with pytest.raises(ValueError, match="needs the batch's 'action' chunk") as i:
        p.forward({k: v for k, v in good.items() if k != "action"})
    raised_by_the_plugin(i)
    with torch.no_grad():
        list(p.model.head.parameters())[-1].fill_(float("inf"))
    with pytest.raises(FloatingPointError, match="training diverged.*before the optimizer step") as i:
        p.forward(good)
    raised_by_the_plugin(i)


def test_one_frame_episodes(data):
    """psg_jepa trains on them (the earlier frame and the chunk are padded, as LeRobot pads any episode end); the
    pretraining stage refuses them, naming the window it needs."""
    p = make(jepa_config(), data.one_frame)
    p.train()
    loss, _ = p.forward(batch_of(p, data.one_frame, [0, 1, 2]))
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="every episode of the dataset is shorter than one training window") as i:
        make(wm_config(), data.one_frame)
    raised_by_the_plugin(i)


# --- pretraining: data the objective cannot use -----------------------------------------------------------------------
def test_pretraining_refuses_nan_state_before_the_first_step(data):
    """The Delta q statistics (and LeRobot's normalization) would be NaN; refused when the policy is built."""
    with pytest.raises(ValueError, match=r"observation.state holds NaN or inf in 1 frame\(s\) .*frames \[5\], "
                                         r"episodes \[0\]") as info:
        make(wm_config(), data.nan_state)
    raised_by_the_plugin(info)


def test_pretraining_on_images_that_are_not_in_0_1(data):
    p = make(wm_config(), data.clean)
    batch = batch_of(p, data.clean, [0, 1])
    batch[CAM] = batch[CAM] * 255  # e.g. frames converted to float without scaling
    with pytest.raises(ValueError, match=r"float images must lie in \[0, 1\]") as info:
        p.forward(batch)
    raised_by_the_plugin(info)


def test_pretraining_needs_a_camera():
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_psg.pretrain.modeling_psg_world_model import PSGWorldModelPolicy

    config = wm_config(input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(2,))},
                       output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))})
    with pytest.raises(ValueError, match="needs a camera: the dataset has no observation.images") as info:
        PSGWorldModelPolicy(config)
    raised_by_the_plugin(info)


def test_a_dataset_without_episodes(data):
    from lerobot_psg.evaluation.dataset import DatasetArgs
    from lerobot_psg.evaluation.probe_cli import ProbeConfig, probe

    with pytest.raises(ValueError, match="has no episodes.*Record episodes into it first") as info:
        make(wm_config(), data.empty)
    raised_by_the_plugin(info)
    with pytest.raises(ValueError, match="has no episodes") as info:
        probe(ProbeConfig(encoders="pixels:4", dataset=DatasetArgs(repo_id=REPO, root=str(data.empty)),
                          output_dir=str(data.tmp / "probe_empty")))
    raised_by_the_plugin(info)


def test_the_pretraining_cli_prints_the_plugins_message(ckpts, data, monkeypatch):
    """lerobot-train itself (its argument parsing, dataset and make_policy), in process: a damaged encoder stops it
    with the plugin's error, before an output folder exists."""
    from accelerate.state import AcceleratorState
    from lerobot.scripts.lerobot_train import main as lerobot_train

    out = data.tmp / "train_out"
    monkeypatch.setattr(sys, "argv", [
        "lerobot-train", "--policy.type=psg_jepa", f"--policy.encoder_path={ckpts.damaged['wm_cut_data']}",
        f"--dataset.repo_id={REPO}", f"--dataset.root={data.clean}", f"--output_dir={out}", "--steps=1",
        "--batch_size=2", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false"])
    root_logger = logging.getLogger()
    handlers, level = root_logger.handlers[:], root_logger.level
    try:
        with pytest.raises(CheckpointError, match="model.safetensors cannot be read") as info:
            lerobot_train()
    finally:  # lerobot-train set up accelerate and logging in this process
        AcceleratorState._reset_state(True)
        root_logger.handlers[:], root_logger.level = handlers, level
    raised_by_the_plugin(info)
    assert not out.exists()


# --- evaluation commands: data they cannot score ----------------------------------------------------------------------
def test_evaluations_on_data_they_cannot_score(ckpts, data):
    from lerobot_psg.evaluation.dataset import DatasetArgs
    from lerobot_psg.evaluation.probe_cli import ProbeConfig, probe
    from lerobot_psg.evaluation.rollout_cli import RolloutConfig, rollout

    def args(root):
        return DatasetArgs(repo_id=REPO, root=str(root))

    # NaN in a target column would give NaN scores without a word.
    with pytest.raises(ValueError, match=r"observation.state holds NaN or inf .*frames \[5\].*--dataset.episodes") \
            as info:
        probe(ProbeConfig(encoders="pixels:4", dataset=args(data.nan_state), output_dir=str(data.tmp / "p_nan"),
                          mlp_steps=2, allow_trained_episodes=True))
    raised_by_the_plugin(info)
    with pytest.raises(ValueError, match="every episode is too short for this target") as info:
        probe(ProbeConfig(encoders="pixels:4", dataset=args(data.one_frame), output_dir=str(data.tmp / "p_one"),
                          mlp_steps=2))
    raised_by_the_plugin(info)
    with pytest.raises(ValueError, match="no episode is longer than .*Lower --horizons or record longer") as info:
        rollout(RolloutConfig(encoders=str(ckpts.wm), dataset=args(data.one_frame), output_dir=str(data.tmp / "r"),
                              horizons="1,2", allow_trained_episodes=True))
    raised_by_the_plugin(info)


def test_the_evaluation_cli_prints_one_line(ckpts, data, monkeypatch, capsys):
    """The --encoders error through the command's own entry point (argument parsing, run_main)."""
    from lerobot_psg.evaluation.probe_cli import main as probe_main

    monkeypatch.setattr(sys, "argv", ["lerobot-psg-probe", f"--encoders={ckpts.damaged['wm_garbage']}",
                                      f"--dataset.repo_id={REPO}", f"--dataset.root={data.clean}",
                                      f"--output_dir={data.tmp / 'probe_cli'}"])
    with pytest.raises(SystemExit) as code:
        probe_main()
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert code.value.code == 2 and last.startswith("error: encoder ") and "truncated or corrupted" in last
    assert "Traceback" not in err and not (data.tmp / "probe_cli").exists()


# --- lerobot-psg-encode: all or nothing -------------------------------------------------------------------------------
def test_encode_with_a_damaged_encoder_writes_nothing(ckpts, data, capsys):
    from lerobot_psg.policy.encoded_dataset import main as encode_main

    out = data.tmp / "enc_damaged"
    with pytest.raises(SystemExit) as code:
        encode_main([f"--encoder={ckpts.damaged['wm_cut_header']}", f"--dataset.repo_id={REPO}",
                     f"--dataset.root={data.clean}", f"--output_root={out}"])
    err = capsys.readouterr().err
    assert code.value.code == 2 and "model.safetensors cannot be read" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("exists", [False, True])
def test_encode_interrupted_while_writing_leaves_the_output_as_it_was(ckpts, data, monkeypatch, exists):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_psg.policy.encoded_dataset import write_encoded_dataset

    out = data.tmp / f"enc_interrupted_{exists}"
    if exists:
        write_encoded_dataset(str(ckpts.wm), "cls", REPO, data.clean, out)
        before = sorted(p.relative_to(out) for p in out.rglob("*"))
    real, saved = LeRobotDataset.save_episode, []

    def save_then_stop(self, *args, **kwargs):
        if saved:
            raise KeyboardInterrupt  # Ctrl-C during the second episode
        saved.append(real(self, *args, **kwargs))

    monkeypatch.setattr(LeRobotDataset, "save_episode", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        write_encoded_dataset(str(ckpts.wm), "cls", REPO, data.clean, out, overwrite=exists)
    assert saved  # it was interrupted half-way
    if exists:  # the old dataset stays whole (meta/psg_encoded.json included)
        assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    else:
        assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.*"))  # and no staging folder is left either


# --- recorder: all or nothing, settings checked first -----------------------------------------------------------------
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from lerobot_psg.sim.record import record_dataset

    root = tmp_path_factory.mktemp("rec") / "tc"
    record_dataset("aloha_transfer_cube", 1, root, image_size=32, episode_length=3, require_success=False,
                   progress=False)
    return root


@pytest.mark.parametrize("kwargs,needle", [
    (dict(seed_start=5000), r"demo seeds must lie in 0..999"),
    (dict(image_size=16), r"image_size 16x16 is too small.*AV1 video.*32x32 or more"),
    (dict(image_size="96x"), r"image_size must be N or HxW .*got '96x'"),
    (dict(episode_length=0), r"episode_length must be >= 1 \(or left unset for aloha_transfer_cube's \d+\), got 0"),
    (dict(episode_length=-3), r"episode_length must be >= 1"),
    (dict(num_episodes=0), r"num_episodes must be >= 1"),
])
def test_recorder_settings_are_checked_before_an_existing_root_is_touched(recorded, kwargs, needle):
    from lerobot_psg.sim.record import record_dataset

    before = sorted(p.relative_to(recorded) for p in recorded.rglob("*"))
    kwargs = dict(num_episodes=1, image_size=32) | kwargs
    with pytest.raises(ValueError, match=needle) as info:
        record_dataset("aloha_transfer_cube", root=recorded, overwrite=True, progress=False, **kwargs)
    raised_by_the_plugin(info)
    assert sorted(p.relative_to(recorded) for p in recorded.rglob("*")) == before


def test_recorder_cli_explains_an_unparsable_image_size(tmp_path, capsys):
    from lerobot_psg.sim.record import main

    with pytest.raises(SystemExit) as code:
        main(["--env=aloha_transfer_cube", f"--root={tmp_path / 'r'}", "--image_size=big"])
    err = capsys.readouterr().err
    assert code.value.code == 2 and "image_size must be N or HxW (e.g. 96 or 96x128), got 'big'" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("exists", [False, True])
def test_recorder_interrupted_leaves_the_root_as_it_was(recorded, tmp_path, monkeypatch, exists):
    from lerobot_psg.sim import record as R

    root = tmp_path / "tc"
    if exists:
        shutil.copytree(recorded, root)
    before = sorted(p.relative_to(root) for p in root.rglob("*")) if exists else None
    real, seeds = R.generate_episode, []

    def stop_at_the_second(env, seed, *args, **kwargs):
        seeds.append(seed)
        if len(seeds) == 2:
            raise KeyboardInterrupt  # Ctrl-C (not an episode crash, which is skipped and reported)
        return real(env, seed, *args, **kwargs)

    monkeypatch.setattr(R, "generate_episode", stop_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        R.record_dataset("aloha_transfer_cube", 2, root, image_size=32, episode_length=3, require_success=False,
                         progress=False, overwrite=exists)
    assert seeds == [0, 1]  # the first episode had been written
    assert (sorted(p.relative_to(root) for p in root.rglob("*")) == before) if exists else not root.exists()
    assert not list(tmp_path.glob(".tc.*"))


def test_recorder_without_a_single_episode_writes_nothing(tmp_path, monkeypatch):
    from lerobot_psg.sim import record as R

    monkeypatch.setattr(R, "generate_episode", lambda *a, **k: {"success": False})  # the expert never succeeds
    with pytest.raises(ValueError, match=r"no episode of aloha_transfer_cube was successful in 3 attempt\(s\).*"
                                         r"nothing was written.*--keep_failed") as info:
        R.record_dataset("aloha_transfer_cube", 1, tmp_path / "none", image_size=32, max_attempts=3, progress=False)
    raised_by_the_plugin(info)
    assert not (tmp_path / "none").exists() and not list(tmp_path.glob(".none.*"))
