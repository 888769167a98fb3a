"""CEM over the world model's predictor: it finds actions that reach a goal the predictor itself produced, beats
random shooting on the same budget, refuses bad settings, and runs beside GC-IDM in lerobot-psg-plan."""

import json
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_psg.evaluation.cem import CEMPlanner, CEMSettings
from lerobot_psg.evaluation.closed_loop import CEMPolicy
from lerobot_psg.world_model import SIZE_PRESETS, WorldModelConfig
from lerobot_psg.world_model.model import WorldModel
from lerobot_psg.evaluation.planar_arm_data import record_planar_arm_dataset
from conftest import cli


class LinearWorldModel:
    """z_{t+1} = z_t + a_t B: the goal of a known action sequence is known in closed form."""

    def __init__(self, chunk: int, dim: int, seed: int = 0):
        self.B = torch.randn(chunk, dim, generator=torch.Generator().manual_seed(seed))
        self.cfg = SimpleNamespace(context_frames=3)

    def rollout(self, latents, actions):
        h = actions.shape[1] - latents.shape[1] + 1
        steps = torch.cumsum(actions[:, -h:] @ self.B, dim=1)
        return latents[:, -1:] + steps


def tiny_world_model(seed: int) -> WorldModel:
    """The real predictor at the tiny size, with its AdaLN-zero modulation randomized: at initialization it is zero,
    so actions would not change any prediction and there would be nothing to plan."""
    torch.manual_seed(seed)
    cfg = WorldModelConfig(**SIZE_PRESETS["tiny"], action_dim=2, frameskip=2, state_dim=2, joint_dim=2,
                           sigreg_num_proj=16)
    model = WorldModel(cfg)
    for name, p in model.predictor.named_parameters():
        if "modulation" in name:
            torch.nn.init.normal_(p, std=0.3)
    return model.eval()


def random_shooting_cost(planner: CEMPlanner, context, context_actions, goal, budget: int, seed: int) -> float:
    """The best of `budget` sequences drawn from CEM's initial Gaussian: what CEM must beat with the same number of
    rollouts."""
    cfg = planner.settings
    chunk = planner.init_std.shape[0]
    g = torch.Generator().manual_seed(seed)
    plans = planner.init_std * torch.randn(budget, cfg.horizon, chunk, generator=g)
    with torch.no_grad():
        return float(planner.cost(context, context_actions, goal, planner._clip(plans)).min())


@pytest.mark.parametrize("model_kind", ["linear", "tiny_world_model"])
@pytest.mark.parametrize("seed", [0, 1])
def test_cem_reaches_a_goal_the_predictor_produced(model_kind, seed):
    horizon, chunk = 3, 4
    if model_kind == "linear":
        model, dim = LinearWorldModel(chunk, 6, seed), 6
    else:
        model = tiny_world_model(seed)
        dim = model.cfg.embed_dim
    g = torch.Generator().manual_seed(100 + seed)
    context = torch.randn(2, dim, generator=g)  # two observed latents and the chunk executed between them
    context_actions = torch.randn(1, chunk, generator=g)
    target = torch.randn(horizon, chunk, generator=g)  # the known plan, inside CEM's initial spread
    with torch.no_grad():
        goal = model.rollout(context[None], torch.cat([context_actions, target])[None])[0, -1]
    settings = CEMSettings(horizon=horizon, samples=64, elites=8, iterations=12, receding_horizon=horizon)
    planner = CEMPlanner(model, settings, action_std=np.ones(chunk), seed=seed)
    plan = planner.plan(context, context_actions, goal)  # receding_horizon = horizon: the whole refit mean
    assert plan.shape == (horizon, chunk)
    with torch.no_grad():
        found = float(planner.cost(context, context_actions, goal, plan[None])[0])
        start = float(planner.cost(context, context_actions, goal, torch.zeros(1, horizon, chunk))[0])
    costs = planner.costs
    assert len(costs) == settings.iterations
    assert costs[-1] < 0.2 * costs[0], costs  # the elites' best cost falls over the iterations
    assert found < 0.1 * start, (found, start)  # far nearer the goal than the initial (zero) mean plan
    shooting = random_shooting_cost(planner, context, context_actions, goal, settings.samples * settings.iterations,
                                    seed)
    assert found < 0.5 * shooting, (found, shooting)


def test_cem_warm_starts_with_the_unexecuted_rest_of_its_plan():
    model = LinearWorldModel(2, 3)
    planner = CEMPlanner(model, CEMSettings(horizon=4, samples=16, elites=4, iterations=2, receding_horizon=1),
                         action_std=np.ones(2), low=-np.ones(2), high=np.ones(2))
    first = planner.plan(torch.zeros(1, 3), torch.zeros(0, 2), torch.ones(3))
    assert first.shape == (1, 2) and (first.abs() <= 1).all()  # clipped to the demonstrations' range
    warm = planner.warm
    assert warm.shape == (4, 2) and torch.equal(warm[-1], torch.zeros(2))
    planner.reset()
    assert planner.warm is None


