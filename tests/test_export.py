"""ONNX export: parity with torch at any batch, masks, metadata, the manifest's schema, map arrays,
bad input, and the reference client of docs/EXPORT.md playing like the torch controller."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from jsonschema import ValidationError

from hmars_rl.config import to_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import make_worlds
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.export import (export_checkpoint, export_map, export_team, load_exported_team, manifest_schema,
                             read_manifest, read_model_metadata, validate_manifest)
from hmars_rl.policies.region import MASKED_LOGIT
from hmars_rl.policies.team import TeamController, TeamSpec, region_adjacency, region_mask, region_pools
from hmars_rl.policies.checkpoint import save_checkpoint
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.checkpoint import build_policy
from hmars_rl.world.grid import MOVE_NAMES, MOVES

DOC = Path(__file__).resolve().parents[1] / "docs" / "EXPORT.md"
MODELS = ("drones_region", "drones_cell", "humans_region", "humans_cell")
PAD = 3  # R_max = the map's regions + PAD: padding rows must stay masked


def make_env(height: int, width: int, connectivity: int) -> EnvConfig:
    """A small non-square random map; G = 16 does not divide 24 x 30 (adaptive pooling) but divides 32 x 32."""
    env = EnvConfig()
    env.map.generator, env.map.height, env.map.width = "random", height, width
    env.map.connectivity, env.map.params = connectivity, {"density": 0.15}
    env.hierarchy.cache = False
    env.observation.global_size = 16
    env.max_steps = 30
    env.validate()
    return env


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny networks: threads only contend on a shared machine (tens of ms per call with two)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@dataclasses.dataclass
class Exported:
    env: EnvConfig
    world: object
    policy: object
    folder: Path
    summary: dict
    manifest: dict
    arrays: dict
    sessions: dict

    def session(self, model: str) -> ort.InferenceSession:
        if model not in self.sessions:
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            self.sessions[model] = ort.InferenceSession(str(self.folder / f"{model}.onnx"), opts)
        return self.sessions[model]


@pytest.fixture(scope="module", params=[(24, 30, 4), (32, 32, 8)], ids=["4conn-24x30", "8conn-32x32"])
def exported(request, tmp_path_factory, one_thread) -> Exported:
    """Random weights, exported once per map, with R_max padded by PAD."""
    env = make_env(*request.param)
    world = make_worlds(env, 1)[0]
    spec = TeamSpec.of(SearchCore(env, [world], 1))
    policy = build_policy(spec, PolicyConfig(option_timeout=4), seed=0)
    folder = tmp_path_factory.mktemp("export")
    summary = export_team(policy, env, world, folder, max_regions=world.finest.n_regions + PAD)
    manifest = read_manifest(folder)
    arrays = dict(np.load(folder / manifest["maps"][world.grid.name]["file"]))
    return Exported(env, world, policy, folder, summary, manifest, arrays, {})


def random_inputs(manifest: dict, model: str, n: int, arrays: dict, seed: int) -> dict[str, np.ndarray]:
    """Inputs of ``model`` for a batch of ``n``: random channels, a one-hot self pixel, random masks
    with at least one choice per row (padding regions always masked)."""
    rng = np.random.default_rng(seed)
    sizes = manifest["sizes"]
    if model.endswith("_region"):
        g = sizes["global_size"]
        images = rng.random((n, sizes["image_channels"], g, g)).astype(np.float32)
        images[:, [4, 7]] = 0
        images[np.arange(n), 4, rng.integers(g, size=n), rng.integers(g, size=n)] = 1
        images[:, 7] = images[:, 4]
        mask = (rng.random((n, sizes["max_regions"])) < 0.5) * arrays["region_mask"]
        mask[np.arange(n), rng.integers(int(arrays["region_mask"].sum()), size=n)] = 1
        return {"images": images, "pool": arrays["pool"], "mask": mask.astype(np.float32)}
    k = sizes["window"]
    mask = rng.random((n, sizes["n_actions"])) < 0.5
    mask[:, 0] = True  # stay is always legal
    return {"window": rng.uniform(-1, 1, (n, sizes["window_channels"], k, k)).astype(np.float32),
            "mask": mask.astype(np.float32)}


@pytest.mark.parametrize("n", [1, 3, 7])
@pytest.mark.parametrize("model", MODELS)
def test_models_match_torch_at_any_batch_and_respect_masks(exported, model, n):
    feed = random_inputs(exported.manifest, model, n, exported.arrays, seed=n)
    group, level = model.split("_")
    with torch.no_grad():
        want = getattr(exported.policy.groups[group], level)(*(torch.from_numpy(v) for v in feed.values())).numpy()
    (got,) = exported.session(model).run(None, feed)
    assert got.shape == want.shape == (n, feed["mask"].shape[1])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    masked = feed["mask"] < 0.5
    assert np.all(got[masked] == MASKED_LOGIT) and np.all(got[~masked] > MASKED_LOGIT / 2)
    assert not masked[np.arange(n), got.argmax(1)].any()


def test_models_declare_their_tensors_and_carry_the_manifest(exported):
    folder, manifest = exported.folder, exported.manifest
    assert sorted(exported.summary["models"]) == sorted(MODELS) == sorted(manifest["models"])
    without_maps = {k: v for k, v in manifest.items() if k != "maps"}
    for name, entry in manifest["models"].items():
        path = folder / entry["file"]
        model = onnx.load(str(path))
        onnx.checker.check_model(model, full_check=True)
        assert not list(folder.glob("*.data")) and model.opset_import[0].version >= 15
        props = {p.key: p.value for p in model.metadata_props}
        assert (props["model"], props["group"], props["level"]) == (name, entry["group"], entry["level"])
        assert props["schema_version"] == str(manifest["schema_version"])
        assert read_model_metadata(path) == without_maps
        declared = [(t["name"], t["shape"]) for t in entry["inputs"] + entry["outputs"]]
        graph = [(v.name, [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim])
                 for v in list(model.graph.input) + list(model.graph.output)]
        assert graph == declared


def test_manifest_follows_the_simulator(exported):
    env, world, policy, manifest = exported.env, exported.world, exported.policy, exported.manifest
    core = SearchCore(env, [world], 1)
    n_moves = core.n_moves
    assert [a["name"] for a in manifest["actions"]] == [*MOVE_NAMES[:n_moves], "defuse"]
    assert [a["delta"] for a in manifest["actions"][:n_moves]] == MOVES[:n_moves].tolist()
    assert manifest["actions"][-1]["index"] == core.defuse_action
    assert manifest["agent_order"] == core.agent_names
    for group in manifest["groups"]:
        assert group["agent_indices"] == policy.spec.agents(group["name"])
    assert manifest["options"]["timeout"] == policy.cfg.option_timeout == 4
    assert manifest["cell_size_m"] == world.grid.cell_size_m and manifest["connectivity"] == env.map.connectivity
    sizes = manifest["sizes"]
    assert (sizes["global_size"], sizes["window"], sizes["max_regions"]) == (16, core.window_size,
                                                                             world.finest.n_regions + PAD)
    assert sizes["image_channels"] == core.GLOBAL_CHANNELS + core.REGIONAL_CHANNELS
    assert sizes["window_channels"] == core.WINDOW_CHANNELS
    assert [c["name"] for c in manifest["observations"]["images"]] == list(core.IMAGE_LAYOUT)
    ranges = {c["name"]: c["range"] for c in manifest["observations"]["images"]}
    assert ranges["mates_goals"] == [0.0, 1.0] and ranges["region_information"] == [0.0, None]  # pairs; map-bound


def test_manifest_validates_against_its_schema_and_catches_edits(exported):
    manifest = exported.manifest
    assert json.loads((exported.folder / "export.schema.json").read_text()) == manifest_schema()
    validate_manifest(manifest)
    broken = json.loads(json.dumps(manifest))
    del broken["options"]["timeout"]
    with pytest.raises(ValidationError):
        validate_manifest(broken)
    broken = json.loads(json.dumps(manifest))
    broken["actions"].pop()
    with pytest.raises(ConfigError, match=r"sizes\.n_actions is \d+"):
        validate_manifest(broken)
    broken = json.loads(json.dumps(manifest))
    broken["models"]["drones_region"]["inputs"][1]["shape"] = [7, 5]
    with pytest.raises(ConfigError, match="models.drones_region"):
        validate_manifest(broken)


def test_map_arrays_describe_the_hierarchy(exported):
    env, world, manifest, arrays = exported.env, exported.world, exported.manifest, exported.arrays
    level, grid, k = world.finest, world.grid, world.finest.n_regions
    r_max = manifest["sizes"]["max_regions"]
    assert arrays["region_of_cell"].dtype == np.int32 and arrays["pool"].dtype == np.float32
    np.testing.assert_array_equal(arrays["region_of_cell"], level.region_grid(grid))
    assert np.all((arrays["region_of_cell"] == -1) == ~grid.free)
    core = SearchCore(env, [world], 1)
    np.testing.assert_array_equal(arrays["pool"][:k], region_pools(core)[0].numpy())  # the core pads to k
    np.testing.assert_allclose(arrays["pool"].sum(1), (np.arange(r_max) < k).astype(float), atol=1e-6)
    np.testing.assert_array_equal(arrays["region_mask"], np.pad(region_mask(core)[0].numpy(), (0, PAD)))
    adjacency = arrays["adjacency"]
    assert np.array_equal(adjacency, adjacency.T) and not adjacency.diagonal().any() and not adjacency[k:].any()
    np.testing.assert_array_equal(adjacency[:k, :k], level.adjacency.toarray())
    medoids = arrays["medoids"]
    assert np.all(arrays["region_of_cell"][medoids[:k, 0], medoids[:k, 1]] == np.arange(k))
    assert np.all(medoids[k:] == -1)
    assert arrays["region_sizes"][:k].sum() == grid.n_free
    table = core.goal_distance_table()[:k, : grid.free.size].numpy().reshape(k, *grid.shape)
    np.testing.assert_array_equal(arrays["goal_distance"][:k], table)
    assert np.all(np.isinf(arrays["goal_distance"][k:]))


def reference_client() -> dict:
    """The python block of docs/EXPORT.md's "Reference client" section, executed."""
    text = DOC.read_text().split("## Reference client", 1)[1]
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, str(DOC), "exec"), namespace)
    return namespace


