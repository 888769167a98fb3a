"""The reproduction study's report (benchmarks/study.py --report): the docs/results.md section and its plots, made
from the stages' records alone (benchmarks/runner.py's RecordStore), so a study whose outputs are gone still reports
what it measured. study.py declares and runs the stages; this module reads what they measured and writes it up: the
probe, rollout, planning, ablation and loss-share tables, psg's verdict against lewm per metric, and the commands.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from results_section import REPO, RESULTS_MD, fmt, generated_by, machines_line, mean_std, shown, write_section
from runner import adopt_logs, read_invocations, read_json, read_stage_log, recorded_episodes
from study_presets import DATASET_NAMES, PRESETS, REPORT_IN_DOCS, dataset_evals

NO_VERDICT = "no verdict"


# --- a pretraining run's logged loss terms -------------------------------------------------------------------------
def parse_train_log(text: str) -> list[dict]:
    """The windows lerobot-train logged (its `step:... loss:... dynamic_weighted:...` lines), oldest first."""
    windows = []
    for line in re.split(r"[\r\n]", text):
        if " smpl:" not in line or "loss:" not in line:
            continue
        values = {}
        for key, value in re.findall(r"(\w+):(-?[\d.]+(?:e[-+]?\d+)?)\b", line[line.index("step:"):]):
            try:
                values[key] = float(value)
            except ValueError:
                pass
        windows.append(values)
    return windows


def loss_terms(stage, logs: Path) -> dict | None:
    """Each term's weighted share of the total loss, from the run's logs (the pretraining logs every term and its
    weighted contribution; the share is computed here: dynamic_weighted / loss, likewise for the others). `stage` is a
    study.py Stage (its output folder and log name are read), not imported here: study.py imports this module."""
    path = stage.output / "loss_terms.json"
    cached = read_json(path)
    if cached is not None:
        return cached
    log = logs / stage.log_name
    def from_step(path: Path) -> int:  # <stage>.resumed_from_<step>.log (an older driver wrote <stage>.resumed.log)
        return int(re.sub(r"\D", "", path.stem[len(log.stem):]) or 0)

    resumed = sorted(logs.glob(f"{log.stem}.resumed*.log"), key=from_step)
    texts = [p.read_text(errors="replace") for p in (log, *resumed) if p.is_file()]
    windows = [w for text in texts for w in parse_train_log(text) if w.get("loss")]
    if not windows:
        return None
    shares = {}
    for term in ("fwd", "sigreg_weighted", "static_weighted", "dynamic_weighted", "idm_weighted"):
        values = [w[term] / w["loss"] for w in windows if term in w]
        if values:
            name = term.removesuffix("_weighted")
            shares[name] = {"final": values[-1], "mean": float(np.mean(values))}
    result = {"windows": len(windows), "final_loss": windows[-1]["loss"], "share": shares, "last_window": windows[-1]}
    path.write_text(json.dumps(result, indent=2))
    return result


# --- report ------------------------------------------------------------------------------------------------------
def compare(name: str, psg: tuple, lewm: tuple, higher_is_better: bool, verdicts: dict) -> None:
    """psg against lewm on one metric: a tie when the means lie within the pooled std of the two over seeds. With
    fewer than two seeds a side there is no spread to judge a difference by, so no verdict is drawn."""
    (mp, sp, np_), (ml, sl, nl) = psg, lewm
    if not np_ or not nl:
        return
    if min(np_, nl) < 2:
        verdicts.setdefault(NO_VERDICT, []).append(name)
        return
    pooled = math.sqrt((sp ** 2 + sl ** 2) / 2)
    diff = (mp - ml) if higher_is_better else (ml - mp)
    verdict = "ties" if abs(mp - ml) <= pooled else ("wins" if diff > 0 else "loses")
    verdicts.setdefault(verdict, []).append(f"{name} ({mp:.3g} vs {ml:.3g})")


def probe_section(p, env, stages, img_dir, rel, verdicts) -> list[str]:
    runs = [(s, s.result()) for s in stages if s.kind == "probe" and s.dataset == env
            and not s.id.endswith("/ablations")]
    runs = [(s, r) for s, r in runs if r]
    if not runs:
        return ["Probes: not measured yet."]
    labels = list(p["encoders"]) + list(p["floors"])
    cells: dict = {}  # (kind, target, label, probe) -> values over seeds
    targets = []
    for _, payload in runs:
        for kind in ("single", "pair"):
            for target, per in (payload["results"].get(kind) or {}).items():
                if (kind, target) not in targets:
                    targets.append((kind, target))
                for label, res in per.items():
                    for probe in ("linear", "mlp"):
                        cells.setdefault((kind, target, label, probe), []).append(res[probe]["r"])
    header = ["Encoder", *[t if k == "single" else f"{t} (pair)" for k, t in targets], "mean of single (linear)"]
    rows = []
    for label in labels:
        row = [label]
        for kind, target in targets:
            row.append(f"{fmt(mean_std(cells.get((kind, target, label, 'linear'), [])))} / "
                       f"{fmt(mean_std(cells.get((kind, target, label, 'mlp'), [])))}")
        per_seed = [np.mean([per[label]["linear"]["r"] for per in payload["results"]["single"].values()
                             if label in per]) for _, payload in runs if any(label in per for per in
                                                                             payload["results"]["single"].values())]
        row.append(fmt(mean_std(per_seed)))
        rows.append(row)
    for kind, target in targets:
        for probe in ("linear", "mlp"):
            compare(f"{target} {probe} r", mean_std(cells.get((kind, target, "psg", probe), [])),
                    mean_std(cells.get((kind, target, "lewm", probe), [])), True, verdicts)
    split = runs[0][1]["split"]
    plot = img_dir / f"study_{p['name']}_probes_{env}.png"
    probe_plot(cells, targets, labels, plot, DATASET_NAMES.get(env, env))
    return [f"**Probes (Tables 1-2)**, Pearson r on the {len(split['test_episodes'])} held-out episodes "
            f"(linear / MLP, mean ± std over {len(runs)} seed(s); camera `{runs[0][1]['camera']}`, pair stride "
            f"{runs[0][1]['pair_stride']}; {split['leak_check']}):", "", md_table(header, rows), "",
            f"![probes, {env}]({rel(plot)})"]


def probe_plot(cells, targets, labels, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(targets)), 3.4))
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        stats = [mean_std(cells.get((kind, t, label, "linear"), [])) for kind, t in targets]
        ax.bar(np.arange(len(targets)) + k * width, [np.nan_to_num(m) for m, _, _ in stats], width,
               yerr=[s for _, s, _ in stats], label=label, capsize=2)
    ax.set_xticks(np.arange(len(targets)) + 0.4 - width / 2, [t for _, t in targets], rotation=30, ha="right")
    ax.set_ylabel("linear probe r (held-out)")
    ax.set_ylim(min(0.0, ax.get_ylim()[0]), 1.0)
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def seed_curves(curves: dict) -> dict:
    """label -> per-seed curves over horizons 1..H  ->  line_plot's series: the mean and (with 2+ seeds) the std."""
    return {label: (list(range(1, len(c[0]) + 1)), np.mean(c, 0).tolist(),
                    np.std(c, 0, ddof=1).tolist() if len(c) > 1 else None) for label, c in curves.items()}


