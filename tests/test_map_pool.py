"""Training across maps: procedural and street maps in one pool, and the street maps kept unseen."""

from __future__ import annotations

import numpy as np
import pytest

from hmars_rl.config import from_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import TRAINING_STREET_MAPS, MapPool
from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.experiment import ExperimentConfig
from hmars_rl.trainers import teacher
from hmars_rl.trainers.callbacks import StopAfter
from hmars_rl.world.maps import load_map

from .test_trainers import tiny, train


def env_256() -> EnvConfig:
    return from_dict(EnvConfig, {"map": {"height": 256, "width": 256}, "observation": {"global_size": 16},
                                 "max_steps": 20})


def test_a_street_map_outside_the_training_set_is_refused_naming_the_allowed_ones():
    with pytest.raises(ConfigError, match="street_maps: .NewYork_0_256. is not a training street map "
                                          r"\(choose from Berlin_0_256, Berlin_1_256, Boston_0_256, Paris_1_256\)"):
        from_dict(ExperimentConfig, {"train": {"street_maps": ["Boston_0_256", "NewYork_0_256"]}})
    with pytest.raises(ConfigError, match="'Boston_0_256' is named twice"):
        from_dict(ExperimentConfig, {"train": {"street_maps": ["Boston_0_256", "Boston_0_256"]}})
    with pytest.raises(ConfigError, match="train_maps: 0 with no street_maps leaves no training map"):
        from_dict(ExperimentConfig, {"train": {"train_maps": 0}})
    assert "NewYork_0_256" not in TRAINING_STREET_MAPS and "Boston_0_256" in TRAINING_STREET_MAPS


def test_a_street_map_of_another_shape_than_env_map_names_both_shapes():
    env = from_dict(EnvConfig, {"map": {"height": 64, "width": 64}})
    with pytest.raises(ConfigError, match="Boston_0_256 is 256x256, the procedural maps of env.map are 64x64"):
        MapPool(1, ("Boston_0_256",)).worlds(env)


def test_the_pool_puts_procedural_maps_first_then_the_street_maps_in_order():
    env = env_256()
    pool = MapPool(1, ("Paris_1_256", "Boston_0_256"))
    worlds = pool.worlds(env)
    assert len(pool) == 3 and [w.grid.name for w in worlds[1:]] == ["Paris_1_256", "Boston_0_256"]
    boston = load_map("Boston_0_256")
    assert np.array_equal(worlds[2].grid.free, boston.free)
    assert worlds[0].grid.shape == (256, 256) and not np.array_equal(worlds[0].grid.free, boston.free)
    assert [w.grid.name for w in pool.worlds(env, [2])] == ["Boston_0_256"]
    core = SearchCore(env, worlds, 6)
    core.reset(seed=0)
    assert set(core.world_of_env.tolist()) <= {0, 1, 2}
    # region counts are the hierarchy's per map; the core pads to the largest
    assert core.max_regions == max(w.finest.n_regions for w in worlds)


def test_teacher_samples_name_their_map_by_its_position_in_the_pool():
    env = env_256()
    pool = MapPool(0, ("Berlin_0_256", "Boston_0_256"))
    data = teacher.collect(env, teacher.TeacherJob(pool, 2, 2, 0, 1, workers=2))
    # two workers, one map each: worker 1's map is position 1 of the pool, not its own 0
    assert set(data["region_world"].tolist()) == {0, 1}
    assert len(data["cell_action"]) == 2 * 2 * 4  # envs x steps x agents


def test_resuming_mappo_with_other_training_maps_is_refused_naming_both(tmp_path):
    exp = tiny(tmp_path)
    train(exp, StopAfter(1))
    exp.train.train_maps = 2
    with pytest.raises(CheckpointError, match="written with train.train_maps 1, this config has 2"):
        train(exp, resume=True)