def sim_state(core: SearchCore) -> dict[str, np.ndarray]:
    """Environment 0 of ``core`` as the reference client's ``sim``."""
    return {"belief": core.grid_view(core.belief)[0].numpy(), "free": core.grid_view(core.free)[0].numpy(),
            "searched": core.grid_view(core.searched)[0].numpy(), "pos": core.pos[0].numpy(),
            "action_mask": core.action_mask()[0].numpy()}


def test_reference_client_plays_like_the_torch_controller(exported):
    """The doc's numpy observations equal the simulator's, and its option logic with the ONNX models
    chooses the same goals and actions as the torch controller (greedy), step after step."""
    env, world, policy = exported.env, exported.world, exported.policy
    ref = reference_client()
    team = ref["Team"](exported.folder, world.grid.name)
    core = SearchCore(env, [world], 1)
    core.reset(seed=3)
    ctl = TeamController(policy, core, greedy=True)
    g, r = env.observation.global_size, env.observation.window_radius
    timeouts = 0
    for _ in range(14):
        sim = sim_state(core)
        obs = core.observe()
        images = ref["images"](sim, team.arrays, g, env.drones.count, team.goal, team.drone_sensor)
        np.testing.assert_allclose(images, torch.cat([obs["global"], obs["regional"]], 2)[0].numpy(), atol=1e-5)
        timeouts += int((team.age >= team.manifest["options"]["timeout"]).sum())
        actions = team.act(sim)
        act = ctl.act()
        np.testing.assert_array_equal(team.goal, ctl.options.goal[0].numpy())
        np.testing.assert_array_equal(actions, act.action[0].numpy())
        for a in range(core.A):
            np.testing.assert_allclose(ref["window"](sim, team.arrays, a, team.goal[a], r, env.drones.count),
                                       act.window[0, a].numpy(), atol=1e-6)
        core.step(act.action)
    assert timeouts > 0  # the options were renewed on timeout at least once
    sampled = team.act(sim_state(core), np.random.default_rng(0))
    assert np.all(sim_state(core)["action_mask"][np.arange(core.A), sampled])


