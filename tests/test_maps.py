"""Map loaders (Moving AI, ASCII, PNG, NPY, search path) and the procedural generators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.sparse.csgraph import connected_components

from hmars_rl.errors import MapError
from hmars_rl.world.generators import GENERATORS, city_blocks, generate, random_obstacles, rooms
from hmars_rl.world.grid import GridMap
from hmars_rl.world.maps import MOVINGAI_URL, load_map, parse_movingai
from tests.conftest import map_file

REPO = Path(__file__).resolve().parents[1]

ROWS = ["..@.", ".G@.", "...."]  # one component: the right column joins along the bottom row
EXPECTED = np.array([[c in ".G" for c in row] for row in ROWS])


def movingai_text(rows: list[str], newline: str = "\n", height: int | None = None, width: int | None = None) -> str:
    h = len(rows) if height is None else height
    w = len(rows[0]) if width is None else width
    return newline.join(["type octile", f"height {h}", f"width {w}", "map", *rows]) + newline


def write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode("ascii"))  # bytes: keep CRLF exactly as written
    return path


# ----------------------------------------------------------------------------- loaders


@pytest.mark.parametrize("newline", ["\n", "\r\n"], ids=["LF", "CRLF"])
def test_movingai_line_endings(tmp_path: Path, newline: str) -> None:
    grid = load_map(write(tmp_path / "tiny.map", movingai_text(ROWS, newline)))
    assert grid.name == "tiny"
    assert grid.shape == (3, 4)
    np.testing.assert_array_equal(grid.free, EXPECTED)
    assert grid.dropped == 0


def test_movingai_every_legend_char() -> None:
    rows = [".G@OTSW", "......."]
    free = parse_movingai(movingai_text(rows), source="legend.map")
    np.testing.assert_array_equal(free[0], [True, True, False, False, False, False, False])
    assert free[1].all()


def test_ascii_map(tmp_path: Path) -> None:
    grid = load_map(write(tmp_path / "plan.txt", "\n".join(["..#.", ".G#.", "...."]) + "\n"))
    np.testing.assert_array_equal(grid.free, EXPECTED)


def test_png_map(tmp_path: Path) -> None:
    grey = np.where(EXPECTED, 255, 0).astype(np.uint8)
    Image.fromarray(grey, mode="L").save(tmp_path / "plan.png")
    np.testing.assert_array_equal(load_map(tmp_path / "plan.png").free, EXPECTED)


def test_npy_map(tmp_path: Path) -> None:
    np.save(tmp_path / "plan.npy", (~EXPECTED).astype(np.uint8))  # nonzero = obstacle
    grid = load_map(tmp_path / "plan.npy", cell_size_m=2.5)
    np.testing.assert_array_equal(grid.free, EXPECTED)
    assert grid.cell_size_m == 2.5


@pytest.mark.parametrize("where", ["repo", "elsewhere"])
def test_load_by_name_on_search_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str) -> None:
    monkeypatch.delenv("HMARS_MAPS_DIR", raising=False)
    monkeypatch.chdir(REPO if where == "repo" else tmp_path)  # the shipped maps, wherever the cwd
    grid = load_map("Boston_0_256")
    assert grid.name == "Boston_0_256"
    assert grid.shape == (256, 256)
    assert (grid.n_free, grid.dropped) == (47651, 117)


def test_env_var_maps_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write(tmp_path / "mine.map", movingai_text(ROWS))
    monkeypatch.setenv("HMARS_MAPS_DIR", str(tmp_path))
    np.testing.assert_array_equal(load_map("mine").free, EXPECTED)


def test_largest_component_kept_and_dropped_counted(tmp_path: Path) -> None:
    rows = ["...@..", "...@..", "@@@@@@", "......"]  # islands of 6, 4 and 6: a tie goes to the first
    grid = load_map(write(tmp_path / "islands.map", movingai_text(rows)))
    assert grid.n_free == 6
    assert grid.dropped == 10
    assert grid.free[:2, :3].all() and not grid.free[:, 3:].any() and not grid.free[2:].any()
    assert connected_components(grid.graph, directed=False)[0] == 1


def test_diagonal_only_link_is_no_link_under_8_connectivity(tmp_path: Path) -> None:
    rows = ["..@", "..@", "@@."]  # (2, 2) touches the block only at a corner
    path = write(tmp_path / "corner.map", movingai_text(rows))
    assert load_map(path, connectivity=4).dropped == 1
    assert load_map(path, connectivity=8).dropped == 1  # no corner cutting, so still an island


BAD_MAPS = {
    "too_few_rows": movingai_text(ROWS[:2], height=3),
    "too_many_rows": movingai_text(ROWS + ["...."], height=3),
    "wrong_width": movingai_text(["..@.", ".G@", "...."]),
    "missing_header": "\n".join(ROWS) + "\n",
    "bad_height": movingai_text(ROWS).replace("height 3", "height three"),
    "zero_height": movingai_text(ROWS).replace("height 3", "height 0"),
    "no_width": movingai_text(ROWS).replace("width 4\n", ""),
    "unknown_char": movingai_text(["..@.", ".X@.", "...."]),
    "no_free_cell": movingai_text(["@@", "TT"]),
    "empty": "",
}


@pytest.mark.parametrize("case", sorted(BAD_MAPS))
def test_malformed_map_names_the_file(tmp_path: Path, case: str) -> None:
    path = write(tmp_path / f"{case}.map", BAD_MAPS[case])
    with pytest.raises(MapError) as err:
        load_map(path)
    message = str(err.value)
    assert case in message  # the file (by name or stem)
    assert "\n" not in message


def test_unreadable_images_raise_map_error(tmp_path: Path) -> None:
    (tmp_path / "broken.png").write_bytes(b"not a png")
    np.save(tmp_path / "cube.npy", np.zeros((2, 2, 2)))
    for name in ("broken.png", "cube.npy"):
        with pytest.raises(MapError, match=name.split(".")[0]):
            load_map(tmp_path / name)


def test_missing_map_points_to_movingai(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(MapError) as err:
        load_map("No_Such_Map_512", maps_dir=tmp_path)
    assert "No_Such_Map_512" in str(err.value)
    assert "movingai.com/benchmarks" in str(err.value) and MOVINGAI_URL in str(err.value)


def test_shipped_maps_match_their_sums_and_the_full_set() -> None:
    """The maps in the package are the Moving AI files byte for byte: their SHA256SUMS, and the
    full set's copies where ``../shared/maps/movingai`` is beside the project."""
    import hashlib

    from hmars_rl.world.maps import SHARED_MAPS, SHIPPED_MAPS_DIR

    sums = dict(reversed(line.split()) for line in (SHIPPED_MAPS_DIR / "SHA256SUMS").read_text().splitlines())
    shipped = sorted(p.name for p in SHIPPED_MAPS_DIR.iterdir() if p.suffix in (".map", ".scen"))
    assert sorted(sums) == shipped and "Boston_0_256.map" in sums
    for name, digest in sums.items():
        assert hashlib.sha256((SHIPPED_MAPS_DIR / name).read_bytes()).hexdigest() == digest, name
    full = REPO / SHARED_MAPS / "SHA256SUMS"
    if full.is_file():
        full_sums = dict(reversed(line.split()) for line in full.read_text().splitlines())
        assert {n: full_sums.get(n) for n in sums} == sums


