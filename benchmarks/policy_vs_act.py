"""psg_jepa against LeRobot's ACT: the same demos, the same machine, the same wall-clock training budget.

Every run trains from scratch on the first `--episodes` demos of `--root` and is evaluated by the real `lerobot-eval`
on the same `--eval_episodes` episodes of aloha_fast (env seeds `--eval_seed` onwards):

- `act`: stock `lerobot-train --policy.type=act` with LeRobot's defaults, except what this machine forces: the
  ImageNet ResNet-18 weights cannot be downloaded here, so the backbone trains from scratch
  (`--policy.pretrained_backbone_weights=null`), and the images are the dataset's. ACT's learning rate is constant,
  so it trains until the budget is spent and its last checkpoint saved within the budget is evaluated. ACT feeds
  observation.environment_state (the true cube pose) to its transformer whenever its dataset has it, so when the
  demos recorded it (psg_jepa's `--policy.estimate_env_state=true` learns it as a training label), ACT trains on a
  copy of the same demos without that feature: `<out>/act_demos/`, made once by LeRobot's
  `dataset_tools.remove_feature` (videos copied as they are, not re-encoded) and reused while the demos are unchanged.
- `psg`, `lewm`: the labelled recipe, the main job until 2026-12-24 (configs/policy/aloha_transfer_cube_cpu.json:
  pretrain, encode, train the head; the encoder's variant is the method), the whole pipeline inside the same budget.
- `random`: the same head on a frozen randomly initialized encoder (no pretraining; the head gets the whole budget's
  recipe all the same).

`--readout cls` (or `patches`) runs the psg_jepa methods again with the head's visual input read from the encoder
alone, without the preset's pixel thumbnail: the runs where the encoder decides what the policy knows of the cube.
They are `<method>_<readout>_s<seed>`, reuse the world model of the same method and seed's preset run when it has
finished (its pretraining time counts in theirs), and are rows of their own in the table.
A frozen encoder's encoding of the demos is made once per encoder, readout and demos: a run of another setting
that would encode the same trains on the one a finished encoding left (`encoded_elsewhere`; its seconds count in both).

No method gets the true cube pose at eval: aloha_fast reports it only with `--env.include_env_state=true`, which the
eval here never passes, and a checkpoint whose input_features lack it is never fed it.

Each (method, seed) is one folder under `--out` with `result.json`, and the same result is kept in `--records`
(benchmarks/records/policy_vs_act/<run>.json, committed with the code, so a finished run outlives its outputs on a
new machine); a finished run is skipped, so the study goes on where it stopped when the same command is rerun; with
`--hours H` (the sitting's length) a run starts only if the longest finished run of its method (for a psg_jepa
method without one, of any psg_jepa method) still fits, since a stopped run starts over. Beside the records,
`invocations.jsonl` has a line per invocation and `stage_log.jsonl` one per run per invocation (ran, skipped,
deferred by --hours, busy, failed, interrupted), as the study's; two invocations on one `--out` never run the same
run at once (a run is locked while it runs, `<out>/locks/<run>.lock`, and the other skips it as busy). The records,
logs, locks and sitting are benchmarks/runner.py's, shared with benchmarks/study.py. `--report` writes the table
and the plot into docs/results.md (between the policy_vs_act markers) from whatever runs are finished. Time ACT on
an otherwise idle machine: it trains for a wall-clock budget; the psg_jepa runs take their preset's steps whatever
the time, so their success may be measured beside other work (the report names such runs).

The demos are recorded as the main job records them (its preset's `record`: lossless frames with the cube pose):

    lerobot-psg-record --env=aloha_transfer_cube --num_episodes=150 --root=data/tc150_lossless --image_size=72x96 \
        --cameras=top --env_state --video=false --num_workers=2
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/policy_vs_act.py --root data/tc150_lossless --seeds 0,1,2

The number of demos and the image size default to the preset's `record` section, so the comparison runs on the main
job's data (`--episodes` takes the first N of `--root` instead); the eval renders in the shading the demos' own
recording says they were rendered in.
    python benchmarks/policy_vs_act.py --report
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from aloha_eval import lerobot_eval_aloha_fast
from results_section import (REPO, busy_cores, generated_by, git_commit, machine, machines_line, shown,
                             write_section)
from runner import (BIN, Demos, RecordStore, Sitting, StageLog, claimed_unit, encode_command, encoded_elsewhere,
                    head_command, new_invocation, parameter_counts, pretrained_encoder, ran_once, resumable_train,
                    with_flags)

from lerobot_psg.evaluation.cell_cache import checkpoint_identity
from lerobot_psg.policy.configuration_psg_jepa import VISUAL_READOUTS
from lerobot_psg.recipe import encode_section, env_state_of, flag_value, reads_object_labels
from lerobot_psg.recording_meta import recorded_render_flags
from lerobot_psg.sim.features import ENV_STATE_KEY as ENV_STATE
from lerobot_psg.stage_runner import exits_when_stopped, run_logged

REPO_ID = "local/aloha_transfer_cube"
PRESET = REPO / "configs" / "policy" / "aloha_transfer_cube_cpu.json"
METHODS = ("psg", "act", "lewm", "action_idm", "random")  # psg first: its pipeline time is ACT's budget
SECTION = "policy_vs_act"  # its markers in docs/results.md


def last_complete_checkpoint(output_dir: Path) -> Path:
    """The newest numbered checkpoint whose weights were written completely (a kill can interrupt a save)."""
    done = []
    for d in sorted((output_dir / "checkpoints").glob("[0-9]*")):
        model = d / "pretrained_model" / "model.safetensors"
        if model.is_file() and (d / "pretrained_model" / "config.json").is_file():
            try:
                from safetensors import safe_open

                with safe_open(str(model), "pt"):
                    done.append(d)
            except Exception:  # noqa: BLE001 - a truncated file is exactly what is skipped here
                pass
    if not done:
        raise SystemExit(f"no complete checkpoint under {output_dir}/checkpoints: raise --budget_min or lower "
                         "--act_save_freq")
    return done[-1] / "pretrained_model"


def dataset_features(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())["features"]


def without_privileged_state(flags: list[str], features: dict) -> list[str]:
    """The preset grounds pretraining on the cube pose too (a training target, never an input). Demos recorded
    without it ground on the robot state alone; demos with it keep the preset's state_keys."""
    keys = flag_value(flags, "policy.state_keys")
    if keys is None or ENV_STATE in features:
        return flags
    kept = [k for k in keys.strip("[]").split(",") if k and k != ENV_STATE]
    return with_flags(flags, policy__state_keys=f"[{','.join(kept)}]")


