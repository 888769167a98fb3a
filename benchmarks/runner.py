"""What the long resumable benchmarks (study.py, policy_vs_act.py) share, written once: an experiment is a list of
units (a study's stages, a comparison's runs), each named, and a driver that runs the units not yet finished.

- RecordStore: one small JSON per finished unit, named by it (`<folder>/<name>.json`), written whole or not at all.
- StageLog: `<records>/invocations.jsonl` (one line per invocation) and `<records>/stage_log.jsonl` (one line per
  unit per invocation: what it did with the unit, and how long a run of it took).
- unit_lock: two invocations on one output folder never run a unit at once; the second skips it as busy.
- Sitting: `--hours`, the length of this sitting, and whether a unit of an expected duration still fits in it.
- The psg_jepa pipeline the policy benchmarks (policy_vs_act.py, libero_goal.py) share: `Demos`, the encoder each
  run reads, pretrained once per method, seed and flags and shared through a lock (`pretrained_encoder`; random
  init saves an untrained one), the commands that encode the demos with it and train the head on them, and a
  checkpoint's parameter counts.

The report writer they share is results_section.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from results_section import git_commit, machine

from lerobot_psg.stage_runner import checkpoint_step, run_logged
from lerobot_psg.staging import write_atomic

BIN = Path(sys.executable).parent  # the environment's CLIs (lerobot-train, lerobot-psg-encode, ...)


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # missing, or cut short by a kill
        return None


class RecordStore:
    """One JSON file per unit in `folder`, at `layout` with the unit's name in it (`{name}.json`: a name with
    slashes is a path below the folder; `{name}/result.json`: one folder per unit). A record is written whole or
    not at all (write_atomic), so a reader never sees one half-written, and the writer's temporary file
    (`<file>.<pid>.tmp`) never matches a record's name. Without a folder (None) there are no records."""

    def __init__(self, folder: Path | None, layout: str = "{name}.json", indent: int = 1, end: str = "\n"):
        self.folder, self.layout, self.indent, self.end = folder, layout, indent, end

    def path(self, name: str) -> Path:
        return self.folder / self.layout.format(name=name)

    def read(self, name: str) -> dict | None:
        """The unit's record; None when there is none (or no folder)."""
        return read_json(self.path(name)) if self.folder else None

    def write(self, name: str, record: dict) -> Path | None:
        if self.folder is None:
            return None
        path = self.path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(record, indent=self.indent) + self.end)
        return path

    def names(self, pattern: str = "*") -> dict[str, Path]:
        """The records whose name matches the glob `pattern`: name -> file, sorted by file."""
        if not self.folder:
            return {}
        head, tail = self.layout.split("{name}")
        found = {}
        for path in sorted(self.folder.glob(self.layout.format(name=pattern))):
            relative = str(path.relative_to(self.folder))
            found[relative[len(head):len(relative) - len(tail)]] = path
        return found


def new_invocation(**fields) -> dict:
    """invocations.jsonl's line for this invocation: its id (the time and the process), `fields` (a study's
    preset), its command line, the code it runs (the commit, `+dirty` with uncommitted changes) and the machine."""
    return {"id": f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}", **fields, "argv": sys.argv,
            "commit": git_commit(), "machine": machine(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}