def test_search_order_explicit_then_env_then_shipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hmars_rl.world.maps import SHIPPED_MAPS_DIR, resolve_map, search_path

    mine, env = tmp_path / "mine", tmp_path / "env"
    for folder, rows in ((mine, ROWS), (env, ["...."])):
        folder.mkdir()
        write(folder / "Boston_0_256.map", movingai_text(rows))
    monkeypatch.setenv("HMARS_MAPS_DIR", str(env))
    assert search_path(mine)[:3] == [mine, env, SHIPPED_MAPS_DIR]
    assert resolve_map("Boston_0_256", mine) == mine / "Boston_0_256.map"
    assert resolve_map("Boston_0_256") == env / "Boston_0_256.map"
    monkeypatch.delenv("HMARS_MAPS_DIR")
    assert resolve_map("Boston_0_256") == SHIPPED_MAPS_DIR / "Boston_0_256.map"


def test_real_maps_in_both_line_endings_load() -> None:
    raw = map_file("den312d.map").read_bytes()
    text = raw.decode("ascii")
    lf = parse_movingai(text.replace("\r\n", "\n"))
    crlf = parse_movingai(text.replace("\r\n", "\n").replace("\n", "\r\n"))
    np.testing.assert_array_equal(lf, crlf)
    assert lf.shape == (81, 65)


# ----------------------------------------------------------------------------- generators

SIZES = [(5, 9), (9, 5), (40, 72), (1, 1)]


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generator_deterministic_per_seed(kind: str) -> None:
    a, b = generate(kind, 48, 64, seed=7), generate(kind, 48, 64, seed=7)
    np.testing.assert_array_equal(a.free, b.free)
    assert a.name == b.name == f"{kind}_48x64_s7"


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generator_differs_across_seeds(kind: str) -> None:
    maps = [generate(kind, 48, 64, seed=s).free for s in range(4)]
    assert all(not np.array_equal(maps[0], m) for m in maps[1:])


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generator_uses_no_global_rng(kind: str) -> None:
    np.random.seed(1)
    state = np.random.get_state()[1].copy()
    a = generate(kind, 32, 40, seed=3)
    assert np.array_equal(np.random.get_state()[1], state)
    np.random.seed(99)
    np.testing.assert_array_equal(a.free, generate(kind, 32, 40, seed=3).free)


