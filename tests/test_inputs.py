"""Issue 32: a user's mistake gets one line and exit 2, never a traceback or a plausible result;
numbers are finite and in range, outputs are checked before the work, sizes before allocation."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from hmars_rl.cli import main
from hmars_rl.cli import eval as eval_verb
from hmars_rl.world.memory import ENV_VAR

ROOT = Path(__file__).resolve().parent.parent
CKPT = str(ROOT / "checkpoints" / "default.pt")


def error_line(capsys, argv: list[str]) -> str:
    """The one ``hmars: error:`` line that ``hmars ARGV`` prints (asserting exit 2, one line)."""
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("hmars: error:"), (argv, rc, err)
    return lines[0]


def yaml_file(tmp_path: Path, text: str | bytes, name: str = "c.yaml") -> str:
    p = tmp_path / name
    p.write_bytes(text) if isinstance(text, bytes) else p.write_text(text)
    return str(p)


@pytest.mark.parametrize("text,needle", [
    ("train:\n  ppo:\n    lr: .inf\n", "train.ppo.lr: must be a finite number, got inf"),
    ("env:\n  reward:\n    defuse: .nan\n", "env.reward.defuse: must be a finite number, got nan"),
    ("env:\n  reward:\n    time_penalty: -1.0e+308\n", "env.reward.time_penalty: -1e+308 is out of range"),
    ("env:\n  reward:\n    time_penalty: -1e308\n", "got '-1e308' (a string: YAML reads an exponent as text"),
    ("env:\n  seed: 100000000000000000000000\n", "env.seed: 100000000000000000000000 does not fit in 64 bits"),
    ("env:\n  seed: -1\n", "env.seed: a seed must be >= 0, got -1"),
    ("train:\n  eval:\n    heldout_seed: -3\n", "train.eval.heldout_seed: a seed must be >= 0, got -3"),
])
def test_config_numbers_are_finite_and_in_range(tmp_path, capsys, text, needle):
    assert needle in error_line(capsys, ["world", "--config", yaml_file(tmp_path, text)])


def test_a_graph_team_with_augmented_region_images_is_refused_before_any_work(tmp_path, capsys):
    text = "train:\n  policy:\n    region_arch: graph\n  teacher:\n    augment_regions: true\n"
    line = error_line(capsys, ["train", "--config", yaml_file(tmp_path, text), "--quiet", "--name", "g"])
    assert "teacher.augment_regions: true needs policy.region_arch cnn" in line and "got region_arch graph" in line


def test_contradictions_name_both_values(tmp_path, capsys):
    line = error_line(capsys, ["world", "--config", yaml_file(tmp_path, "env:\n  max_steps: 100\n  max_steps: 200\n")])
    assert "key 'max_steps' given twice: '100' (line 2) and '200' (line 3)" in line
    line = error_line(capsys, ["world", "--config", yaml_file(tmp_path, "env:\n  humans:\n    pd: 0.3\n    pfa: 0.6\n")])
    assert "env.humans.pfa: the false-alarm rate 0.6 is above the detection probability pd 0.3" in line


@pytest.mark.parametrize("text,needle", [
    (bytes(range(256)), "not a YAML text file (byte 0x80 at offset 128 is not UTF-8)"),
    ("env:\n  max_steps: [1, 2\n", "not valid YAML"),
    ("- env\n- train\n", "config: expected a mapping of ExperimentConfig fields, got ['env', 'train']"),
    ("[]\n", "config: expected a mapping of ExperimentConfig fields, got []"),
    ("42\n", "got 42"),
])
def test_binary_malformed_or_non_mapping_yaml_is_one_line(tmp_path, capsys, text, needle):
    assert needle in error_line(capsys, ["world", "--config", yaml_file(tmp_path, text)])


def test_every_yaml_of_the_cli_gets_the_same_checks(tmp_path, capsys):
    listed = yaml_file(tmp_path, "- dyads\n")
    assert "expected a mapping of StudyConfig fields" in error_line(capsys, ["study", "--study", listed])
    assert "not a YAML text file" in error_line(capsys, ["guide", "--guidance", yaml_file(tmp_path, b"\xff\xfe")])


@pytest.mark.parametrize("argv,needle", [
    (["run", "--steps", "0"], "--steps: must be >= 1, got 0"),
    (["run", "--steps", "-5"], "--steps: must be >= 1, got -5"),
    (["run", "--compliance", "nan"], "--compliance: must be a finite number, got 'nan'"),
    (["demo", "--steps", "0"], "--steps: must be >= 1, got 0"),
    (["eval", CKPT, "--episodes", "0"], "--episodes: must be >= 1, got 0"),
    (["eval", CKPT, "--workers", "0"], "--workers: must be >= 1, got 0"),
    (["eval", CKPT, "--temperature", "inf"], "--temperature: must be a finite number"),
    (["bench", "env", "--repeats", "0"], "--repeats: must be >= 1, got 0"),
    (["bench", "env", "--threads", "0"], "--threads: must be >= 1, got 0"),
    (["bench", "env", "--batch-sizes", "64", "0"], "--batch-sizes: must be >= 1, got 0"),
    (["bench", "task", "--workers", "0"], "--workers: must be >= 1, got 0"),
    (["train", "--seeds", "-1"], "--seeds: expected distinct seeds >= 0"),
    (["study", "--dyads", "0"], "--dyads: must be >= 1, got 0"),
    (["guide", "--frame-every", "0"], "--frame-every: must be >= 1, got 0"),
    (["world", "--levels", "abc"], "--levels: expected a whole number, got 'abc'"),
    (["world", "den312d", "--maps-dir", "no_such_dir"], "--maps-dir: no_such_dir: no such folder"),
    (["eval", CKPT, "--maps-dir", "no_such_dir"], "--maps-dir: no_such_dir: no such folder"),
])
def test_counts_and_folders_are_checked_by_argparse_types(capsys, argv, needle):
    line = error_line(capsys, argv)
    assert needle in line and f"(see hmars {argv[0]} --help)" in line


def test_outputs_are_checked_before_the_work(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    unwritable = "/proc/hmars_no_such_dir/out"
    cases = [
        (["world", "--json", str(tmp_path)], f"--json: {tmp_path} is a folder; give a file path"),
        (["world", "--json", f"{afile}/w.json"], f"--json: cannot write {afile}: {afile} is a file, not a folder"),
        (["world", "--render", f"{unwritable}.png"], "--render: cannot write /proc/hmars_no_such_dir: /proc is not writable"),
        (["run", "--render", str(tmp_path)], "--render: "),
        (["demo", "--out", str(afile)], f"--out: {afile} is a file; give a folder"),
        (["export", CKPT, "--out", f"{afile}/x"], "--out: cannot write"),
        (["guide", "--schema", f"{unwritable}.json"], "--schema: cannot write"),
        (["study", "--out", f"{afile}/s"], "--out: cannot write"),
        (["bench", "planners", "--plot", str(tmp_path)], "--plot: "),
        (["train", "--json", f"{unwritable}.json"], "--json: cannot write"),
    ]
    for argv, needle in cases:
        assert needle in error_line(capsys, argv), argv
    assert not list(tmp_path.glob("*.json")) and afile.read_text() == "x"


def untimed(episode: dict) -> dict:
    return {k: v for k, v in episode.items() if k != "seconds" and not k.startswith("replan_ms")}


def test_eval_writes_each_episode_as_it_finishes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "e.json"
    argv = ["eval", CKPT, "--episodes", "2", "--steps", "5", "--planners", "hmars", "--workers", "1", "--quiet",
            "--json", str(out)]

    def crash(path, payload):
        raise KeyboardInterrupt  # the evaluation dies just before its JSON

    monkeypatch.setattr(eval_verb, "write_json", crash)
    assert main(argv) == 130
    partial = Path(f"{out}.partial.jsonl")
    episodes = [json.loads(ln) for ln in partial.read_text().splitlines()]
    assert [e["planner"] for e in episodes] == ["hmars", "hmars"] and not out.exists()
    monkeypatch.undo()
    capsys.readouterr()
    assert main(argv) == 0
    report = json.loads(out.read_text())
    assert [untimed(e) for e in report["episodes"]] == [untimed(e) for e in episodes]
    assert not partial.exists()  # the final JSON as before, the partial gone


def test_sizes_are_refused_before_allocation(tmp_path, capsys, monkeypatch):
    huge = yaml_file(tmp_path, "env:\n  map:\n    height: 100000\n    width: 100000\n")
    t0 = time.perf_counter()
    line = error_line(capsys, ["world", "--config", huge])
    assert time.perf_counter() - t0 < 5  # milliseconds: no map is made
    assert "a 100000x100000 map would need about 2,980.2 GB of memory, above the limit of" in line
    assert ENV_VAR in line
    monkeypatch.setenv(ENV_VAR, "0.5")
    assert main(["world"]) == 0  # a 64x64 map: about 1.3 MB
    capsys.readouterr()
    line = error_line(capsys, ["bench", "env", "--maps", "procedural64", "--batch-sizes", "4096", "--quiet"])
    assert "4096 simulator(s) on 1 64x64 map(s) would need about 1.0 GB of memory, above the limit of 0.5 GB" in line
    monkeypatch.setenv(ENV_VAR, "lots")
    assert f"{ENV_VAR}: expected a positive number of GB, got 'lots'" in error_line(capsys, ["world"])


@pytest.mark.parametrize("content,needle", [
    (b"\x00\x01" + bytes(range(128, 256)), "not a session log (byte 0x80 at offset"),
    (b'{"kind": "nope"}\n', "line 1 is not a session log entry"),
    (b"not json\n", "line 1 is not JSON"),
])
def test_serve_analyse_refuses_what_is_not_a_session_log(tmp_path, capsys, content, needle):
    log = tmp_path / "s.jsonl"
    log.write_bytes(content)
    assert needle in error_line(capsys, ["serve", "--analyse", str(log)])


def test_maps_fetch_refuses_a_base_url_that_is_no_address(tmp_path, capsys):
    line = error_line(capsys, ["maps", "fetch", "Boston_0_1024", "--base-url", "nowhere", "--dest", str(tmp_path)])
    assert "--base-url must be an http(s):// or file:// address, got 'nowhere'" in line
