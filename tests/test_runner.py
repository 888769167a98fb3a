"""benchmarks/runner.py, what study.py and policy_vs_act.py share: a unit's lock refuses a second holder while the
first holds it and is free after; the sitting refuses a unit that does not fit and accepts one that does; records
round-trip, written whole or not at all, and a half-written temporary file is never read as a record; the
invocation and stage logs."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

import runner  # noqa: E402
from runner import RecordStore, Sitting, StageLog, unit_lock  # noqa: E402


def test_a_second_holder_of_a_unit_is_refused_while_the_first_holds_it_and_gets_it_after(tmp_path):
    locks = tmp_path / "locks"  # made by the first holder
    with unit_lock(locks, "psg_s0") as first:
        assert first and (locks / "psg_s0.lock").is_file()
        with unit_lock(locks, "psg_s0") as second:  # another open of the same lock: refused
            assert not second
        with unit_lock(locks, "psg_s1") as other:  # another unit is free
            assert other
        # Another process (a second invocation) is refused too.
        code = (f"import sys; sys.path.insert(0, {str(REPO / 'benchmarks')!r}); from runner import unit_lock\n"
                f"with unit_lock(__import__('pathlib').Path({str(locks)!r}), 'psg_s0') as ours: print(ours)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert out.strip() == "False"
    with unit_lock(locks, "psg_s0") as again:  # released when the first holder's block ended
        assert again
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "True"


def test_a_lock_is_released_when_its_holder_dies(tmp_path):
    """However the process ends (here SIGKILL, no cleanup at all), the OS releases its lock."""
    code = (f"import sys, time; sys.path.insert(0, {str(REPO / 'benchmarks')!r}); from runner import unit_lock\n"
            f"with unit_lock(__import__('pathlib').Path({str(tmp_path)!r}), 'u') as ours:\n"
            "    print(ours, flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "True"
        with unit_lock(tmp_path, "u") as ours:
            assert not ours
    finally:
        proc.kill()
        proc.wait()
    with unit_lock(tmp_path, "u") as ours:
        assert ours


def test_the_sitting_refuses_a_unit_that_does_not_fit_and_accepts_one_that_does(tmp_path, capsys):
    log = StageLog(tmp_path, {"id": "inv", "commit": "abc"})
    sitting = Sitting(1.0, "[x] ")  # an hour from now
    assert sitting.fits("short", 30 * 60, "it starts over", log)
    assert sitting.fits("unknown", None, "it starts over", log)  # no time known yet: it starts while time is left
    assert not sitting.fits("long", 2 * 3600, "it starts over", log)
    printed = capsys.readouterr().out
    assert printed == "[x] long: expected 120 min, 60 min left in this sitting: left for the next (it starts over)\n"
    (entry,) = runner.read_stage_log(tmp_path)  # only the refused unit is logged, as deferred
    assert (entry["stage"], entry["status"]) == ("long", "deferred")
    assert entry["note"] == "expected 7200 s, 3600 s left" and entry["invocation"] == "inv"
    assert not sitting.used() and 3590 < sitting.left() <= 3600

    over = Sitting(1.0, "[x] ", start=time.time() - 3601)  # started over an hour ago
    assert over.used() and not over.fits("tiny", 1, "why") and not over.fits("unknown", None, "why")
    assert "[x] unknown: expected ? min, 0 min left" in capsys.readouterr().out

    endless = Sitting(None)  # no --hours: everything fits and nothing is used up
    assert endless.deadline is None and endless.left() is None and not endless.used()
    assert endless.fits("long", 1e9, "why", log)
    assert Sitting.until(time.time() + 120).fits("two minutes", 60, "why")


def test_records_round_trip_and_a_half_written_file_is_never_read_as_a_record(tmp_path, monkeypatch):
    store = RecordStore(tmp_path / "records")
    rec = {"stage": "probe/ogbench_cube/s0", "result": {"r": [0.5, 0.25]}}
    path = store.write("probe/ogbench_cube/s0", rec)  # a name with slashes: a path below the folder
    assert path == tmp_path / "records" / "probe" / "ogbench_cube" / "s0.json"
    assert store.read("probe/ogbench_cube/s0") == rec and path.read_text() == json.dumps(rec, indent=1) + "\n"
    assert store.read("probe/ogbench_cube/s1") is None

    # A writer killed after writing part of its temporary file, before the rename: the record is the old one, and
    # the temporary file is no record.
    def killed(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        store.write("probe/ogbench_cube/s0", {"stage": "new"})
    monkeypatch.undo()
    (left,) = (tmp_path / "records" / "probe" / "ogbench_cube").glob("*.tmp")
    assert left.name == f"s0.json.{os.getpid()}.tmp"
    left.write_text('{"stage": "half')  # cut short
    assert store.read("probe/ogbench_cube/s0") == rec
    assert store.names("*/*/*") == {"probe/ogbench_cube/s0": path}

    runs = RecordStore(tmp_path / "runs", indent=2)  # policy_vs_act's records, logs beside them
    runs.write("psg_s0", {"seed": 0})
    (tmp_path / "runs" / "psg_s1.json.123.tmp").write_text('{"se')
    for log in ("stage_log.jsonl", "invocations.jsonl"):
        (tmp_path / "runs" / log).write_text("{}\n")
    assert list(runs.names("*_s*")) == ["psg_s0"] and list(runs.names()) == ["psg_s0"]
    assert runs.read("psg_s1") is None

    results = RecordStore(tmp_path / "out", "{name}/result.json", indent=2, end="")  # one folder per run
    results.write("act_s1", {"seed": 1})
    (tmp_path / "out" / "act_s2").mkdir()  # a run under way: no result yet
    assert results.names("*_s*") == {"act_s1": tmp_path / "out" / "act_s1" / "result.json"}
    assert (tmp_path / "out" / "act_s1" / "result.json").read_text() == json.dumps({"seed": 1}, indent=2)

    none = RecordStore(None)  # no records folder: nothing is read or written
    assert none.names() == {} and none.read("x") is None and none.write("x", {}) is None


def test_the_logs_have_a_line_per_invocation_and_per_unit_and_old_logs_are_adopted(tmp_path):
    records, out = tmp_path / "records", tmp_path / "out"
    out.mkdir()
    (out / "stage_log.jsonl").write_text(json.dumps({"invocation": "old", "stage": "a", "status": "ran"}) + "\n")
    invocation = runner.new_invocation(preset="cpu")
    assert list(invocation)[:2] == ["id", "preset"] and {"argv", "commit", "machine", "started"} <= set(invocation)
    log = StageLog(records, invocation, out)
    log.write("b", "ran", 12.34)
    log.write(type("Stage", (), {"id": "c/d"})(), "busy", note="run by another invocation")  # a stage: its id
    assert [(e["invocation"], e["stage"], e["status"]) for e in runner.read_stage_log(records)] == [
        ("old", "a", "ran"), (invocation["id"], "b", "ran"), (invocation["id"], "c/d", "busy")]
    assert runner.read_stage_log(records)[1]["seconds"] == 12.3
    assert not (out / "stage_log.jsonl").exists() and (out / "stage_log.jsonl.adopted").is_file()
    assert [i["id"] for i in runner.read_invocations(records)] == [invocation["id"]]
    assert runner.read_stage_log(tmp_path / "none") == [] and runner.read_invocations(tmp_path / "none") == []


def test_an_encoder_another_invocation_is_pretraining_is_waited_for_not_pretrained_again(tmp_path, monkeypatch):
    """Two runs that share an encoder (two settings, or two invocations): the second waits on the encoder's lock and
    takes the encoder the first wrote; it neither pretrains it again nor deletes the first's unfinished folder."""
    import threading

    commands = []
    monkeypatch.setattr(runner, "run_logged", lambda cmd, log, timeout=None: commands.append(cmd) or 5.0)
    monkeypatch.setattr(runner, "ENCODER_WAIT_S", 0.05)
    demos = runner.Demos("local/x", tmp_path / "demos", 3)
    flags = ["--policy.model_size=cpu", "--steps=10"]
    got = {}

    def second():
        got["encoder"] = runner.pretrained_encoder(tmp_path, "psg", 0, flags, demos, [])

    # Find the encoder's folder name the way the benchmark names it, by running it once in a scratch --out.
    scratch = tmp_path / "scratch"
    assert runner.pretrained_encoder(scratch, "psg", 0, flags, demos, [])[0] == \
        runner.encoder_checkpoint(runner.encoder_folder(scratch, "psg", 0, runner.encoder_flags(flags, "psg"), demos),
                                  "psg")
    (name,) = [d.name for d in (scratch / "encoders").iterdir()]
    assert [str(c) for c in commands[0][1:]] == [
        "--policy.type=psg_world_model", "--dataset.repo_id=local/x", f"--dataset.root={tmp_path / 'demos'}",
        "--dataset.episodes=[0,1,2]", "--policy.model_size=cpu", "--steps=10", "--policy.variant=psg",
        f"--output_dir={scratch / 'encoders' / name / 'train'}"]
    commands.clear()
    # The first invocation holds the lock of the encoder it is pretraining; its folder is there, not done yet.
    partial = tmp_path / "encoders" / name
    partial.mkdir(parents=True)
    (partial / "pretrain.log").write_text("step 100 of the first invocation")
    with unit_lock(tmp_path / "locks", f"encoder_{name}") as ours:
        assert ours
        waiter = threading.Thread(target=second)
        waiter.start()
        time.sleep(0.5)
        assert waiter.is_alive() and (partial / "pretrain.log").is_file()  # waiting; the first's work untouched
        (partial / "done.json").write_text(json.dumps({"encoder": str(partial / "enc"), "seconds": 900.0}))
    waiter.join(timeout=10)
    assert got["encoder"] == (partial / "enc", 900.0) and commands == []  # taken, not pretrained again
    # Random init keeps only the geometry of the flags: its folder does not depend on the steps.
    assert runner.encoder_flags([*flags, "--policy.frameskip=5"], "random") == ["--policy.model_size=cpu",
                                                                               "--policy.frameskip=5"]


