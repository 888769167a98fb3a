"""benchmarks/study.py: the dry run lists every stage, a finished stage is skipped on a rerun (read from the driver's
own stage log), and --report writes its marked section. The fast tests run one real stage (the smoke preset's
OGBench recording) through the driver; the whole smoke pipeline end to end is the slow test (several minutes)."""

import json
import os
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
import study  # noqa: E402
import study_presets  # noqa: E402
import study_report  # noqa: E402
from results_section import mean_std  # noqa: E402

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "WANDB_MODE": "disabled"}


def driver(*args, check=True):
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "study.py"), *map(str, args)], env=ENV,
                          capture_output=True, text=True, timeout=1800)
    if check and proc.returncode != 0:
        raise AssertionError(f"study.py {args} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n"
                             f"{proc.stderr[-3000:]}")
    return proc


def statuses(records: Path) -> list[dict]:
    """The stage log's entries of the driver's last invocation (the smoke preset keeps it in <out>/records)."""
    log = study.read_stage_log(records)
    return [e for e in log if e["invocation"] == log[-1]["invocation"]]


def test_a_preset_runs_cem_on_the_world_model_seeds_it_names_and_gcidm_on_every_seed(tmp_path):
    """The cpu preset plans with CEM beside GC-IDM on seed 0 of the expert task demos only (cem_seeds): seeds 1 and 2
    run GC-IDM alone, while seed 0's command, and every plan stage on the play data, keep CEM and its flags."""
    stages = {s.id: s for s in study.build_stages("cpu", tmp_path, ["gcidm", "cem"])}
    cem_flags = study.PRESETS["cpu"]["cem"]
    for seed in (0, 1, 2):
        for env, with_cem in (("ogbench_cube_task", seed == 0), ("ogbench_cube", True)):
            cmd = stages[f"plan/{env}/s{seed}"].cmd
            assert ("--planners=gcidm,cem" if with_cem else "--planners=gcidm") in cmd, (env, seed)
            assert all((flag in cmd) == with_cem for flag in cem_flags), (env, seed)
    # A preset without cem_seeds runs CEM on every seed it plans on.
    smoke = {s.id: s for s in study.build_stages("smoke", tmp_path, ["gcidm", "cem"])}
    assert "--planners=gcidm,cem" in smoke["plan/ogbench_cube_task/s0"].cmd


