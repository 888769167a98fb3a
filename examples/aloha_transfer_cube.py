"""PSG-JEPA on ALOHA transfer cube, end to end, with LeRobot's own CLIs:

1. record scripted demonstrations       lerobot-psg-record --env=aloha_transfer_cube ...
2. pretrain the grounded encoder        lerobot-train --policy.type=psg_world_model ...
3. encode every frame once (frozen)     lerobot-psg-encode --encoder=<step 2> ...     (presets with "encode")
4. train the policy on that encoder     lerobot-train --policy.type=psg_jepa --policy.encoder_path=<step 2> ...
5. evaluate it                          lerobot-eval --policy.path=<step 4> --env.type=aloha_fast ...

and print the success rate. Every command is printed before it runs, so each stage can be rerun by hand.

    python examples/aloha_transfer_cube.py                     # the CPU main job, label-free (2 cores)
    python examples/aloha_transfer_cube.py --config cpu        # the labelled recipe (the cube pose as a label)
    python examples/aloha_transfer_cube.py --config gpu        # full size, one GPU
    python examples/aloha_transfer_cube.py --config stock --out outputs/stock_frames --stock_eval   # stock-env frames
    python examples/aloha_transfer_cube.py --out runs/tc --train_steps 300 --eval_episodes 2   # a quicker look
    python examples/aloha_transfer_cube.py --config paper --dataset.repo_id=lerobot/aloha_sim_transfer_cube_human
    python examples/aloha_transfer_cube.py --config frozen_labelfree --readout cls_pixels --dataset.root=data/mine --out runs/mine

Your own dataset: `--dataset.repo_id` and/or `--dataset.root` (LeRobot's spelling: a repo id alone is read from the
local HF cache, or from the Hub where it is reachable) replace step 1: the encoder is pretrained and the policy trained
on that dataset with the preset's flags. Two facts the data may not give: the entries of observation.state that are
joint angles (the pretraining's Delta q target: from the recording's meta/psg_recording.json, else LeRobot's ALOHA
layout, else pass --policy.joint_indices=[...]) and the camera (observation.images.top, else the only one, else pass
--camera=...). A preset that learns from observation.environment_state (the object pose only a simulator records:
cpu, gpu) is refused on a dataset without it; the label-free presets (paper, frozen_labelfree, finetune_te) need
none. The policy is evaluated where an env fits the dataset: its state in the ALOHA layout and an ALOHA sim camera ->
the stock `--env.type=aloha` for 480x640 top frames (the Hub's lerobot/aloha_sim_* render), aloha_fast at the
dataset's image size otherwise (`--eval_env` overrides); where none fits, it stops after training and prints the
checkpoint. `lerobot-psg-record --hub_layout` records demos laid out as the Hub's lerobot/aloha_sim_* datasets (no
project metadata), to try this path offline.

The presets live in configs/policy/aloha_transfer_cube_<name>.json (CLI flags per stage): labelfree (the default),
cpu (labelled), gpu, and the settings benchmarks/policy_vs_act.py compares; `--config` also takes a
preset file, e.g. configs/policy/aloha_insertion_cpu.json (the labelled recipe on ALOHA insertion). A preset's "encode"
section names the readout once (and the thumbnail size for "cls_pixels"); the head is trained with the same.
Stages whose output already exists are skipped, so an interrupted run resumes where it stopped (a rerun with other
settings on the same --out is refused). `--stock_eval` also
evaluates the same checkpoint on LeRobot's stock `--env.type=aloha` (480x640, shadows: slower, and visually unlike the
fast env).
A training stage killed mid-way (a session limit, Ctrl-C) resumes from its last checkpoint with LeRobot's
`--resume=true` when the same command is run again; a recording killed mid-way keeps the episodes it generated
(`lerobot-psg-record --resume`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from lerobot_psg.dataset_layout import (IMAGE_PREFIX, STATE_KEY, DatasetLayoutError, aloha_joint_indices,
                                        camera_for, image_hw, joint_indices_for)
from lerobot_psg.policy.encoded_dataset import readout_flags as readout_flags_of
from lerobot_psg.policy.configuration_psg_jepa import VISUAL_READOUTS
from lerobot_psg.recipe import encode_section, flag_value, load_preset, override, preset_needs
from lerobot_psg.recording_meta import read_recording_meta, recorded_render_flags
from lerobot_psg.sim.features import ALOHA_CAMERAS, ENV_STATE_KEY
from lerobot_psg.stage_runner import exits_when_stopped, run, same_command_as_before, stage_env, train_stage

REPO = Path(__file__).resolve().parent.parent
# A rerun on the same --out goes on from the stages it finished, if their commands are the same but for these flags:
# more steps train on from the last checkpoint, and another device computes the same stage.
REUSABLE_DESPITE = ("--steps=", "--policy.device=", "--device=")
# The console scripts of this environment (where the plugin is installed); PSG_BIN points elsewhere, e.g. at the
# bin/ of a `pip install --target` folder (examples/gpu_check.sh).
BIN = Path(os.environ.get("PSG_BIN") or Path(sys.executable).parent)


def eval_flags(preset: dict, data: Path) -> list[str]:
    """The preset's aloha_fast eval flags, with frames rendered as its demos (at `data`) were."""
    return [*preset["eval"], *recorded_render_flags(data)]