def test_an_encoder_pretraining_stopped_after_a_checkpoint_resumes_from_it(tmp_path, monkeypatch):
    """A session's end kills a pretraining after its checkpoint of step 500: the next invocation resumes it with
    LeRobot's --resume from that checkpoint instead of deleting the folder; one killed before any checkpoint starts
    over."""
    commands = []
    monkeypatch.setattr(runner, "run_logged", lambda cmd, log, timeout=None: commands.append(cmd) or 5.0)
    demos = runner.Demos("local/x", tmp_path / "demos", 3)
    flags = ["--policy.model_size=cpu", "--steps=1500", "--save_freq=500"]
    wm = runner.encoder_folder(tmp_path, "psg", 0, runner.encoder_flags(flags, "psg"), demos)
    ckpt = wm / "train" / "checkpoints" / "000500" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (ckpt / "model.safetensors").write_bytes(b"weights")
    (ckpt / "train_config.json").write_text("{}")
    (wm / "train" / "checkpoints" / "last").symlink_to("000500")
    encoder, _ = runner.pretrained_encoder(tmp_path, "psg", 0, flags, demos, [])
    last = wm / "train" / "checkpoints" / "last" / "pretrained_model"
    assert [str(c) for c in commands[0][1:]] == [f"--config_path={last / 'train_config.json'}", "--resume=true"]
    assert (ckpt / "model.safetensors").is_file() and encoder == runner.encoder_checkpoint(wm, "psg")
    assert json.loads((wm / "done.json").read_text())["resumed_from"] == 500

    commands.clear()
    other = runner.encoder_folder(tmp_path, "lewm", 0, runner.encoder_flags(flags, "lewm"), demos)
    (other / "train" / "checkpoints").mkdir(parents=True)  # started, never checkpointed
    runner.pretrained_encoder(tmp_path, "lewm", 0, flags, demos, [])
    assert "--policy.type=psg_world_model" in [str(c) for c in commands[0]]
    assert not (other / "train" / "checkpoints").exists()