@pytest.mark.parametrize("kind", sorted(GENERATORS))
@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_generator_any_size(kind: str, size: tuple[int, int]) -> None:
    params = {"density": 0.0} if kind == "random" and size == (1, 1) else {}
    grid = generate(kind, *size, seed=0, **params)
    assert isinstance(grid, GridMap)
    assert grid.shape == size
    assert grid.n_free >= 1
    assert connected_components(grid.graph, directed=False)[0] == 1


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_generator_connectivity(kind: str) -> None:
    four = generate(kind, 60, 80, seed=2, connectivity=4)
    eight = generate(kind, 60, 80, seed=2, connectivity=8, cell_size_m=1.5)
    assert (four.connectivity, eight.connectivity, eight.cell_size_m) == (4, 8, 1.5)
    # 8-connected edges include the 4-connected ones, so components can only merge.
    assert eight.n_free >= four.n_free
    assert connected_components(eight.graph, directed=False)[0] == 1


def test_random_density_and_component() -> None:
    grid = random_obstacles(200, 150, seed=0, density=0.2)
    source_free = grid.n_free + grid.dropped
    assert abs(source_free / grid.free.size - 0.8) < 0.01
    assert 0 < grid.dropped < 0.02 * grid.free.size  # 20% obstacles percolate: a few islands
    assert random_obstacles(30, 30, seed=0, density=0.0).free.all()


def test_city_looks_like_a_city() -> None:
    grid = city_blocks(256, 256, seed=0)
    assert 0.45 < grid.free.mean() < 0.75
    # Streets: some rows and columns are open from edge to edge.
    assert grid.free.all(axis=1).sum() >= 10 and grid.free.all(axis=0).sum() >= 10
    # Buildings: obstacle runs of several cells, not salt-and-pepper noise.
    blocked = ~grid.free
    interior = blocked[1:-1, 1:-1] & blocked[:-2, 1:-1] & blocked[2:, 1:-1] & blocked[1:-1, :-2] & blocked[1:-1, 2:]
    assert interior.sum() > 0.5 * blocked.sum()
    denser = city_blocks(256, 256, seed=0, fill=1.0, plaza=0.0, courtyard=0.0)
    assert denser.free.mean() < grid.free.mean()


def test_rooms_all_reachable_with_walls() -> None:
    for seed in range(5):
        grid = rooms(64, 96, seed=seed)
        assert grid.dropped == 0  # every room has a door into the rest
        assert 0.6 < grid.free.mean() < 0.95
    open_plan = rooms(64, 96, seed=0, room_size=200)
    assert open_plan.free.all()


BAD_PARAMS = [
    ("random", {"density": 1.0}, "density"),
    ("random", {"density": -0.1}, "density"),
    ("city", {"block_size": 0.5}, "block_size"),
    ("city", {"street_width": 0}, "street_width"),
    ("city", {"jitter": 1.0}, "jitter"),
    ("city", {"fill": 1.5}, "fill"),
    ("city", {"plaza": -1}, "plaza"),
    ("rooms", {"room_size": 2}, "room_size"),
    ("rooms", {"door_width": 0}, "door_width"),
    ("rooms", {"corridor_width": -1}, "corridor_width"),
    ("rooms", {"extra_doors": 2.0}, "extra_doors"),
    ("city", {"connectivity": 6}, "connectivity"),
    ("rooms", {"cell_size_m": 0.0}, "cell_size_m"),
    ("city", {"colour": "red"}, "colour"),
]


@pytest.mark.parametrize(("kind", "params", "word"), BAD_PARAMS, ids=[f"{k}-{w}" for k, _, w in BAD_PARAMS])
def test_bad_generator_params(kind: str, params: dict, word: str) -> None:
    with pytest.raises(MapError) as err:
        generate(kind, 20, 30, seed=0, **params)
    message = str(err.value)
    assert message.startswith(f"{kind}:") and word in message and "\n" not in message


@pytest.mark.parametrize(("height", "width", "seed"), [(0, 5, 0), (5, -1, 0), (5, 5, -1), (5.0, 5, 0)])
def test_bad_size_or_seed(height: int, width: int, seed: int) -> None:
    with pytest.raises(MapError, match="height|width|seed"):
        generate("city", height, width, seed=seed)


def test_unknown_generator() -> None:
    with pytest.raises(MapError, match="'forest'.*city, random, rooms"):
        generate("forest", 10, 10, seed=0)


def test_no_free_cell_drawn_is_a_map_error() -> None:
    with pytest.raises(MapError, match="no free cell"):
        random_obstacles(2, 2, seed=1, density=0.999)