@pytest.mark.parametrize("preset", ["cpu", "gpu", "smoke"])
def test_every_stage_is_built_in_order(preset, tmp_path):
    p = study.PRESETS[preset]
    stages = study.build_stages(preset, tmp_path, ["gcidm"])
    kinds = [s.kind for s in stages]
    n_main = len(p["seeds"]) * len(p["datasets"])
    evals = {env: study_presets.dataset_evals(p, env) for env in p["datasets"]}
    assert evals["ogbench_cube_task"] == ["plan"] and evals["ogbench_cube"] == ["probe", "rollout", "plan"]
    assert kinds.count("data") == len(p["datasets"])
    assert kinds.count("pretrain") == n_main * len(p["encoders"]) + len(p["ablations"])
    with_probes = sum("probe" in e for e in evals.values())
    assert kinds.count("probe") == len(p["seeds"]) * with_probes + 1
    assert kinds.count("rollout") == len(p["seeds"]) * with_probes + 1
    # the oracles, one plan stage per seed on each planning dataset, and the ablations' where they plan
    assert kinds.count("plan") == (1 + len(p["seeds"]) * len(p["plan"]) + ("plan" in p["ablation_evals"])
                                   + ("cem_lewm" in p))
    ids = [s.id for s in stages]
    # The oracles run before any encoder is pretrained, on held-out replay instances of the expert task demos.
    oracles = stages[ids.index("plan/ogbench_cube_task/oracles")]
    assert ids.index(oracles.id) < kinds.index("pretrain") and oracles.needs == ["data/ogbench_cube_task"]
    assert "--protocol=replay" in oracles.cmd and "--planners=expert,demo,gcidm_state,random" in oracles.cmd
    assert not any(c.startswith("--encoders") for c in oracles.cmd)
    assert len(set(ids)) == len(ids)
    for i, s in enumerate(stages):  # every stage comes after the stages it reads
        assert all(ids.index(n) < i for n in s.needs), s.id
    for s in stages:
        if s.kind == "pretrain":
            assert f"--dataset.eval_split={p['eval_split']}" in s.cmd and f"--steps={p['steps']}" in s.cmd
    plan = next(s for s in stages if s.kind == "plan" and s.checkpoints)
    assert "--env=ogbench_cube" in plan.cmd and any(c.startswith("--encoders=") and "lewm=" in c for c in plan.cmd)
    # On the expert task demos the latent planners run LeWM's replay protocol, the floors beside the encoders.
    replay = next(s for s in stages if s.id == "plan/ogbench_cube_task/s0")
    assert "--protocol=replay" in replay.cmd and f"--dataset.root={tmp_path / 'data' / 'ogbench_cube_task'}" in replay.cmd
    (encoders,) = [c for c in replay.cmd if c.startswith("--encoders=")]
    assert all(f in encoders for f in p["floors"]) and "psg=" in encoders
    assert oracles.output != replay.output and "--held_out_last=true" in oracles.cmd
    if "cem_lewm" in p:  # LeWM's CEM beside the cheaper one: its defaults, on seed 0's psg and lewm, after them
        cem = stages[ids.index("plan/ogbench_cube_task/cem_lewm")]
        assert "--planners=cem" in cem.cmd and "--cem.receding_horizon=5" in cem.cmd
        assert not any(c.startswith(("--cem.samples", "--cem.elites", "--cem.iterations")) for c in cem.cmd)
        assert cem.needs[1:] == ["pretrain/ogbench_cube_task/psg_s0", "pretrain/ogbench_cube_task/lewm_s0"]
        assert ids.index(replay.id) < ids.index(cem.id) < ids.index("pretrain/ogbench_cube_task/psg_s1")


def test_the_cem_section_sets_lewms_settings_beside_the_cheaper_ones(tmp_path):
    p = {**study.PRESETS["cpu"], "name": "cpu"}
    stages = study.build_stages("cpu", tmp_path, ["gcidm", "cem"], records=tmp_path / "records")
    (section,) = [line for line in study_report.cem_lewm_section(p, "ogbench_cube_task", stages) if line]
    assert "not measured yet" in section and "plan/ogbench_cube_task/cem_lewm" in section

    def record(stage_id: str, settings: dict, cells: dict) -> types.SimpleNamespace:
        result = {"config": {"cem": settings}, "goal_instances": ["g"] * 50, "results": {"cem": cells}}
        return types.SimpleNamespace(id=stage_id, result=lambda: result)

    lewm = record("plan/ogbench_cube_task/cem_lewm",
                  {"samples": 300, "elites": 30, "iterations": 30, "horizon": 5, "receding_horizon": 5},
                  {"psg": {"success": [0.5], "ms_per_step": [120.0]}, "lewm": {"success": [0.25], "ms_per_step": [110.0]}})
    cheap = record("plan/ogbench_cube_task/s0",
                   {"samples": 100, "elites": 10, "iterations": 10, "horizon": 5, "receding_horizon": 1},
                   {"psg": {"success": [0.1], "ms_per_step": [40.0]}})
    text = "\n".join(study_report.cem_lewm_section(p, "ogbench_cube_task", [cheap, lewm]))
    assert "300 samples, 30 elites, 30 iterations, horizon 5, receding horizon 5" in text
    assert "| psg | 50.0 | 120 | 10.0 | 40 |" in text and "| lewm | 25.0 | 110 |  |  |" in text


