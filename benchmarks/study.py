"""The reproduction study of issue 10: psg vs lewm vs action_idm (three seeds, two datasets), the four ablations,
random-init and raw-pixel floors, every evaluation on episodes that no encoder was pretrained on.

Every stage is one call of the project's own CLIs, printed before it runs:

1. data      lerobot-psg-record: ALOHA transfer cube (--randomize, the cube pose via --env_state) and OGBench cube
             play data
2. pretrain  lerobot-train --policy.type=psg_world_model --policy.variant=<v> --dataset.eval_split=0.2 (LeRobot
             holds the last 20% of the episodes out; the evaluations read that from each train_config.json and
             test on exactly those)
3. probe     lerobot-psg-probe: linear and MLP probes, Pearson r (Tables 1-2), with the random-init / pixel floors
   rollout   lerobot-psg-rollout: open-loop latent error by horizon
   plan      lerobot-psg-plan: GC-IDM (planner epochs x data fraction, Table 3) and CEM where the CLI has it,
             OGBench cube
4. --report  a docs/results.md section between the study's markers, generated from the stages' records
             (benchmarks/study_report.py)

A finished stage is skipped, so the same command run again goes on where it stopped (over several sittings); a
pretraining run stopped mid-way resumes from its last checkpoint with LeRobot's --resume. Stopping the driver
(Ctrl-C, or `kill`: SIGTERM) stops the running stage's CLI with it, and the stage log keeps the time it had. A
second invocation on the same --out may run beside it (on the core the first leaves idle): a stage is locked while
it runs, and the other skips it as busy.

What a finished stage measured is kept apart from its outputs, in --records (for the cpu and gpu presets
benchmarks/records/study_<preset>/, committed with the code; for smoke <out>/records): one small JSON per stage
(an evaluation's results and the command and checkpoint steps they came from, a pretraining run's final step and
loss terms, a recording's episode count), and the invocation and stage logs. The report reads only the records,
and a finished evaluation stays finished when the checkpoints, data and logs under --out are gone (a new machine,
a work tree laid anew): the study then records or pretrains again only what an unfinished evaluation still needs.
To run a study of your own from nothing, give it a --records folder of its own. The presets are data, in
benchmarks/study_presets.py; the report is benchmarks/study_report.py's; the records, the logs, the stage locks
and --hours are benchmarks/runner.py's, which policy_vs_act.py shares.

    python benchmarks/study.py --preset cpu --dry_run    # the stages and their exact commands, nothing run
    python benchmarks/study.py --preset cpu              # run the study, or go on with it
    python benchmarks/study.py --preset cpu --hours 2.8  # the same within a 2.8 h sitting (no evaluation cut off)
    python benchmarks/study.py --preset cpu --report     # docs/results.md section and docs/img/ plots
    python benchmarks/study.py --preset smoke            # the whole pipeline on tiny settings (minutes)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from results_section import REPO
from runner import (BIN, RecordStore, Sitting, StageLog, claimed_unit, new_invocation, read_json, read_stage_log,
                    recorded_episodes)
from study_presets import PRESETS, REPORT_IN_DOCS, dataset_evals
from study_report import loss_terms, report

from lerobot_psg.stage_runner import checkpoint_step, exits_when_stopped, run, stage_env, train_stage
from lerobot_psg.staging import write_atomic

KINDS = ("data", "pretrain", "probe", "rollout", "plan")
EVAL_JSON = {"probe": "probes.json", "rollout": "rollout.json", "plan": "plan.json"}

RECORDS = REPO / "benchmarks" / "records"  # the cpu and gpu presets' records, committed (see the module docstring)


@dataclass
class Stage:
    id: str  # e.g. pretrain/ogbench_cube/psg_s0; also its log's name
    kind: str
    dataset: str
    cmd: list[str]  # ends with the output flag (--root= / --output_dir=)
    output: Path
    seed: int | None = None
    variant: str | None = None
    steps: int | None = None  # pretrain
    needs: list[str] = field(default_factory=list)  # stage ids whose outputs this one reads
    checkpoints: list[Path] = field(default_factory=list)  # eval: the pretraining runs it reads
    records: Path | None = None  # the study's records folder (see the module docstring)
    out: Path | None = None  # the study's --out

    @property
    def log_name(self) -> str:
        return self.id.replace("/", ".") + ".log"

    @property
    def record_store(self) -> RecordStore:
        return RecordStore(self.records)

    @property
    def record_path(self) -> Path:
        return self.record_store.path(self.id)

    def record(self) -> dict | None:
        return self.record_store.read(self.id)

    def done(self) -> bool:
        """Whether this stage's outputs are there for the stages that read them (data, checkpoints), or, for an
        evaluation, whether its record stands."""
        if self.kind == "data":
            return (self.output / "meta" / "info.json").is_file()
        if self.kind == "pretrain":
            step = checkpoint_step(self.output)
            return step is not None and step >= self.steps
        rec = self.record()
        if rec is None or not self.same_command(rec.get("cmd")):
            return False  # not run, or run by another preset: stale, not done
        # A checkpoint trained to another step after this evaluation (a preset with more steps) makes it stale too;
        # one that is gone (a new machine), was trained again to the same step by the same recipe, or is being
        # trained again (its run not yet at the steps it was started for) does not. Counting a run under way as
        # stale made a sitting on a new machine pretrain what only recorded evaluations read (34 min, 2026-12-19).
        steps = [finished_run_step(c) for c in self.checkpoints]
        return all(now is None or now == then for now, then in zip(steps, rec["checkpoint_steps"]))

    def finished(self) -> bool:
        """Whether this stage has run to its end at some time, its outputs kept or not (the report's count)."""
        if self.done():
            return True
        if self.kind in EVAL_JSON:  # an evaluation keeps only its record, which done() has read
            return False
        rec = self.record()
        return rec is not None and (self.kind != "pretrain" or rec.get("step", 0) >= self.steps)

    def result(self) -> dict | None:
        """An evaluation's results (its CLI's JSON), from its record."""
        return (self.record() or {}).get("result") if self.done() else None

    def same_command(self, recorded: list[str] | None) -> bool:
        """Whether a record was made by this stage's command. lerobot-psg-plan had one protocol, the whole task,
        before it had --protocol: a plan record without the flag ran what `--protocol=full_task` runs now."""
        now = self.portable(self.cmd)
        if recorded is not None and self.kind == "plan" and not any(c.startswith("--protocol=") for c in recorded):
            now = [c for c in now if c != "--protocol=full_task"]
        return recorded == now

    def portable(self, cmd: list) -> list[str]:
        """`cmd` with the study's folder and the environment's bin/ named, not spelled: a record made under another
        --out or checkout matches the same stage here."""
        text = [str(c).replace(str(BIN), "$BIN") for c in cmd]
        return [c.replace(str(self.out), "$OUT") for c in text] if self.out else text

    def outputs_finished(self) -> bool:
        """Whether the outputs under --out show this stage run to its end (an evaluation: its JSON and the command
        it came from, written by this driver once its CLI returned)."""
        if self.kind in ("data", "pretrain"):
            return self.done()
        made = read_json(self.output / "stage_command.json") or {}
        return (read_json(self.output / EVAL_JSON[self.kind]) is not None and made.get("cmd") == self.cmd
                and "checkpoint_steps" in made)

    def shell(self) -> str:
        return " ".join(shlex.quote(str(c)) for c in self.cmd)


def finished_run_step(output_dir: Path) -> int | None:
    """The step of a pretraining run's last checkpoint once the run has reached the steps it was started for (its
    checkpoint's train_config.json says how many); None while it is under way or when it is gone."""
    step = checkpoint_step(output_dir)
    if step is None:
        return None
    config = read_json(output_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json") or {}
    return step if step >= config.get("steps", step) else None


def episodes_arg(episodes) -> str:
    return f"--dataset.episodes=[{','.join(map(str, episodes))}]"


@lru_cache(maxsize=1)
def plan_cli_planners() -> tuple[str, ...]:
    """The planners the installed lerobot-psg-plan offers (what its --help lists under --planners), read from its
    config class: ('gcidm',) for a CLI from before CEM, which has no --planners flag at all."""
    from dataclasses import fields

    try:
        from lerobot_psg.evaluation import plan_cli
    except Exception as e:  # noqa: BLE001 - a broken CLI fails its own stage, with its own message, not the dry run
        print(f"[study] WARNING: lerobot-psg-plan does not import ({e!r}); assuming GC-IDM only", file=sys.stderr)
        return ("gcidm",)
    if "planners" not in {f.name for f in fields(plan_cli.PlanConfig)}:
        return ("gcidm",)
    return tuple(getattr(plan_cli, "PLANNER_CHOICES", ("gcidm",)))


def resolve_planners(requested: str | None) -> list[str]:
    available = plan_cli_planners()
    if requested is None:
        return list(available)
    planners = [p for p in requested.split(",") if p]
    missing = [p for p in planners if p not in available]
    if not planners or missing:
        raise SystemExit(f"--planners={requested!r}: this lerobot-psg-plan offers {', '.join(available)} "
                         f"(see `lerobot-psg-plan --help`)")
    return planners


def build_stages(preset_name: str, out: Path, planners: list[str], records: Path | None = None) -> list[Stage]:
    """Every stage of the study in the order it runs: both datasets, then per seed and dataset the pretraining runs
    and their evaluations (a sitting's evaluations are recorded as soon as the runs they read are there, so what a
    lost machine takes with it is at most one dataset's unfinished runs), then the ablations and theirs."""
    from lerobot_psg.sim.features import ENV_SPECS
    from lerobot_psg.world_model.config import variant_names

    p = PRESETS[preset_name]
    unknown = sorted({*p["encoders"], *p["ablations"]} - set(variant_names()))
    if unknown:
        raise SystemExit(f"preset {preset_name}: unknown variant(s) {unknown}; configs/variants/ has "
                         f"{', '.join(variant_names())}")
    device = [f"--policy.device={p['device']}"]
    stages: list[Stage] = []
    data = {}
    for env, d in p["datasets"].items():
        if env not in ENV_SPECS:
            raise SystemExit(f"preset {preset_name}: unknown env {env!r}")
        root = out / "data" / env
        data[env] = root
        stages.append(Stage(f"data/{env}", "data", env, [
            str(BIN / "lerobot-psg-record"), f"--env={env}", f"--num_episodes={d['episodes']}", *d["record"],
            *p["record"], "--overwrite", "--resume", f"--root={root}"], root, records=records, out=out))

    def dataset_flags(env: str) -> list[str]:
        return [f"--dataset.repo_id=local/{env}", f"--dataset.root={data[env]}"]

    oracle = p.get("oracles")
    if oracle:  # first: what the harness allows is written down before any latent planner runs
        from lerobot_psg.evaluation.plan_cli import ORACLE_CHOICES

        env = oracle["dataset"]
        output = out / "eval" / env / "plan_oracles"
        stages.append(Stage(f"plan/{env}/oracles", "plan", env, [
            str(BIN / "lerobot-psg-plan"), f"--planners={','.join(ORACLE_CHOICES)}", *dataset_flags(env),
            *oracle["plan"], "--held_out_last=true", f"--test_fraction={p['eval_split']}",  # the pretraining's split
            f"--output_dir={output}"], output, needs=[f"data/{env}"], records=records, out=out))

    def pretrain(env: str, variant: str, seed: int) -> Stage:
        output = out / "pretrain" / env / f"{variant}_s{seed}"
        steps = p["steps"]
        cmd = [str(BIN / "lerobot-train"), "--policy.type=psg_world_model", f"--policy.variant={variant}",
               *dataset_flags(env), f"--dataset.eval_split={p['eval_split']}", *p["pretrain"],
               f"--policy.scheduler_decay_steps={steps}", f"--steps={steps}", f"--seed={seed}", *device,
               "--wandb.enable=false", f"--output_dir={output}"]
        return Stage(f"pretrain/{env}/{variant}_s{seed}", "pretrain", env, cmd, output, seed, variant, steps,
                     needs=[f"data/{env}"], records=records, out=out)

    def evaluation(kind: str, env: str, runs: list[Stage], tag: str, floors: list[str] = ()) -> Stage:
        output = out / "eval" / env / f"{kind}_{tag}"
        specs = [f"{r.variant}={r.output}" for r in runs] + list(floors)
        seed = runs[0].seed
        extra: list[str] = []
        if kind == "probe":
            extra = [*p["probe"], f"--seed={seed}"]  # the random-init floor is drawn per seed too
            if p["probe_fit_episodes"]:
                n = recorded_episodes(data[env], p["datasets"][env]["episodes"],
                                      records / "data" / f"{env}.json" if records else None)
                held = math.ceil(n * p["eval_split"])  # LeRobot's eval_split: the last ceil(n * split) episodes
                extra.append(episodes_arg(range(max(0, n - held - p["probe_fit_episodes"]), n)))
        elif kind == "rollout":
            extra = [*p["rollout"], f"--seed={seed}"]
        elif kind == "plan":
            extra = [*p["plan"][env], f"--seeds={','.join(map(str, p['plan_seeds']))}"]
            cem_seeds = p.get("cem_seeds", {}).get(env)  # the preset may run CEM on some world-model seeds only
            here = [x for x in planners if x != "cem" or cem_seeds is None or seed in cem_seeds]
            if len(plan_cli_planners()) > 1:  # a CLI from before CEM has no --planners flag (GC-IDM only)
                extra.append(f"--planners={','.join(here)}")
            if "cem" in here:
                extra += p["cem"]
        cmd = [str(BIN / f"lerobot-psg-{kind}"), f"--encoders={','.join(specs)}", *dataset_flags(env), *extra,
               f"--output_dir={output}"]
        return Stage(f"{kind}/{env}/{tag}", kind, env, cmd, output, seed, needs=[f"data/{env}", *[r.id for r in runs]],
                     checkpoints=[r.output for r in runs], records=records, out=out)

    def cem_lewm_stage(cem: dict, runs: list[Stage]) -> Stage:
        env = cem["dataset"]
        output = out / "eval" / env / "plan_cem_lewm"
        cmd = [str(BIN / "lerobot-psg-plan"), f"--encoders={','.join(f'{r.variant}={r.output}' for r in runs)}",
               *dataset_flags(env), *cem["plan"], f"--output_dir={output}"]
        return Stage(f"plan/{env}/cem_lewm", "plan", env, cmd, output, runs[0].seed,
                     needs=[f"data/{env}", *[r.id for r in runs]], checkpoints=[r.output for r in runs],
                     records=records, out=out)

    main_runs: dict[tuple[str, int], list[Stage]] = {}
    for seed in p["seeds"]:
        for env in p["datasets"]:
            runs = [pretrain(env, v, seed) for v in p["encoders"]]
            main_runs[env, seed] = runs
            stages += runs
            for kind in dataset_evals(p, env):
                floors = p["floors"] if kind == "probe" or (kind == "plan" and env in p["plan_floors"]) else []
                stages.append(evaluation(kind, env, runs, f"s{seed}", floors))
            cem = p.get("cem_lewm")
            if cem and (cem["dataset"], cem["seed"]) == (env, seed):
                stages.append(cem_lewm_stage(cem, [r for r in runs if r.variant in cem["encoders"]]))
    if p["ablations"]:
        env, seed = p["ablation_dataset"], p["seeds"][0]
        runs = [pretrain(env, v, seed) for v in p["ablations"]]
        stages += runs
        reference = main_runs[env, seed][:2]  # psg and lewm of the same seed, the ends the ablations lie between
        for kind in p["ablation_evals"]:
            stages.append(evaluation(kind, env, reference + runs, "ablations"))
    return stages


# --- running -----------------------------------------------------------------------------------------------------
def write_record(stage: Stage, logs: Path, commit: str | None) -> None:
    """Keep what a stage that has run to its end measured (see the module docstring); a record that says the same
    is left as it is. `commit`: the code that ran it, the commit its invocation started at (None: outputs of a
    driver from before the records, made by code unknown)."""
    if stage.records is None or not stage.outputs_finished():
        return
    if stage.kind == "data":
        rec = {"total_episodes": recorded_episodes(stage.output, 0)}
    elif stage.kind == "pretrain":
        rec = {"step": checkpoint_step(stage.output), "loss_terms": loss_terms(stage, logs)}
    else:
        made = read_json(stage.output / "stage_command.json")
        rec = {"cmd": stage.portable(stage.cmd), "checkpoint_steps": made["checkpoint_steps"],
               "result": read_json(stage.output / EVAL_JSON[stage.kind])}
    old = stage.record() or {}
    if all(old.get(k) == v for k, v in rec.items()):
        return
    stage.record_store.write(stage.id, {"stage": stage.id, "commit": commit, "at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                        **rec})


def needed(stage: Stage, every_stage: list[Stage]) -> bool:
    """Whether a stage that is not done has to run: an evaluation always; a recording or a pretraining run only
    while a stage that reads it is neither done nor itself unneeded (its evaluations are recorded)."""
    readers = [s for s in every_stage if stage.id in s.needs]
    return stage.kind in EVAL_JSON or any(not r.done() and needed(r, every_stage) for r in readers)


def stage_lock(logs: Path, stage: Stage, log: StageLog):
    """Yields whether this invocation holds the stage (runner.claimed_unit; its lock file beside the stage's log)."""
    return claimed_unit(logs, stage.log_name.removesuffix(".log"), log, "[study] ", unit=stage)


def run_stage(stage: Stage, logs: Path, timings: dict, log: StageLog) -> None:
    t0 = time.time()
    resumed = stage.kind == "pretrain" and checkpoint_step(stage.output) is not None
    try:
        if stage.kind == "pretrain":
            (stage.output / "loss_terms.json").unlink(missing_ok=True)  # read again from the logs once it is done
            assert stage.cmd[-1].startswith("--output_dir=")
            train_stage(stage.cmd[:-1], stage.output, stage.steps, logs / stage.log_name, timings, stage.id)
        else:
            run(stage.cmd, logs / stage.log_name, timings, stage.id)
    except SystemExit:
        log.write(stage, "failed", time.time() - t0, f"see {logs / stage.log_name}")
        raise
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM (see stopped_by_sigterm); its CLI has been stopped with it
        log.write(stage, "interrupted", time.time() - t0, {"pretrain": "resumes from its last checkpoint",
                                                             "data": "goes on from its kept episodes"}.get(
            stage.kind, "starts over"))
        raise
    if stage.kind in EVAL_JSON:  # the checkpoints' steps now: what the evaluation read
        write_atomic(stage.output / "stage_command.json", json.dumps(
            {"cmd": stage.cmd, "checkpoint_steps": [checkpoint_step(c) for c in stage.checkpoints]}, indent=1))
    log.write(stage, "resumed" if resumed else "ran", time.time() - t0)
    write_record(stage, logs, log.commit)


def expected_seconds(stage: Stage, preset: dict, history: list[dict]) -> float:
    """What `stage` should take: the longest finished run of its kind on its dataset in the stage log, else of its
    kind, else the preset's estimate."""
    ran = [(e["stage"].split("/"), e["seconds"]) for e in history if e["status"] == "ran" and "seconds" in e]
    of_kind = [sec for (kind, *rest), sec in ran if kind == stage.kind]
    same = [sec for (kind, *rest), sec in ran if kind == stage.kind and rest[:1] == [stage.dataset]]
    return max(same or of_kind or [preset["estimate_s"][stage.kind]])


def run_study(a, stages: list[Stage], every_stage: list[Stage]) -> None:
    """Run `stages` in order; a stage whose inputs (from `every_stage`) are not there yet waits for a later run.
    With `a.hours` (the sitting's length) nothing starts after it, and an evaluation, which starts over when it is
    stopped, starts only if its expected time still fits; a pretraining run or a recording goes on from its
    checkpoints or kept episodes next time, so it starts while any time is left."""
    os.environ.update(stage_env(PRESETS[a.preset]["device"]))  # OMP_NUM_THREADS per device, as the example's stages
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("WANDB_MODE", "disabled")
    logs = a.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    log = StageLog(a.records, new_invocation(preset=a.preset), a.out)
    timings = read_json(logs / "timings.json") or {}
    by_id = {s.id: s for s in every_stage}
    t_start = time.time()
    sitting = Sitting(getattr(a, "hours", None), "[study] ", t_start)
    history = read_stage_log(a.records)
    for stage in stages:
        if stage.done():
            print(f"[study] {stage.id}: done, skipped", flush=True)
            log.write(stage, "skipped")
            write_record(stage, logs, None)  # outputs of a driver from before the records
        elif not needed(stage, every_stage):
            print(f"[study] {stage.id}: not needed, skipped: every stage that reads it is recorded", flush=True)
            log.write(stage, "not needed")
            continue
        else:
            waiting = [n for n in stage.needs if not by_id[n].done()]
            if waiting:
                print(f"[study] {stage.id}: waiting for {', '.join(waiting)}", flush=True)
                log.write(stage, "waiting", note=", ".join(waiting))
                continue
            if sitting.used():
                print(f"[study] the sitting's {a.hours} h are used: stopping before {stage.id}; the same command "
                      "goes on from here", flush=True)
                log.write(stage, "stopped", note="--hours used")
                break
            if stage.kind in EVAL_JSON and sitting.deadline is not None:  # it starts over when stopped
                need = expected_seconds(stage, PRESETS[a.preset], history)
                if not sitting.fits(stage.id, need, "an evaluation starts over when stopped", log):
                    continue
            with stage_lock(logs, stage, log) as ours:
                if not ours:
                    continue
                if stage.done():  # finished by another invocation meanwhile
                    log.write(stage, "skipped")
                    continue
                run_stage(stage, logs, timings, log)
        if stage.kind == "pretrain":
            loss_terms(stage, logs)
    print(f"[study] this invocation: {time.time() - t_start:.0f} s; report with: python benchmarks/study.py "
          f"--preset {a.preset} --out {a.out} --report", flush=True)


def select(stages: list[Stage], kinds: str | None, datasets: str | None, preset: dict) -> list[Stage]:
    chosen = stages
    if kinds:
        wanted = kinds.split(",")
        bad = sorted(set(wanted) - set(KINDS))
        if bad:
            raise SystemExit(f"--stages: unknown stage kind(s) {bad}; choose from {', '.join(KINDS)}")
        chosen = [s for s in chosen if s.kind in wanted]
    if datasets:
        wanted = datasets.split(",")
        bad = sorted(set(wanted) - set(preset["datasets"]))
        if bad:
            raise SystemExit(f"--datasets: {bad} not in this preset; choose from {', '.join(preset['datasets'])}")
        chosen = [s for s in chosen if s.dataset in wanted]
    return chosen


def dry_run(a, stages: list[Stage]) -> None:
    p = PRESETS[a.preset]
    print(f"# study preset {a.preset}: {p['description']}\n# out: {a.out}\n# records: {a.records}\n"
          f"# precision: {p['precision']}")
    for stage in stages:
        state = "done" if stage.done() else "to run" if needed(stage, stages) else "not needed"
        print(f"\n## [{stage.kind}] {stage.id} ({state})\n{stage.shell()}")
    counts = {k: sum(s.kind == k for s in stages) for k in KINDS}
    est = sum(p["estimate_s"][s.kind] for s in stages)
    left = sum(p["estimate_s"][s.kind] for s in stages if not s.done() and needed(s, stages))
    print(f"\n# {len(stages)} stages: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n)
          + f"; estimated {est / 3600:.1f} h in all, {left / 3600:.1f} h left (per-stage estimates: "
          + ", ".join(f"{k} {v / 60:.0f} min" for k, v in p["estimate_s"].items()) + ")")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    ap.add_argument("--smoke", action="store_true", help="the same as --preset smoke")
    ap.add_argument("--out", type=Path, default=None, help="default: outputs/study_<preset>")
    ap.add_argument("--dry_run", action="store_true", help="print the stages and their commands, run nothing")
    ap.add_argument("--report", action="store_true", help="only write the results section from finished stages")
    ap.add_argument("--stages", default=None, help=f"run only these stage kinds (comma-separated: {', '.join(KINDS)})")
    ap.add_argument("--datasets", default=None, help="run only these datasets (comma-separated)")
    ap.add_argument("--hours", type=float, default=None,
                    help="the length of this sitting: start nothing after it, and an evaluation stage (it starts "
                         "over when stopped) only if its expected time, from the stage log, still fits")
    ap.add_argument("--planners", default=None,
                    help="lerobot-psg-plan planners (gcidm,cem); default: every one the installed CLI offers")
    ap.add_argument("--results_md", type=Path, default=None,
                    help="where --report writes (default: docs/results.md for cpu/gpu, <out>/results.md for smoke)")
    ap.add_argument("--img_dir", type=Path, default=None, help="where --report puts its plots")
    ap.add_argument("--records", type=Path, default=None,
                    help="where finished stages' results and the logs are kept (default: benchmarks/records/"
                         "study_<preset> for cpu/gpu, the project's own run; <out>/records for smoke); a folder of "
                         "your own runs a study of your own from nothing")
    a = ap.parse_args(argv)
    if a.smoke:
        a.preset = "smoke"
    a.out = (a.out or REPO / "outputs" / f"study_{a.preset}").absolute()
    a.records = (a.records or (RECORDS / f"study_{a.preset}" if a.preset in REPORT_IN_DOCS else a.out / "records")
                 ).resolve()
    stages = build_stages(a.preset, a.out, resolve_planners(a.planners), a.records)
    if a.report:
        report(a, stages)
        return
    chosen = select(stages, a.stages, a.datasets, PRESETS[a.preset])
    if a.dry_run:
        dry_run(a, chosen)
        return
    with exits_when_stopped("[study] ", "the stage log keeps the time the running stage had; "
                                        "the same command goes on from here"):
        run_study(a, chosen, stages)
    if chosen == stages:
        report(a, stages)


if __name__ == "__main__":
    main()
