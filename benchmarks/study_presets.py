"""benchmarks/study.py's presets, as data: per preset its datasets, seeds, encoders and ablations, and each stage
kind's flags (the recording's, lerobot-train's, the evaluation CLIs'), with the reasons for each number. study.py
builds its stages from them (build_stages) and runs them; nothing here runs anything.
"""

# About 20 minutes a run on the idle 2-core machine: docs/scaling.md measured this recipe end to end at 0.38 s per
# step with two loader workers (3000 steps: 19 min). Twice the 1500 steps of sections 7-8, because psg and lewm tied
# on held-out probes after 1000 steps and an independent run separated them only after 2000 (measured lessons).
CPU_PRETRAIN_STEPS = 3000

# Planning as LeWM and the paper measure it: 100 expert task demos (OGBench's scripted expert, 120 steps each; LeWM
# trains on cube_single_expert) and LeWM's replay protocol on 200 instances, the paper's number (lerobot-psg-plan's
# defaults under --protocol=replay: goal 25 steps ahead, a 50-step budget, OGBench's 4 cm criterion).
REPLAY_PLAN = ["--env=ogbench_cube", "--protocol=replay", "--num_eval_episodes=200"]
# The oracles, before any encoder is pretrained: on the episodes --dataset.eval_split will hold out of the
# pretraining (--held_out_last; per task, as LeRobot splits), so on the instances the latent planners are tested on.
ORACLES = {"dataset": "ogbench_cube_task",
           "plan": [*REPLAY_PLAN, "--epochs=5,25", "--data_fractions=1.0", "--seeds=0,1,2"]}

# LeWM's CEM as its eval config runs it (lerobot-psg-plan's CEM defaults: 300 samples, 30 elites, 30 iterations,
# horizon 5; and LeWM's receding horizon 5, where the CLI re-plans after every chunk by default), beside the cheaper
# setting a preset's "cem" flags give: its success and planning time per env step with one seed's psg and lewm world
# models, on 50 replay instances (LeWM's eval count) of the same held-out demos.
CEM_LEWM = {"dataset": "ogbench_cube_task", "seed": 0, "encoders": ["psg", "lewm"],
            "plan": ["--env=ogbench_cube", "--protocol=replay", "--num_eval_episodes=50", "--planners=cem",
                     "--cem.receding_horizon=5", "--seeds=0"]}

# Issue 31's goal for Table 3, which the report checks the measured cells against (the paper: 95.0 vs 80.7).
PLAN_GOAL = {"dataset": "ogbench_cube_task", "epochs": 5, "success": 0.90, "over_lewm": 0.10,
             "source": "issue 31, after the paper's Table 3 (95.0 vs 80.7)"}