def test_the_plan_goal_is_checked_against_the_measured_cells_and_the_true_state_planner():
    p = {**study.PRESETS["cpu"], "name": "cpu"}
    oracle_results = {"random_policy": {"mean": 0.2}, "gcidm_state": {"1.0": {"5": {"success": [0.8, 0.8, 0.8]}}}}
    oracles = types.SimpleNamespace(id="plan/ogbench_cube_task/oracles", result=lambda: {"results": oracle_results})

    def check(psg: list[float], lewm: list[float]) -> str:
        success = {("psg", "1.0", "5"): mean_std(psg), ("lewm", "1.0", "5"): mean_std(lewm)}
        return " ".join(study_report.goal_check(p, "ogbench_cube_task", [oracles], success, ["0.25", "1.0"]))

    below = check([0.74, 0.70, 0.72], [0.66, 0.68, 0.67])
    assert "psg 72.0±2.0, lewm 67.0±1.0 over 3 world-model seed(s), a lead of +5.0 points: **not met**" in below
    # (0.72 - 0.2) / (0.8 - 0.2) of the true-state planner's gain; 80% < the 90% goal: the planner is the cap
    assert "reaches 80.0% at 5 epochs" in below and "psg keeps 87%" in below and "training budget" in below
    oracle_results["gcidm_state"]["1.0"]["5"]["success"] = [0.97, 0.97, 0.97]
    assert "the latent holds success back" in check([0.74], [0.66])
    assert "**met**" in check([0.93, 0.95], [0.80, 0.82])
    assert study_report.goal_check(p, "ogbench_cube", [oracles], {}, ["1.0"]) == []  # the goal names its dataset


def test_the_plan_tables_show_the_floors_and_say_how_many_seeds_measured_each_row(tmp_path):
    p = {**study.PRESETS["cpu"], "name": "cpu"}

    def cell(success: float) -> dict:
        return {str(float(f)): {e: {"success": [success], "offline_mse": [1 - success]} for e in ("5", "25")}
                for f in (0.25, 1.0)}

    def stage(seed: int, encoders: dict) -> types.SimpleNamespace:
        result = {"config": {"epochs": "5,25", "data_fractions": "0.25,1.0", "max_steps": 50, "protocol": "replay"},
                  "goal_instances": ["g"] * 200, "results": {"encoders": encoders, "random_policy": {"mean": 0.19}}}
        return types.SimpleNamespace(id=f"plan/ogbench_cube_task/s{seed}", kind="plan", dataset="ogbench_cube_task",
                                     result=lambda: result)

    stages = [stage(0, {"psg": cell(0.8), "lewm": cell(0.6)}),
              stage(1, {"psg": cell(0.7), "lewm": cell(0.6), "random:cpu": cell(0.3), "pixels:16": cell(0.2)})]
    text = "\n".join(study_report.plan_section(p, "ogbench_cube_task", stages, tmp_path, str, {}))
    assert "| psg | 75.0±7.1 | 75.0±7.1 |" in text and "| random policy | 19.0±0.0 | 19.0±0.0 |" in text
    assert "| random:cpu (1 of 2 seeds) | 30.0 | 30.0 |" in text and "| pixels:16 (1 of 2 seeds) | 20.0 |" in text
    assert "| random:cpu (1 of 2 seeds) | 0.700 |" in text  # the held-out action error table has them too


def test_dry_run_lists_every_stage_and_runs_nothing(tmp_path, capsys):
    out = tmp_path / "cpu"
    # Records of their own: the project's committed ones (benchmarks/records) would make stages done or not needed.
    proc = driver("--preset", "cpu", "--out", out, "--records", tmp_path / "records_cpu", "--dry_run")  # the CLI once
    study.main(["--preset", "gpu", "--out", str(tmp_path / "gpu"), "--records", str(tmp_path / "records_gpu"),
                "--dry_run"])
    for preset, text in (("cpu", proc.stdout), ("gpu", capsys.readouterr().out)):
        stages = study.build_stages(preset, (tmp_path / preset).resolve(), list(study.plan_cli_planners()))
        for s in stages:
            assert f"] {s.id} (to run)" in text and s.shell() in text
        assert f"# {len(stages)} stages" in text
        assert not (tmp_path / preset).exists()


@pytest.mark.parametrize("args, needle", [
    (["--stages", "pretrian", "--dry_run"], "choose from data, pretrain"),
    (["--datasets", "fetch", "--dry_run"], "choose from aloha_transfer_cube, ogbench_cube"),
    (["--planners", "mpc", "--dry_run"], "this lerobot-psg-plan offers gcidm"),
    (["--report"], "run `python benchmarks/study.py --preset smoke"),
])
def test_bad_input_is_refused_with_the_choices(tmp_path, args, needle):
    with pytest.raises(SystemExit, match=re.escape(needle)):
        study.main(["--preset", "smoke", "--out", str(tmp_path / "none"), *args])
    assert not (tmp_path / "none").exists()