def rollout_section(p, env, stages, img_dir, rel, verdicts) -> list[str]:
    runs = [s.result() for s in stages if s.kind == "rollout" and s.dataset == env
            and not s.id.endswith("/ablations")]
    runs = [r for r in runs if r]
    if not runs:
        return ["Rollout: not measured yet."]
    horizons = list(runs[0]["results"][next(iter(runs[0]["results"]))]["mse"])
    rel_err = {}  # (label, h) -> MSE / latent variance over seeds
    curves = {}
    for r in runs:
        for label, res in r["results"].items():
            for h in horizons:
                rel_err.setdefault((label, h), []).append(res["mse"][h] / res["latent_variance"])
            curves.setdefault(label, []).append(np.asarray(res["mse_per_horizon"]) / res["latent_variance"])
    rows = [[label, *[fmt(mean_std(rel_err[(label, h)]), 3) for h in horizons]] for label in p["encoders"]
            if (label, horizons[0]) in rel_err]
    for h in horizons:
        compare(f"rollout error h={h}", mean_std(rel_err.get(("psg", h), [])),
                mean_std(rel_err.get(("lewm", h), [])), False, verdicts)
    plot = img_dir / f"study_{p['name']}_rollout_{env}.png"
    from lerobot_psg.evaluation.report import line_plot

    series = seed_curves(curves)
    plot.parent.mkdir(parents=True, exist_ok=True)
    line_plot(series, "horizon (model steps)", "latent MSE / latent variance", plot,
              f"Open-loop rollout, {DATASET_NAMES.get(env, env)}")
    return [f"**Open-loop rollout error** (latent MSE divided by the encoder's latent variance, so encoders with "
            f"different latent scales compare; horizons in model steps; mean ± std over {len(runs)} seed(s), "
            f"{runs[0]['results'][next(iter(runs[0]['results']))]['num_segments']} segments of the held-out "
            "episodes):", "", md_table(["Encoder", *[f"h={h}" for h in horizons]], rows), "",
            f"![rollout, {env}]({rel(plot)})", *readout_section(p, env, runs, horizons, img_dir, rel, verdicts)]