class StageLog:
    """<records>/stage_log.jsonl: one line per unit (a stage, a run) per invocation (ran, resumed, skipped,
    waiting, failed, interrupted (stopped by Ctrl-C or SIGTERM, with the seconds it had), busy (run by another
    invocation at that moment), not needed (what reads it is recorded); with --hours also deferred and stopped);
    <records>/invocations.jsonl: one line per invocation."""

    def __init__(self, records: Path, invocation: dict, out: Path | None = None):
        self.path = records / "stage_log.jsonl"
        self.invocation = invocation["id"]
        self.commit = invocation["commit"]  # the code this invocation runs: its stages' records name it
        records.mkdir(parents=True, exist_ok=True)
        if out is not None:
            adopt_logs(out, records)
        with open(records / "invocations.jsonl", "a") as f:
            f.write(json.dumps(invocation) + "\n")

    def write(self, unit, status: str, seconds: float | None = None, note: str = "") -> None:
        """`unit`: its name, or a stage (anything with an `id`)."""
        entry = {"invocation": self.invocation, "stage": getattr(unit, "id", unit), "status": status,
                 "at": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if seconds is not None:
            entry["seconds"] = round(seconds, 1)
        if note:
            entry["note"] = note
        with open(self.path, "a") as f:
            f.write(json.dumps(entry) + "\n")


def recorded_episodes(root: Path, planned: int, record: Path | None = None) -> int:
    """The episodes the recorder wrote (it can write fewer when the expert fails often), from the dataset or, where
    it is gone, from its stage's record; else the planned count."""
    info = read_json(root / "meta" / "info.json") or (read_json(record) if record else None)
    return int(info["total_episodes"]) if info else planned


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def read_stage_log(records: Path) -> list[dict]:
    return read_jsonl(records / "stage_log.jsonl")


def read_invocations(records: Path) -> list[dict]:
    return read_jsonl(records / "invocations.jsonl")


def adopt_logs(out: Path, records: Path) -> None:
    """Logs an older driver wrote under --out move to the records (appended, then the old file renamed)."""
    for name in ("invocations.jsonl", "stage_log.jsonl"):
        old = out / name
        if old.is_file() and old.resolve() != (records / name).resolve():
            with open(records / name, "a") as f:
                f.write(old.read_text())
            old.rename(old.with_suffix(".jsonl.adopted"))


@contextmanager
def unit_lock(folder: Path, name: str):
    """Yields whether this invocation holds the unit `name` (its lock file `<folder>/<name>.lock`): two invocations
    on one output folder (the main run and one with --stages, say) never run a unit at once. The OS releases the
    lock when its process ends, however it ends."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{name}.lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True


@contextmanager
def claimed_unit(folder: Path, name: str, log, prefix: str, unit=None):
    """unit_lock, plus what every driver does when another invocation holds the unit: say so and log it busy.
    `unit`: what the message and the log name (StageLog.write's unit: a stage), if not the lock's `name`."""
    unit = name if unit is None else unit
    with unit_lock(folder, name) as ours:
        if not ours:
            print(f"{prefix}{getattr(unit, 'id', unit)}: another invocation is running it, skipped", flush=True)
            log.write(unit, "busy", note="run by another invocation")
        yield ours


class Sitting:
    """`--hours`: the length of this sitting, from its start (None: no limit). A unit that starts over when it is
    stopped should start only if its expected time still fits (`fits`); past the deadline (`used`) nothing
    should."""

    def __init__(self, hours: float | None, prefix: str = "", start: float | None = None):
        self.hours, self.prefix = hours, prefix  # prefix: the driver's, before what it prints ("[study] ")
        self.deadline = (time.time() if start is None else start) + hours * 3600 if hours else None

    @classmethod
    def until(cls, deadline: float | None, prefix: str = "") -> Sitting:
        sitting = cls(None, prefix)
        sitting.deadline = deadline
        return sitting

    def left(self) -> float | None:
        return None if self.deadline is None else self.deadline - time.time()

    def used(self) -> bool:
        return self.deadline is not None and self.left() <= 0

    def fits(self, name: str, need: float | None, why: str, log: StageLog | None = None) -> bool:
        """Whether unit `name`, expected to take `need` seconds (None: not known yet), still fits: always without
        --hours; else while time is left and its expected time (when known) is within it. A unit that does not fit
        is left for the next sitting, said so (`why`: what makes waiting for it better than starting it) and, with a
        log, logged as deferred."""
        left = self.left()
        if left is None or left > 0 and (need is None or need <= left):
            return True
        print(f"{self.prefix}{name}: expected {'?' if need is None else f'{need / 60:.0f}'} min, "
              f"{max(left, 0) / 60:.0f} min left in this sitting: left for the next ({why})", flush=True)
        if log is not None:
            log.write(name, "deferred", note=f"expected {'?' if need is None else f'{need:.0f}'} s, "
                                             f"{max(left, 0):.0f} s left")
        return False


# --- the psg_jepa pipeline: the encoder a run reads, the head trained on it ----------------------------------------
def with_flags(flags: list[str], **values) -> list[str]:
    """`flags` with each `name=value` replaced or added (a `__` in a name stands for its dot)."""
    from lerobot_psg.recipe import override  # imports the policy config (lerobot): not for every runner user

    for name, value in values.items():
        flags = override(flags, name.replace("__", "."), value)
    return flags


@dataclass(frozen=True)
class Demos:
    """The demos a stage reads: the first `episodes` episodes of the LeRobotDataset at `root`."""

    repo_id: str
    root: Path
    episodes: int

    def flags(self) -> list[str]:
        return [f"--dataset.repo_id={self.repo_id}", f"--dataset.root={self.root}",
                f"--dataset.episodes=[{','.join(map(str, range(self.episodes)))}]"]


# All that a never-trained encoder (the random-init floor) takes from the pretraining flags: its geometry.
RANDOM_ENCODER_FLAGS = ("--policy.model_size", "--policy.frameskip", "--policy.num_frames")
ENCODER_WAIT_S = 30.0


def encoder_flags(flags: list[str], method: str) -> list[str]:
    """The pretraining flags of encoder `method` (its --policy.variant); random init keeps only the geometry."""
    flags = with_flags(flags, policy__variant=method)
    return [f for f in flags if f.startswith(RANDOM_ENCODER_FLAGS)] if method == "random" else flags


def encoder_folder(out: Path, method: str, seed: int, flags: list[str], demos: Demos) -> Path:
    """`<out>/encoders/<method>_s<seed>_<digest>`: one folder per method, seed, pretraining flags (`flags`, as
    encoder_flags gives them) and demos, so every run and setting that pretrains the same way shares it."""
    digest = hashlib.sha256(json.dumps([flags, demos.episodes, str(demos.root)]).encode()).hexdigest()[:8]
    return out / "encoders" / f"{method}_s{seed}_{digest}"


def encoder_checkpoint(folder: Path, method: str) -> Path:
    """Where a finished pretraining in `folder` leaves the encoder (random init: the untrained one it saves)."""
    if method == "random":
        return folder / "checkpoints" / "000000" / "pretrained_model"
    return folder / "train" / "checkpoints" / "last" / "pretrained_model"


def pretrain_command(folder: Path, flags: list[str], demos: Demos, common: list[str]) -> list:
    return [BIN / "lerobot-train", "--policy.type=psg_world_model", *demos.flags(), *flags, *common,
            f"--output_dir={folder / 'train'}"]


def pretrained_encoder(out: Path, method: str, seed: int, flags: list[str], demos: Demos, common: list[str],
                       prefix: str = "") -> tuple[Path, float]:
    """The encoder a psg_jepa run reads, and the seconds its pretraining took. One pretraining per method, seed,
    pretraining flags (the preset's, before encoder_flags) and demos, kept under `<out>/encoders/` and shared by
    every setting that pretrains the same way (a `done.json` beside it marks it complete; an interrupted one
    resumes from its last checkpoint, or starts over without one). Two invocations that need it at once pretrain it once: the second waits on its lock."""
    flags = encoder_flags(flags, method)
    wm = encoder_folder(out, method, seed, flags, demos)
    waited = False
    while True:
        with unit_lock(out / "locks", f"encoder_{wm.name}") as ours:
            if ours:
                return _pretrain_encoder(method, seed, wm, flags, demos, common, prefix)
        if not waited:
            print(f"{prefix}the {method} encoder of seed {seed} is being pretrained by another invocation: "
                  "waiting for it", flush=True)
            waited = True
        time.sleep(ENCODER_WAIT_S)


def _pretrain_encoder(method: str, seed: int, wm: Path, flags: list[str], demos: Demos, common: list[str],
                      prefix: str) -> tuple[Path, float]:
    """pretrained_encoder's work, under the encoder's lock."""
    done = wm / "done.json"
    if done.is_file():
        record = json.loads(done.read_text())
        print(f"{prefix}the {method} encoder of seed {seed}: {record['encoder']} (pretrained before)", flush=True)
        return Path(record["encoder"]), record["seconds"]
    # The folder is named by the method, seed, flags and demos (encoder_folder), so a checkpoint in it is one of
    # this very pretraining, stopped (a session's end): LeRobot's --resume goes on from it. Anything else goes.
    step = None
    if method == "random":
        if wm.exists():
            shutil.rmtree(wm)
        wm.mkdir(parents=True)
        t0 = time.time()
        encoder = save_random_encoder(seed, wm, flags, demos)
        seconds = time.time() - t0
    else:
        wm.mkdir(parents=True, exist_ok=True)  # resumable_train clears a stopped run without a checkpoint
        seconds, step = resumable_train(pretrain_command(wm, flags, demos, common), wm / "train", wm / "pretrain.log",
                                        f"{prefix}the {method} encoder of seed {seed}: ")
        encoder = encoder_checkpoint(wm, method)
    # A resumed pretraining's seconds are this invocation's only: resumed_from says so.
    record = {"encoder": str(encoder), "seconds": round(seconds, 1), "flags": flags}
    if step is not None:
        record["resumed_from"] = step
    write_atomic(done, json.dumps(record))
    return encoder, seconds


def resumable_train(cmd: list, output_dir: Path, log: Path, prefix: str = "",
                    reads: list | None = None) -> tuple[float, int | None]:
    """lerobot-train `cmd` (its --output_dir is `output_dir`), resumed with LeRobot's --resume from the last
    complete checkpoint of a run of the same command that was stopped (a session's end); returns the seconds
    this invocation trained and the step it resumed from (None: it started from nothing). The command, and what
    it reads besides its flags (`reads`: checkpoint_identity of the encoder, say), are kept beside the output
    (`<output_dir>.cmd.json`): a checkpoint of another command, or of other inputs, is never resumed: it goes."""
    run = _what_runs(cmd, reads)
    kept = output_dir.with_name(f"{output_dir.name}.cmd.json")
    step = checkpoint_step(output_dir)
    if step is not None and kept.is_file() and read_json(kept) != run:
        print(f"{prefix}the checkpoint in {output_dir} is of another command or input: training from the start",
              flush=True)
        step = None
    if step is None:
        if output_dir.exists():
            shutil.rmtree(output_dir)
        output_dir.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(kept, json.dumps(run))
        return run_logged(cmd, log), None
    print(f"{prefix}resuming its training from step {step}", flush=True)
    config = output_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    seconds = run_logged([BIN / "lerobot-train", f"--config_path={config}", "--resume=true"],
                         log.with_name(f"{log.stem}.resumed_from_{step}{log.suffix}"))
    return seconds, step


def ran_once(cmd: list, marker: Path, log: Path, reads: list | None = None) -> tuple[float, bool]:
    """A stage that is not resumable but need not run twice (an encoding): run `cmd`, then keep its command, what it
    reads (`reads`, as resumable_train's) and its seconds in `marker`; when `marker` already holds this very
    command and inputs, its seconds without running it. Returns the seconds and whether it ran now."""
    run = _what_runs(cmd, reads)
    done = read_json(marker)
    if done and {k: done.get(k) for k in run} == run:
        return done["seconds"], False
    marker.parent.mkdir(parents=True, exist_ok=True)
    seconds = run_logged(cmd, log)
    write_atomic(marker, json.dumps({**run, "seconds": round(seconds, 1)}))
    return seconds, True


def encoded_elsewhere(out: Path, cmd: list, reads: list | None) -> tuple[Path, dict] | None:
    """A finished encoding under `out` (`<out>/<run>/encode.done.json`, ran_once's marker) of the same encoder
    (`reads`: its identity), readout and demos as the lerobot-psg-encode command `cmd`: another run's or setting's.
    Its folder and marker, or None. The commands are compared as lerobot-psg-encode parses them, so a flag spelled
    out at its default matches one left out; where the output goes and the batch size do not count. An encoding
    takes minutes and is the same whatever head reads it."""
    from lerobot_psg.policy.encoded_dataset import argument_parser

    ignored = ("output_root", "output_repo_id", "overwrite", "batch_size")

    def parsed(command) -> dict:
        return vars(argument_parser().parse_args([str(c) for c in command[1:]]))

    def what(flags: dict) -> dict:
        return {k: v for k, v in flags.items() if k not in ignored}

    want, identity = what(parsed(cmd)), _what_runs([], reads)["reads"]
    for marker in sorted(out.glob("*/encode.done.json")):
        done = read_json(marker)
        if not done or done.get("reads") != identity:
            continue
        flags = parsed(done["cmd"])
        if what(flags) == want and Path(flags["output_root"]).is_dir():
            return Path(flags["output_root"]), done
    return None


def _what_runs(cmd: list, reads: list | None) -> dict:
    return json.loads(json.dumps({"cmd": [str(c) for c in cmd], "reads": reads or []}))


def save_random_encoder(seed: int, out: Path, pretrain_flags: list[str], demos: Demos) -> Path:
    """A psg_world_model checkpoint that was never trained (the random-init floor), laid out like lerobot-train's:
    the geometry of `pretrain_flags`, the features (and recording defaults: camera, joint indices) of the demos."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    torch.manual_seed(seed)
    geometry = {k.removeprefix("--policy."): v for k, v in (f.split("=", 1) for f in pretrain_flags)
                if k in RANDOM_ENCODER_FLAGS}
    cfg = PSGWorldModelConfig(model_size=geometry.get("model_size", "cpu"),
                              frameskip=int(geometry.get("frameskip", 5)),
                              num_frames=int(geometry.get("num_frames", 4)), device="cpu")
    policy = make_policy(cfg, ds_meta=LeRobotDatasetMetadata(demos.repo_id, root=demos.root))
    ckpt = encoder_checkpoint(out, "random")
    policy.save_pretrained(ckpt)
    (ckpt / "train_config.json").write_text(json.dumps({"dataset": {
        "repo_id": demos.repo_id, "root": str(demos.root), "episodes": list(range(demos.episodes))}}))
    return ckpt


def encode_command(encoder: Path, encode: dict, demos: Demos, encoded: Path) -> tuple[list, list[str]]:
    """The lerobot-psg-encode command that writes every frame of the demos through the frozen encoder into
    `encoded` (a preset's "encode" section: readout and cameras), and the dataset flags a head then trains on."""
    from lerobot_psg.policy.encoded_dataset import readout_flags

    encode_flags, head_flags = readout_flags(encode)
    cmd = [BIN / "lerobot-psg-encode", f"--encoder={encoder}", *encode_flags, *demos.flags(),
           f"--output_root={encoded}", "--overwrite"]
    return cmd, [f"--dataset.repo_id={demos.repo_id}_encoded", f"--dataset.root={encoded}", *head_flags]


def head_command(encoder: Path, train_data: list[str], train_flags: list[str], common: list[str],
                 output_dir: Path) -> list:
    """lerobot-train of the psg_jepa head on `encoder`: `train_data` the demos' flags (or an encoded dataset's)."""
    return [BIN / "lerobot-train", "--policy.type=psg_jepa", f"--policy.encoder_path={encoder}", *train_data,
            *train_flags, *common, f"--output_dir={output_dir}"]


def parameter_counts(checkpoint: Path) -> tuple[int, int]:
    """A saved policy's parameters, and how many of them trained (a frozen psg_jepa encoder's did not)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    policy = get_policy_class(cfg.type).from_pretrained(checkpoint)
    total = sum(p.numel() for p in policy.parameters())
    trainable = total
    if getattr(cfg, "freeze_encoder", False) and getattr(policy.model, "encoder", None) is not None:
        trainable -= sum(p.numel() for p in policy.model.encoder.parameters())
    return total, trainable