def parse_indices(text: str) -> list[int]:
    """`[0,1,2]` (LeRobot's list spelling) or `0,1,2` -> [0, 1, 2]."""
    try:
        return [int(v) for v in text.strip().strip("[]").split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of indices: {text!r} (e.g. [0,1,2,3,4,5])") from None


# --- your own dataset ---------------------------------------------------------------------------------------------
# Words of each ALOHA sim task in a dataset's task text (the Hub's and lerobot-psg-record's name the objects).
SIM_TASK_WORDS = {"AlohaTransferCube-v0": ("cube",), "AlohaInsertion-v0": ("insert", "peg", "socket")}
TASK_NAMES = {"AlohaTransferCube-v0": "ALOHA transfer cube", "AlohaInsertion-v0": "ALOHA insertion"}
STOCK_HW = (480, 640)  # the only frame size LeRobot's stock aloha env renders (its top camera)


class OwnDataset:
    """An existing LeRobot dataset in place of the recording: where it is and what its metadata says."""

    def __init__(self, repo_id: str, root: Path, meta) -> None:
        self.repo_id, self.root = repo_id, root
        self.features = meta.features
        self.fps, self.robot_type = meta.fps, meta.robot_type
        self.episodes, self.frames = meta.total_episodes, meta.total_frames
        self.cameras = list(meta.camera_keys)
        self.tasks = [str(t) for t in meta.tasks.index]
        self.recording = read_recording_meta(root)  # {} unless lerobot-psg-record wrote it

    @property
    def flags(self) -> list[str]:
        return [f"--dataset.repo_id={self.repo_id}", f"--dataset.root={self.root}"]

    def describe(self) -> str:
        shapes = ", ".join(f"{k} {tuple(f['shape'])}" for k, f in self.features.items()
                           if k == "action" or k.startswith("observation."))
        return (f"{self.repo_id}: {self.episodes} episodes, {self.frames} frames at {self.fps} fps, robot "
                f"{self.robot_type}; {shapes}; tasks {self.tasks}; at {self.root}")


def open_dataset(repo_id: str | None, root: Path | None) -> OwnDataset:
    """The dataset of --dataset.repo_id / --dataset.root, complete on disk: a root is read as it is; a repo id alone
    from LeRobot's local cache ($HF_LEROBOT_HOME/<repo_id>), else downloaded from the Hub (not with HF_HUB_OFFLINE=1).
    Every stage is then given its root, so none of them downloads."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import HF_LEROBOT_HOME

    if root is not None:
        root = Path(os.path.abspath(root))  # absolute, a symlink kept as given (the stages read the same path)
        if not (root / "meta" / "info.json").is_file():
            raise SystemExit(f"--dataset.root={root} is not a LeRobot dataset (no meta/info.json there); give the "
                             "folder that holds meta/, data/ (and videos/), or drop --dataset.root to read "
                             "--dataset.repo_id from the local HF cache or the Hub")
    repo_id = repo_id or f"local/{root.name}"
    try:
        ds = LeRobotDataset(repo_id, root=root)
    except Exception as e:  # not in the cache and the Hub unreachable (offline), unknown repo, ...
        where = root or HF_LEROBOT_HOME / repo_id
        offline = os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on")
        hint = (" HF_HUB_OFFLINE is set, so only the local cache is read: download it where the Hub is reachable, "
                "or pass --dataset.root=<its folder>." if offline else "")
        reason = str(e).rstrip(". ")
        raise SystemExit(f"cannot open dataset {repo_id} ({where}): {type(e).__name__}: {reason}.{hint}") from None
    return OwnDataset(repo_id, Path(os.path.abspath(ds.root)), ds.meta)


def label_free_presets() -> list[str]:
    """The presets of configs/policy/ that need no observation.environment_state, as `--config <name> (<file>)`."""
    found = []
    for path in sorted((REPO / "configs" / "policy").glob("aloha_transfer_cube_*.json")):
        if ENV_STATE_KEY not in preset_needs(json.loads(path.read_text())):
            found.append(f"--config {path.stem.removeprefix('aloha_transfer_cube_')} ({path.relative_to(REPO)})")
    return found


def check_dataset_fits(preset: dict, name: str, own: OwnDataset) -> None:
    """Refuse, before anything runs, a preset that reads a key the dataset lacks; the object-pose label by name."""
    missing = {k: why for k, why in preset_needs(preset).items() if k not in own.features}
    if ENV_STATE_KEY in missing:
        raise SystemExit(
            f"preset {name} learns from {ENV_STATE_KEY} ({missing[ENV_STATE_KEY]}): the object pose, a label only a "
            f"simulator records, and {own.repo_id} has none (like any teleoperated or real-robot dataset). Use a "
            "label-free preset: " + "; ".join(label_free_presets()))
    if missing:
        raise SystemExit(f"preset {name} reads {', '.join(missing)} ({'; '.join(missing.values())}), which "
                         f"{own.repo_id} does not have; its features: {', '.join(own.features)}")


def sim_task(own: OwnDataset, preset: dict) -> str:
    """The ALOHA sim task a dataset's task text names (one of SIM_TASK_WORDS), else the preset's."""
    text = " ".join(own.tasks).lower()
    named = [task for task, words in SIM_TASK_WORDS.items() if any(w in text for w in words)]
    return named[0] if len(named) == 1 else flag_value(preset["eval"], "env.task")


def dataset_evals(preset: dict, own: OwnDataset, camera: str, choice: str,
                  stock_eval: bool) -> tuple[list[tuple[str, list[str]]], str]:
    """(the lerobot-eval stages that fit the dataset, as (stage, flags), and a line that says which env and why).
    An env fits a dataset whose state and action are LeRobot's ALOHA layout and whose camera is one the ALOHA sim
    renders: the stock `aloha` env for 480x640 top frames (what it renders; the Hub's lerobot/aloha_sim_* were
    recorded in it), unless the recording says they were cheap-shaded, else aloha_fast at the dataset's image size.
    `choice` (auto, aloha_fast, aloha, none) overrides the env; none fits -> no stage, and the line says why."""
    if choice == "none":
        return [], "no evaluation (--eval_env none)"
    recorded = own.recording.get("env")
    if recorded and not recorded.startswith("aloha"):
        return [], f"no evaluation: {own.repo_id} was recorded in {recorded}, and this example evaluates on ALOHA"
    if not recorded and aloha_joint_indices(own.features.get(STATE_KEY, {})) is None:
        return [], (f"no evaluation: no env fits {own.repo_id}, its {STATE_KEY} is not LeRobot's ALOHA layout (14 "
                    "entries, per arm 6 joints and a gripper), so no ALOHA env can feed its policy")
    if tuple(own.features["action"]["shape"]) != (14,):
        return [], f"no evaluation: its action is {tuple(own.features['action']['shape'])}, ALOHA's is (14,)"
    short = camera.removeprefix(IMAGE_PREFIX)
    if short not in ALOHA_CAMERAS:
        return [], (f"no evaluation: no env fits {own.repo_id}, its camera {short} is not one the ALOHA sim renders "
                    f"({', '.join(ALOHA_CAMERAS)}): a real robot's? Evaluate the checkpoint on that robot")
    task, (h, w) = sim_task(own, preset), image_hw(own.features[camera])
    stock_fits = (h, w) == STOCK_HW and short == "top"
    env = choice if choice != "auto" else (
        "aloha" if stock_fits and own.recording.get("cheap_shading") is not True else "aloha_fast")
    episodes = flag_value(preset["eval"], "eval.n_episodes")
    stock = ["--env.type=aloha", f"--env.task={task}", f"--eval.n_episodes={episodes}", "--eval.batch_size=1"]
    if env == "aloha" and not stock_fits:
        return [], (f"no evaluation: the stock aloha env renders only {STOCK_HW[0]}x{STOCK_HW[1]} top frames, and "
                    f"the policy was trained on {short} frames at {h}x{w}; use --eval_env aloha_fast")
    if env == "aloha":
        return [("eval", stock)], f"evaluating on LeRobot's stock aloha env ({task}, top camera at {h}x{w})"
    flags = [f for f in preset["eval"] if not f.startswith(("--env.observation_", "--env.cameras=", "--env.task="))]
    flags = override(flags, "env.type", "aloha_fast")
    flags = [*flags, f"--env.task={task}", f"--env.observation_height={h}", f"--env.observation_width={w}",
             f"--env.cameras={short}", *recorded_render_flags(own.root)]
    evals = [("eval", flags)] + ([("eval_stock", stock)] if stock_eval and short == "top" else [])
    return evals, f"evaluating on aloha_fast ({task}, {short} camera at {h}x{w}, as the dataset's frames)"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="labelfree",
                   help="labelfree (default: images and joints only), cpu (the labelled recipe: the cube pose as a "
                        "training label), gpu, a preset name (paper, frozen_labelfree, finetune_te, ...: "
                        "configs/policy/aloha_transfer_cube_<name>.json) or a preset JSON file")
    p.add_argument("--out", type=Path, default=Path("outputs/psg_aloha_transfer_cube"))
    p.add_argument("--device", default=None, help="override the preset's device (cpu, cuda, mps)")
    p.add_argument("--episodes", type=int, default=None, help="demonstrations to record")
    p.add_argument("--pretrain_steps", type=int, default=None)
    p.add_argument("--train_steps", type=int, default=None)
    p.add_argument("--eval_episodes", type=int, default=None, help="0: no evaluation")
    p.add_argument("--encoder_path", default=None,
                   help="skip pretraining: use this psg_world_model checkpoint (folder or Hub repo id)")
    p.add_argument("--stock_eval", action="store_true", help="also run lerobot-eval on the stock aloha env")
    p.add_argument("--readout", choices=VISUAL_READOUTS, default=None,
                   help="what the head reads of a frozen encoder, in place of the preset's 'encode' readout: e.g. "
                        "cls_pixels (the latent and a 32x32 thumbnail of each frame); give it a new --out (a rerun "
                        "on an --out made with another readout is refused)")
    own_data = p.add_argument_group("your own dataset, in place of recording demos")
    own_data.add_argument("--dataset.repo_id", dest="dataset_repo_id", default=None,
                          help="a LeRobot dataset: read from --dataset.root, else the local HF cache, else the Hub")
    own_data.add_argument("--dataset.root", dest="dataset_root", type=Path, default=None,
                          help="its local folder (the one holding meta/info.json)")
    own_data.add_argument("--policy.joint_indices", dest="joint_indices", type=parse_indices, default=None,
                          help="the entries of observation.state that are joint angles, e.g. [0,1,2,3,4,5] (default: "
                               "the recording's meta/psg_recording.json, else LeRobot's ALOHA layout)")
    own_data.add_argument("--camera", default=None,
                          help="the camera to train on, e.g. top (default: top, else the dataset's only camera)")
    own_data.add_argument("--eval_env", choices=("auto", "aloha_fast", "aloha", "none"), default="auto",
                          help="the env to evaluate on (auto: the one that fits the dataset; none: no evaluation)")
    a = p.parse_args()
    own_dataset = a.dataset_repo_id is not None or a.dataset_root is not None
    if not own_dataset and (a.joint_indices is not None or a.camera is not None or a.eval_env != "auto"):
        p.error("--policy.joint_indices, --camera and --eval_env go with --dataset.repo_id / --dataset.root")
    if own_dataset and a.episodes is not None:
        p.error("--episodes is the number of demos to record; with --dataset.* the dataset's episodes are used")

    preset = load_preset(a.config)
    if a.readout is not None:
        if "encode" not in preset:
            p.error(f"--readout picks what the head reads of a frozen encoder's encoded frames; --config {a.config} "
                    "trains the encoder with the head (no 'encode' section): set --policy.readout.type in its "
                    "'train' flags instead, or pick a frozen preset (cpu, frozen_labelfree)")
        preset = {**preset, "encode": encode_section(preset, a.readout)}
    device = a.device or preset["device"]
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.environ.update(stage_env(device))  # what every stage's CLI inherits
    timings: dict[str, float] = {}
    if (out / "timings.json").is_file():  # stages finished by an earlier, interrupted run of the same command
        timings = json.loads((out / "timings.json").read_text())
    common = [f"--policy.device={device}", "--wandb.enable=false"]

    pretrain, train, encode_cameras = list(preset["pretrain"]), list(preset["train"]), []
    if own_dataset:
        own = open_dataset(a.dataset_repo_id, a.dataset_root)
        print(f"[dataset] {own.describe()}", flush=True)
        check_dataset_fits(preset, a.config, own)
        try:
            camera = camera_for(own.cameras, own.recording, a.camera, own.repo_id)
            if a.encoder_path is None:  # the pretraining grounds the encoder in these joints
                joints, source = ((a.joint_indices, "--policy.joint_indices") if a.joint_indices is not None
                                  else joint_indices_for(own.features, own.recording, own.repo_id))
                print(f"[dataset] joint indices of {STATE_KEY} (Delta q): {joints}, from {source}", flush=True)
                pretrain = override(pretrain, "policy.joint_indices", "[" + ",".join(map(str, joints)) + "]")
        except DatasetLayoutError as e:
            raise SystemExit(f"[dataset] {e}") from None
        h, w = image_hw(own.features[camera])
        print(f"[dataset] camera {camera} ({h}x{w}; the encoder resizes it to its own input size)", flush=True)
        pretrain = override(pretrain, "policy.camera_key", camera)
        encode_cameras = [f"--cameras={camera}"]
        if "encode" not in preset and len(own.cameras) > 1:  # the head reads the frames: the encoder's camera only
            train = override(train, "policy.camera_keys", f"[{camera}]")
        data, dataset = own.root, own.flags
        evals, eval_note = dataset_evals(preset, own, camera, a.eval_env, a.stock_eval)
    else:
        data = out / "data"
        rec = preset["record"]
        h, w = rec["image_size"]
        record = [BIN / "lerobot-psg-record", f"--env={preset['env']}",
                  f"--num_episodes={a.episodes or rec['num_episodes']}", f"--root={data}", f"--image_size={h}x{w}",
                  f"--cameras={','.join(rec['cameras'])}", f"--num_workers={rec.get('num_workers', 1)}",
                  "--overwrite", "--resume",  # a recording killed mid-way goes on from the episodes it kept
                  *(["--env_state"] if rec.get("env_state") else []),
                  *(["--video=false"] if rec.get("video") is False else []),  # "video": false -> lossless frames
                  *(["--cheap_shading=false"] if rec.get("cheap_shading") is False else []),  # shadows, multisampling
                  *([f"--render_size={'x'.join(map(str, rec['render_size']))}"] if rec.get("render_size") else [])]
        same_command_as_before("record", record, data, REUSABLE_DESPITE)
        if not (data / "meta" / "info.json").is_file():
            run(record, out / "record.log", timings, "record")
        dataset = [f"--dataset.repo_id=local/{preset['env']}", f"--dataset.root={data}"]
        evals = [("eval", eval_flags(preset, data))]
        if a.stock_eval:
            evals.append(("eval_stock", ["--env.type=aloha", f"--env.task={flag_value(preset['eval'], 'env.task')}",
                                         "--eval.batch_size=1"]))
        eval_note = None
    if a.eval_episodes == 0:
        evals, eval_note = [], "no evaluation (--eval_episodes 0)"

    encoder = a.encoder_path
    if encoder is None:
        encoder = out / "world_model"
        flags = override(pretrain, "steps", a.pretrain_steps)
        cmd = [BIN / "lerobot-train", "--policy.type=psg_world_model", *dataset, *flags, *common]
        same_command_as_before("pretrain", cmd, encoder, REUSABLE_DESPITE)
        train_stage(cmd, encoder, int(flag_value(flags, "steps")), out / "pretrain.log", timings, "pretrain")

    train_data, readout_flags = dataset, []
    if "encode" in preset:  # a frozen encoder: encode every frame once, train the head on those outputs
        encoded = out / "data_encoded"
        # The preset's encode section is the one home of the readout: the head is trained with the same.
        encode_flags, readout_flags = readout_flags_of(preset["encode"])
        cmd = [BIN / "lerobot-psg-encode", f"--encoder={encoder}", *encode_flags, *encode_cameras, *dataset,
               f"--output_root={encoded}", "--overwrite", f"--device={device}"]
        same_command_as_before("encode", cmd, encoded, REUSABLE_DESPITE)
        if not (encoded / "meta" / "psg_encoded.json").is_file():
            run(cmd, out / "encode.log", timings, "encode")
        train_data = [f"--dataset.repo_id=local/{preset['env']}_encoded", f"--dataset.root={encoded}"]

    policy_dir = out / "policy"
    ckpt = policy_dir / "checkpoints" / "last" / "pretrained_model"
    flags = override(train, "steps", a.train_steps)
    flags = [*flags, *readout_flags]
    cmd = [BIN / "lerobot-train", "--policy.type=psg_jepa", f"--policy.encoder_path={encoder}", *train_data, *flags,
           *common]
    same_command_as_before("train", cmd, policy_dir, REUSABLE_DESPITE)
    train_stage(cmd, policy_dir, int(flag_value(flags, "steps")), out / "train.log", timings, "train")

    if eval_note:
        print(f"\n[eval] {eval_note}", flush=True)
    results = {}
    for stage, flags in evals:
        eval_dir = out / stage
        if eval_dir.exists():
            eval_dir.rename(out / f"{stage}.previous.{int(time.time())}")
        flags = override(flags, "eval.n_episodes", a.eval_episodes or flag_value(preset["eval"], "eval.n_episodes"))
        run([BIN / "lerobot-eval", f"--policy.path={ckpt}", *flags, f"--policy.device={device}",
             f"--output_dir={eval_dir}"], out / f"{stage}.log", timings, stage)
        overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
        results[stage] = (flag_value(flags, "env.type"), flag_value(flags, "env.task"), overall)

    summary = {"config": a.config, **({"readout": a.readout} if a.readout else {}), "device": device,
               **({"dataset": {"repo_id": own.repo_id, "root": str(own.root)}} if own_dataset else {}),
               "checkpoint": str(ckpt), "seconds": timings, "total_seconds": round(sum(timings.values()), 1),
               **{f"{stage}_success_rate": r["pc_success"] / 100 for stage, (_, _, r) in results.items()},
               **{f"{stage}_episodes": r["n_episodes"] for stage, (_, _, r) in results.items()},
               **({"evaluation": eval_note} if not results and eval_note else {})}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print("\n" + json.dumps(summary, indent=2))
    for stage, (env, task, r) in results.items():
        name = "stock aloha" if env == "aloha" else env
        print(f"Success rate on {TASK_NAMES.get(task, task)} ({name}): {r['pc_success']:.1f}% over "
              f"{r['n_episodes']} episodes")
    if not results:
        print(f"Trained policy (not evaluated): {ckpt}\n"
              f"Evaluate it with: {BIN / 'lerobot-eval'} --policy.path={ckpt} --env.type=<an env that fits> ...")


if __name__ == "__main__":
    with exits_when_stopped("", "the same command goes on from the last finished stage "
                                "(a pretraining or training run from its last checkpoint)"):
        main()