def readout_section(p, env, runs, horizons, img_dir, rel, verdicts) -> list[str]:
    """The rollout in the state's units: a linear probe, fit on encoded latents of half the held-out episodes,
    reads the state from the predicted latents of the other half (lerobot-psg-rollout's state readout)."""
    runs = [r for r in runs if all("state_readout" in res for res in r["results"].values())]
    if not runs:
        return []
    cells, curves = {}, {}  # (label, h, "predicted" | "encoded") -> r over seeds; label -> predicted curves
    for r in runs:
        for label, res in r["results"].items():
            mean_r = res["state_readout"]["mean_r"]
            for h in horizons:
                for kind in ("predicted", "encoded"):
                    cells.setdefault((label, h, kind), []).append(mean_r[kind][int(h) - 1])
            curves.setdefault(label, []).append(np.asarray(mean_r["predicted"]))
    labels = [label for label in p["encoders"] if label in curves]
    rows = [[label, *[f"{fmt(mean_std(cells[(label, h, 'predicted')]), 3)} / "
                      f"{mean_std(cells[(label, h, 'encoded')])[0]:.3f}" for h in horizons]] for label in labels]
    for h in horizons:
        compare(f"state r read from the rollout, h={h}", mean_std(cells.get(("psg", h, "predicted"), [])),
                mean_std(cells.get(("lewm", h, "predicted"), [])), True, verdicts)
    first = next(iter(runs[0]["results"].values()))["state_readout"]
    plot = img_dir / f"study_{p['name']}_rollout_state_{env}.png"
    from lerobot_psg.evaluation.report import line_plot

    series = seed_curves(curves)
    line_plot(series, "horizon (model steps)", "state r from the predicted latent", plot,
              f"State read from the rollout, {DATASET_NAMES.get(env, env)}")
    return ["", f"**The state read from the rollout** (the same segments in the state's units, which every encoder "
            f"shares: Pearson r, mean over the targets {', '.join(first['targets'])}, of a linear probe fit on the "
            f"encoded latents of {len(first['fit_episodes'])} held-out episodes and read from the predicted latents "
            f"of the other {len(first['scored_episodes'])}, mean ± std over {len(runs)} seed(s) / the same probe on "
            "the encoder's own latents of those frames, what a perfect predictor would give):", "",
            md_table(["Encoder", *[f"h={h}" for h in horizons]], rows), "",
            f"![state read from the rollout, {env}]({rel(plot)})"]