def check_demos(root: Path, methods: list[str], preset: dict, episodes: int) -> None:
    """Refuse what would make the comparison unfair or fail hours in: no method may read the true cube pose as an
    input (ACT gets a copy of the demos without it, see act_demos; psg_jepa may learn it as a label only)."""
    info = json.loads((root / "meta" / "info.json").read_text())
    if episodes > info["total_episodes"]:
        raise SystemExit(f"--episodes={episodes} but {root} has {info['total_episodes']} episodes")
    cameras = preset.get("record", {}).get("cameras", [])
    missing = [c for c in cameras if f"observation.images.{c}" not in info["features"]]
    if missing:
        rec = preset["record"]
        raise SystemExit(f"the preset reads camera(s) {missing}, which {root} does not have: record the demos with "
                         f"them (lerobot-psg-record --env={preset.get('env', 'aloha_transfer_cube')} "
                         f"--cameras={','.join(rec['cameras'])} ...) and pass that folder as --root")
    if any(m != "act" for m in methods):
        env_state = env_state_of(preset["train"])  # its deprecated spellings folded in
        if env_state == "input":
            raise SystemExit(f"the preset's head reads {ENV_STATE} (the true cube pose) as an input "
                             "(--policy.env_state=input): a privileged input that ACT does not get and aloha_fast "
                             "does not report at eval here. Learn it as a label instead: "
                             "--policy.env_state=estimate (or estimate+visual)")
        if env_state != "none" and ENV_STATE not in info["features"]:
            raise SystemExit(f"the preset's --policy.env_state={env_state} learns {ENV_STATE} from the demos, and "
                             f"{root} has none: record them with it (lerobot-psg-record ... --env_state)")


def source_files(root: Path) -> dict:
    """What identifies a dataset's contents: every file's size and modification time."""
    return {str(p.relative_to(root)): [p.stat().st_size, p.stat().st_mtime_ns]
            for d in ("meta", "data", "videos", "images") for p in sorted((root / d).rglob("*")) if p.is_file()}


def act_demos(root: Path, out: Path) -> Path:
    """The demos as ACT trains on them: `root` itself, or when it has ENV_STATE a copy without it, `out/act_demos`,
    made by LeRobot's own remove_feature (every episode and frame as they are; videos copied byte for byte, image
    frames re-embedded as the same PNG bytes; stats.json without the feature). The copy is built in a temporary
    folder, stamped and then renamed, so a killed build is never reused; a copy is reused only while its stamp
    matches the demos' files."""
    if ENV_STATE not in dataset_features(root):
        return root
    import shutil

    view, partial = out / "act_demos", out / "act_demos.partial"
    stamp = {"source": str(root), "removed": [ENV_STATE], "files": source_files(root)}
    marker = view / "act_demos.json"
    if marker.is_file() and json.loads(marker.read_text()) == stamp:
        return view
    from lerobot.datasets.dataset_tools import remove_feature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    print(f"[policy_vs_act] ACT's demos: {root} without {ENV_STATE} -> {view}", flush=True)
    if partial.exists():
        shutil.rmtree(partial)
    out.mkdir(parents=True, exist_ok=True)
    remove_feature(LeRobotDataset(REPO_ID, root=root), ENV_STATE, output_dir=partial, repo_id=REPO_ID)
    (partial / marker.name).write_text(json.dumps(stamp))
    if view.exists():
        shutil.rmtree(view)
    partial.rename(view)
    return view