def test_parse_train_log_reads_the_weighted_terms():
    line = ("Training:  50%|#####     | 2/4\rINFO 2026-12-15 02:39:40 ot_train.py:641 step:1K smpl:8 ep:0 epch:0.09 "
            "loss:0.500 grdn:4.082 lr:3.4e-05 updt_s:0.041 fwd:0.262 sigreg_weighted:0.123 static_weighted:0.082 "
            "dynamic_weighted:0.050\n")
    (w,) = study_report.parse_train_log(line)
    assert w["loss"] == 0.5 and w["dynamic_weighted"] == 0.05 and w["lr"] == 3.4e-05


def test_loss_terms_read_every_resume_of_a_run_in_order(tmp_path):
    """A run stopped twice has three logs; the shares' mean is over all their windows, `final` is the last one's."""
    def window(loss, dynamic):
        return (f"INFO 2026-12-18 05:00:00 ot_train.py:641 step:1 smpl:8 ep:0 epch:0.1 loss:{loss} grdn:1.0 "
                f"lr:1e-4 fwd:0.1 dynamic_weighted:{dynamic}\n")

    (stage,) = [s for s in study.build_stages("smoke", tmp_path, ["gcidm"]) if s.id == "pretrain/ogbench_cube/psg_s0"]
    logs = tmp_path / "logs"
    logs.mkdir()
    stem = stage.log_name.removesuffix(".log")
    (logs / stage.log_name).write_text(window(1.0, 0.1))
    (logs / f"{stem}.resumed_from_10.log").write_text(window(1.0, 0.3))
    (logs / f"{stem}.resumed_from_2.log").write_text(window(1.0, 0.2))
    stage.output.mkdir(parents=True)
    terms = study_report.loss_terms(stage, logs)
    assert terms["windows"] == 3 and terms["share"]["dynamic"]["final"] == 0.3
    assert abs(terms["share"]["dynamic"]["mean"] - 0.2) < 1e-9


def test_a_finished_stage_is_skipped_and_the_report_writes_its_section(tmp_path):
    out = tmp_path / "study"
    driver("--preset", "smoke", "--out", out, "--stages", "data", "--datasets", "ogbench_cube")
    assert [(e["stage"], e["status"]) for e in statuses(out / 'records')] == [("data/ogbench_cube", "ran")]
    assert (out / "data" / "ogbench_cube" / "meta" / "info.json").is_file()
    (invocation,) = [json.loads(line) for line in (out / "records" / "invocations.jsonl").read_text().splitlines()]
    record = json.loads((out / "records" / "data" / "ogbench_cube.json").read_text())
    assert record["total_episodes"] == 4 and record["commit"] == invocation["commit"]  # the code that ran it
    driver("--preset", "smoke", "--out", out, "--stages", "data", "--datasets", "ogbench_cube")
    assert [(e["stage"], e["status"]) for e in statuses(out / 'records')] == [("data/ogbench_cube", "skipped")]
    # A stage whose inputs are missing waits (it is not run, and not an error).
    study.main(["--preset", "smoke", "--out", str(out), "--stages", "probe", "--datasets", "aloha_transfer_cube"])
    assert [e["status"] for e in statuses(out / 'records')] == ["waiting"]

    results = tmp_path / "results.md"
    results.write_text("# Results\n\nkept text\n")
    for _ in range(2):  # the second report replaces the section, it does not append another
        study.main(["--preset", "smoke", "--out", str(out), "--report", "--results_md", str(results),
                    "--img_dir", str(tmp_path / "img")])
    text = results.read_text()
    assert text.startswith("# Results\n\nkept text\n")
    assert text.count("<!-- study_smoke:begin -->") == 1 and text.count("<!-- study_smoke:end -->") == 1
    assert "not measured yet" in text and "lerobot-psg-record" in text