def plan_section(p, env, stages, img_dir, rel, verdicts) -> list[str]:
    runs = [s.result() for s in stages if s.kind == "plan" and s.dataset == env
            and not s.id.endswith(("/ablations", "/oracles", "/cem_lewm"))]
    runs = [r for r in runs if r]
    if not runs:
        return ["Planning with the encoders: not measured yet.", "", *cem_lewm_section(p, env, stages)]
    cfg = runs[0]["config"]
    epochs, fractions = cfg["epochs"].split(","), cfg["data_fractions"].split(",")
    out = []
    gcidm = [r["results"].get("encoders") or {} for r in runs]
    if any(gcidm):
        # The floors (random init, raw pixels) are Table 3's rows too, where the plan stage ran them.
        labels = [label for label in [*p["encoders"], *p["floors"]] if any(label in g for g in gcidm)]
        rnd = [r["results"]["random_policy"]["mean"] for r in runs if r["results"].get("random_policy")]
        success = {(label, frac, e): gcidm_stat(gcidm, label, frac, e, "success")
                   for label in labels for frac in fractions for e in epochs}
        for frac in fractions:
            rows = [[row_name(gcidm, label), *[fmt(success[label, frac, e], 1, 100) for e in epochs]]
                    for label in labels]
            if rnd:
                rows.append(["random policy", *[fmt(mean_std(rnd), 1, 100)] * len(epochs)])
            for e in epochs:
                compare(f"GC-IDM success, {100 * float(frac):g}% data, {e} epochs",
                        gcidm_stat(gcidm, "psg", frac, e, "success"), gcidm_stat(gcidm, "lewm", frac, e, "success"),
                        True, verdicts)
            out += [f"**GC-IDM success rate (%) on {DATASET_NAMES.get(env, env)}, {100 * float(frac):g}% of the "
                    f"training episodes** (Table 3; mean ± std over {len(runs)} world-model seed(s), "
                    f"{len(runs[0]['goal_instances'])} goal instances, max {cfg['max_steps']} env steps, protocol "
                    f"`{cfg.get('protocol', 'full_task')}`):", "",
                    md_table(["Planner epochs", *epochs], rows), ""]
        out += offline_mse_table(gcidm, labels, epochs, fractions, len(runs), verdicts)
        out += goal_check(p, env, stages, success, fractions)
        measured = [m for m, _, n in success.values() if n] + rnd
        if measured and max(measured) == 0:
            out += ["Every GC-IDM planner, and the random policy, reached **0%** of the goals: success sits at the "
                    "floor for every encoder at this scale, so it separates none of them. The held-out action error "
                    "above is the measurement that does.", ""]
        full = str(max(float(f) for f in fractions))
        series = {}
        for label in labels:
            vals = [[np.mean(g[label][full][e]["success"]) for e in epochs] for g in gcidm
                    if label in g and all(g[label][full][e]["success"] for e in epochs)]
            if vals:
                series[label] = ([int(e) for e in epochs], np.mean(vals, 0).tolist(),
                                 np.std(vals, 0, ddof=1).tolist() if len(vals) > 1 else None)
        if series:
            from lerobot_psg.evaluation.report import line_plot

            plot = img_dir / f"study_{p['name']}_plan_{env}.png"
            plot.parent.mkdir(parents=True, exist_ok=True)
            line_plot(series, "planner epochs", "success rate", plot, f"GC-IDM, {100 * float(full):g}% of the demos")
            out += [f"![GC-IDM planning]({rel(plot)})", ""]
    cem = [r["results"].get("cem") or {} for r in runs]
    if any(cem):
        rows = []
        for label in p["encoders"]:
            cells = [c[label] for c in cem if label in c and "success" in c[label]]
            if not cells:
                continue
            succ = mean_std([np.mean(c["success"]) for c in cells])
            ms = mean_std([np.mean(c["ms_per_step"]) for c in cells])
            rows.append([label, fmt(succ, 1, 100), fmt(ms, 0)])
        stat = {lab: mean_std([np.mean(c[lab]["success"]) for c in cem if lab in c and "success" in c[lab]])
                for lab in ("psg", "lewm")}
        compare("CEM success", stat["psg"], stat["lewm"], True, verdicts)
        settings = runs[0]["config"].get("cem", {})
        out += [f"**CEM over each world model's predictor** (LeWM's planner; settings {settings}; mean ± std over "
                f"world-model seeds):", "", md_table(["Encoder", "success (%)", "planning ms per env step"], rows), ""]
        if all(max(c["success"]) == 0 for per in cem for c in per.values() if c.get("success")):
            out += ["CEM, too, reached 0% of the goals with every world model.", ""]
    return out + cem_lewm_section(p, env, stages)