@pytest.mark.parametrize("kwargs,needle", [
    (dict(horizon=0), "plan at least 1 model step"),
    (dict(samples=10, elites=20), "lower --cem.elites or raise --cem.samples"),
    (dict(elites=1), "keep at least 2"),
    (dict(iterations=0), "at least 1 iteration"),
    (dict(init_std=0.0), "must be positive"),
    (dict(horizon=3, receding_horizon=4), "between 1 and --cem.horizon=3"),
    (dict(receding_horizon=2, history=3), "use --cem.receding_horizon=1 or --cem.history=1"),
])
def test_bad_cem_settings_say_how_to_fix_them(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        CEMSettings(**kwargs).validate()


def test_cem_history_defaults_to_the_predictors_context_and_cannot_exceed_it():
    assert CEMSettings().resolved_history(3) == 3
    assert CEMSettings(receding_horizon=5).resolved_history(3) == 1
    with pytest.raises(ValueError, match="context of 3 frames"):
        CEMSettings(history=4).resolved_history(3)


class RecordingModel(LinearWorldModel):
    def rollout(self, latents, actions):
        self.seen = (latents[0].clone(), actions[0, : latents.shape[1] - 1].clone())
        return super().rollout(latents, actions)


def test_cem_policy_feeds_the_predictor_its_observed_history():
    """Latents one model step apart and the chunks executed between them, at most `history` of them."""
    model = RecordingModel(4, 3)  # chunk of frameskip 2 x 2-dim actions
    encoder = SimpleNamespace(embed=lambda images: images.float().flatten(1)[:, :3])
    planner = CEMPlanner(model, CEMSettings(horizon=2, samples=8, elites=2, iterations=1), action_std=np.ones(4))
    policy = CEMPolicy(encoder, planner, mean=np.zeros(2), std=np.ones(2), history=3)
    policy.start(np.zeros((1, 3, 3), np.uint8))
    executed = []
    for k in range(5):
        image = np.full((1, 3, 3), k, np.uint8)
        actions = policy(image)
        assert actions.shape == (2, 2)  # one chunk: frameskip env actions
        latents, chunks = model.seen
        assert len(latents) == min(k + 1, 3) and len(chunks) == len(latents) - 1
        assert torch.equal(latents[-1], torch.full((3,), float(k)))
        if chunks.numel():
            torch.testing.assert_close(chunks, torch.as_tensor(np.array(executed[-len(chunks):]), dtype=torch.float32))
        executed.append(actions.reshape(-1))  # mean 0, std 1: raw = normalized


# --- lerobot-psg-plan --planners=gcidm,cem on tiny data --------------------------------------------------------------
@pytest.fixture(scope="module")
def planar(tmp_path_factory):
    """Goal-directed planar-arm demos and untrained psg / lewm checkpoints written in process (lerobot-train's
    layout), so the CLI test spends its time in the command, not in pretraining."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    tmp = tmp_path_factory.mktemp("plan_cem")
    record_planar_arm_dataset(tmp / "ds", num_episodes=8, length=30, hw=(24, 32), seed=0)
    meta = LeRobotDatasetMetadata("local/planar_arm_goals", root=tmp / "ds")
    for variant in ("psg", "lewm"):
        torch.manual_seed(0)
        config = PSGWorldModelConfig(variant=variant, model_size="tiny", frameskip=2, sigreg_num_proj=16,
                                     device="cpu")
        make_policy(config, ds_meta=meta).save_pretrained(tmp / variant / "pretrained_model")
    return tmp


def test_plan_cli_reports_cem_beside_gcidm(planar):
    out = planar / "plan"
    proc = subprocess.run(
        [cli("lerobot-psg-plan"), f"--encoders=psg={planar / 'psg'},lewm={planar / 'lewm'},pixels:8",
         "--planners=gcidm,cem", "--env=planar_arm", "--dataset.repo_id=local/planar_arm_goals",
         f"--dataset.root={planar / 'ds'}", "--epochs=1", "--data_fractions=1.0", "--seeds=0,1", "--chunk=2",
         "--planner.hidden=16", "--num_eval_episodes=2", "--max_steps=4", "--cem.samples=8", "--cem.elites=2",
         "--cem.iterations=2", "--cem.horizon=2", "--goal_offset=8", f"--output_dir={out}"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((out / "plan.json").read_text())["results"]
    for label in ("psg", "lewm"):
        cem = results["cem"][label]
        assert len(cem["success"]) == 2 and 0.0 <= cem["success_mean"] <= 1.0
        assert len(cem["ms_per_step"]) == 2 and cem["ms_per_step_mean"] > 0
        assert cem["frameskip"] == 2 and cem["history"] == 3
        assert results["encoders"][label]["1.0"]["1"]["ms_per_step_mean"] > 0  # GC-IDM timed the same way
    assert "skipped" in results["cem"]["pixels:8"]  # no predictor to plan over
    md = (out / "plan.md").read_text()
    table = md[md.index("**Planners side by side**"):]
    for label in ("psg", "lewm"):
        assert f"| {label} | CEM |" in table and f"| {label} | GC-IDM |" in table
    assert "| pixels:8 | CEM | n/a | n/a |" in table and "ms / env step" in table


def test_plan_cli_refuses_cem_without_a_predictor_or_an_env(planar, tmp_path):
    from lerobot_psg.evaluation.dataset import DatasetArgs
    from lerobot_psg.evaluation.plan_cli import PlanConfig, plan

    ds = DatasetArgs(repo_id="local/planar_arm_goals", root=str(planar / "ds"))
    with pytest.raises(ValueError, match="none of --encoders is a psg_world_model checkpoint"):
        plan(PlanConfig(encoders="pixels:4", dataset=ds, planners="cem", env="planar_arm", output_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="scored closed loop only"):
        plan(PlanConfig(encoders=str(planar / "psg"), dataset=ds, planners="cem", env="none",
                        output_dir=str(tmp_path)))
    with pytest.raises(ValueError, match="--planners=gcidm,cem"):
        plan(PlanConfig(encoders="pixels:4", dataset=ds, planners="mppi", output_dir=str(tmp_path)))
