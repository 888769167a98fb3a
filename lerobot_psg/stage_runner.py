"""Running a pipeline's stages (record, lerobot-train, lerobot-eval, ...) as subprocesses: each with its output
teed to a log and its time kept in timings.json beside it, in the thread environment its device wants; a
lerobot-train stage resumed from its last checkpoint; a driver stopped by Ctrl-C or SIGTERM stopping its running
stage with it; or (run_logged) a long benchmark's run logged only, in a session of its own, with an optional
wall-clock budget. Used by examples/aloha_transfer_cube.py and the benchmarks that drive stages (benchmarks/study.py,
policy_vs_act.py)."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path

from lerobot_psg.staging import write_atomic


def stage_env(device: str, environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment the stages' CLIs run in (`environ`, default os.environ, plus defaults): OMP_NUM_THREADS is 1
    for a CPU run (on a small shared CPU, OpenMP oversubscription makes every step many times slower) and 8 on an
    accelerator, where the host threads feed the device; a value the user set is kept. This is the one place that
    decides it: examples/setup_env.sh leaves OMP_NUM_THREADS alone, since only the driver knows the device."""
    env = dict(os.environ if environ is None else environ)
    defaults = {"OMP_NUM_THREADS": "1" if device == "cpu" else "8", "MUJOCO_GL": "egl"}
    # Set but empty counts as unset, as in the shell's ${VAR:-default}.
    env.update({key: value for key, value in defaults.items() if not env.get(key)})
    return env


def run(cmd: list[str], log: Path, timings: dict, stage: str) -> None:
    """Run one stage; its output (progress bars included) goes to the terminal and to `log`."""
    print(f"\n[{stage}] " + " ".join(shlex.quote(str(c)) for c in cmd), flush=True)
    t0 = time.time()
    with open(log, "wb") as f:
        proc = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                preexec_fn=default_sigint)
        try:
            while chunk := proc.stdout.read1(4096):
                f.write(chunk)
                sys.stdout.buffer.write(chunk)
                sys.stdout.buffer.flush()
            returncode = proc.wait()
        except BaseException:  # Ctrl-C, or a SIGTERM its caller turned into KeyboardInterrupt: the stage stops too
            stop_child(proc)
            raise
    # Saved beside the logs, so a rerun after an interruption still reports the stages finished before it.
    timings[stage] = round(time.time() - t0, 1)
    path = log.parent / "timings.json"
    # Merged with the file: another run writing the same folder (a study run with --stages) may have added stages.
    timings.update({**(json.loads(path.read_text()) if path.is_file() else {}), stage: timings[stage]})
    write_atomic(path, json.dumps(timings, indent=2))
    if returncode != 0:
        tail = log.read_text().splitlines()[-25:]
        raise SystemExit(f"[{stage}] failed (exit {returncode}); last lines of {log}:\n" + "\n".join(tail))
    print(f"[{stage}] done in {timings[stage]:.0f} s (log: {log})", flush=True)


def default_sigint() -> None:
    """In a stage's CLI before it starts (Popen's preexec_fn): SIGINT back to its default. A driver started in the
    background by a shell (`nohup ... &`) has SIGINT ignored, and a child inherits that, so stop_child's SIGINT would
    wait out its grace and end in SIGKILL, with no KeyboardInterrupt cleanup and, for a budgeted run, past its budget."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_logged(cmd: list, log: Path, timeout: float | None = None) -> float:
    """Run a CLI with its output in `log` only (a long benchmark's run: its progress bars would flood the driver's
    terminal); returns its wall time. It runs in a session of its own, so a budget's SIGINT reaches its whole process
    group; with `timeout` it is stopped (SIGINT, then SIGKILL) when the time is up and this returns normally (a
    wall-clock training budget is not a failure); Ctrl-C or SIGTERM of the driver stops it too."""
    t0 = time.time()
    proc = None
    with open(log, "w") as f:
        # Popen inside the try: a SIGTERM that lands just after the child started, before the wait, must stop it too
        # (on a loaded machine the parent can lose the core for long enough; a test once saw the child run on).
        try:
            proc = subprocess.Popen([str(c) for c in cmd], stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True, preexec_fn=default_sigint)
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            stop_child(proc, grace_s=60, group=True)
            return time.time() - t0
        except BaseException:  # Ctrl-C (its own session does not get it) or SIGTERM: the run stops with us
            if proc is not None:
                stop_child(proc, grace_s=60, group=True)
            raise
    if code != 0:
        raise SystemExit(f"{cmd[0]} failed (exit {code}); see {log}")
    return time.time() - t0


def stop_child(proc: subprocess.Popen, grace_s: float = 30.0, group: bool = False) -> None:
    """Stop a stage's CLI as Ctrl-C would (SIGINT; to its whole process group with `group`, for one started with
    start_new_session), then kill it if it is still there after `grace_s`: a stage left running after its driver
    was stopped would go on training beside the next driver's copy of it."""
    if proc.poll() is not None:
        return
    send = (lambda sig: os.killpg(proc.pid, sig)) if group else proc.send_signal
    send(signal.SIGINT)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        send(signal.SIGKILL)
        proc.wait()