def goal_check(p, env, stages, success: dict, fractions: list[str]) -> list[str]:
    """The preset's planning goal (psg's GC-IDM success at a planner budget, and its lead over lewm) against what was
    measured, beside GC-IDM on the true simulator state at the same budget on the same instances (the oracle stage):
    where psg's latent planner is as good as the true-state one, the planner, not the latent, holds success back."""
    goal = p.get("plan_goal")
    if not goal or goal["dataset"] != env:
        return []
    e, full = str(goal["epochs"]), str(max(float(f) for f in fractions))
    psg, lewm = success.get(("psg", full, e)), success.get(("lewm", full, e))
    if not psg or not psg[2]:
        return []
    oracle = next((s.result() for s in stages if s.id == f"plan/{env}/oracles"), None) or {}
    state = ((oracle.get("results") or {}).get("gcidm_state") or {}).get(str(float(full)), {}).get(e, {})
    lead = (psg[0] - lewm[0]) if lewm and lewm[2] else float("nan")
    met = psg[0] >= goal["success"] and lead >= goal["over_lewm"]
    lines = [f"**Against the goal** ({goal['source']}: psg's GC-IDM at least {100 * goal['success']:g}% at {e} planner "
             f"epochs on all the training episodes, and at least {100 * goal['over_lewm']:g} points above lewm): "
             f"psg {fmt(psg, 1, 100)}, lewm {fmt(lewm, 1, 100)} over {psg[2]} world-model seed(s), a lead of "
             f"{100 * lead:+.1f} points: **{'met' if met else 'not met'}**."]
    if state.get("success"):
        s_mean = float(np.mean(state["success"]))
        floor = ((oracle.get("results") or {}).get("random_policy") or {}).get("mean")
        share = (f"; psg keeps {100 * (psg[0] - floor) / (s_mean - floor):.0f}% of the true-state planner's gain "
                 f"over the random floor ({100 * floor:.1f}%)") if floor is not None and s_mean > floor else ""
        cause = (f"the goal's {100 * goal['success']:g}% lies above what even the true state gives this planner at "
                 f"{e} epochs, so the planner's training budget holds success back before the latent does"
                 if s_mean < goal["success"] else
                 f"the true state gives this planner the goal, so the latent holds success back")
        lines.append(f"GC-IDM on the true simulator state (qpos and qvel in place of a latent, the oracle table "
                     f"above) reaches {100 * s_mean:.1f}% at {e} epochs on the same instances{share}: {cause}.")
    return [" ".join(lines), ""]


def cem_lewm_section(p, env, stages) -> list[str]:
    """LeWM's CEM settings beside the preset's cheaper ones, for the world models of one seed: success and planning
    ms per env step of each (the cheaper setting's cells from that seed's plan stage)."""
    cem = p.get("cem_lewm")
    if not cem or cem["dataset"] != env:
        return []
    stage_id = f"plan/{env}/cem_lewm"
    lewm = next((s for s in stages if s.id == stage_id), None)
    result = lewm.result() if lewm else None
    if not result:
        return [f"CEM at LeWM's own settings: not measured yet (stage `{stage_id}`).", ""]
    cheap_stage = next((s for s in stages if s.id == f"plan/{env}/s{cem['seed']}"), None)
    cheap = ((cheap_stage.result() if cheap_stage else None) or {}).get("results", {}).get("cem") or {}

    def cells(res: dict, label: str) -> list[str]:
        c = res.get(label) or {}
        if "success" not in c:
            return ["", ""]
        return [f"{100 * np.mean(c['success']):.1f}", f"{np.mean(c['ms_per_step']):.0f}"]

    def described(r: dict | None) -> str:
        c = (r or {}).get("config", {}).get("cem", {})
        return (f"{c.get('samples')} samples, {c.get('elites')} elites, {c.get('iterations')} iterations, horizon "
                f"{c.get('horizon')}, receding horizon {c.get('receding_horizon')}") if c else "not run"

    n = len(result.get("goal_instances", []))
    rows = [[label, *cells(result["results"].get("cem") or {}, label), *cells(cheap, label)]
            for label in cem["encoders"]]
    return [f"**CEM at LeWM's own settings** ({described(result)}; {n} goal instances, world-model seed "
            f"{cem['seed']}) beside the cheaper setting above ({described(cheap_stage.result() if cheap_stage else None)};"
            f" its instances). Planning time is wall time per env step on this machine:", "",
            md_table(["Encoder", "LeWM's CEM: success (%)", "ms per env step", "cheaper CEM: success (%)",
                      "ms per env step"], rows), ""]


def oracle_section(p, stages) -> list[str]:
    """The harness check: lerobot-psg-plan's own table of the oracles beside the floor, from the oracle stage's
    record, with the protocol it ran."""
    from types import SimpleNamespace

    from lerobot_psg.evaluation.plan_cli import oracles_table, protocol_line

    env = p["oracles"]["dataset"]
    stage = next(s for s in stages if s.id == f"plan/{env}/oracles")
    result = stage.result()
    if not result:
        return [f"Not measured yet (stage `{stage.id}`)."]
    cfg = SimpleNamespace(**result["config"])
    facts = result["protocol"]
    epochs, fractions, seeds = (cfg.epochs.split(","), cfg.data_fractions.split(","),
                                [int(x) for x in cfg.seeds.split(",")])
    split = result["split"]
    return [f"{DATASET_NAMES.get(env, env)}: {len(split['train_episodes']) + len(split['test_episodes'])} expert "
            f"task demos, the instances drawn from the {len(split['test_episodes'])} held out; {facts['instances']} "
            f"goal instances, at most {facts['max_steps']} env steps each." + protocol_line("ogbench_cube", cfg, facts),
            "", oracles_table(result["results"], [int(e) for e in epochs], [float(f) for f in fractions], seeds, cfg)]


