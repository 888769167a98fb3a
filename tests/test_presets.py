"""Every preset in configs/policy/ names only fields that exist and values that validate: the policy flags of its
pretrain and train stages parse into the plugin's configs with draccus, as lerobot-train would parse them."""

import json
from pathlib import Path

import draccus
import pytest

from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.configuration_psg_jepa import (DEPRECATED_FLAT_KEYS, ENV_STATE_ALIASES, HeadSpec,
                                                    PSGJEPAConfig, ReadoutSpec, TaskSpec)
from lerobot_psg.policy.encoded_dataset import readout_flags
from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
from lerobot_psg.recipe import check_preset, encode_section, env_state_of, preset_needs, reads_object_labels
from lerobot_psg.world_model.config import variant_names

PRESETS = sorted((Path(__file__).resolve().parent.parent / "configs" / "policy").glob("*.json"))


def policy_flags(flags: list[str]) -> list[str]:
    return ["--" + f.removeprefix("--policy.") for f in flags if f.startswith("--policy.")]


@pytest.mark.parametrize("preset", PRESETS, ids=lambda p: p.stem)
def test_preset_flags_parse_into_the_configs(preset):
    p = json.loads(preset.read_text())
    assert {"env", "record", "pretrain", "train", "eval", "device"} <= set(p), preset.name
    world_model = draccus.parse(config_class=PSGWorldModelConfig, args=policy_flags(p["pretrain"]))
    assert world_model.variant in variant_names()
    train = p["train"] + (readout_flags(p["encode"])[1] if "encode" in p else [])  # as the example passes them
    policy = draccus.parse(config_class=PSGJEPAConfig, args=policy_flags(train))
    if policy.env_state.startswith("estimate"):  # the pose is a training label: the demos must record it
        assert p["record"].get("env_state"), f"{preset.name} estimates the env state but records none"
    assert env_state_of(p["train"]) == policy.env_state  # the recipe reads the flags as the config does
    deprecated = [f for f in p["train"] if f.split("=")[0].removeprefix("--policy.") in ENV_STATE_ALIASES]
    assert not deprecated, f"{preset.name}: {deprecated} are deprecated, say it with --policy.env_state"
    flat = [f for f in p["train"] if f.split("=")[0].removeprefix("--policy.") in DEPRECATED_FLAT_KEYS]
    assert not flat, f"{preset.name}: {flat} are deprecated, spell them --policy.readout.*, .head.* or .task.*"
    for flag in p["train"] + p["pretrain"]:
        assert flag.startswith("--") and "=" in flag, f"{preset.name}: {flag!r} is not --name=value"


def test_a_misspelled_field_fails_to_parse():
    with pytest.raises(SystemExit):  # draccus's argparse: "unrecognized arguments"
        draccus.parse(config_class=PSGJEPAConfig, args=["--estimate_env_stat=true"])


def test_the_nested_policy_settings_parse_as_lerobot_train_parses_them():
    """`--policy.readout.*`, `--policy.head.*` and `--policy.task.*` through draccus from lerobot-train's own config
    class; the deprecated flat flags give the same config, and a nested flag wins over a flat one that contradicts
    it."""
    from lerobot.configs.train import TrainPipelineConfig

    def parsed(*flags):
        return draccus.parse(TrainPipelineConfig, args=["--policy.type=psg_jepa", "--dataset.repo_id=local/x",
                                                        "--policy.model_size=tiny", *flags]).policy

    new = parsed("--policy.readout.type=cls_pixels", "--policy.readout.thumbnail_size=8", "--policy.readout.queries=3",
                 "--policy.readout.value_dim=4", "--policy.head.hidden_dim=64", "--policy.head.num_blocks=2",
                 "--policy.head.dropout=0.1", "--policy.head.proprio_hidden_dim=32", "--policy.task.condition=true",
                 "--policy.task.names=[pick,place]", "--policy.task.embed_dim=8")
    assert isinstance(new, PSGJEPAConfig)
    assert new.readout == ReadoutSpec(type="cls_pixels", queries=3, value_dim=4, thumbnail_size=8)
    assert new.head == HeadSpec(hidden_dim=64, num_blocks=2, dropout=0.1, proprio_hidden_dim=32)
    assert new.task == TaskSpec(condition=True, names=["pick", "place"], embed_dim=8)
    old = parsed("--policy.visual_readout=cls_pixels", "--policy.thumbnail_size=8", "--policy.readout_queries=3",
                 "--policy.readout_value_dim=4", "--policy.head_hidden_dim=64", "--policy.head_num_blocks=2",
                 "--policy.head_dropout=0.1", "--policy.proprio_hidden_dim=32", "--policy.condition_on_task=true",
                 "--policy.task_names=[pick,place]", "--policy.task_embed_dim=8")
    assert (old.readout, old.head, old.task) == (new.readout, new.head, new.task)
    assert parsed("--policy.head.hidden_dim=64", "--policy.head_hidden_dim=32").head.hidden_dim == 64
    with pytest.raises(PSGConfigError, match=r"unknown --policy.readout.type 'spatial'; choose one of cls, patches"):
        draccus.parse(config_class=PSGJEPAConfig, args=["--readout.type=spatial"])


