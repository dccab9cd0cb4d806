"""examples/world_client.py, a client that runs the world itself in numpy (docs/EXPORT.md, "Run
the world in the simulator"), closed loop against the Python simulator on Boston_0_256 for 300
steps: with docs/EXPORT.md's reference client and the exported models on top, its belief, masks,
searched cells, positions, mines and model inputs stay within 1e-5 of the simulator's and its
actions are the torch controller's; driven by H-MARS, its confirm and defuse follow the
simulator's. The noise draws of the readings are the simulator's (the client takes any
``uniform``), as are the mines (drawn by torch); the prior it computes itself."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import make_worlds
from hmars_rl.envs.view import planner_view
from hmars_rl.experiment import load_config
from hmars_rl.export import export_team, read_manifest
from hmars_rl.planning.base import make_planner
from hmars_rl.policies.checkpoint import build_policy
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.team import TeamController, TeamSpec
from hmars_rl.world import belief as bel
from tests.test_export import reference_client

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "examples" / "world_client.py"
STEPS = 300


def world_client():
    spec = importlib.util.spec_from_file_location("world_client", CLIENT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def boston_env(tmp_path: Path, n_targets: int):
    """The default simulator on Boston_0_256, with more mines: finds happen within 300 steps."""
    env = load_config().env
    return dataclasses.replace(
        env, map=dataclasses.replace(env.map, source="file", name="Boston_0_256"), max_steps=STEPS,
        targets=dataclasses.replace(env.targets, n_targets=n_targets),
        hierarchy=dataclasses.replace(env.hierarchy, cache_dir=str(tmp_path / "cache")))


def start(client, core: SearchCore, free: np.ndarray, manifest_env: dict, seed: int):
    """The client's world at the simulator's reset: its own prior, the simulator's mines and starts."""
    core.reset(seed=seed)
    w = core.W
    world = client.World(free, manifest_env)
    p0 = client.prior(free, manifest_env["targets"], seed)
    np.testing.assert_array_equal(p0, core.grid_view(core.belief)[0].numpy())  # the prior, bit for bit
    mines = core.mine_cell[0].numpy()
    world.reset(p0, np.stack([mines // w, mines % w], 1), core.pos[0].numpy())
    return world


def step_both(core: SearchCore, world, actions: np.ndarray) -> dict:
    """One step of the simulator and of the client, the client given the simulator's noise draws."""
    state = core.torch_rng.get_state()
    res = core.step(torch.as_tensor(actions)[None])
    gen = torch.Generator()
    gen.set_state(state)
    out = world.step(actions, lambda n: torch.rand((1, n), generator=gen)[0].numpy())
    assert out["confirmed"] == int(res.confirmed[0]) and out["defused"] == int(res.defused[0])
    return out


def same_state(core: SearchCore, world) -> None:
    np.testing.assert_allclose(world.belief, core.grid_view(core.belief)[0].numpy(), rtol=0, atol=1e-5)
    np.testing.assert_array_equal(world.searched, core.grid_view(core.searched)[0].numpy())
    np.testing.assert_array_equal(world.pos, core.pos[0].numpy())
    np.testing.assert_array_equal(world.confirmed, core.mine_confirmed[0].numpy())
    np.testing.assert_array_equal(world.defused, core.mine_defused[0].numpy())
    np.testing.assert_array_equal(world.action_mask(), core.action_mask()[0].numpy())


def test_the_client_imports_numpy_alone():
    tree = ast.parse(CLIENT.read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert names <= {"__future__", "collections", "math", "numpy"}, names


def test_footprints_and_sight_lines_are_the_simulators():
    client = world_client()
    rng = np.random.default_rng(0)
    free = rng.random((23, 31)) > 0.3
    for radius in (0.0, 1.0, 1.5, 2.0, 3.0, 4.5):
        offs = client.footprint_offsets(radius)
        np.testing.assert_array_equal(offs, bel.footprint_offsets(radius))
        rows, cols = rng.integers(0, 23, 40), rng.integers(0, 31, 40)
        for los in (False, True):
            want = bel.footprint_visibility(free, rows, cols, radius, los)
            got = np.stack([client.visible(free, int(r), int(c), offs, los) for r, c in zip(rows, cols)])
            np.testing.assert_array_equal(got, want)


def test_water_filling_is_the_simulators():
    client = world_client()
    rng = np.random.default_rng(1)
    for n in (0, 3, 40, 150.5):
        w = rng.random(400) ** 6 * (rng.random(400) > 0.5)
        np.testing.assert_array_equal(client.water_fill(w, n), bel.scale_to_expected(w, n))


def test_the_exported_team_on_the_clients_world_plays_the_simulators_300_steps(tmp_path):
    """Closed loop: the reference client's ONNX team (random weights) acts on the world client's
    state; confirm and defuse are the next test's (this team finds no mine in 300 steps)."""
    torch.set_num_threads(1)
    client = world_client()
    env = boston_env(tmp_path, n_targets=400)
    world_s = make_worlds(env, 1)[0]
    core = SearchCore(env, [world_s], 1)
    policy = build_policy(TeamSpec.of(core), PolicyConfig(option_timeout=4), seed=0)
    folder = tmp_path / "export"
    export_team(policy, env, world_s, folder)
    manifest = read_manifest(folder)
    ref = reference_client()
    team = ref["Team"](folder, world_s.grid.name)
    free = team.arrays["region_of_cell"] >= 0  # the map's free cells, as the export gives them
    world = start(client, core, free, manifest["env_config"], seed=5)
    ctl = TeamController(policy, core, greedy=True)
    seen: dict = {}
    for name in ("images", "window"):  # record what the reference client feeds its models
        fn = ref[name]
        ref[name] = lambda *a, _fn=fn, _name=name, **k: seen.setdefault(_name, []).append(_fn(*a, **k)) or seen[_name][-1]
    g, timeout = env.observation.global_size, manifest["options"]["timeout"]
    decisions = 0
    for _ in range(STEPS):
        seen.clear()
        here = team.arrays["region_of_cell"][world.pos[:, 0], world.pos[:, 1]]
        due = (team.goal < 0) | (team.age >= timeout) | ((here == team.goal) & (team.start != team.goal))
        obs = core.observe() if due.any() else None  # the images of this step, before its choices
        actions = team.act(world.sim())
        act = ctl.act()
        assert ("images" in seen) == (obs is not None)
        if obs is not None:
            decisions += 1
            want = torch.cat([obs["global"], obs["regional"]], 2)[0].numpy()
            assert seen["images"][0].shape == (core.A, 9, g, g)
            got = seen["images"][0]
            cells, regional = [0, 1, 2, 3, 4, 7, 8], [5, 6]
            np.testing.assert_allclose(got[:, cells], want[:, cells], rtol=0, atol=1e-5)
            # Channels 5 and 6 sum a region's cells (about 180 on Boston_0_256): the simulator
            # sums in float32, the reference client in float64; they part by up to 2e-5 of the sum.
            np.testing.assert_allclose(got[:, regional], want[:, regional], rtol=5e-5, atol=1e-5)
        np.testing.assert_array_equal(team.goal, ctl.options.goal[0].numpy())
        np.testing.assert_array_equal(actions, act.action[0].numpy())
        np.testing.assert_allclose(np.stack(seen["window"]), act.window[0].numpy(), rtol=0, atol=1e-5)
        step_both(core, world, actions)
        same_state(core, world)
    # Region choices were made (every 4 steps at least: the option timeout) and the drones searched.
    assert decisions >= STEPS // 4 and world.searched.sum() > 100


def test_confirm_and_defuse_under_h_mars_follow_the_simulator(tmp_path):
    """The simulator's H-MARS drives both worlds: its humans confirm and defuse (dyadic) mines."""
    client = world_client()
    env = boston_env(tmp_path, n_targets=200)
    core = SearchCore(env, make_worlds(env, 1), 1)
    world = start(client, core, core.worlds[0].grid.free, dataclasses.asdict(env), seed=2)
    planner = make_planner("hmars", env)
    view = planner_view(core, 0)
    totals = {"confirmed": 0, "defused": 0}
    for _ in range(STEPS):
        decisions = planner.plan(view)
        actions = np.array([decisions[n].action for n in core.agent_names], dtype=np.int64)
        out = step_both(core, world, actions)
        totals = {k: totals[k] + out[k] for k in totals}
        same_state(core, world)
    assert totals["confirmed"] > 0 and totals["defused"] > 0, totals
