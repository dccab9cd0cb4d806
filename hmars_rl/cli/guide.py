"""``hmars guide``: guidance streams for every human of an episode, or the section 4.2 comparison.

One episode (default): writes to ``--out`` the messages (``messages.jsonl``, one per human per
step), each human's minimap GIF (and MP4 with ``--mp4``), key frames as PNG, the paper's Fig. 2
for the belief of one step, and ``summary.json`` (also ``--json``). ``--compare`` instead runs
the comparison of the four descriptive types over ``--episodes`` seeds and writes its table,
plot and JSON. ``--schema PATH`` writes the message JSON schema.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from hmars_rl.cli.common import (
    add_common,
    check_outputs,
    env_config_for_map,
    nonneg_float,
    nonneg_int,
    positive_int,
    print_summary,
    probability,
    write_json,
)
from hmars_rl.config import load_yaml, to_dict
from hmars_rl.envs.factory import make_worlds
from hmars_rl.errors import ConfigError
from hmars_rl.guidance.compare import comparison_markdown, plot_comparison, run_guidance_comparison
from hmars_rl.guidance.config import GuidanceConfig, StreamConfig, check_heatmap_type, check_modality
from hmars_rl.guidance.frames import save_gif, save_mp4
from hmars_rl.guidance.video import four_types_video
from hmars_rl.guidance.message import message_schema
from hmars_rl.guidance.minimap import for_gif, pmf_scale, stream_frame
from hmars_rl.guidance.render import render_belief_from_view
from hmars_rl.guidance.streams import MessageWriter, TeamGuidance
from hmars_rl.rollout.episode import make_episode, run_episode


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``guide`` verb on the ``hmars`` subparsers."""
    p = subparsers.add_parser("guide", help="guidance per human: messages, minimaps, Fig. 2; --compare: paper 4.2")
    p.add_argument("--map", default=None, help="a named/file map instead of the config's procedural one")
    p.add_argument("--planner", default="hmars", help="the planner whose decisions are turned into guidance")
    p.add_argument("--checkpoint", default=None, help="with --planner learned: the trained team (e.g. checkpoints/default.pt)")
    p.add_argument("--humans", type=positive_int, default=None, help="humans in the team (default: env.humans.count)")
    p.add_argument("--out", default="out/guide", help="output folder (default out/guide)")
    p.add_argument("--seed", type=nonneg_int, default=None, help="episode seed (compare: the first seed)")
    p.add_argument("--steps", type=positive_int, default=None, help="steps per episode (default: env.max_steps; compare: 200)")
    p.add_argument("--guidance", default=None, metavar="YAML", help="a guidance config file (docs/GUIDANCE.md)")
    p.add_argument("--modality", default=None, help="every stream's modality: prescriptive, descriptive, both, dynamic")
    p.add_argument("--type", dest="heatmap", default=None,
                   help="every stream's descriptive type: 1 state_pmf, 2 regional, 3 local_pmf, 4 dynamic")
    p.add_argument("--stream", action="append", default=[], metavar="HUMAN=MODALITY[,TYPE]",
                   help="one human's modality (and type), e.g. human_1=prescriptive or human_0=both,3; repeatable")
    p.add_argument("--compliance", type=probability, default=1.0, help="probability a simulated human follows its guidance")
    p.add_argument("--no-hysteresis", action="store_true", help="show every decision as it comes")
    p.add_argument("--margin", type=nonneg_float, default=None, help="relative switch margin of the hysteresis")
    p.add_argument("--frame-every", type=positive_int, default=2, help="draw every k-th step into the GIFs")
    p.add_argument("--px", type=int, default=512, help="minimap size in pixels (the longer side)")
    p.add_argument("--zoom", choices=["auto", "map"], default="auto",
                   help="auto: zoom on the human for the limited-horizon heatmap; map: always the whole map")
    p.add_argument("--no-frames", action="store_true", help="no minimaps (messages and summary only)")
    p.add_argument("--mp4", action="store_true", help="also write MP4s (ffmpeg of the imageio-ffmpeg wheel, or on PATH)")
    p.add_argument("--four-types", action="store_true",
                   help="one episode's video (OUT/four_types.mp4, GIF without ffmpeg): the human's minimap under the "
                        "four descriptive types side by side, arrows, time bar, legend")
    p.add_argument("--validate", action="store_true", help="check every message against the schema (slow)")
    p.add_argument("--fig2-step", type=nonneg_int, default=None, help="step whose belief Fig. 2 shows (default: mid-episode)")
    p.add_argument("--compare", action="store_true", help="the comparison of the four descriptive types (paper 4.2)")
    p.add_argument("--episodes", type=positive_int, default=20, help="compare: seeded episodes")
    p.add_argument("--plot", default=None, metavar="PNG", help="compare: the plot (default OUT/guidance_compare.png)")
    p.add_argument("--markdown", default=None, metavar="MD", help="compare: also write the table as Markdown")
    p.add_argument("--schema", default=None, metavar="PATH", help="write the message JSON schema to PATH and stop")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p)
    p.set_defaults(func=run)
    return p