def run_records(a) -> RecordStore:
    """--records: one `<run>.json` per finished run (none without --records)."""
    return RecordStore(a.records, indent=2)


def run_results(a) -> RecordStore:
    """The same result in the run's own folder under --out: `<out>/<run>/result.json`."""
    return RecordStore(a.out, "{name}/result.json", indent=2, end="")


def finished_runs(a, pattern: str = "*_s*") -> list[dict]:
    """The results of the finished runs whose name matches `pattern`, each with its name as "run": those under
    --out and those only --records still has (their outputs gone with an earlier machine). The records' glob,
    `<pattern>.json`, matches neither the logs beside them (.jsonl) nor a record being written (.tmp)."""
    found = run_records(a).names(pattern)
    found.update(run_results(a).names(pattern))
    return [{**json.loads(found[name].read_text()), "run": name} for name in sorted(found)]


def finished_result(a, name: str) -> dict | None:
    runs = finished_runs(a, name)
    return runs[0] if runs else None


BUSY_CORES = 0.5  # more other work than this at a run's start or end: its wall times are not comparable


def busiest(result: dict) -> float:
    """The most cores other work kept busy at the run's start or end (0 for runs that predate recording it)."""
    return max(result.get("busy_cores_at_start") or 0, result.get("busy_cores_at_end") or 0)


def act_budget_s(a, seed: int) -> tuple[float, str]:
    """Equal wall-clock budget, and where it came from: ACT trains as long as the psg run of the same seed took for
    its whole pipeline (pretrain + encode + train), or --budget_min when given or when no psg run has finished.
    A psg run timed beside other work (its success does not depend on it, its time does) gives no budget: then
    the mean of the psg runs timed on an idle machine does, and without one the benchmark stops and asks."""
    if a.budget_min is not None:
        return a.budget_min * 60, "--budget_min"
    psg = finished_runs(a, run_name("psg", seed, None))
    if not psg:
        return 45.0 * 60, "the 45-minute default (no psg run of this seed)"
    (res,) = psg
    if busiest(res) <= BUSY_CORES:
        return res["train_seconds"], f"{res['run']}'s pipeline"
    idle = {r["run"]: r["train_seconds"] for r in finished_runs(a, run_name("psg", "*", None))
            if busiest(r) <= BUSY_CORES}
    if not idle:
        raise SystemExit(f"psg_s{seed} was timed with {busiest(res):.1f} cores of other work busy, so its pipeline "
                         f"time is no budget for ACT, and no psg run was timed on an idle machine. Run ACT with "
                         f"--budget_min set to the idle pipeline time, or rerun psg_s{seed} on an idle machine.")
    return float(np.mean(list(idle.values()))), f"the mean pipeline of {', '.join(idle)} (timed idle)"


def expected_run_s(a, method: str) -> float | None:
    """A run's expected wall time (training + eval): the longest finished run of the same method and readout; for
    a psg_jepa method that has none yet, the longest of the other psg_jepa methods' (the same pipeline; an encoder
    of its own to pretrain at most adds what random init skips, so the longest is the estimate to use)."""
    def longest(m: str) -> float | None:
        times = [r["train_seconds"] + r["eval_seconds"] for r in finished_runs(a, run_name(m, "*", a.readout, a.setting))]
        return max(times) if times else None

    own = longest(method)
    if own is not None or method == "act":
        return own
    others = [t for m in METHODS if m not in ("act", method) and (t := longest(m)) is not None]
    return max(others) if others else None


def fits_in_sitting(a, method: str, seed: int, sitting: Sitting, log: StageLog | None = None) -> bool:
    """With --hours: start a run (it starts over when stopped) only if its expected time still fits (a run whose
    time no finished run tells yet starts while any time is left); one that does not is logged as deferred."""
    name = run_name(method, seed, a.readout, a.setting)
    if sitting.deadline is None or finished_result(a, name):
        return True
    return sitting.fits(name, expected_run_s(a, method), "the same command goes on from it", log)


def run_name(method: str, seed: int | str, readout: str | None, setting: str | None = None) -> str:
    """A run's folder: `psg_s0`; `psg_cls_s0` for a psg_jepa method with another readout than the preset's;
    `psg_paper_s0` for a preset of another setting than the main job's (its "name"); seed "*": the glob of every
    seed's."""
    if method == "act":
        return f"{method}_s{seed}"
    return "_".join([method, *([setting] if setting else []), *([readout] if readout else []), f"s{seed}"])