def test_psg_against_lewm_wins_ties_and_loses_by_the_pooled_std():
    verdicts = {}
    study_report.compare("r", mean_std([0.9, 0.92, 0.91]), mean_std([0.7, 0.72, 0.71]), True, verdicts)
    study_report.compare("close r", mean_std([0.90, 0.95]), mean_std([0.91, 0.93]), True, verdicts)
    study_report.compare("error", mean_std([0.5, 0.52]), mean_std([0.3, 0.31]), False, verdicts)
    study_report.compare("one seed", mean_std([0.9]), mean_std([0.1]), True, verdicts)
    assert [v.split(" (")[0] for v in verdicts["wins"]] == ["r"]
    assert [v.split(" (")[0] for v in verdicts["ties"]] == ["close r"]
    assert [v.split(" (")[0] for v in verdicts["loses"]] == ["error"]
    assert verdicts[study_report.NO_VERDICT] == ["one seed"]


@pytest.mark.slow
def test_smoke_study_end_to_end_then_every_stage_is_skipped(tmp_path):
    out = tmp_path / "study"
    driver("--smoke", "--out", out)
    every = [s.id for s in study.build_stages("smoke", out.resolve(), list(study.plan_cli_planners()))]
    first = statuses(out / 'records')
    assert [e["stage"] for e in first] == every and {e["status"] for e in first} == {"ran"}
    report = (out / "results.md").read_text()
    assert "<!-- study_smoke:begin -->" in report and "Where psg wins, ties or loses" in report
    oracles = report.split("#### Planning: the oracles and the floor")[1].split("###")[0]
    assert "Protocol `replay`" in oracles and "| scripted expert |" in oracles and "| random policy |" in oracles
    # The ablation table has Table 5's state and transition probe columns, a number in each for every variant.
    table = report.split("**Ablations (Table 5)**")[1].split("\n\n")[1].splitlines()
    cols = [c.strip() for c in table[0].split("|")[1:-1]]
    transition = cols.index("transition: mean pair-target r, linear")
    assert [row.split("|")[1].strip() for row in table[2:]] == ["psg", "lewm", *study.PRESETS["smoke"]["ablations"]]
    for row in table[2:]:
        assert -1 <= float(row.split("|")[1:-1][transition]) <= 1, row
    shares = json.loads((out / "pretrain" / "ogbench_cube" / "psg_s0" / "loss_terms.json").read_text())
    assert 0 < shares["share"]["dynamic"]["final"] < 1
    driver("--smoke", "--out", out)
    assert [(e["stage"], e["status"]) for e in statuses(out / 'records')] == [(s, "skipped") for s in every]

    # A pretraining run stopped after its step-2 checkpoint, with every evaluation that reads it recorded: nothing
    # needs it, so it is not run. With one of those records gone it resumes from its checkpoint, that evaluation
    # runs again, and the others, of the same recipe at the same step, stand; everything else stays skipped.
    ckpts = out / "pretrain" / "ogbench_cube" / "psg_s0" / "checkpoints"
    shutil.rmtree(ckpts / "000004")
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to("000002")
    driver("--smoke", "--out", out)
    rerun = {e["stage"]: e["status"] for e in statuses(out / 'records')}
    assert rerun.pop("pretrain/ogbench_cube/psg_s0") == "not needed"
    assert set(rerun.values()) == {"skipped"} and study.checkpoint_step(ckpts.parent) == 2
    (out / "records" / "probe" / "ogbench_cube" / "s0.json").unlink()
    driver("--smoke", "--out", out)
    rerun = {e["stage"]: e["status"] for e in statuses(out / 'records')}
    assert rerun.pop("pretrain/ogbench_cube/psg_s0") == "resumed"
    assert rerun.pop("probe/ogbench_cube/s0") == "ran"
    assert set(rerun.values()) == {"skipped"}
    assert study.checkpoint_step(ckpts.parent) == 4

    # A new machine: the outputs are gone, the records are kept (for the cpu preset, in git). Nothing is recorded
    # or pretrained again, every evaluation is done, and the report says what it said.
    before = (out / "results.md").read_text()  # the report of the records as they are now (psg_s0's terms resumed)
    shutil.copytree(out / "records", tmp_path / "records")
    shutil.rmtree(out)
    driver("--smoke", "--out", out, "--records", tmp_path / "records")
    again = {e["stage"]: e["status"] for e in statuses(tmp_path / "records")}
    assert {s for s, status in again.items() if status == "not needed"} == {
        s for s in every if s.startswith(("data/", "pretrain/"))}
    assert {status for s, status in again.items() if s.split("/")[0] in study.EVAL_JSON} == {"skipped"}
    assert not (out / "data").exists() and not (out / "pretrain").exists()

    def strip(text):  # what differs between two reports of the same records: date, commit, invocations, paths
        return re.sub(r"(on \d{4}-\d\d-\d\d \(commit [^)]*\)|over \d+ invocation.*?\)\.|under `[^`]*`|"
                      r"records in `[^`]*`)", "", text)

    assert strip((out / "results.md").read_text()).split("### Commands")[0] == strip(before).split("### Commands")[0]