def checkpointed(output_dir: Path, step: int) -> Path:
    """`output_dir` as lerobot-train leaves it when stopped after its checkpoint of `step`."""
    ckpt = output_dir / "checkpoints" / f"{step:06d}" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (ckpt / "model.safetensors").write_bytes(b"weights")
    (ckpt / "train_config.json").write_text("{}")
    (output_dir / "checkpoints" / "last").symlink_to(f"{step:06d}")
    return ckpt


def test_a_head_training_stopped_after_a_checkpoint_resumes_only_with_the_same_command_and_inputs(tmp_path,
                                                                                                 monkeypatch):
    """resumable_train: a stopped run of the same command and inputs goes on from its last checkpoint; one of
    another command, or with other inputs (an encoder pretrained again), starts from nothing and its checkpoints
    go; without a checkpoint it starts from nothing."""
    commands = []
    monkeypatch.setattr(runner, "run_logged", lambda cmd, log, timeout=None: commands.append(cmd) or 5.0)
    head = tmp_path / "run" / "policy"
    cmd = ["lerobot-train", "--policy.type=psg_jepa", "--steps=10000", f"--output_dir={head}"]
    assert runner.resumable_train(cmd, head, tmp_path / "run" / "train.log", reads=[["model", 1, 2]]) == (5.0, None)
    assert commands == [cmd]
    checkpointed(head, 2000)  # the session ended after step 2000's checkpoint
    commands.clear()
    seconds, step = runner.resumable_train(cmd, head, tmp_path / "run" / "train.log", reads=[["model", 1, 2]])
    assert (seconds, step) == (5.0, 2000)
    config = head / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert [str(c) for c in commands[0][1:]] == [f"--config_path={config}", "--resume=true"]
    assert (head / "checkpoints" / "002000").is_dir()

    commands.clear()  # the encoder it reads was pretrained again: its checkpoint is of the old one
    assert runner.resumable_train(cmd, head, tmp_path / "run" / "train.log", reads=[["model", 1, 3]])[1] is None
    assert commands == [cmd] and not head.exists()  # (the mocked lerobot-train wrote nothing)
    checkpointed(head, 2000)
    commands.clear()  # another command (the preset's steps changed)
    other = [*cmd[:2], "--steps=20000", cmd[3]]
    assert runner.resumable_train(other, head, tmp_path / "run" / "train.log", reads=[["model", 1, 3]])[1] is None
    assert commands == [other] and not head.exists()


def test_a_stage_run_once_is_not_run_again_for_the_same_command_and_inputs(tmp_path, monkeypatch):
    commands = []
    monkeypatch.setattr(runner, "run_logged", lambda cmd, log, timeout=None: commands.append(cmd) or 7.0)
    marker, log = tmp_path / "encode.done.json", tmp_path / "encode.log"
    cmd = ["lerobot-psg-encode", "--encoder=/x"]
    assert runner.ran_once(cmd, marker, log, reads=[1]) == (7.0, True)
    assert runner.ran_once(cmd, marker, log, reads=[1]) == (7.0, False) and len(commands) == 1
    assert runner.ran_once(cmd, marker, log, reads=[2]) == (7.0, True) and len(commands) == 2  # another encoder
    assert runner.ran_once([*cmd, "--x"], marker, log, reads=[2]) == (7.0, True) and len(commands) == 3
    marker.write_text('{"cmd": ')  # cut short by a kill: run again
    assert runner.ran_once(cmd, marker, log, reads=[2])[1] and len(commands) == 4