def run_psg_jepa(a, method: str, seed: int, run_dir: Path, preset: dict) -> dict:
    """Pretrain (or reuse) the encoder, then train the head: on a frozen encoder's outputs encoded once when the
    preset has an "encode" section, else on the camera frames themselves (the encoder fine-tuned jointly unless the
    preset's train flags freeze it)."""
    demos = Demos(REPO_ID, a.root, a.episodes)
    common = ["--policy.device=cpu", "--wandb.enable=false", f"--seed={seed}"]
    times = {}
    base = a.out / run_name(method, seed, None, a.setting)
    done = finished_result(a, base.name) if a.readout is not None else None
    # Runs record their encoder; those from before that have it where run_psg_jepa wrote it.
    encoder = Path(done.get("encoder") or base / "world_model" / "checkpoints" /
                   ("000000" if method == "random" else "last") / "pretrained_model") if done else None
    if encoder is not None and encoder.is_dir():  # the same encoder: pretrained once (and still on this machine)
        times["pretrain"] = done["seconds"]["pretrain"]
        print(f"[policy_vs_act] {run_dir.name}: the encoder of {base.name} ({encoder})", flush=True)
    else:
        flags = without_privileged_state(preset["pretrain"], dataset_features(a.pretrain_root))
        encoder, times["pretrain"] = pretrained_encoder(a.out, method, seed, flags,
                                                        Demos(REPO_ID, a.pretrain_root, a.episodes), common,
                                                        "[policy_vs_act] ")
    head = run_dir / "policy"
    # A run stopped before (a session's end) keeps its encoding and goes on from its head's last checkpoint.
    resumed, reads = {}, checkpoint_identity(str(encoder))  # an encoder pretrained again is another input
    if "encode" in preset or a.readout is not None:
        section = encode_section(preset, a.readout)
        cmd, train_data = encode_command(encoder, section, demos, run_dir / "data_encoded")
        # Another setting's run of the same encoder and readout encoded these demos already: its encoding is this
        # run's (its seconds count here, as a shared pretraining's do). A run that encoded itself keeps its own.
        shared = None if (run_dir / "encode.done.json").is_file() else encoded_elsewhere(a.out, cmd, reads)
        if shared is not None:
            encoded, done_encode = shared
            cmd, train_data = encode_command(encoder, section, demos, encoded)
            times["encode"] = done_encode["seconds"]
            print(f"[policy_vs_act] {run_dir.name}: encoded before, by {encoded.parent.name}", flush=True)
        else:
            times["encode"], ran = ran_once(cmd, run_dir / "encode.done.json", run_dir / "encode.log", reads)
            if not ran:
                print(f"[policy_vs_act] {run_dir.name}: encoded before", flush=True)
    else:  # the head reads the frames: the encoder runs in every training step
        train_data = demos.flags()
    times["train"], step = resumable_train(head_command(encoder, train_data, preset["train"], common, head), head,
                                           run_dir / "train.log", f"[policy_vs_act] {run_dir.name}: ", reads)
    if step is not None:
        resumed["train"] = step
    readout = (encode_section(preset, a.readout)["visual_readout"] if "encode" in preset or a.readout
               else flag_value(preset["train"], "policy.readout.type")
               or flag_value(preset["train"], "policy.visual_readout") or "cls")  # the latter: deprecated
    return {"checkpoint": str(head / "checkpoints" / "last" / "pretrained_model"), "seconds": times,
            "readout": readout, "encoder": str(encoder), **({"resumed_from": resumed} if resumed else {})}


def run_act(a, seed: int, run_dir: Path) -> dict:
    episodes = f"--dataset.episodes=[{','.join(map(str, range(a.episodes)))}]"
    out = run_dir / "act"
    demos = act_demos(a.root, a.out)
    cmd = [BIN / "lerobot-train", "--policy.type=act", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={demos}",
           episodes, "--policy.pretrained_backbone_weights=null", "--policy.device=cpu", "--policy.push_to_hub=false",
           "--wandb.enable=false", f"--seed={seed}", "--steps=1000000", f"--save_freq={a.act_save_freq}",
           "--log_freq=50", f"--num_workers={a.act_workers}", f"--output_dir={out}"]
    budget, budget_from = act_budget_s(a, seed)
    seconds = run_logged(cmd, run_dir / "train.log", timeout=budget)
    ckpt = last_complete_checkpoint(out)
    if ENV_STATE in json.loads((ckpt / "config.json").read_text())["input_features"]:
        raise SystemExit(f"{ckpt} reads {ENV_STATE} as an input; ACT must train on demos without it")
    return {"checkpoint": str(ckpt), "seconds": {"train": seconds}, "act_steps": int(ckpt.parent.name),
            "budget_s": round(budget, 1), "budget_from": budget_from, "act_root": str(demos),
            "env_state_removed": demos != a.root}


