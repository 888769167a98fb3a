"""A preset of configs/policy/ (an end-to-end recipe: the CLI flags of each stage, as JSON) read as data: loading and
checking one, reading and replacing its flags, and what its stages read from a dataset. Used by
examples/aloha_transfer_cube.py and the benchmarks that run its recipe; nothing here runs a stage
(lerobot_psg/stage_runner.py does)."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_psg.dataset_layout import STATE_KEY
from lerobot_psg.errors import PSGConfigError
from lerobot_psg.policy.configuration_psg_jepa import ENV_STATE_ALIASES, fold_env_state
from lerobot_psg.sim.features import ENV_STATE_KEY

# The repository this package runs from (an editable install or the source tree on PYTHONPATH): configs/ is there.
REPO = Path(__file__).resolve().parent.parent
POLICY_PRESETS = REPO / "configs" / "policy"
# The train flags that state what a preset's 'encode' section states (with the deprecated spellings).
READOUT_FLAGS = ("--policy.readout.type=", "--policy.readout.thumbnail_size=", "--policy.visual_readout=",
                 "--policy.thumbnail_size=")


def load_preset(name_or_path: str) -> dict:
    """A preset JSON file, or the name of one in configs/policy/ (`cpu` -> aloha_transfer_cube_cpu.json), checked."""
    path = Path(name_or_path)
    if not path.is_file():
        if not POLICY_PRESETS.is_dir():
            raise SystemExit(f"no preset {name_or_path!r}, and no {POLICY_PRESETS} to find it in: lerobot_psg runs "
                             f"from {REPO}, not from the repository (installed without -e?). Install it from a "
                             "checkout with `pip install -e <repo>` (or put the checkout first on PYTHONPATH), or "
                             "pass the preset as a JSON file")
        path = POLICY_PRESETS / f"aloha_transfer_cube_{name_or_path}.json"
    if not path.is_file():
        raise SystemExit(f"no preset {name_or_path!r}: pass cpu, gpu or a JSON file like configs/policy/"
                         "aloha_transfer_cube_cpu.json")
    preset = json.loads(path.read_text())
    check_preset(preset, str(path))
    return preset


def check_preset(preset: dict, name: str) -> None:
    """Refuse, before anything runs, a preset that states a fact twice: the readout belongs to 'encode' (the head is
    trained with it), the shading and render size to 'record' (aloha_fast evaluates frames rendered as the demos
    were)."""
    stated = [f for f in preset["train"] if f.startswith(READOUT_FLAGS)]
    if stated and "encode" in preset:
        raise SystemExit(f"{name}: {stated} in 'train' repeats the 'encode' section; state the readout there only")
    stated = [f for f in preset["eval"] if f.startswith(("--env.cheap_shading", "--env.render_"))]
    if stated:
        raise SystemExit(f"{name}: {stated} in 'eval' restates how the demos were rendered; set \"cheap_shading\" "
                         "and \"render_size\" in 'record' only")


def encode_section(preset: dict, readout: str | None = None) -> dict:
    """The preset's "encode" section (its readout's one home), or the same with `readout` in place of its readout
    (`--readout` of the example and of benchmarks/policy_vs_act.py): the cameras it encodes are kept, and a
    thumbnail size only goes with "cls_pixels" (the preset's, else the readout's default)."""
    encode = preset.get("encode", {"visual_readout": "cls"})
    if readout is None:
        return encode
    kept = {k: v for k, v in encode.items() if k not in ("visual_readout", "thumbnail_size")}
    return {"visual_readout": readout, **({"thumbnail_size": encode.get("thumbnail_size", 32)}
                                           if readout == "cls_pixels" else {}), **kept}


def override(flags: list[str], name: str, value) -> list[str]:
    """Replace (or add) `--name=value` in a list of CLI flags."""
    if value is None:
        return flags
    return [f for f in flags if not f.startswith(f"--{name}=")] + [f"--{name}={value}"]


def flag_value(flags: list[str], name: str, default: str | None = None) -> str | None:
    """The value of `--name=...` in a list of CLI flags (a preset's stage), or `default` where it is not there."""
    return next((f.split("=", 1)[1] for f in flags if f.startswith(f"--{name}=")), default)


def flag_list(flags: list[str], name: str) -> list[str]:
    """The items of a list flag `--name=[a,b]` in a list of CLI flags ([] where it is not there)."""
    value = flag_value(flags, name)
    return [v.strip() for v in value.strip("[]").split(",") if v.strip()] if value else []


def env_state_of(train_flags: list[str]) -> str:
    """What the head trained with these psg_jepa flags does with observation.environment_state, one of the config's
    ENV_STATES ("none", "input", "estimate", "estimate+visual"): `--policy.env_state`, or its deprecated flags
    (`--policy.use_env_state`, `--policy.estimate_env_state`, `--policy.head_reads_visual`) folded as the config
    folds them. Flags that contradict each other raise the config's PSGConfigError."""
    given = {}
    for name in ENV_STATE_ALIASES:
        value = flag_value(train_flags, f"policy.{name}")
        if value is None:
            continue
        if value.lower() not in ("true", "false"):
            raise PSGConfigError(f"--policy.{name}={value}: true or false (deprecated: use --policy.env_state)")
        given[name] = value.lower() == "true"
    return fold_env_state(flag_value(train_flags, "policy.env_state", "none"), given)


def reads_object_labels(preset: dict) -> bool:
    """Whether a preset learns from observation.environment_state, the object pose only a simulator writes: as a
    pretraining target, as the policy's input or as its estimator's label."""
    return (ENV_STATE_KEY in flag_list(preset["pretrain"], "policy.state_keys")
            or env_state_of(preset["train"]) != "none")


def preset_needs(preset: dict) -> dict[str, str]:
    """The dataset keys a preset's stages read, each with the flag that reads it."""
    needs = {key: "its pretraining's --policy.state_keys" for key in
             flag_list(preset["pretrain"], "policy.state_keys") or [STATE_KEY]}
    env_state = env_state_of(preset["train"])  # input, estimate, estimate+visual: each reads it
    if env_state != "none":
        needs.setdefault(ENV_STATE_KEY, f"its head's --policy.env_state={env_state}")
    needs["action"] = "every stage"
    return needs