def test_reference_clients_shared_draws_are_the_controllers(exported):
    """The doc's ``choose(..., shared=True)`` draws every row from one number as ``sample`` does."""
    from hmars_rl.policies.region import masked_logits
    from hmars_rl.policies.team import sample

    ref = reference_client()
    assert ref["Team"](exported.folder, exported.world.grid.name).manifest["options"]["region_draws"] == "shared_by_humans"
    gen = torch.Generator().manual_seed(0)
    for trial in range(50):
        logits = masked_logits(torch.randn(2, 9, generator=gen), torch.rand(2, 9, generator=gen) > 0.3)
        logits[:, 0] = 0.5  # one allowed choice at least
        u = float(np.random.default_rng(trial).random())
        want, _ = sample(logits, None, 1.0, torch.full((2,), u))
        got = ref["choose"](logits.numpy().astype(np.float64), np.random.default_rng(trial), shared=True)
        assert got.tolist() == want.tolist()


def test_export_checkpoint_writes_the_folder(tmp_path, one_thread):
    env = make_env(24, 30, 4)
    world = make_worlds(env, 1)[0]
    spec = TeamSpec.of(SearchCore(env, [world], 1))
    policy = build_policy(spec, PolicyConfig(), seed=1)
    ckpt = save_checkpoint(tmp_path / "ckpt_1.pt", {
        "policy": policy.state_dict(), "spec": dataclasses.asdict(spec),
        "config": {"env": to_dict(env), "train": {"policy": to_dict(PolicyConfig())}}})
    out = tmp_path / "out"
    summary = export_checkpoint(str(ckpt), str(out), goal_distances=False)
    assert set(summary) == {"out_dir", "manifest", "schema", "models", "maps", "sizes"}
    assert all(Path(p).is_file() for p in [summary["manifest"], *summary["models"].values(), *summary["maps"].values()])
    manifest = read_manifest(out)
    assert manifest["source"]["checkpoint"] == str(ckpt) and len(manifest["source"]["sha256"]) == 64
    assert list(manifest["maps"]) == [world.grid.name] and manifest["sizes"]["max_regions"] == world.finest.n_regions
    assert "goal_distance" not in np.load(summary["maps"][world.grid.name]).files
    feed = random_inputs(manifest, "humans_cell", 3, {}, seed=0)
    with torch.no_grad():
        want = policy.groups["humans"].cell(*(torch.from_numpy(v) for v in feed.values())).numpy()
    (got,) = ort.InferenceSession(summary["models"]["humans_cell"]).run(None, feed)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)

    data = ckpt.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])  # truncated: the digest at the file's end is gone
    with pytest.raises(CheckpointError, match="no digest inside the file.*truncated"):
        export_checkpoint(str(ckpt), str(tmp_path / "bad"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        export_checkpoint(str(junk), str(tmp_path / "bad"))


def test_maps_that_do_not_fit_are_refused_naming_both_counts(exported, tmp_path):
    env, world, policy = exported.env, exported.world, exported.policy
    folder = Path(shutil.copytree(exported.folder, tmp_path / "export"))  # the other tests expect one map
    k = world.finest.n_regions
    with pytest.raises(ConfigError, match=rf"{k} regions, more than the export's max_regions {k - 1}"):
        export_team(policy, env, world, tmp_path / "small", max_regions=k - 1)
    other = dataclasses.replace(env, observation=dataclasses.replace(env.observation, global_size=32))
    with pytest.raises(ConfigError, match="global_size: the networks have 16, the environment config gives 32"):
        export_team(policy, other, world, tmp_path / "other")
    with pytest.raises(ConfigError, match="opset: must be >= 15, got 13"):
        export_team(policy, env, world, tmp_path / "old", opset=13)
    with pytest.raises(ConfigError, match="not an export folder"):
        export_map(tmp_path, "anything")

    r_max = exported.manifest["sizes"]["max_regions"]
    big = tmp_path / "big.npy"
    np.save(big, np.zeros((48, 50), dtype=np.uint8))  # about sqrt(2400) = 49 regions
    with pytest.raises(ConfigError, match=rf"(\d+) regions, more than the export's max_regions {r_max}") as err:
        export_map(folder, str(big))
    assert int(re.search(r"(\d+) regions", str(err.value)).group(1)) > r_max

    small = tmp_path / "small.npy"
    np.save(small, np.zeros((9, 11), dtype=np.uint8))  # about 10 regions
    entry = export_map(folder, str(small))
    manifest = read_manifest(folder)
    assert set(manifest["maps"]) == {world.grid.name, "small"} and manifest["maps"]["small"] == entry
    arrays = dict(np.load(folder / entry["file"]))
    assert arrays["region_of_cell"].shape == (9, 11) and arrays["pool"].shape == (r_max, 16 * 16)


def test_a_graph_teams_region_model_takes_any_region_count(tmp_path, one_thread):
    """The graph region model's ``regions`` axis is dynamic: ONNX Runtime gives torch's logits for the
    map's own tokens (from the simulator) and for more regions than the export was traced at; a
    map with more regions than max_regions is added, not refused."""
    from hmars_rl.envs.region_tokens import RegionTokens

    env = make_env(24, 30, 4)
    world = make_worlds(env, 1)[0]
    core = SearchCore(env, [world], 2)
    cfg = PolicyConfig(region_arch="graph", region_patch=4, graph_hidden=16)
    policy = build_policy(TeamSpec.of(core), cfg, seed=0)
    export_team(policy, env, world, tmp_path)
    manifest = read_manifest(tmp_path)
    arrays = dict(np.load(tmp_path / manifest["maps"][world.grid.name]["file"]))
    assert manifest["region_arch"] == "graph" and len(manifest["observations"]["tokens"]) == \
        manifest["sizes"]["token_features"]
    session = ort.InferenceSession(str(tmp_path / "humans_region.onnx"))
    region = policy.groups["humans"].region
    core.reset(seed=0)
    tokens = RegionTokens(core, 4).actor_tokens(torch.tensor([0, 1, 1]), torch.tensor([2, 3, 0]))
    k = world.finest.n_regions
    gen = torch.Generator().manual_seed(0)
    for t, adj in ((tokens, torch.from_numpy(arrays["adjacency_mean"])),
                   (torch.rand(3, k + 9, tokens.shape[2], generator=gen), torch.rand(k + 9, k + 9, generator=gen))):
        mask = torch.rand(t.shape[:2], generator=gen) < 0.7
        mask[:, 0] = True
        with torch.no_grad():
            want = region(t, adj, mask).numpy()
        (got,) = session.run(None, {"tokens": t.numpy(), "adjacency": adj.numpy(), "mask": mask.float().numpy()})
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)
    np.testing.assert_allclose(arrays["adjacency_mean"], region_adjacency(core)[0].numpy(), atol=1e-7)
    big = tmp_path / "big.npy"
    np.save(big, np.zeros((48, 50), dtype=np.uint8))  # more regions than this export's max_regions
    entry = export_map(tmp_path, str(big))
    assert entry["n_regions"] > manifest["sizes"]["max_regions"]


@pytest.mark.parametrize("arch", ["cnn", "graph"])
def test_an_export_folder_plays_the_episode_its_team_plays(tmp_path, one_thread, arch):
    """The exported models behind the controller (``load_exported_team``) take the torch team's
    region choices and moves at every step of a greedy episode on the same seed."""
    env = make_env(24, 30, 4)
    world = make_worlds(env, 1)[0]
    probe = SearchCore(env, [world], 1)
    cfg = PolicyConfig(region_arch=arch, region_patch=4, graph_hidden=16)
    policy = build_policy(TeamSpec.of(probe), cfg, seed=0).eval()
    export_team(policy, env, world, tmp_path, max_regions=world.finest.n_regions + 3)
    exported = load_exported_team(tmp_path)
    assert exported.spec == policy.spec and exported.cfg.option_timeout == policy.cfg.option_timeout
    runs = []
    for team in (policy, exported):
        core = SearchCore(env, [world], 1)
        core.reset(seed=5)
        ctl = TeamController(team, core, seed=1, greedy=True)
        moves, goals = [], []
        for _ in range(env.max_steps):
            act = ctl.act()
            moves.append(act.action.clone())
            goals.append(ctl.options.goal.clone())
            res = core.step(act.action)
            if bool((res.terminated | res.truncated).any()):
                break
        runs.append((torch.stack(moves), torch.stack(goals)))
    assert len(runs[0][0]) == len(runs[1][0]) >= 20
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    assert len(set(runs[0][1].reshape(-1).tolist())) > 1  # the team chose more than one region


def test_an_export_folder_with_a_model_missing_is_refused_naming_it(tmp_path, one_thread):
    env = make_env(24, 30, 4)
    world = make_worlds(env, 1)[0]
    policy = build_policy(TeamSpec.of(SearchCore(env, [world], 1)), PolicyConfig(), seed=0)
    export_team(policy, env, world, tmp_path)
    (tmp_path / "humans_cell.onnx").unlink()
    with pytest.raises(ConfigError, match="names humans_cell.onnx, which is not there"):
        load_exported_team(tmp_path)
    with pytest.raises(ConfigError, match="not an export folder"):
        load_exported_team(tmp_path / "nothing")