def gcidm_stat(gcidm: list[dict], label: str, frac: str, epochs: str, metric: str) -> tuple[float, float, int]:
    """One GC-IDM cell's `metric` (success, offline_mse), each world-model seed's planner seeds averaged: mean ± std
    over the world-model seeds that have it."""
    cells = [g[label][str(float(frac))][epochs].get(metric) for g in gcidm if label in g]
    return mean_std([np.mean(c) for c in cells if c])


def row_name(gcidm: list[dict], label: str) -> str:
    """A GC-IDM table's row name, saying so where fewer stages than the table's seeds measured it (a stage run with
    fewer encoders or floors than the others)."""
    n = sum(label in g for g in gcidm)
    return label if n == len(gcidm) else f"{label} ({n} of {len(gcidm)} seeds)"


def offline_mse_table(gcidm: list[dict], labels: list[str], epochs: list[str], fractions: list[str], n_runs: int,
                      verdicts: dict) -> list[str]:
    """The GC-IDM planners' action error on the held-out episodes (hindsight goals, normalized actions): offline,
    it reads how well each encoder's latents determine the action to a goal, also where closed-loop success is 0."""
    if not labels:
        return []
    rows = [[row_name(gcidm, label), *[fmt(gcidm_stat(gcidm, label, frac, e, "offline_mse"), 3)
                                       for frac in fractions for e in epochs]] for label in labels]
    if {"psg", "lewm"} <= set(labels):
        for frac in fractions:
            for e in epochs:
                compare(f"GC-IDM held-out action MSE, {100 * float(frac):g}% data, {e} epochs",
                        gcidm_stat(gcidm, "psg", frac, e, "offline_mse"),
                        gcidm_stat(gcidm, "lewm", frac, e, "offline_mse"), False, verdicts)
    header = ["Encoder", *[f"{100 * float(f):g}% data, {e} epochs" for f in fractions for e in epochs]]
    return [f"**GC-IDM held-out action MSE** (lower is better; the planner's action for a hindsight goal from the "
            f"same held-out episode, normalized units; mean ± std over {n_runs} world-model seed(s)):", "",
            md_table(header, rows), ""]


def ablation_section(p, stages, rel) -> list[str]:
    env = p["ablation_dataset"]
    probe = next((s.result() for s in stages if s.id == f"probe/{env}/ablations"), None)
    rollout = next((s.result() for s in stages if s.id == f"rollout/{env}/ablations"), None)
    plan = next((s.result() for s in stages if s.id == f"plan/{env}/ablations"), None)
    gcidm = (plan or {}).get("results", {}).get("encoders") or {}
    if gcidm:  # the cell of the most planner epochs on all the training episodes
        full = str(max(float(f) for f in plan["config"]["data_fractions"].split(",")))
        most = str(max(int(e) for e in plan["config"]["epochs"].split(",")))
    if not probe and not rollout:
        return ["Ablations: not measured yet."]
    labels = ["psg", "lewm", *p["ablations"]]
    horizons = list(next(iter(rollout["results"].values()))["mse"]) if rollout else []
    # The state read from the rollout at its farthest horizon, where the ablations' predictors differ most.
    readout_h = horizons[-1] if rollout and any("state_readout" in r for r in rollout["results"].values()) else None
    rows = []
    for label in labels:
        row = [label]
        if probe:  # Table 5's two probe columns, state (single latents) and transition (pairs), and the MLP's
            for kind, probe_kind in (("single", "linear"), ("single", "mlp"), ("pair", "linear")):
                vals = [per[label][probe_kind]["r"] for per in probe["results"][kind].values() if label in per]
                row.append(f"{np.mean(vals):.2f}" if vals else "-")
        if rollout and label in rollout["results"]:
            res = rollout["results"][label]
            row += [f"{res['mse'][h] / res['latent_variance']:.3f}" for h in horizons]
            if readout_h:
                row.append(f"{res['state_readout']['mean_r']['predicted'][int(readout_h) - 1]:.2f}"
                           if "state_readout" in res else "-")
        elif rollout:
            row += ["-"] * (len(horizons) + bool(readout_h))
        if gcidm:
            cell = gcidm.get(label, {}).get(full, {}).get(most, {})
            row.append(f"{100 * np.mean(cell['success']):.1f}" if cell.get("success") else "-")
        rows.append(row)
    header = ["Variant", *(["state: mean single-target r, linear", "state: mean single-target r, MLP",
                            "transition: mean pair-target r, linear"] if probe else []),
              *[f"rollout h={h}" for h in horizons], *([f"state r from the rollout, h={readout_h}"] if readout_h else []),
              *([f"GC-IDM success (%), {most} epochs, {100 * float(full):g}% data"] if gcidm else [])]
    descriptions = []
    for v in p["ablations"]:
        d = read_json(REPO / "configs" / "variants" / f"{v}.json") or {}
        descriptions.append(f"`{v}`: {d.get('description', '')}")
    return [f"**Ablations (Table 5)**, {DATASET_NAMES.get(env, env)}, seed {p['seeds'][0]} (psg and lewm of the "
            "same seed for reference; rollout error as above, MSE / latent variance; the state read from the rollout "
            "as above):", "", md_table(header, rows), "",
            *[f"- {d}" for d in descriptions]]


