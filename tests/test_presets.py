"""Every preset in configs/policy/ names only fields that exist and values that validate: the policy flags of its
pretrain and train stages parse into the plugin's configs with draccus, as lerobot-train would parse them."""

import json
from pathlib import Path

import draccus
import pytest

from lerobot_psg.policy.configuration_psg_jepa import PSGJEPAConfig
from lerobot_psg.policy.encoded_dataset import readout_flags
from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig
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
    if policy.estimate_env_state:  # the pose is a training label: the demos must record it
        assert p["record"].get("env_state"), f"{preset.name} estimates the env state but records none"
    for flag in p["train"] + p["pretrain"]:
        assert flag.startswith("--") and "=" in flag, f"{preset.name}: {flag!r} is not --name=value"


def test_a_misspelled_field_fails_to_parse():
    with pytest.raises(SystemExit):  # draccus's argparse: "unrecognized arguments"
        draccus.parse(config_class=PSGJEPAConfig, args=["--estimate_env_stat=true"])