def one_run(a, method: str, seed: int, preset: dict) -> dict:
    run_dir = a.out / run_name(method, seed, a.readout, a.setting)
    done = finished_result(a, run_dir.name)
    if done:
        return done
    if run_dir.exists() and method == "act":  # an interrupted ACT run starts over: its budget is one sitting's
        import shutil

        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)  # a psg_jepa run goes on (run_psg_jepa)
    print(f"[policy_vs_act] {run_dir.name} ...", flush=True)
    started = dict(machine=machine(), commit=git_commit(), date=time.strftime("%Y-%m-%d %H:%M"),  # runs span sittings
                   busy_cores_at_start=busy_cores())  # other work on the machine: its wall times would say little
    res = run_act(a, seed, run_dir) if method == "act" else run_psg_jepa(a, method, seed, run_dir, preset)
    hw = tuple(int(x) for x in a.image_hw.split("x"))
    t0 = time.time()
    ev = lerobot_eval_aloha_fast(Path(res["checkpoint"]), run_dir / "eval", hw, a.eval_episodes, a.eval_seed,
                                 extra=recorded_render_flags(a.root))  # frames rendered as the demos were
    total, trainable = parameter_counts(Path(res["checkpoint"]))
    res.update(method=method, seed=seed, setting=a.setting, preset=shown(a.preset), object_labels=method == "act" or reads_object_labels(preset),
               **ev, eval_seconds=round(time.time() - t0, 1),
               train_seconds=round(sum(res["seconds"].values()), 1), params=total, trainable_params=trainable,
               budget_min=round(res["budget_s"] / 60, 1) if "budget_s" in res else None, episodes=a.episodes,
               eval_episodes=a.eval_episodes, **started, busy_cores_at_end=busy_cores(),
               **({"pretrain_root": str(a.pretrain_root)} if a.pretrain_root != a.root else {}))
    run_results(a).write(run_dir.name, res)
    run_records(a).write(run_dir.name, res)
    print(f"[policy_vs_act] {run_dir.name}: success {ev['success_rate']:.2f}", flush=True)
    return res


def run_in_turn(a, method: str, seed: int, preset: dict, sitting: Sitting, log: StageLog) -> None:
    """One run in its turn, each turn a line of the stage log: skipped when finished; deferred when it does not fit
    in the sitting; busy while another invocation on the same --out runs it (its lock, `<out>/locks/<run>.lock`);
    else run (ran; failed, or interrupted by Ctrl-C or SIGTERM, with the seconds it had)."""
    name = run_name(method, seed, a.readout, a.setting)
    if finished_result(a, name):
        log.write(name, "skipped")
        return
    if not fits_in_sitting(a, method, seed, sitting, log):
        return
    with claimed_unit(a.out / "locks", name, log, "[policy_vs_act] ") as ours:
        if not ours:
            return
        if finished_result(a, name):  # finished by another invocation meanwhile
            log.write(name, "skipped")
            return
        t0 = time.time()
        try:
            one_run(a, method, seed, preset)
        except SystemExit:
            log.write(name, "failed", time.time() - t0, f"see the logs under {a.out / name}")
            raise
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM; its CLI has been stopped with it
            log.write(name, "interrupted", time.time() - t0, "starts over")
            raise
        log.write(name, "ran", time.time() - t0)