def parse_stream(text: str):
    """``HUMAN=MODALITY[,TYPE]`` as a :class:`StreamConfig` (ConfigError on a malformed one)."""

    human, sep, rest = text.partition("=")
    if not sep or not human or not rest:
        raise ConfigError(f"--stream: expected HUMAN=MODALITY[,TYPE], got {text!r}")
    modality, _, heatmap = rest.partition(",")
    return StreamConfig(human=human.strip(), modality=check_modality(modality.strip(), f"--stream {human}"),
                        heatmap=check_heatmap_type(heatmap.strip(), f"--stream {human}") if heatmap else None)


def guidance_config(args: argparse.Namespace, cfg):
    """The guidance config: the experiment's ``guidance`` section (when it has one), or
    ``--guidance``, with the command-line overrides applied; validated."""

    g = load_yaml(GuidanceConfig, args.guidance) if args.guidance else getattr(cfg, "guidance", None) or GuidanceConfig()
    changes: dict = {}
    if args.modality is not None:
        changes["modality"] = check_modality(args.modality, "--modality")
    if args.heatmap is not None:
        changes["heatmap"] = check_heatmap_type(args.heatmap, "--type")
    if args.no_hysteresis:
        changes["hysteresis"] = False
    if args.margin is not None:
        changes["switch_margin"] = args.margin
    if args.stream:
        given = [parse_stream(s) for s in args.stream]
        names = {s.human for s in given}
        changes["streams"] = [s for s in g.streams if s.human not in names] + given
    g = dataclasses.replace(g, **changes)
    g.validate()
    return g


