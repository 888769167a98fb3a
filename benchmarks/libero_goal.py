"""The LIBERO-Goal policy benchmark of issue 32 (the paper's Table 4): psg_jepa, task-conditioned, on each encoder
(psg, lewm, action_idm, random init), over the 10 LIBERO-Goal tasks, every method evaluated by the real
`lerobot-eval` from the same init states.

The stages, each one call of the project's own CLIs or LeRobot's:

1. demos     lerobot-psg-record --env=libero_goal --task=all: the scripted experts, `demos_per_task` per task, from
             the init states past the eval's (lerobot-eval runs a task's episode k from its init state k, so the
             demos start at init state `--eval.n_episodes`: docs/libero_offline.md)
2. pretrain  lerobot-train --policy.type=psg_world_model --policy.variant=<method> on the demos: once per method
             and seed, shared by every preset that pretrains the same way (benchmarks/runner.py's
             pretrained_encoder); random init saves an untrained encoder
3. encode    lerobot-psg-encode (presets with an "encode" section: the frozen encoder's outputs, once)
4. train     lerobot-train --policy.type=psg_jepa, task-conditioned (--policy.task.condition=true)
5. eval_t<k> lerobot-eval --env.type=libero --env.task=libero_goal --env.task_ids=[k], one per task, so a stopped
             evaluation loses one task at most

The presets are data (configs/policy/libero_goal_cpu.json: the paper's protocol, the encoder fine-tuned jointly;
libero_goal_frozen_cpu.json: the CPU-affordable variant, the encoder frozen and the frames encoded once). Each run
(method x seed x preset) is a folder under --out; a finished step leaves `<run>/<step>.done.json` with its command,
so the same command rerun goes on from the first step not done (a stopped step starts over; the recorder goes on
from its kept episodes). A finished run's record, with the success of each task and episode, the wall time of each
step, the commit, machine and date, is `<records>/<run>.json` (benchmarks/records/libero_goal/, committed with the
code); a finished run is skipped. With `--hours H` a step starts only if its expected time (the longest such step
in the stage log, else the preset's estimate_s) still fits; the recording runs until the sitting ends and goes on
next time. The records, logs, locks and sitting are benchmarks/runner.py's, shared with study.py and
policy_vs_act.py. `--report` writes the table into docs/results.md (between the libero_goal markers).

    python benchmarks/libero_goal.py --dry_run                                   # the plan and its commands
    python benchmarks/libero_goal.py --preset configs/policy/libero_goal_frozen_cpu.json --hours 10
    python benchmarks/libero_goal.py --report
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from results_section import (REPO, RESULTS_MD, busy_cores, fmt, generated_by, git_commit, machine, machines_line,
                             mean_std, shown, write_section)
from runner import (BIN, Demos, RecordStore, Sitting, StageLog, encode_command, encoder_checkpoint, encoder_flags,
                    encoder_folder, head_command, new_invocation, parameter_counts, pretrain_command, resumable_train,
                    pretrained_encoder, read_json, read_stage_log, claimed_unit, unit_lock)

from lerobot_psg.recipe import check_preset, flag_value
from lerobot_psg.recording_meta import read_recording_meta
from lerobot_psg.sim.libero_goal import INIT_STATES_PER_TASK  # a constant: no LIBERO import
from lerobot_psg.stage_runner import exits_when_stopped, run_logged, stage_env
from lerobot_psg.staging import write_atomic

PREFIX = "[libero_goal] "
REPO_ID = "local/libero_goal"  # the recorder's repo id for libero_goal
TASK_IDS = tuple(range(10))  # LeRobot's libero_goal task ids
PRESETS = (REPO / "configs" / "policy" / "libero_goal_cpu.json", REPO / "configs" / "policy" /
           "libero_goal_frozen_cpu.json")
METHODS = ("psg", "lewm", "action_idm", "random")
ENCODER_NAMES = {"psg": "psg (PSG-JEPA)", "lewm": "lewm (LeWM)", "action_idm": "action_idm (ActionIDM)",
                 "random": "random init"}
# The paper's Table 4 (LIBERO-Goal, mean success %): its own demos, budget and hardware, for reference only.
PAPER = "PSG-JEPA 85.3 ± 3.9, ActionIDM 82.6, DINOv2 80.1, LeWM 77.7"
SECTION = "libero_goal"  # its markers in docs/results.md


# --- the preset and the plan --------------------------------------------------------------------------------------
def load_preset(path: Path) -> dict:
    """A LIBERO-Goal preset, refused before anything runs when its 'eval' states what the benchmark sets: the image
    size (the demos', from 'record'), the tasks (--tasks), the checkpoint and the output folder (per run)."""
    preset = json.loads(Path(path).read_text())
    check_preset(preset, str(path))
    stated = [f for f in preset["eval"] if f.startswith(("--env.observation_", "--env.task", "--env.type",
                                                         "--policy.path", "--output_dir"))]
    if stated:
        raise SystemExit(f"{path}: {stated} in 'eval' restate what the benchmark sets (the image size from "
                         "'record', the tasks from --tasks, the checkpoint and output folder per run): drop them")
    if flag_value(preset["eval"], "eval.n_episodes") is None:
        raise SystemExit(f"{path}: 'eval' needs --eval.n_episodes (the episodes per task)")
    return preset


def eval_episodes(preset: dict) -> int:
    """lerobot-eval's episodes per task: they start from init states 0..N-1 of each task, for every method."""
    return int(flag_value(preset["eval"], "eval.n_episodes"))


def common_flags(seed: int) -> list[str]:
    """What every lerobot-train of a run takes besides its stage's flags."""
    return ["--policy.device=cpu", "--wandb.enable=false", f"--seed={seed}"]


@dataclass(frozen=True)
class Step:
    """One CLI call: `kind` is record, pretrain, encode, train or eval_t<task id>; `output` the folder it writes
    (None for a pretraining, whose encoder runner.pretrained_encoder keeps)."""

    run: str
    kind: str
    cmd: list
    output: Path | None = None

    @property
    def id(self) -> str:
        return f"{self.run}/{self.kind}"

    def shell(self) -> str:
        return " ".join(shlex.quote(str(c)) for c in self.cmd)


def all_tasks(a) -> bool:
    return tuple(a.tasks) == TASK_IDS


def demos_root(a, preset: dict) -> Path:
    """--root, else a folder under --out named by what the recording holds (two presets with the same 'record'
    and eval episodes share it)."""
    if a.root is not None:
        return a.root
    rec = preset["record"]
    h, w = rec["image_size"]
    tasks = "all" if all_tasks(a) else "t" + "-".join(map(str, a.tasks))
    return a.out / "demos" / (f"goal_{tasks}_{rec['demos_per_task']}_per_task_from_init{eval_episodes(preset)}_"
                              f"{h}x{w}{'' if rec.get('video', True) else '_lossless'}")


def demos_of(a, preset: dict) -> Demos:
    return Demos(REPO_ID, demos_root(a, preset), preset["record"]["demos_per_task"] * len(a.tasks))


def record_step(a, preset: dict) -> Step:
    """The demos: `demos_per_task` per task, round-robin over the tasks, from the first init state past the eval's
    (demo seed s is task s mod n from init state s div n, so --seed_start = n x the eval's episodes per task)."""
    rec, n, first = preset["record"], len(a.tasks), eval_episodes(preset)
    if first + rec["demos_per_task"] > INIT_STATES_PER_TASK:
        raise SystemExit(f"{rec['demos_per_task']} demos per task from init state {first} (past the eval's "
                         f"{first} episodes per task) need more than the {INIT_STATES_PER_TASK} init states a task has")
    h, w = rec["image_size"]
    root = demos_root(a, preset)
    tasks = "all" if all_tasks(a) else ",".join(map(str, a.tasks))
    cmd = [BIN / "lerobot-psg-record", "--env=libero_goal", f"--task={tasks}",
           f"--num_episodes={rec['demos_per_task'] * n}", f"--seed_start={first * n}", f"--image_size={h}x{w}",
           f"--cameras={','.join(rec['cameras'])}", f"--video={str(rec.get('video', True)).lower()}",
           f"--root={root}", "--resume"]  # --resume: goes on from the episodes a stopped recording kept, if any
    return Step("demos", "record", cmd, root)


def run_name(method: str, seed: int | str, preset: dict) -> str:
    return f"{method}_{preset['name']}_s{seed}"


def eval_command(checkpoint: Path, task_id: int, preset: dict, out: Path) -> list:
    """lerobot-eval of one task at the demos' image size: its episodes start from the task's init states 0..N-1."""
    h, w = preset["record"]["image_size"]
    return [BIN / "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=libero", "--env.task=libero_goal",
            f"--env.task_ids=[{task_id}]", f"--env.observation_height={h}", f"--env.observation_width={w}",
            "--policy.device=cpu", *preset["eval"], f"--output_dir={out}"]


def run_steps(a, preset: dict, method: str, seed: int) -> list[Step]:
    """A run's steps in order, with their exact commands (every path is known before anything runs). Random init
    has no pretraining command: its untrained encoder is saved in-process."""
    name = run_name(method, seed, preset)
    run_dir, demos, common = a.out / name, demos_of(a, preset), common_flags(seed)
    flags = encoder_flags(preset["pretrain"], method)
    folder = encoder_folder(a.out, method, seed, flags, demos)
    encoder = encoder_checkpoint(folder, method)
    steps = [Step(name, "pretrain", [] if method == "random" else pretrain_command(folder, flags, demos, common))]
    train_data = demos.flags()  # the frames: the encoder runs (and, unless frozen, trains) in every step
    if "encode" in preset:
        cmd, train_data = encode_command(encoder, preset["encode"], demos, run_dir / "data_encoded")
        steps.append(Step(name, "encode", cmd, run_dir / "data_encoded"))
    steps.append(Step(name, "train", head_command(encoder, train_data, preset["train"], common, run_dir / "policy"),
                      run_dir / "policy"))
    checkpoint = run_dir / "policy" / "checkpoints" / "last" / "pretrained_model"
    steps += [Step(name, f"eval_t{k}", eval_command(checkpoint, k, preset, run_dir / "eval" / f"task_{k}"),
                   run_dir / "eval" / f"task_{k}") for k in a.tasks]
    return steps


# --- the demos ----------------------------------------------------------------------------------------------------
def recorded(root: Path) -> bool:
    """The recorder writes its dataset whole or not at all: info.json is there once it is complete."""
    return (root / "meta" / "info.json").is_file()


def check_demos(root: Path, task_ids: tuple[int, ...], preset: dict) -> dict[int, dict]:
    """The demos' tasks (task id -> name, language, init states), refused when a task has none, or when a demo
    starts from an init state that the eval runs (0..episodes - 1): the policy would be tested on its own scenes."""
    meta = read_recording_meta(root)
    if meta.get("env") != "libero_goal" or "libero" not in meta:
        raise SystemExit(f"{root} is not a libero_goal recording of lerobot-psg-record (see its "
                         "meta/psg_recording.json)")
    tasks = {info["task_id"]: {"name": name, **info} for name, info in meta["libero"]["tasks"].items()}
    missing = [k for k in task_ids if not tasks.get(k, {}).get("init_states")]
    if missing:
        raise SystemExit(f"{root} has no demo of task(s) {missing}")
    first = eval_episodes(preset)
    seen = {k: [s for s in tasks[k]["init_states"] if s < first] for k in task_ids}
    seen = {k: v for k, v in seen.items() if v}
    if seen:
        raise SystemExit(f"{root}'s demos start from init states that lerobot-eval runs (its {first} episodes per "
                         f"task start from init states 0-{first - 1}), task id: init states {seen}. Record them past "
                         f"those: lerobot-psg-record --seed_start={first * len(task_ids)} with these tasks.")
    h, w = preset["record"]["image_size"]
    if list(meta.get("image_hw", [])) != [h, w]:
        raise SystemExit(f"{root} was recorded at {meta.get('image_hw')}; the preset evaluates at {h}x{w}")
    planned = preset["record"]["demos_per_task"] * len(task_ids)
    if meta.get("num_episodes", 0) < planned:  # the recorder ran out of seeds: every stage reads the first `planned`
        raise SystemExit(f"{root} has {meta.get('num_episodes')} demos, the preset trains on {planned} (the "
                         f"recorder's log says which attempts failed: {meta.get('failed_seeds')})")
    return tasks


def ensure_demos(a, preset: dict, sitting: Sitting, log: StageLog) -> dict[int, dict] | None:
    """The demos' tasks (check_demos), recorded first if they are not there: until the sitting ends at most (the
    recorder is stopped then, and goes on from its kept episodes next time). None while they are not complete."""
    step = record_step(a, preset)
    if recorded(step.output):
        log.write(step.id, "skipped")
        return check_demos(step.output, a.tasks, preset)
    if sitting.used():
        log.write(step.id, "stopped", note="--hours used")
        return None
    with unit_lock(a.out / "locks", f"demos_{step.output.name}") as ours:
        if not ours:
            print(f"{PREFIX}the demos are being recorded by another invocation", flush=True)
            log.write(step.id, "busy", note="recorded by another invocation")
            return None
        print(f"{PREFIX}recording the demos: {step.shell()}", flush=True)
        step.output.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        try:
            run_logged(step.cmd, step.output.parent / f"{step.output.name}.log", timeout=sitting.left())
        except SystemExit:
            log.write(step.id, "failed", time.time() - t0, f"see {step.output.parent / step.output.name}.log")
            raise
        except KeyboardInterrupt:
            log.write(step.id, "interrupted", time.time() - t0, "goes on from its kept episodes")
            raise
        if not recorded(step.output):  # stopped at the sitting's end
            log.write(step.id, "stopped", time.time() - t0, "the sitting ended; it goes on from its kept episodes")
            return None
        log.write(step.id, "ran", time.time() - t0)
    return check_demos(step.output, a.tasks, preset)


# --- a run --------------------------------------------------------------------------------------------------------
def records(a) -> RecordStore:
    """--records: one `<run>.json` per finished run."""
    return RecordStore(a.records, indent=2)


def finished_runs(a, pattern: str = "*_s*") -> list[dict]:
    """The finished runs' records whose name matches `pattern` (the glob matches neither the logs beside them nor
    a record being written)."""
    return [{**json.loads(path.read_text()), "run": name} for name, path in records(a).names(pattern).items()]


def expected_s(a, preset: dict, step: Step) -> float:
    """What `step` should take: the longest such step of this preset in the stage log (pretrain: of its method;
    eval: of any task), else the preset's estimate_s (none for random init's untrained encoder)."""
    kind = "eval_task" if step.kind.startswith("eval_t") else step.kind
    setting = f"_{preset['name']}_s"
    method = step.run.split(setting)[0]
    seen = []
    for e in read_stage_log(a.records):
        run, _, done_kind = e["stage"].partition("/")
        if e["status"] != "ran" or "seconds" not in e or setting not in run:
            continue
        same = done_kind.startswith("eval_t") if kind == "eval_task" else done_kind == kind
        if same and (kind != "pretrain" or run.split(setting)[0] == method):
            seen.append(e["seconds"])
    if seen:
        return max(seen)
    return 0.0 if kind == "pretrain" and not step.cmd else float(preset["estimate_s"][kind])  # random: seconds


def step_marker(a, step: Step) -> Path:
    return a.out / step.run / f"{step.kind}.done.json"


def command_of(step: Step) -> list[str]:
    return [str(c) for c in step.cmd]


def task_result(eval_info: Path, tasks: dict[int, dict]) -> dict:
    """One task's lerobot-eval result (its eval_info.json's per_task entry): each episode's success."""
    info = json.loads(eval_info.read_text())
    (task,) = info["per_task"]
    k = int(task["task_id"])
    successes = [bool(s) for s in task["metrics"]["successes"]]
    return {"task_id": k, "name": tasks[k]["name"], "language": tasks[k]["language"], "successes": successes,
            "success_rate": sum(successes) / len(successes), "eval_ep_s": round(info["overall"]["eval_ep_s"], 1)}


def encoder_ready(a, preset: dict, method: str, seed: int) -> bool:
    """Whether the run's encoder has been pretrained (by any run or preset that shares it)."""
    folder = encoder_folder(a.out, method, seed, encoder_flags(preset["pretrain"], method), demos_of(a, preset))
    return (folder / "done.json").is_file()


def run_step(a, preset: dict, method: str, seed: int, step: Step, tasks: dict[int, dict],
             fresh: bool = False) -> tuple[dict, bool]:
    """Run one step: what its marker keeps (its command, seconds and, for an eval, the task's results), and
    whether it made something new (an encoder pretrained by another run or preset before is not). `fresh`: a step
    it reads was made again, so a stopped training's checkpoint is of the old one and goes."""
    if step.kind == "pretrain":
        new = not encoder_ready(a, preset, method, seed)
        encoder, seconds = pretrained_encoder(a.out, method, seed, preset["pretrain"], demos_of(a, preset),
                                              common_flags(seed), PREFIX)
        return {"cmd": command_of(step), "seconds": round(seconds, 1), "encoder": str(encoder)}, new
    print(f"{PREFIX}{step.id} ...", flush=True)
    log = a.out / step.run / f"{step.kind}.log"
    if step.kind == "train":  # stopped before: it goes on from its last checkpoint
        if fresh and step.output.exists():
            shutil.rmtree(step.output)
        seconds, resumed = resumable_train(step.cmd, step.output, log, f"{PREFIX}{step.id}: ")
        done = {"cmd": command_of(step), "seconds": round(seconds, 1),
                **({"resumed_from": resumed} if resumed is not None else {})}
        return done, True
    if step.output.exists() and step.kind != "encode":  # stopped before: it starts over (the encoder overwrites)
        shutil.rmtree(step.output)
    step.output.parent.mkdir(parents=True, exist_ok=True)
    seconds = run_logged(step.cmd, log)
    done = {"cmd": command_of(step), "seconds": round(seconds, 1)}
    if step.kind.startswith("eval_t"):
        done["result"] = task_result(step.output / "eval_info.json", tasks)
        print(f"{PREFIX}{step.id}: {sum(done['result']['successes'])}/{len(done['result']['successes'])}",
              flush=True)
    return done, True


def run_one(a, preset: dict, method: str, seed: int, tasks: dict[int, dict], sitting: Sitting,
            log: StageLog) -> dict | None:
    """The run's steps that are not done, in order, then its record. A step is done when its marker holds its
    command and no step it reads (the pretraining, encoding, training before it) made something new in this
    invocation. None while a step does not fit in the sitting (it is left for the next)."""
    name = run_name(method, seed, preset)
    (a.out / name).mkdir(parents=True, exist_ok=True)  # its steps' markers and logs
    markers, changed = {}, False
    for step in run_steps(a, preset, method, seed):
        marker = read_json(step_marker(a, step))
        if not changed and marker and marker["cmd"] == command_of(step):
            markers[step.kind] = marker
            continue
        ready = step.kind == "pretrain" and encoder_ready(a, preset, method, seed)  # by another run: no time
        if not ready and not sitting.fits(step.id, expected_s(a, preset, step), "it starts over when stopped", log):
            return None
        t0, started = time.time(), step_context()
        try:
            done, new = run_step(a, preset, method, seed, step, tasks, fresh=changed)
        except SystemExit:
            log.write(step.id, "failed", time.time() - t0, f"see the logs under {a.out / name}")
            raise
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM; its CLI has been stopped with it
            log.write(step.id, "interrupted", time.time() - t0, "starts over")
            raise
        log.write(step.id, "ran" if new else "skipped", time.time() - t0)
        done.update(started, busy_cores_at_end=busy_cores())
        write_atomic(step_marker(a, step), json.dumps(done, indent=1))
        # What a later step reads changed: every later step runs again (the evaluations read only the head).
        markers[step.kind], changed = done, changed or (new and not step.kind.startswith("eval_t"))
    record = run_record(a, preset, method, seed, markers, tasks)
    records(a).write(name, record)
    return record


def step_context() -> dict:
    """What a step's marker says about where and when it ran (a run may span sittings, commits and machines)."""
    return {"commit": git_commit(), "machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "busy_cores_at_start": busy_cores()}  # other work on the machine: its wall time would say little


def steps_and_batch(flags: list[str]) -> dict:
    return {"steps": int(flag_value(flags, "steps")), "batch_size": int(flag_value(flags, "batch_size"))}


def run_record(a, preset: dict, method: str, seed: int, markers: dict, tasks: dict[int, dict]) -> dict:
    """A finished run: per task each episode's success, the mean, what it trained on and for how long, the wall
    time of each step, and the commits, machines and dates its steps ran at."""
    evals = {k: markers[f"eval_t{k}"]["result"] for k in a.tasks}
    successes = [s for r in evals.values() for s in r["successes"]]
    checkpoint = a.out / run_name(method, seed, preset) / "policy" / "checkpoints" / "last" / "pretrained_model"
    total, trainable = parameter_counts(checkpoint)
    seconds = {kind: m["seconds"] for kind, m in markers.items() if not kind.startswith("eval_t")}
    seconds["eval"] = round(sum(markers[f"eval_t{k}"]["seconds"] for k in a.tasks), 1)
    ran = [m for m in markers.values() if "commit" in m]
    return {
        "method": method, "seed": seed, "setting": preset["name"], "preset": shown(Path(a.preset).resolve()),
        "freeze_encoder": flag_value(preset["train"], "policy.freeze_encoder") == "true",
        "task_ids": list(a.tasks), "tasks": {str(k): r for k, r in evals.items()},
        "success_rate": sum(successes) / len(successes),
        "demos": {"root": str(demos_root(a, preset)), "episodes": demos_of(a, preset).episodes,
                  "per_task": {str(k): len(tasks[k]["init_states"]) for k in a.tasks},
                  "init_states": {str(k): [min(tasks[k]["init_states"]), max(tasks[k]["init_states"])]
                                  for k in a.tasks}},
        "pretrain": steps_and_batch(preset["pretrain"]) if method != "random" else None,
        "train": steps_and_batch(preset["train"]),
        "eval_episodes_per_task": eval_episodes(preset), "eval_seed": int(flag_value(preset["eval"], "seed", "1000")),
        "seconds": seconds, "encoder": markers["pretrain"]["encoder"], "checkpoint": str(checkpoint),
        "params": total, "trainable_params": trainable,
        "commits": sorted({m["commit"] for m in ran}), "machines": [m["machine"] for m in ran],
        "dates": [min(m["date"] for m in ran), max(m["date"] for m in ran)] if ran else [],
        "busy_cores": max([max(m.get("busy_cores_at_start") or 0, m.get("busy_cores_at_end") or 0) for m in ran]
                          or [0]),
    }


def run_in_turn(a, preset: dict, method: str, seed: int, tasks: dict[int, dict], sitting: Sitting,
                log: StageLog) -> None:
    """One run in its turn: skipped when finished; busy while another invocation on the same --out runs it (its
    lock, `<out>/locks/<run>.lock`); else its steps that are not done."""
    name = run_name(method, seed, preset)
    if records(a).read(name):
        log.write(name, "skipped")
        return
    with claimed_unit(a.out / "locks", name, log, PREFIX) as ours:
        if not ours:
            return
        record = run_one(a, preset, method, seed, tasks, sitting, log)
    if record:
        print(f"{PREFIX}{name}: success {100 * record['success_rate']:.1f}%", flush=True)


def dry_run(a, preset: dict, methods: list[str], seeds: list[int]) -> None:
    """The steps and their exact commands, each marked done or to run, and the time left by the estimates."""
    step = record_step(a, preset)
    print(f"# {shown(a.preset)} ({preset['name']}): {preset['description']}\n# out: {a.out}\n# records: {a.records}")
    print(f"\n## {step.id} ({'done' if recorded(step.output) else 'to run'})\n{step.shell()}")
    left = 0.0 if recorded(step.output) else float(preset["estimate_s"]["record"])
    for seed in seeds:
        for method in methods:
            finished = records(a).read(run_name(method, seed, preset)) is not None
            for step in run_steps(a, preset, method, seed):
                marker = read_json(step_marker(a, step))
                done = finished or bool(marker and marker["cmd"] == command_of(step))
                left += 0 if done else expected_s(a, preset, step)
                print(f"\n## {step.id} ({'done' if done else 'to run'})\n"
                      f"{step.shell() or '(an untrained encoder, saved in-process)'}")
    print(f"\n# about {left / 3600:.1f} h left by the stage log and the preset's estimate_s "
          f"({', '.join(f'{k} {v / 60:.0f} min' for k, v in preset['estimate_s'].items())})")


# --- report -------------------------------------------------------------------------------------------------------
def task_languages(runs: list[dict]) -> dict[int, str]:
    """Each task's instruction: from the records, else from LIBERO itself where the extra is installed."""
    found = {int(k): r["language"] for run in runs for k, r in run["tasks"].items()}
    if found:
        return found
    try:
        from lerobot_psg.sim.libero_goal import task_names

        return {k: name.replace("_", " ") for k, name in enumerate(task_names())}
    except Exception:  # noqa: BLE001 - without the extra (or its assets) the table keeps the ids only
        return {}


def init_states(lo: int, hi: int) -> str:
    return f"init state {lo}" if lo == hi else f"init states {lo}-{hi}"


def counts_line(preset: dict | None, runs: list[dict]) -> str:
    """What the numbers come from: demos, pretraining and head steps, rollouts; measured (the records) or, for a
    preset with no finished run yet, what it plans."""
    if runs:
        r = runs[0]
        per_task = sorted(set(r["demos"]["per_task"].values()))
        lo = min(v[0] for v in r["demos"]["init_states"].values())
        hi = max(v[1] for v in r["demos"]["init_states"].values())
        pretrain = next((x["pretrain"] for x in runs if x.get("pretrain")), None)
        demos = f"{r['demos']['episodes']} demos ({'-'.join(map(str, per_task))} per task, {init_states(lo, hi)})"
        train, episodes = r["train"], r["eval_episodes_per_task"]
        tasks = len(r["task_ids"])
    else:
        rec = preset["record"]
        demos = (f"{rec['demos_per_task'] * len(TASK_IDS)} demos planned ({rec['demos_per_task']} per task, from init "
                 f"state {eval_episodes(preset)})")
        pretrain, train = steps_and_batch(preset["pretrain"]), steps_and_batch(preset["train"])
        episodes, tasks = eval_episodes(preset), len(TASK_IDS)
    said = [demos]
    if pretrain:
        said.append(f"{pretrain['steps']} pretraining steps at batch {pretrain['batch_size']} per encoder and seed")
    said.append(f"{train['steps']} head steps at batch {train['batch_size']}")
    said.append(f"{episodes} lerobot-eval rollout{'s' if episodes > 1 else ''} per task ({episodes * tasks} per run; "
                f"{init_states(0, episodes - 1)}, the same for every method)")
    return "; ".join(said) + "."


def minutes(runs: list[dict], kinds: tuple[str, ...]) -> str:
    return f"{sum(sum(r['seconds'].get(k, 0) for k in kinds) for r in runs) / len(runs) / 60:.0f} min"


def task_cell(runs: list[dict], task_id: int) -> str:
    """A task's success (%), the mean over the runs' seeds ("-" where none evaluated it)."""
    mean, _, n = mean_std([r["tasks"][str(task_id)]["success_rate"] for r in runs if str(task_id) in r["tasks"]])
    return f"{100 * mean:.0f}" if n else "-"


def setting_table(name: str, preset: dict | None, runs: list[dict], task_ids: list[int]) -> list[str]:
    """Table 4's layout: one row per encoder, the success (%) of each task (mean over seeds) and of all tasks
    (mean ± std over seeds, n - 1), with the wall times beside them; 'not measured yet' for an encoder without a
    finished run."""
    header = ["encoder", "seeds", *map(str, task_ids), "mean ± std over seeds", "pipeline wall time (pretrain + "
              "encode + train)", "eval wall time"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    methods = list(preset["methods"] if preset else []) + sorted({r["method"] for r in runs} - set(
        preset["methods"] if preset else []))
    for method in methods:
        rs = sorted((r for r in runs if r["method"] == method), key=lambda r: r["seed"])
        if not rs:
            lines.append(f"| {ENCODER_NAMES.get(method, method)} | - | " + "- | " * len(task_ids)
                         + "not measured yet | - | - |")
            continue
        per_task = [task_cell(rs, k) for k in task_ids]
        overall = fmt(mean_std([r["success_rate"] for r in rs]), 1, 100)
        lines.append(f"| {ENCODER_NAMES.get(method, method)} | {','.join(str(r['seed']) for r in rs)} | "
                     + " | ".join(per_task) + f" | **{overall}** | {minutes(rs, ('pretrain', 'encode', 'train'))} | "
                     f"{minutes(rs, ('eval',))} |")
    return lines


def report(a) -> Path:
    """docs/results.md's libero_goal section (or --results), from the records alone."""
    commit = git_commit()
    runs = finished_runs(a)
    presets = {preset["name"]: (path, preset) for path, preset in ((p, load_preset(p)) for p in PRESETS)}
    settings = [*presets, *sorted({r["setting"] for r in runs} - set(presets))]
    task_ids = sorted({k for r in runs for k in r["task_ids"]}) or list(TASK_IDS)
    body = [f"{generated_by('python benchmarks/libero_goal.py --report', commit)} from {len(runs)} finished runs "
            f"(`{shown(a.records)}`). psg_jepa, task-conditioned (`--policy.task.condition=true`), on each encoder, "
            "trained on the scripted experts' demos (`lerobot-psg-record --env=libero_goal`, docs/libero_offline.md) "
            "and evaluated by `lerobot-eval --env.type=libero --env.task=libero_goal`, one task at a time, from the "
            "same init states for every method; success in % per LeRobot task id. The paper's Table 4 (its own "
            f"demos, budget and hardware): {PAPER}; DINOv2 is not run here (its weights cannot be downloaded on these "
            "machines)."]
    languages = task_languages(runs)
    if languages:
        body += ["", "Tasks: " + "; ".join(f"{k} {languages[k]}" for k in task_ids if k in languages) + "."]
    for name in settings:
        path, preset = presets.get(name, (None, None))
        rs = [r for r in runs if r["setting"] == name]
        how = ("the encoder frozen, every frame encoded once" if (preset and "encode" in preset) or
               any(r["freeze_encoder"] for r in rs) else "the paper's protocol: the encoder fine-tuned jointly")
        body += ["", f"**`{name}`** ({how}; `{shown(path) if path else rs[0]['preset']}`): {counts_line(preset, rs)}",
                 "", *setting_table(name, preset, rs, task_ids)]
    if runs:
        busy = [f"{r['run']} ({r['busy_cores']:.1f} cores)" for r in runs if r["busy_cores"] > BUSY_CORES]
        when = sorted({f"{r['dates'][0]} ({', '.join(r['commits'])})" for r in runs})
        body += ["", machines_line([m for r in runs for m in r["machines"]]) + f" Runs started: {', '.join(when)}."
                 + (f" Runs with other work on the machine at a step's start or end (wall times not comparable): "
                    f"{', '.join(busy)}." if busy else "")]
    path = write_section(SECTION, "LIBERO-Goal policy benchmark (issue 32)", "\n".join(body), a.results)
    print("\n".join(body))
    return path


BUSY_CORES = 0.5  # more other work than this at a step's start or end: the run's wall times are not comparable


# --- main ---------------------------------------------------------------------------------------------------------
def parse_tasks(text: str) -> tuple[int, ...]:
    if text == "all":
        return TASK_IDS
    tasks = tuple(dict.fromkeys(int(t) for t in text.split(",")))
    bad = [t for t in tasks if t not in TASK_IDS]
    if bad:
        raise SystemExit(f"--tasks: {bad} are not LIBERO-Goal task ids (0-9)")
    return tasks


DEFAULT_RECORDS = REPO / "benchmarks" / "records" / "libero_goal"


def parse_args(argv: list[str] | None = None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", type=Path, default=PRESETS[0], help="a LIBERO-Goal preset (configs/policy/)")
    p.add_argument("--methods", default=None, help="comma-separated (default: the preset's)")
    p.add_argument("--seeds", default=None, help="comma-separated (default: the preset's)")
    p.add_argument("--tasks", default="all", help="LeRobot's libero_goal task ids, comma-separated, or all")
    p.add_argument("--root", type=Path, default=None,
                   help="the demos (default: recorded under --out, named by the preset's record section)")
    p.add_argument("--out", type=Path, default=Path("outputs/libero_goal"))
    p.add_argument("--records", type=Path, default=DEFAULT_RECORDS,
                   help="where each finished run's record is kept (default: the project's own, committed)")
    p.add_argument("--results", type=Path, default=RESULTS_MD, help="the markdown file --report writes into")
    p.add_argument("--hours", type=float, default=None,
                   help="the length of this sitting: a step starts only if its expected time still fits; the "
                        "recording stops at its end and goes on next time")
    p.add_argument("--dry_run", action="store_true", help="print the steps and their commands; run nothing")
    p.add_argument("--report", action="store_true", help="only write the report of the finished runs")
    a = p.parse_args(argv)
    a.tasks = parse_tasks(a.tasks)
    if not all_tasks(a) and a.records.resolve() == DEFAULT_RECORDS.resolve():
        raise SystemExit("--tasks with a subset of the tasks is not the benchmark: give it --records (and --out) "
                         "of its own")
    a.out, a.records = a.out.resolve(), a.records.resolve()
    a.root = a.root.resolve() if a.root else None
    return a


def main(argv: list[str] | None = None) -> None:
    a = parse_args(argv)
    if a.report:
        report(a)
        return
    preset = load_preset(a.preset)
    methods = a.methods.split(",") if a.methods else list(preset["methods"])
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise SystemExit(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    seeds = [int(s) for s in a.seeds.split(",")] if a.seeds else list(preset["seeds"])
    if a.dry_run:
        dry_run(a, preset, methods, seeds)
        return
    os.environ.update(stage_env(preset["device"]))  # one OpenMP thread per stage on a CPU
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("WANDB_MODE", "disabled")
    sitting = Sitting(a.hours, PREFIX)
    log = StageLog(a.records, new_invocation(preset=shown(a.preset.resolve()), setting=preset["name"]))
    with exits_when_stopped(PREFIX, "the same command goes on from the step under way (it starts over); the "
                                    "finished steps and runs are kept"):
        tasks = ensure_demos(a, preset, sitting, log)
        if tasks is None:
            print(f"{PREFIX}the demos are not complete yet: the same command goes on recording them", flush=True)
            return
        for seed in seeds:
            for method in methods:
                run_in_turn(a, preset, method, seed, tasks, sitting, log)
    report(a)


if __name__ == "__main__":
    main()