@contextmanager
def stopped_by_sigterm():
    """SIGTERM (`kill`, a session's end) stops a driver as Ctrl-C does, so its `run` stops the running stage's CLI
    with it and the driver can note how far it got, instead of dying alone while its child trains on."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def exits_when_stopped(name: str, what_next: str):
    """A driver's main: stopped by Ctrl-C or SIGTERM (stopped_by_sigterm), it exits with one line that says so and
    what rerunning the same command does (`what_next`), instead of a traceback from wherever the signal landed."""
    try:
        with stopped_by_sigterm():
            yield
    except KeyboardInterrupt as e:
        raise SystemExit(f"{name}stopped ({e or 'Ctrl-C'}); {what_next}") from None


def checkpoint_step(output_dir: Path) -> int | None:
    """The step of lerobot-train's last complete checkpoint in `output_dir` (LeRobot names checkpoint folders by step
    and points `checkpoints/last` at the newest one only once it is written), or None."""
    last = output_dir / "checkpoints" / "last"
    if not (last / "pretrained_model" / "model.safetensors").is_file():
        return None
    return int(last.resolve().name)


def same_command_as_before(stage: str, cmd: list, output: Path, may_change: tuple[str, ...] = ("--steps=",)) -> None:
    """A driver that skips or resumes a stage by what its `output` holds must not reuse it for another command (a
    rerun with another --readout would evaluate the old head): the stage's command is kept beside its output
    (`<output>.cmd.json`), and a command that differs is refused, naming the flags that differ, before anything is
    run or removed. Flags starting with one of `may_change` may differ (`--steps`: a rerun trains on to more steps).
    An output from before the command was kept is taken as it is."""
    kept = output.with_name(f"{output.name}.cmd.json")
    now = [str(c) for c in cmd if not str(c).startswith(may_change)]
    if kept.is_file():
        before = json.loads(kept.read_text())
        if before != now:
            was = " ".join(c for c in before if c not in now) or "(the same flags in another order)"
            new = " ".join(c for c in now if c not in before)
            raise SystemExit(f"[{stage}] {output} was made by another command: it had {was}; this one has {new}. "
                             "Pass another --out to run with these settings (or delete this one); the earlier "
                             "command goes on from what is there.")
    output.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(kept, json.dumps(now))


def train_stage(cmd: list, output_dir: Path, steps: int, log: Path, timings: dict, stage: str) -> None:
    """A lerobot-train stage that survives an interrupted session: skipped when its last checkpoint is at `steps`,
    resumed with LeRobot's --resume from the last checkpoint when it stopped before, started afresh otherwise."""
    done = checkpoint_step(output_dir)
    if done is not None and done >= steps:
        print(f"[{stage}] already done ({output_dir}, step {done})", flush=True)
        return
    if done is not None:
        config = output_dir / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
        print(f"[{stage}] resuming from step {done} of {steps}", flush=True)
        # One log per resume (named by its step): a run resumed twice keeps every window it logged.
        run([cmd[0], f"--config_path={config}", "--resume=true", f"--steps={steps}"],
            log.with_suffix(f".resumed_from_{done}.log"), timings, f"{stage} (resumed from step {done})")
        return
    if output_dir.exists():  # started but never checkpointed: nothing to keep
        shutil.rmtree(output_dir)
    run([*cmd, f"--output_dir={output_dir}"], log, timings, stage)