def example_module():
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "examples" / "aloha_transfer_cube.py"
    spec = importlib.util.spec_from_file_location("aloha_transfer_cube_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# The example runs the ALOHA presets; the LIBERO-Goal ones are benchmarks/libero_goal.py's
# (tests/test_libero_goal_benchmark.py).
ALOHA_PRESETS = [p for p in PRESETS if json.loads(p.read_text())["env"].startswith("aloha_")]


@pytest.mark.parametrize("preset", ALOHA_PRESETS, ids=lambda p: p.stem)
def test_the_example_loads_every_aloha_preset(preset):
    assert example_module().load_preset(str(preset))["env"].startswith("aloha_")


def test_every_preset_is_the_examples_or_the_libero_benchmarks():
    others = [p.name for p in PRESETS if p not in ALOHA_PRESETS and json.loads(p.read_text())["env"] != "libero_goal"]
    assert not others and len(ALOHA_PRESETS) < len(PRESETS)


def test_a_fact_stated_twice_is_refused_before_anything_runs():
    preset = json.loads(PRESETS[0].read_text())
    preset.setdefault("encode", {"visual_readout": "cls"})
    with pytest.raises(SystemExit, match="repeats the 'encode' section"):
        check_preset({**preset, "train": [*preset["train"], "--policy.readout.type=cls"]}, "p.json")
    for restated in ("--env.cheap_shading=false", "--env.render_height=480"):
        with pytest.raises(SystemExit, match="restates how the demos were rendered"):
            check_preset({**preset, "eval": [*preset["eval"], restated]}, "p.json")


def test_a_preset_name_without_the_repository_says_how_to_install_it(monkeypatch, tmp_path):
    import lerobot_psg.recipe as recipe

    monkeypatch.setattr(recipe, "POLICY_PRESETS", tmp_path / "configs" / "policy")  # as installed without the repo
    with pytest.raises(SystemExit, match=r"no preset 'cpu', and no .*configs/policy to find it in: .*pip install -e"):
        recipe.load_preset("cpu")
    assert recipe.load_preset(str(PRESETS[0]))["env"].startswith("aloha_")  # a preset file still loads


@pytest.mark.parametrize("flags,env_state", [
    ([], "none"), (["--policy.env_state=input"], "input"), (["--policy.env_state=estimate"], "estimate"),
    (["--policy.use_env_state=true"], "input"), (["--policy.estimate_env_state=true"], "estimate+visual"),
    (["--policy.estimate_env_state=true", "--policy.head_reads_visual=false"], "estimate"),
    (["--policy.env_state=estimate", "--policy.head_reads_visual=false"], "estimate"),
    (["--policy.use_env_state=false", "--policy.estimate_env_state=false"], "none")])
def test_what_a_presets_head_does_with_the_env_state(flags, env_state):
    train = ["--steps=10", *flags]
    assert env_state_of(train) == env_state
    assert reads_object_labels({"pretrain": ["--policy.state_keys=[observation.state]"], "train": train}) == \
        (env_state != "none")
    assert ("observation.environment_state" in preset_needs({"pretrain": [], "train": train})) == \
        (env_state != "none")


@pytest.mark.parametrize("flags,match", [
    (["--policy.use_env_state=true", "--policy.estimate_env_state=true"], "drop --policy.use_env_state"),
    (["--policy.head_reads_visual=false"], "leaves the cameras unread"),
    (["--policy.env_state=input", "--policy.estimate_env_state=true"], "contradicts --policy.env_state=input"),
    (["--policy.env_state=sometimes"], "unknown env_state"),
    (["--policy.use_env_state=maybe"], "true or false")])
def test_contradicting_env_state_flags_are_refused_as_the_config_refuses_them(flags, match):
    with pytest.raises(PSGConfigError, match=match):
        env_state_of(flags)


def test_aloha_fast_evaluates_in_the_shading_the_demos_were_recorded_in(tmp_path):
    from lerobot_psg.recording_meta import write_recording_meta

    example = example_module()
    preset = json.loads(PRESETS[0].read_text())
    (tmp_path / "meta").mkdir()
    write_recording_meta(tmp_path, {"env": preset["env"], "cheap_shading": True})
    assert not any("cheap_shading" in f for f in example.eval_flags(preset, tmp_path))  # the env's default, as recorded
    write_recording_meta(tmp_path, {"env": preset["env"], "cheap_shading": False})
    assert example.eval_flags(preset, tmp_path)[-1] == "--env.cheap_shading=false"
    write_recording_meta(tmp_path, {"env": preset["env"], "cheap_shading": False, "render_hw": [480, 640]})
    assert example.eval_flags(preset, tmp_path)[-3:] == ["--env.cheap_shading=false", "--env.render_height=480",
                                                         "--env.render_width=640"]


def test_the_encode_section_states_the_cameras_the_head_reads():
    encode_args, policy_args = readout_flags({"visual_readout": "cls", "cameras": ["top", "right_wrist"]})
    assert encode_args == ["--visual_readout=cls", "--cameras=top,right_wrist"]
    assert policy_args == ["--policy.readout.type=cls"]  # the head reads every camera the encoded dataset has
    assert readout_flags({"visual_readout": "cls"}) == (["--visual_readout=cls"], ["--policy.readout.type=cls"])
    wrist = json.loads((PRESETS[0].parent / "aloha_transfer_cube_frozen_wrist.json").read_text())
    assert wrist["encode"]["cameras"] == wrist["record"]["cameras"] == ["top", "right_wrist"]
    # Another readout in its place (--readout) keeps the cameras; a thumbnail size goes with cls_pixels only.
    assert encode_section(wrist, "cls_pixels") == {"visual_readout": "cls_pixels", "thumbnail_size": 32,
                                                   "cameras": ["top", "right_wrist"]}
    assert encode_section({"encode": {"visual_readout": "cls_pixels", "thumbnail_size": 16}}, "cls") == {
        "visual_readout": "cls"}
    assert encode_section(wrist) is wrist["encode"]