PRESETS: dict[str, dict] = {
    "cpu": {
        "description": "fits the 2-core CPU: section 7's pretraining recipe, each pretraining run about 20 minutes",
        "device": "cpu",
        "datasets": {
            "aloha_transfer_cube": {"episodes": 300, "record": ["--image_size=72x96", "--cameras=top", "--randomize",
                                                                "--env_state"]},
            "ogbench_cube": {"episodes": 300, "record": ["--image_size=64"]},  # object pose always recorded
            # planning only (no probes, no rollouts): the encoders pretrained on it, then GC-IDM and CEM on them
            "ogbench_cube_task": {"episodes": 100, "record": ["--image_size=64"], "evals": ["plan"]},
        },
        "record": ["--num_workers=2"],
        "eval_split": 0.2,
        "seeds": [0, 1, 2],
        "encoders": ["psg", "lewm", "action_idm"],
        "ablations": ["adjacent", "endpoint", "no_state", "no_transition"],
        "ablation_dataset": "ogbench_cube",
        "ablation_evals": ["probe", "rollout"],  # their planning is left to the gpu preset (CPU time)
        "steps": CPU_PRETRAIN_STEPS,
        "pretrain": ["--policy.model_size=cpu", "--policy.frameskip=5", "--policy.optimizer_lr=5e-4",
                     "--policy.scheduler_warmup_steps=100", "--policy.sigreg_num_proj=256", "--batch_size=16",
                     "--num_workers=2", "--log_freq=100", "--save_freq=250"],
        "precision": "float32 (CPU)",
        "floors": ["random:cpu", "pixels:16"],
        # Probes fit on the last 60 pretraining episodes and test on the 60 held-out ones (as in section 7): every
        # probe stage encodes 120 episodes instead of 300.
        "probe_fit_episodes": 60,
        "probe": ["--mlp_steps=2000"],
        "rollout": ["--num_segments=512", "--horizons=1,2,5,10,20,30", "--state_targets=auto"],
        "plan": {  # per dataset: its lerobot-psg-plan flags
            # the whole task from a random arm pose (the hard setting, on play data)
            "ogbench_cube": ["--env=ogbench_cube", "--epochs=5,25", "--data_fractions=0.25,1.0",
                             "--num_eval_episodes=20", "--max_steps=200", "--protocol=full_task"],
            "ogbench_cube_task": [*REPLAY_PLAN, "--epochs=5,25", "--data_fractions=0.25,1.0"],
        },
        "plan_floors": ["ogbench_cube_task"],  # datasets whose planning also runs on the floors (random, pixels)
        "plan_seeds": [0],  # planner seeds per world-model seed; the spread reported is over world-model seeds
        # The harness check before any latent planner: OGBench's scripted expert, the demonstrations' own actions,
        # GC-IDM on the true simulator state and the random floor.
        "oracles": ORACLES,
        # LeWM's CEM (300 samples, 30 elites, 30 iterations) costs about 9x this per env decision on 2 cores.
        "cem": ["--cem.samples=100", "--cem.elites=10", "--cem.iterations=10"],
        # LeWM's CEM itself, measured beside that cheaper setting: CEM_LEWM's stage.
        "cem_lewm": CEM_LEWM,
        # World-model seeds whose replay plan stage runs CEM beside GC-IDM (Table 3 is GC-IDM's). Seed 0's stage
        # took 7560 s (2026-12-24, beside another job), about two thirds of it CEM's: 176-211 ms per env step
        # against GC-IDM's 2-4 ms, over 200 instances of up to 50 steps for each of 3 world models. CEM on seed 0
        # (and cem_lewm's stage) measures it beside GC-IDM on the same instances; seeds 1 and 2 plan with GC-IDM
        # alone, so each of their plan stages fits a sitting beside its pretraining runs.
        "cem_seeds": {"ogbench_cube_task": [0]},
        "plan_goal": PLAN_GOAL,
        # Seconds per stage, for the dry run's estimate: pretrain is docs/scaling.md's step time; data is section 7's
        # recording rate (200 demos in 742 s, 2 workers) and a 3-episode OGBench timing here (6.6 s per episode,
        # 1 worker); the evaluations are seed 0's own stages (stage_log.jsonl of 2026-12-15: probes 653-811 s,
        # rollouts 79-91 s, plan 4599 s). --hours reads the stage log's own times where it has them.
        "estimate_s": {"data": 1300, "pretrain": 1140, "probe": 900, "rollout": 300, "plan": 4600},
    },
    "gpu": {
        "description": "LeWM scale on one GPU: 224 px ViT-tiny (model_size=lewm), batch 128, LeWM's optimizer",
        "device": "cuda",
        "datasets": {
            "aloha_transfer_cube": {"episodes": 300, "record": ["--image_size=224", "--cameras=top", "--randomize",
                                                                "--env_state"]},
            "ogbench_cube": {"episodes": 300, "record": ["--image_size=224"]},
            "ogbench_cube_task": {"episodes": 100, "record": ["--image_size=224"], "evals": ["plan"]},
        },
        "record": ["--num_workers=8"],
        "eval_split": 0.2,
        "seeds": [0, 1, 2],
        "encoders": ["psg", "lewm", "action_idm"],
        "ablations": ["adjacent", "endpoint", "no_state", "no_transition"],
        "ablation_dataset": "ogbench_cube",
        "ablation_evals": ["probe", "rollout", "plan"],
        "steps": 10000,  # not timed: no GPU was lent to the session that wrote this preset
        # Optimizer and schedule: psg_world_model's defaults, which are LeWM's (AdamW 5e-5, warmup 1000, cosine).
        "pretrain": ["--policy.model_size=lewm", "--policy.frameskip=5", "--batch_size=128", "--num_workers=8",
                     "--log_freq=100", "--save_freq=1000"],
        # Not bf16: psg_world_model has no `dtype` field, so lerobot-train runs it in float32, and its
        # --policy.use_amp=true autocasts to torch's CUDA default, float16, not bf16. (The plain-PyTorch
        # benchmarks/pretrain_throughput.py --dtype bf16 does run the model in bf16.)
        "precision": "float32 (bf16 is not reachable through lerobot-train for psg_world_model; see the preset)",
        "floors": ["random:lewm", "pixels:16"],
        "probe_fit_episodes": None,
        "probe": ["--mlp_steps=2000", "--device=cuda"],
        "rollout": ["--num_segments=512", "--horizons=1,2,5,10,20,30", "--state_targets=auto", "--device=cuda"],
        "plan": {
            "ogbench_cube": ["--env=ogbench_cube", "--epochs=5,10,25,100", "--data_fractions=0.05,0.25,0.5,1.0",
                             "--num_eval_episodes=50", "--max_steps=200", "--protocol=full_task", "--device=cuda"],
            "ogbench_cube_task": [*REPLAY_PLAN, "--epochs=5,25,100", "--data_fractions=0.25,0.5,1.0",
                                  "--device=cuda"],
        },
        "plan_floors": ["ogbench_cube_task"],
        "plan_seeds": [0, 1, 2],
        "oracles": ORACLES,  # the same check as the cpu preset's: it reads the sim state, not the images
        "plan_goal": PLAN_GOAL,
        "cem": [],  # LeWM's own settings (the CLI's defaults)
        "estimate_s": {"data": 900, "pretrain": 3600, "probe": 600, "rollout": 120, "plan": 3600},  # guesses
    },
    "smoke": {
        "description": "the whole pipeline on tiny settings (4 short episodes, 4 steps, one seed): it proves the "
                       "stages run, nothing about the methods",
        "device": "cpu",
        "datasets": {
            "aloha_transfer_cube": {"episodes": 4, "record": ["--image_size=32", "--cameras=top", "--randomize",
                                                              "--env_state", "--episode_length=40",
                                                              "--keep_failed"]},
            "ogbench_cube": {"episodes": 4, "record": ["--image_size=32", "--episode_length=40", "--keep_failed"]},
            # two episodes of each of its 5 tasks: LeRobot's eval_split holds out per task
            "ogbench_cube_task": {"episodes": 10, "record": ["--image_size=32", "--episode_length=40",
                                                             "--keep_failed"], "evals": ["plan"]},
        },
        "record": ["--num_workers=1"],
        "eval_split": 0.25,  # 1 of the 4 episodes
        "seeds": [0],
        "encoders": ["psg", "lewm", "action_idm"],
        "ablations": ["adjacent", "endpoint", "no_state", "no_transition"],
        "ablation_dataset": "ogbench_cube",
        "ablation_evals": ["probe", "rollout"],
        "steps": 4,
        "pretrain": ["--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
                     "--batch_size=4", "--num_workers=0", "--log_freq=2", "--save_freq=2"],
        "precision": "float32 (CPU)",
        "floors": ["random:tiny", "pixels:8"],
        "probe_fit_episodes": None,
        "probe": ["--mlp_steps=20"],
        "rollout": ["--num_segments=8", "--horizons=1,2", "--state_targets=auto"],
        "plan": {
            "ogbench_cube": ["--env=ogbench_cube", "--epochs=1", "--data_fractions=1.0", "--num_eval_episodes=2",
                             "--max_steps=10", "--planner.hidden=16"],
            "ogbench_cube_task": ["--env=ogbench_cube", "--protocol=replay", "--goal_offset=5",
                                  "--num_eval_episodes=2", "--epochs=1", "--data_fractions=1.0",
                                  "--planner.hidden=16"],
        },
        "plan_floors": ["ogbench_cube_task"],
        "plan_seeds": [0],
        "oracles": {"dataset": "ogbench_cube_task",
                    "plan": ["--env=ogbench_cube", "--protocol=replay", "--goal_offset=5", "--num_eval_episodes=2",
                             "--epochs=1", "--data_fractions=1.0", "--seeds=0", "--planner.hidden=16"]},
        "cem": ["--cem.samples=8", "--cem.elites=2", "--cem.iterations=1", "--cem.horizon=2"],
        "estimate_s": {"data": 20, "pretrain": 20, "probe": 30, "rollout": 25, "plan": 30},
    },
}

DATASET_NAMES = {"aloha_transfer_cube": "ALOHA transfer cube", "ogbench_cube": "OGBench cube (play)",
                 "ogbench_cube_task": "OGBench cube (expert task demos)"}

# Where each preset's report goes: the smoke run proves nothing, so its section stays beside its outputs.
REPORT_IN_DOCS = ("cpu", "gpu")


def dataset_evals(p: dict, env: str) -> list[str]:
    """The evaluations a dataset of preset `p` gets, in order: its own "evals" list, else probes and rollouts, and
    planning where the preset plans on it."""
    default = ["probe", "rollout", *(["plan"] if env in p["plan"] else [])]
    return p["datasets"][env].get("evals", default)
