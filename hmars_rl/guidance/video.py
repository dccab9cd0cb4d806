"""One episode as a person would watch it under each of the four descriptive types (paper 4.2).

:func:`four_types_video` plays one seeded episode and, at every ``frame_every``-th step, draws
one human's minimap under each descriptive type (1 state PMF, 2 regional, 3 local PMF, 4
dynamic) side by side, with the arrows and path (modality ``both``), a time bar and a legend
(:func:`~hmars_rl.guidance.minimap.side_by_side`). The four panels show the *same* moment: one
episode is played, steered (with ``guidance.steer``) by the stream of the config's own type; the
other three types' streams are fed the same raw decisions and only drawn. Written as H.264 MP4
through the ``imageio-ffmpeg`` wheel's ffmpeg (:func:`~hmars_rl.guidance.frames.ffmpeg_exe`),
or as a GIF when there is no ffmpeg.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.guidance.frames import ffmpeg_exe, save_gif, save_mp4
from hmars_rl.guidance.minimap import for_gif, side_by_side, stream_frame
from hmars_rl.guidance.streams import TeamGuidance
from hmars_rl.rollout.episode import make_episode, run_episode

TYPES = (1, 2, 3, 4)
TYPE_NAMES = {1: "1 state PMF", 2: "2 regional", 3: "3 local PMF", 4: "4 dynamic"}


def four_types_video(env_config, guidance_config: GuidanceConfig, out_stem: str | Path, *, planner: str = "hmars",
                     planner_params: dict | None = None, steps: int | None = None, human: str | None = None,
                     compliance: float = 1.0, px: int = 320, zoom: str = "auto", frame_every: int = 2,
                     fps: float = 6.0, mp4: bool = True) -> dict:
    """Play one episode and write its four-type side-by-side video (module docstring).

    :param env_config: the simulator's config (its seed is the episode's).
    :param guidance_config: the guidance; each panel uses it with ``modality='both'`` and its type.
    :param out_stem: the video's path without suffix (``.mp4``, or ``.gif`` without ffmpeg).
    :param human: whose display is drawn (default: the first human).
    :param px: each panel's map size in pixels (the longer side).
    :param frame_every: draw every k-th step (and the last).
    :param mp4: False: always the GIF.
    :return: ``{'path', 'format', 'frames', 'steps', 'seed', 'human', 'steering_type', ...}``.
    """
    steps = steps or env_config.max_steps
    ep = make_episode(env_config, planner, planner_params=planner_params or {}, compliance=compliance,
                      human_seed=env_config.seed)
    core = ep.core
    world = core.worlds[0]
    teams = {k: TeamGuidance(dataclasses.replace(guidance_config, modality="both", heatmap=k, streams=[], changes=[]),
                             env_config, world, core.agent_names, core.agent_group) for k in TYPES}
    human = human or teams[1].humans[0]
    if human not in teams[1].humans:
        raise ValueError(f"human {human!r} is not one of the team's humans ({', '.join(teams[1].humans)})")
    steering = guidance_config.heatmap
    steer_hook = teams[steering].hook()
    frames = []

    def draw(view) -> None:
        t = int(view.t[0])
        panels = [stream_frame(teams[k], view, human, px=px, zoom=zoom) for k in TYPES]
        title = (f"{world.grid.name}, seed {env_config.seed}, {human}: the four descriptive types at the same step "
                 f"(the episode steered by type {steering}'s stream)")
        frames.append(side_by_side(panels, t, steps, guidance_config.step_seconds, title))

    def on_step(view, decisions) -> None:
        for k in TYPES:  # the drawn-only streams see the raw decisions, as the steering one does
            if k != steering:
                teams[k].step(view, decisions)
        steer_hook(view, decisions)
        if int(view.t[0]) % frame_every == 0:
            draw(view)

    log = run_episode(core, ep.planner, humans=ep.humans, seed=env_config.seed, max_steps=steps, on_step=on_step)
    stem = Path(out_stem)
    if mp4 and ffmpeg_exe() is not None:
        path, fmt = save_mp4(frames, stem.with_suffix(".mp4"), fps=fps), "mp4"
    else:
        path, fmt = save_gif([for_gif(f) for f in frames], stem.with_suffix(".gif"), ms_per_frame=int(1000 / fps)), "gif"
    return {"path": str(path), "format": fmt, "frames": len(frames), "frame_size": list(frames[0].size),
            "steps": log.steps, "seed": env_config.seed, "human": human, "steering_type": steering,
            "types": [TYPE_NAMES[k] for k in TYPES], **{k: log.summary()[k] for k in ("confirmed", "defused")}}