def report(a) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    commit = git_commit()  # before the plot is written: the tree it is generated from
    every_run = finished_runs(a)
    if not every_run:
        raise SystemExit(f"no finished runs under {a.out} or in {a.records}")
    settings = [r for r in every_run if r.get("setting")]
    if settings:
        report_settings(a, settings, commit)
    rows = [r for r in every_run if not r.get("setting")]  # the main job's preset against ACT
    if not rows:
        return
    preset_readout = encode_section(json.loads(PRESET.read_text()), None)["visual_readout"]
    for r in rows:  # runs from before readouts were recorded used the preset's
        r.setdefault("readout", None if r["method"] == "act" else preset_readout)
    groups = sorted({(r["method"], r["readout"]) for r in rows},
                    key=lambda g: (g[1] not in (None, preset_readout), METHODS.index(g[0]), str(g[1])))
    lines = ["| method | seeds | success (mean ± std over seeds, n - 1) | mean max reward | train wall time | "
             "eval wall time | parameters (trainable) |", "|---|---|---|---|---|---|---|"]
    fig, ax = plt.subplots(figsize=(1.3 * len(groups) + 1, 3))
    labels = []
    for i, (method, readout) in enumerate(groups):
        rs = [r for r in rows if (r["method"], r["readout"]) == (method, readout)]
        s = np.array([r["success_rate"] for r in rs])
        name = {"act": "ACT (backbone from scratch)", "random": "psg_jepa, random-init encoder"}.get(
            method, f"psg_jepa, {method} encoder")
        other = readout not in (None, preset_readout)
        if other:
            name += f", head's visual input: `{readout}` only (no thumbnail)"
        labels.append(f"{method}\n{readout}" if other else method)
        lines.append(f"| {name} | {len(rs)} | {s.mean():.2f} ± {s.std(ddof=1) if len(s) > 1 else 0:.2f} | "
                     f"{np.mean([r['avg_max_reward'] for r in rs]):.2f} | "
                     f"{np.mean([r['train_seconds'] for r in rs]) / 60:.0f} min | "
                     f"{np.mean([r['eval_seconds'] for r in rs]) / 60:.0f} min | "
                     f"{rs[0]['params'] / 1e6:.1f} M ({rs[0]['trainable_params'] / 1e6:.1f} M) |")
        ax.bar(i, s.mean(), color="tab:gray" if method == "act" else "tab:orange" if other else "tab:blue")
        ax.scatter([i] * len(s), s, color="black", zorder=3, s=12)
    ax.set_xticks(list(range(len(groups))), labels, fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    act_budgets = [r["budget_min"] for r in rows if r["method"] == "act" and r.get("budget_min")]
    budget = f"{np.mean(act_budgets):.0f}-minute" if act_budgets else None
    ax.set_title(f"ALOHA transfer cube, {rows[0]['eval_episodes']} episodes"
                 + (f", {budget} budget" if budget else ", no ACT run yet"))
    fig.tight_layout()
    plot = REPO / "docs" / "policy_vs_act.png"
    fig.savefig(plot, dpi=120)
    act_rows = [r for r in rows if r["method"] == "act"]
    # A record keeps the absolute path of the machine that ran it; the copy's place is always <out>/act_demos.
    removed = [f"<out>/{Path(r['act_root']).name}" for r in act_rows if r.get("env_state_removed")]
    # What ACT trained on is known from its runs only: with none finished the report says so, not "no env state".
    if not act_rows:
        env_state = "No ACT run has finished yet."
    elif removed:
        env_state = (f"The demos have observation.environment_state (the true cube pose; psg_jepa may learn it as a "
                     f"training label), which ACT would read as an input: ACT trains on a copy of them without it "
                     f"(`{removed[0]}`). No method gets it at eval.")
    else:
        env_state = "The demos have no observation.environment_state, which ACT would read as an input."
    act_steps = [r["act_steps"] for r in rows if r["method"] == "act"]
    act_note = (f" ACT reached {', '.join(map(str, act_steps))} steps (batch 8) in its budget; psg_jepa's runs take "
                f"the preset's steps whatever the time." if act_steps else "")
    act_note += "".join(f" {r['run']}'s budget: {r['budget_min']} min, {r['budget_from']}." for r in rows
                        if r["method"] == "act" and r.get("budget_from", "").startswith("the mean"))
    unrecorded = [r["run"] for r in rows if "machine" not in r]
    # A run beside other work has wall times that say little (its success does not depend on them).
    busy = incomparable_times(rows)
    where = machines_line([r["machine"] for r in rows if "machine" in r]) + (
        f" Runs that predate recording their machine: {', '.join(unrecorded)}." if unrecorded else "") + (
        f" Runs with other work on the machine at their start or end, or resumed (their wall times are not "
        f"comparable): "
        f"{', '.join(busy)}." if busy else "")
    when = sorted({f"{r['date']} ({r['commit']})" for r in rows if "date" in r})
    body = "\n".join([
        f"{generated_by('python benchmarks/policy_vs_act.py --report', commit)} "
        f"from {len(rows)} finished runs ({f'`{shown(a.records)}`; ' if a.records else ''}outputs under "
        f"`{shown(a.out)}`): {rows[0]['episodes']} demos, "
        f"{f'a {budget}' if budget else 'no ACT run yet, so no'} training budget for ACT (by default the psg run's "
        f"whole pipeline time of the same seed: pretrain + encode + train; when that run was timed beside other "
        f"work, the mean of the psg runs timed on an idle machine), `lerobot-eval` on "
        f"{rows[0]['eval_episodes']} aloha_fast episodes (seeds from "
        f"1000). {env_state}{act_note}", "", where.strip() + (f" Runs started: {', '.join(when)}." if when else ""),
        "", *lines, "", "![policy vs ACT](policy_vs_act.png)"])
    write_section(SECTION, "psg_jepa vs ACT at equal budget", body)
    print("\n".join(lines))


def incomparable_times(rows: list[dict]) -> list[str]:
    """The runs whose wall times say little: timed beside other work, or resumed (only the last part's training
    time is known)."""
    notes = []
    for r in rows:
        why = [f"{busiest(r):.1f} cores busy"] if busiest(r) > BUSY_CORES else []
        why += [f"{stage} resumed from step {step}: its last part's time only"
                for stage, step in r.get("resumed_from", {}).items()]
        if why:
            notes.append(f"{r['run']} ({'; '.join(why)})")
    return notes


BASELINES = ("lewm", "action_idm", "random")
ENCODER_NAMES = {"psg": "psg", "lewm": "lewm", "action_idm": "action_idm", "random": "random init"}


def pooled_verdict(psg: list[dict], other: list[dict]) -> str:
    """psg against a baseline over the seeds both have: pooled successes, the difference and its standard error
    (binomial, both pools independent); above or below when the difference exceeds two standard errors."""
    seeds = {r["seed"] for r in psg} & {r["seed"] for r in other}
    if not seeds:
        return "no common seed yet"
    def pool(rs):
        rs = [r for r in rs if r["seed"] in seeds]
        n = sum(len(r["max_rewards"]) for r in rs)
        return round(sum(r["success_rate"] * len(r["max_rewards"]) for r in rs)), n
    (k1, n1), (k2, n2) = pool(psg), pool(other)
    p1, p2 = k1 / n1, k2 / n2
    se = max(np.sqrt(p1 * (1 - p1) / n1 + p2 * (1 - p2) / n2), 1e-9)
    verdict = "above" if p1 - p2 > 2 * se else "below" if p1 - p2 < -2 * se else "tied with"
    return (f"psg {k1}/{n1} vs {k2}/{n2} over seed{'s' if len(seeds) > 1 else ''} "
            f"{','.join(map(str, sorted(seeds)))}: {100 * (p1 - p2):+.0f} points, standard error {100 * se:.0f}: "
            f"**{verdict}**")


def setting_label(run: dict) -> str:
    """A run's setting as the label-free table names it: its preset's name, with the readout when `--readout` gave
    another one than the preset's (its folder then names the readout too: run_name)."""
    if run["run"] == run_name(run["method"], run["seed"], None, run["setting"]):
        return run["setting"]
    return f"{run['setting']}, {run['readout']}"


def report_settings(a, rows: list[dict], commit: str) -> None:
    """The label-free settings (presets other than the main job's): success per encoder and setting, mean ± std
    over the seeds, and psg pooled against each baseline; a plot of the same."""
    import matplotlib.pyplot as plt

    rows = [{**r, "setting": setting_label(r)} for r in rows]
    settings = sorted({r["setting"] for r in rows}, key=lambda s: (s != "paper", s))
    methods = [m for m in ("psg", *BASELINES) if any(r["method"] == m for r in rows)]
    lines = ["| setting | encoder | object labels | seeds | success (mean ± std over seeds, n - 1) | mean max reward "
             "| pipeline wall time | eval wall time |", "|---|---|---|---|---|---|---|---|"]
    verdicts = []
    fig, ax = plt.subplots(figsize=(1.6 * len(settings) + 3, 3))
    width = 0.8 / max(len(methods), 1)
    labelled = set()  # each encoder named once in the legend, where its first bar is (not every setting has each)
    for i, setting in enumerate(settings):
        for j, method in enumerate(methods):
            rs = [r for r in rows if (r["setting"], r["method"]) == (setting, method)]
            if not rs:
                continue
            s = np.array([r["success_rate"] for r in rs])
            lines.append(f"| `{setting}` | {ENCODER_NAMES[method]} | {'yes' if rs[0].get('object_labels') else 'no'} "
                         f"| {','.join(str(r['seed']) for r in rs)} | {s.mean():.2f} ± {s.std(ddof=1) if len(s) > 1 else 0:.2f} | "
                         f"{np.mean([r['avg_max_reward'] for r in rs]):.2f} | "
                         f"{np.mean([r['train_seconds'] for r in rs]) / 60:.0f} min | "
                         f"{np.mean([r['eval_seconds'] for r in rs]) / 60:.0f} min |")
            x = i + (j - (len(methods) - 1) / 2) * width
            ax.bar(x, s.mean(), width * 0.9, color=f"C{j}",
                   label=None if method in labelled else ENCODER_NAMES[method])
            labelled.add(method)
            ax.scatter([x] * len(s), s, color="black", zorder=3, s=10)
        psg = [r for r in rows if (r["setting"], r["method"]) == (setting, "psg")]
        for base in BASELINES:
            other = [r for r in rows if (r["setting"], r["method"]) == (setting, base)]
            if psg and other:
                verdicts.append(f"- `{setting}`, psg vs {ENCODER_NAMES[base]}: {pooled_verdict(psg, other)}.")
    ax.set_xticks(list(range(len(settings))), [f"`{s}`".strip("`") for s in settings], fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title(f"Transfer cube, no object labels ({rows[0]['eval_episodes']} episodes/run)", fontsize=9)
    fig.tight_layout()
    fig.savefig(REPO / "docs" / "policy_label_free.png", dpi=120)
    presets = {r["setting"]: r.get("preset") for r in rows}
    busy = incomparable_times(rows)
    when = sorted({f"{r['date']} ({r['commit']})" for r in rows})
    body = "\n".join([
        f"{generated_by('python benchmarks/policy_vs_act.py --report', commit)} "
        f"from {len(rows)} finished runs (`{shown(a.records)}`): {rows[0]['episodes']} demos, `lerobot-eval` on "
        f"{rows[0]['eval_episodes']} aloha_fast episodes per run (env seeds from 1000, the same for every run). Each "
        f"setting is a preset, run with `python benchmarks/policy_vs_act.py --preset <preset> --methods "
        f"psg,lewm,action_idm,random --seeds 0,1,2`: "
        + "; ".join(f"`{s}`: `{p}`" for s, p in presets.items() if p) + ". "
        + ("A setting named with a readout after its comma is its preset run with `--readout <readout>` (the head's "
           "visual input; `cls_pixels`: the latent and a thumbnail of the frame). "
           if any(", " in s for s in presets) else "")
        + "No run reads observation.environment_state (the cube pose): the encoders are pretrained grounded in the "
        "robot state only and the head reads camera frames (and, where the setting says, the robot state). DINOv2 "
        "is not in the table: its weights cannot be downloaded on these machines.", "",
        machines_line([r["machine"] for r in rows]) + f" Runs started: {', '.join(when)}."
        + (f" Runs with other work on the machine at their start or end, or resumed (wall times not comparable): "
           f"{', '.join(busy)}." if busy else ""), "",
        *lines, "", *verdicts, "", "![label-free policy](policy_label_free.png)"])
    write_section("policy_label_free", "The policy without object labels", body)
    print("\n".join(lines + verdicts))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=Path("data/tc150_lossless"))
    p.add_argument("--episodes", type=int, default=None, help="the first N demos (default: the preset's record)")
    p.add_argument("--pretrain_root", type=Path, default=None,
                   help="pretrain the encoders on this recording instead of --root (default: --root). An encoder "
                        "reads one camera, so a recording of the same demos with more cameras (the wrist lever) "
                        "shares the encoders pretrained on the one-camera recording")
    p.add_argument("--image_hw", default=None,
                   help="the eval's image size, HxW (default: the preset's record, which is the demos')")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--budget_min", type=float, default=None,
                   help="ACT's training wall time per run; default: the psg run of the same seed's pipeline time")
    p.add_argument("--act_save_freq", type=int, default=100)
    p.add_argument("--act_workers", type=int, default=1)
    p.add_argument("--eval_episodes", type=int, default=50)
    p.add_argument("--eval_seed", type=int, default=1000)
    p.add_argument("--preset", type=Path, default=PRESET)
    p.add_argument("--out", type=Path, default=Path("outputs/policy_vs_act"))
    p.add_argument("--records", type=Path, default=REPO / "benchmarks" / "records" / "policy_vs_act",
                   help="where each finished run's result is kept (default: the project's own, committed); a folder "
                        "of your own runs a comparison of your own from nothing")
    p.add_argument("--readout", default=None, choices=VISUAL_READOUTS,
                   help="the psg_jepa head's visual input, instead of the preset's (runs <method>_<readout>_s<seed>)")
    p.add_argument("--report", action="store_true", help="only write the table and plot of the finished runs")
    p.add_argument("--hours", type=float, default=None,
                   help="the length of this sitting: a run (it starts over when stopped) starts only if the longest "
                        "finished run of its method (a psg_jepa method without one: of any psg_jepa method) still "
                        "fits in what is left")
    a = p.parse_args()
    if a.report:
        return report(a)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    preset = json.loads(a.preset.read_text())
    if a.readout == encode_section(preset, None)["visual_readout"]:
        a.readout = None  # the preset's own: the main runs
    # Runs of another preset than the main job's are a setting of their own, named by the preset.
    a.setting = None if a.preset.resolve() == PRESET.resolve() else preset.get("name") or a.preset.stem
    a.episodes = a.episodes or preset["record"]["num_episodes"]
    a.image_hw = a.image_hw or "x".join(map(str, preset["record"]["image_size"]))
    unknown = sorted(set(a.methods.split(",")) - set(METHODS))
    if unknown:
        raise SystemExit(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    a.root, a.out, a.records = a.root.resolve(), a.out.resolve(), a.records.resolve()
    a.pretrain_root = (a.pretrain_root or a.root).resolve()
    check_demos(a.root, a.methods.split(","), preset, a.episodes)
    seeds = [int(s) for s in a.seeds.split(",")]
    if "act" in a.methods.split(",") and any(not finished_result(a, f"act_s{s}") for s in seeds):
        act_demos(a.root, a.out)  # up front: a problem with ACT's copy shows before the psg runs' hours
    sitting = Sitting(a.hours, "[policy_vs_act] ")
    log = StageLog(a.records, new_invocation(preset=shown(a.preset), setting=a.setting))
    with exits_when_stopped("[policy_vs_act] ", "rerunning the same command keeps the finished runs; the run under "
                                                "way keeps its encoding and resumes its head from its last "
                                                "checkpoint (ACT starts over)"):
        for seed in seeds:
            for method in a.methods.split(","):
                run_in_turn(a, method, seed, preset, sitting, log)
    report(a)


if __name__ == "__main__":
    main()