def test_a_sitting_defers_an_evaluation_that_would_not_fit_and_stops_when_its_hours_are_used(tmp_path, monkeypatch):
    """--hours: an evaluation (it starts over when stopped) starts only if its expected time, the longest of its
    kind in the stage log, fits in what is left; pretraining and recording (resumable) start while time is left."""
    import argparse

    out = tmp_path / "study"
    stages = study.build_stages("smoke", out, ["gcidm"])
    done: set[str] = set()
    monkeypatch.setattr(study.Stage, "done", lambda self: self.id in done)

    def fake_run(stage, logs, timings, log):  # instant, as if each stage had finished
        done.add(stage.id)
        log.write(stage, "ran", 1.0)

    monkeypatch.setattr(study, "run_stage", fake_run)
    out.mkdir(parents=True)
    past = {"invocation": "earlier", "stage": "probe/ogbench_cube/s0", "status": "ran", "seconds": 1000.0}
    (out / "stage_log.jsonl").write_text(json.dumps(past) + "\n")
    probe = next(s for s in stages if s.kind == "probe" and s.dataset == "aloha_transfer_cube")
    assert study.expected_seconds(probe, study.PRESETS["smoke"], study.read_stage_log(out)) == 1000.0

    study.run_study(argparse.Namespace(out=out, records=out, preset="smoke", hours=0.1), stages, stages)  # 360 s
    got = {e["stage"]: e["status"] for e in statuses(out)}
    assert {s.id for s in stages if s.kind == "probe"} == {k for k, v in got.items() if v == "deferred"}
    assert all(got[s.id] == "ran" for s in stages if s.kind != "probe")  # the smoke estimates fit in 360 s

    done.clear()
    other = tmp_path / "other"  # a fresh stage log: invocations within one second share an id
    study.run_study(argparse.Namespace(out=other, records=other, preset="smoke", hours=1e-9), stages, stages)
    assert [(e["stage"], e["status"]) for e in statuses(other)] == [(stages[0].id, "stopped")]


def test_two_runs_writing_one_folder_keep_each_others_stage_timings(tmp_path):
    """A study run with --stages beside the main one: each writes its own stage's time and keeps the other's."""
    from lerobot_psg.stage_runner import run

    main, side = {}, {}  # what each process read at its start: nothing yet
    run([sys.executable, "-c", "pass"], tmp_path / "a.log", main, "pretrain/x")
    run([sys.executable, "-c", "pass"], tmp_path / "b.log", side, "probe/y")
    run([sys.executable, "-c", "pass"], tmp_path / "c.log", main, "pretrain/z")
    on_disk = json.loads((tmp_path / "timings.json").read_text())
    assert sorted(on_disk) == ["pretrain/x", "pretrain/z", "probe/y"] and on_disk == main
    assert not list(tmp_path.glob("*.partial"))