def share_section(p, stages, logs) -> list[str]:
    rows = []
    for s in stages:
        if s.kind != "pretrain" or not s.finished():
            continue
        terms = (s.record() or {}).get("loss_terms") or loss_terms(s, logs)
        share = (terms or {}).get("share", {}).get("dynamic")
        if share is None:
            continue
        rows.append((s.dataset, s.variant, share))
    if not rows:
        return ["Transition term's share: no finished run with a transition term yet."]
    table = []
    for env, variant in dict.fromkeys((e, v) for e, v, _ in rows):
        shares = [sh for e, v, sh in rows if (e, v) == (env, variant)]
        table.append([env, variant, str(len(shares)), fmt(mean_std([x["final"] for x in shares]), 3),
                      fmt(mean_std([x["mean"] for x in shares]), 3)])
    return ["**The transition term's weighted share of the loss** (0.1 * L_dynamic / total loss, from the "
            "pretraining's logged terms; `final`: its last logging window, `mean`: over all windows; mean ± std over "
            "seeds):", "", md_table(["Dataset", "variant", "runs", "final", "mean over the run"], table)]


def md_table(header: list[str], rows: list[list[str]]) -> str:
    from lerobot_psg.evaluation.report import markdown_table

    return markdown_table(header, rows)


def stage_seconds(log: list[dict]) -> tuple[dict, dict]:
    """Per stage, the seconds of every run (stopped ones included: the study's cost) and the seconds of each run
    that finished it, its stopped and resumed parts summed. A stage finishes more than once when a new machine,
    without the old one's outputs, makes again what a later stage reads."""
    seconds, runs, since_last_run = {}, {}, {}
    for entry in log:
        if entry["status"] in ("ran", "resumed", "interrupted"):  # interrupted: the time a stopped run had
            stage, t = entry["stage"], entry.get("seconds", 0.0)
            seconds[stage] = seconds.get(stage, 0.0) + t
            since_last_run[stage] = since_last_run.get(stage, 0.0) + t
            if entry["status"] != "interrupted":
                runs.setdefault(stage, []).append(since_last_run.pop(stage))
    return seconds, runs