def _experiment(args: argparse.Namespace):
    cfg = env_config_for_map(args)
    if args.humans is not None:
        cfg.env.humans = dataclasses.replace(cfg.env.humans, count=args.humans)
    if args.seed is not None:
        cfg.env.seed = args.seed
    if args.px < 64:
        raise ConfigError(f"--px: must be >= 64, got {args.px}")
    cfg.env.validate()
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run ``hmars guide`` (see the module docstring); returns the exit code."""
    check_outputs(args, files=("schema", "json", "plot", "markdown"), folders=("out",))
    if args.schema:
        path = Path(args.schema)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(message_schema(), indent=2) + "\n")
        print(f"message schema written to {path}")
        return 0
    cfg = _experiment(args)
    gcfg = guidance_config(args, cfg)
    if args.compare:
        return _compare(args, cfg, gcfg, write_json)
    if args.four_types:
        params = {"checkpoint": args.checkpoint} if args.planner == "learned" else {}
        video = four_types_video(cfg.env, gcfg, Path(args.out) / "four_types", planner=args.planner,
                                 planner_params=params, steps=args.steps, compliance=args.compliance, px=args.px,
                                 zoom=args.zoom, frame_every=args.frame_every)
        print_summary({k: video[k] for k in ("path", "format", "frames", "steps", "seed", "human", "defused")})
        write_json(args.json, video)
        return 0
    summary = run_guided_episode(args, cfg, gcfg)
    for k in ("map", "planner", "seed", "steps", "confirmed", "defused"):
        print(f"{k:<20} {summary[k]}")
    for name, h in summary["guidance"]["humans"].items():
        print(f"{name:<20} {h['modality']}, type {h['heatmap']}: {h['switches']} switches "
              f"({h['switches_per_min']:.2f}/min; raw {h['raw_switches_per_min']:.2f}/min), "
              f"{h['path_changes']} path changes (raw {h['raw_path_changes']})")
    for k, v in summary["files"].items():
        print(f"{k:<20} {v}")
    write_json(str(Path(args.out) / "summary.json"), summary)
    write_json(args.json, summary)
    return 0


def _compare(args, cfg, gcfg, write_json) -> int:
    world = make_worlds(cfg.env)[0]
    result = run_guidance_comparison(world, cfg.env, planner=args.planner, episodes=args.episodes,
                                     steps=args.steps or 200, seed=cfg.env.seed, guidance=gcfg,
                                     compliance=args.compliance, progress=not args.quiet)
    plot = Path(args.plot or Path(args.out) / "guidance_compare.png")
    result["plot"] = str(plot_comparison(result, plot))
    text = comparison_markdown(result)
    print(text)
    if args.markdown:
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(text + "\n")
    write_json(args.json or str(Path(args.out) / "guidance_compare.json"), result)
    return 0


def run_guided_episode(args: argparse.Namespace, cfg, gcfg) -> dict:
    """One episode with guidance; writes messages, minimaps and Fig. 2 under ``args.out``."""
    from tqdm import tqdm

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = {"checkpoint": args.checkpoint} if args.planner == "learned" else {}
    ep = make_episode(cfg.env, args.planner, planner_params=params, compliance=args.compliance, human_seed=cfg.env.seed)
    core, planner, humans = ep.core, ep.planner, ep.humans
    team = TeamGuidance(gcfg, cfg.env, core.worlds[0], core.agent_names, core.agent_group)
    steps = args.steps or cfg.env.max_steps
    fig2_step = args.fig2_step if args.fig2_step is not None else steps // 2
    writer = MessageWriter(out / "messages.jsonl", validate=args.validate)
    frames: dict[str, list] = {h: [] for h in team.humans}
    key_frames: dict[str, list[str]] = {h: [] for h in team.humans}
    seen: dict[str, set] = {h: set() for h in team.humans}
    files: dict[str, str] = {"messages": str(writer.path)}
    bar = tqdm(total=steps, desc="guide", unit="step", disable=args.quiet)
    last: dict = {}
    free = core.worlds[0].grid.free

    def fig2(view, t: int) -> str:
        path = out / f"fig2_belief_t{t:04d}.png"
        return str(render_belief_from_view(view, path, pmf_vmax=pmf_scale(view.belief[free])))

    def sink(view, messages) -> None:
        t = int(view.t[0])
        bar.update(1)
        last["view"], last["t"] = view, t
        writer(view, messages)
        if t == fig2_step:
            files["fig2"] = fig2(view, t)
        if args.no_frames:
            return
        for h in team.humans:
            rec = team.stream(h).last
            key = (rec.phase, rec.heatmap.shown if rec.show_heatmap else 0)
            is_key = key not in seen[h] and len(key_frames[h]) < 6
            if t % args.frame_every and not is_key:
                continue
            im = stream_frame(team, view, h, px=args.px, zoom=args.zoom)
            if t % args.frame_every == 0:
                frames[h].append(im if args.mp4 else for_gif(im))
            if is_key:
                seen[h].add(key)
                path = out / f"minimap_{h}_t{t:04d}.png"
                im.save(path)
                key_frames[h].append(str(path))

    try:
        log = run_episode(core, planner, humans=humans, seed=cfg.env.seed, max_steps=steps, on_step=team.hook(sink))
    finally:
        writer.close()
        bar.close()
    if "fig2" not in files and "view" in last:
        files["fig2"] = fig2(last["view"], last["t"])
    if not args.no_frames:
        for h in team.humans:
            im = stream_frame(team, last["view"], h, px=args.px, zoom=args.zoom)
            path = out / f"minimap_{h}_t{last['t']:04d}.png"
            im.save(path)
            key_frames[h].append(str(path))
            gif = [for_gif(f) for f in frames[h]] if args.mp4 else frames[h]
            files[f"gif_{h}"] = str(save_gif(gif or [for_gif(im)], out / f"minimap_{h}.gif", ms_per_frame=150))
            if args.mp4:
                files[f"mp4_{h}"] = str(save_mp4(frames[h] or [im], out / f"minimap_{h}.mp4", fps=6))
            files[f"png_{h}"] = ", ".join(Path(p).name for p in key_frames[h])

    return {"map": core.worlds[0].grid.name, "planner": args.planner, "seed": cfg.env.seed,
            "compliance": args.compliance, **log.summary(), "messages": writer.count,
            "guidance": team.summary(), "guidance_config": to_dict(gcfg), "files": files}