def test_a_stage_another_invocation_is_running_is_skipped_not_run_twice(tmp_path):
    import fcntl

    out = tmp_path / "study"
    (out / "logs").mkdir(parents=True)
    (stage,) = [s for s in study.build_stages("smoke", out, ["gcidm"]) if s.id == "data/ogbench_cube"]
    with open(out / "logs" / "data.ogbench_cube.lock", "w") as held:  # as the other invocation's run_study holds it
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        driver("--preset", "smoke", "--out", out, "--stages", "data", "--datasets", "ogbench_cube")
        assert [(e["stage"], e["status"]) for e in statuses(out / 'records')] == [("data/ogbench_cube", "busy")]
        assert not stage.output.exists() and not (out / "logs" / stage.log_name).exists()
    from runner import unit_lock

    with unit_lock(out / "logs", "data.ogbench_cube") as ours:  # released: the next invocation may take it
        assert ours


def children_writing(out: Path) -> list[int]:
    """Processes other than this one whose command line names `out` (a stage's CLI writes there)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError):
            continue
        if proc.name.isdigit() and str(out) in cmdline and "study.py" not in cmdline:
            pids.append(int(proc.name))
    return pids


def test_a_study_stopped_by_sigterm_stops_its_stage_and_keeps_the_time_it_ran(tmp_path):
    """`kill <driver>` (or a session's end): the running stage's CLI stops with the driver instead of training on
    beside the next invocation's copy of it, and the stage log keeps the seconds it had (the report counts them)."""
    import signal
    import time

    out = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, str(REPO / "benchmarks" / "study.py"), "--preset", "smoke", "--out",
                             str(out), "--stages", "data", "--datasets", "aloha_transfer_cube"], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not children_writing(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    children = children_writing(out)  # the recorder (and any worker it forked)
    assert children and proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "stopped (signal 15)" in stderr, stderr[-2000:]
    time.sleep(1.0)  # a forked worker may take a moment to see its parent gone
    assert not children_writing(out)
    (entry,) = [e for e in statuses(out / "records") if e["status"] == "interrupted"]
    assert entry["stage"] == "data/aloha_transfer_cube" and entry["seconds"] >= 1.0
    assert entry["note"] == "goes on from its kept episodes"


def test_a_record_keeps_an_evaluation_done_without_its_outputs_and_what_only_it_needed_is_not_run(tmp_path):
    """The records (benchmarks/records/study_<preset> for cpu/gpu): an evaluation is done by its record while the
    command and the steps of any checkpoint still present agree; a pretraining run or recording read only by recorded
    evaluations is not needed."""
    out, records = tmp_path / "study", tmp_path / "records"
    stages = study.build_stages("smoke", out, ["gcidm"], records)
    by_id = {s.id: s for s in stages}
    probe = by_id["probe/ogbench_cube/s0"]
    assert not probe.done() and study.needed(by_id["pretrain/ogbench_cube/psg_s0"], stages)
    probe.record_path.parent.mkdir(parents=True)
    record = {"cmd": probe.portable(probe.cmd), "checkpoint_steps": [4, 4, 4], "result": {"results": {}}}
    probe.record_path.write_text(json.dumps(record))
    assert probe.done() and probe.finished() and probe.result() == {"results": {}}
    assert all("$OUT" in c or str(tmp_path) not in c for c in record["cmd"])  # no absolute study path in it

    # The psg run still has readers that are not recorded (rollout, plan, the ablations): it is needed.
    assert study.needed(by_id["pretrain/ogbench_cube/psg_s0"], stages)
    # action_idm_s0 of OGBench is read by probe, rollout and plan of seed 0: record the other two as well.
    for sid in ("rollout/ogbench_cube/s0", "plan/ogbench_cube/s0"):
        s = by_id[sid]
        s.record_path.parent.mkdir(parents=True, exist_ok=True)
        s.record_path.write_text(json.dumps({**record, "cmd": s.portable(s.cmd)}))
    assert not study.needed(by_id["pretrain/ogbench_cube/action_idm_s0"], stages)
    assert study.needed(by_id["data/ogbench_cube"], stages)  # the ablations still need their data

    # A checkpoint trained to another step than the evaluation read makes it stale; one at the same step does not.
    last = by_id["pretrain/ogbench_cube/psg_s0"].output / "checkpoints" / "000002"
    (last / "pretrained_model").mkdir(parents=True)
    (last / "pretrained_model" / "model.safetensors").write_bytes(b"")
    (last.parent / "last").symlink_to("000002")
    assert not probe.done()
    # A run under way (trained again on a new machine, its checkpoint short of the steps it was started for) is the
    # same recipe on its way to the step the evaluation read: the record stands, and what else it read is not needed.
    (last / "pretrained_model" / "train_config.json").write_text(json.dumps({"steps": 4}))
    assert probe.done() and not study.needed(by_id["pretrain/ogbench_cube/action_idm_s0"], stages)
    (last / "pretrained_model" / "train_config.json").write_text(json.dumps({"steps": 2}))  # a run of 2 steps
    assert not probe.done()
    record["checkpoint_steps"] = [2, 4, 4]
    probe.record_path.write_text(json.dumps(record))
    assert probe.done()
    # Another preset's command (here another probe seed) is not this stage's record.
    probe.record_path.write_text(json.dumps({**record, "cmd": [*record["cmd"][:-1], "--seed=9"]}))
    assert not probe.done() and not probe.finished()


def test_the_ablation_table_has_table_5s_state_and_transition_columns():
    """Table 5 of the paper reads each variant's state (single latents) and transition (pairs of latents) probes."""
    p = study.PRESETS["cpu"]
    labels = ["psg", "lewm", *p["ablations"]]
    state = {label: 0.5 + 0.05 * i for i, label in enumerate(labels)}

    def probe_cell(linear, mlp):
        return {"linear": {"r": linear}, "mlp": {"r": mlp}}

    results = {"single": {t: {l: probe_cell(state[l] + d, state[l] + d + 0.2) for l in labels}
                          for t, d in (("joint_pos", 0.01), ("gripper", -0.01))},
               "pair": {"joint_vel": {l: probe_cell(state[l] - 0.3, 0.0) for l in labels}}}
    probe = types.SimpleNamespace(id=f"probe/{p['ablation_dataset']}/ablations", result=lambda: {"results": results})
    lines = study_report.ablation_section(p, [probe], None)
    table = [line for line in "\n".join(lines).splitlines() if line.startswith("|")]
    cols = [c.strip() for c in table[0].split("|")[1:-1]]
    assert cols == ["Variant", "state: mean single-target r, linear", "state: mean single-target r, MLP",
                    "transition: mean pair-target r, linear"]
    rows = {row.split("|")[1].strip(): [float(c) for c in row.split("|")[2:-1]] for row in table[2:]}
    assert list(rows) == labels
    for label in labels:
        assert rows[label] == pytest.approx([state[label], state[label] + 0.2, state[label] - 0.3], abs=0.006)


def test_a_stage_made_again_shows_its_last_runs_time_and_the_total():
    """A stage stopped and resumed is one run (its parts summed); a stage a new machine made again shows the run that
    made its outputs, and the total of all its runs beside it, not the sum as if it were one run."""
    log = [{"stage": "data/x", "status": "interrupted", "seconds": 100.0},
           {"stage": "data/x", "status": "resumed", "seconds": 200.0},
           {"stage": "data/x", "status": "skipped"},
           {"stage": "pretrain/y", "status": "interrupted", "seconds": 50.0},
           {"stage": "data/x", "status": "ran", "seconds": 600.0}]
    seconds, runs = study_report.stage_seconds(log)
    assert seconds == {"data/x": 900.0, "pretrain/y": 50.0}
    assert runs == {"data/x": [300.0, 600.0]}  # pretrain/y has not finished a run


def test_a_plan_record_from_before_protocols_stands_for_the_full_task_protocol(tmp_path):
    """lerobot-psg-plan ran only the whole task before it had --protocol: the committed plan records without the
    flag are of today's --protocol=full_task command, and of no other protocol."""
    plan = next(s for s in study.build_stages("cpu", tmp_path, ["gcidm"]) if s.id == "plan/ogbench_cube/s0")
    now = plan.portable(plan.cmd)
    assert "--protocol=full_task" in now
    before = [c for c in now if c != "--protocol=full_task"]
    assert plan.same_command(now) and plan.same_command(before)
    assert not plan.same_command([c.replace("full_task", "replay") for c in now])
    assert not plan.same_command([c for c in before if not c.startswith("--max_steps")])