def report(a, stages: list) -> Path:
    p = {**PRESETS[a.preset], "name": a.preset}
    adopt_logs(a.out, a.records)
    invocations = read_invocations(a.records)
    if not invocations:
        raise SystemExit(f"no study recorded in {a.records} (no invocations.jsonl): run `python benchmarks/study.py "
                         f"--preset {a.preset} --out {a.out} --records {a.records}` first")
    results_md = a.results_md or (RESULTS_MD if a.preset in REPORT_IN_DOCS else a.out / "results.md")
    img_dir = a.img_dir or (results_md.parent / "img" if a.preset in REPORT_IN_DOCS else a.out / "img")

    def rel(path: Path) -> str:
        return os.path.relpath(path, results_md.parent)

    finished = [s for s in stages if s.finished()]
    log = read_stage_log(a.records)
    seconds, runs = stage_seconds(log)

    def stage_time(s) -> str:  # a stopped stage's time so far must not read as a finished stage's
        if s.id not in seconds:
            return ""
        if s not in finished:
            return f" ({seconds[s.id] / 60:.1f} min so far, not finished)"
        if s.id not in runs:  # finished, but no run of it logged its end (only stopped parts)
            return f" ({seconds[s.id] / 60:.1f} min)"
        made = runs[s.id]
        return f" ({made[-1] / 60:.1f} min" + (
            f"; made {len(made)} times, {seconds[s.id] / 60:.1f} min in all)" if len(made) > 1 else ")")

    commits = sorted({i["commit"] for i in invocations})
    loads = [i["machine"].get("load_average_1min") for i in invocations]
    datasets = ", ".join(f"{DATASET_NAMES.get(env, env)} ({recorded_episodes(a.out / 'data' / env, d['episodes'], a.records / 'data' / f'{env}.json')} "
                         "episodes)" for env, d in p["datasets"].items())
    body = [f"{generated_by(f'python benchmarks/study.py --preset {a.preset} --report')} "
            f"from the study's records in `{shown(a.records)}` (its outputs under "
            f"`{shown(a.out)}`). Preset `{a.preset}`: "
            f"{p['description']}. {len(finished)} of {len(stages)} stages finished, over {len(invocations)} "
            f"invocation(s) at commit(s) {', '.join(commits)}; stage wall time so far "
            f"{sum(seconds.values()) / 3600:.1f} h, stopped runs' time included (1-minute load average at the "
            f"invocations' start: {loads}).", "",
            machines_line([i["machine"] for i in invocations]), "",
            f"Data: {datasets}; {100 * p['eval_split']:g}% of the "
            "episodes held out of pretraining (LeRobot's `--dataset.eval_split`: the last ones), and every evaluation "
            "tests on exactly those (each command reads the checkpoints' `train_config.json`). Pretraining: "
            f"{p['steps']} steps, `{' '.join(p['pretrain'])}`, precision {p['precision']}; seeds {p['seeds']}.", ""]
    verdicts_by_env: dict[str, dict] = {}
    for env in p["datasets"]:
        verdicts = verdicts_by_env.setdefault(env, {})
        evals = dataset_evals(p, env)
        body += [f"### {DATASET_NAMES.get(env, env)}", ""]
        if "probe" in evals:
            body += [*probe_section(p, env, stages, img_dir, rel, verdicts), ""]
        if "rollout" in evals:
            body += [*rollout_section(p, env, stages, img_dir, rel, verdicts), ""]
        if p.get("oracles") and p["oracles"]["dataset"] == env:  # what the harness allows, before the planners
            body += ["#### Planning: the oracles and the floor", "", *oracle_section(p, stages), ""]
        if "plan" in evals:
            body += plan_section(p, env, stages, img_dir, rel, verdicts)
    body += ["### Ablations and the transition term", "", *ablation_section(p, stages, rel), "",
             *share_section(p, stages, a.out / "logs"), "", "### Where psg wins, ties or loses against lewm", "",
             "Per metric, psg's mean against lewm's (higher r and success, lower rollout error, are better); a tie "
             "is a difference within the pooled std of the two over seeds (std with n - 1; a metric with fewer "
             "than two seeds a side gets no verdict).", ""]
    for env, verdicts in verdicts_by_env.items():
        if not verdicts:
            body.append(f"- {DATASET_NAMES.get(env, env)}: nothing to compare yet.")
            continue
        parts = [f"psg {v} on {len(verdicts[v])}: {'; '.join(verdicts[v])}" for v in ("wins", "ties", "loses")
                 if verdicts.get(v)]
        if verdicts.get(NO_VERDICT):
            parts.append(f"{len(verdicts[NO_VERDICT])} metric(s) measured with one seed only: no verdict")
        body.append(f"- {DATASET_NAMES.get(env, env)}: " + ". ".join(parts) + ".")
    body += ["", "### Commands", "", "```bash", f"python benchmarks/study.py --preset {a.preset} --out {a.out}",
             f"python benchmarks/study.py --preset {a.preset} --out {a.out} --report", "```", "",
             f"<details><summary>The {len(stages)} stage commands (exact, in order; "
             f"each one's log is under `{a.out / 'logs'}`)</summary>", "", "```bash",
             *[f"# {s.id}{stage_time(s)}\n{s.shell()}" for s in stages], "```", "", "</details>"]
    write_section(f"study_{a.preset}", f"Reproduction study (issue 10), {a.preset} preset", "\n".join(body),
                  results_md)
    print(f"[study] wrote the study_{a.preset} section of {results_md} and its plots under {img_dir}")
    return results_md
