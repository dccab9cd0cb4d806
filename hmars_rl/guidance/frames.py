"""Fast episode frames (PIL, no matplotlib figure per frame) and GIFs.

A frame shows the belief (viridis, scaled to the frame's largest cell probability; obstacles
light grey), each agent's planned path, drones as magenta triangles, humans as orange discs,
confirmed mines as red crosses and defused ones as green plus signs. Colours follow
:mod:`hmars_rl.guidance.render`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np
from PIL import Image, ImageDraw

from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import HmarsError
from hmars_rl.guidance.render import BELIEF_OBSTACLE_RGB
from hmars_rl.planning.base import Decision

try:  # the video extra: a wheel that ships its own ffmpeg binary
    import imageio_ffmpeg
except ImportError:  # pragma: no cover - depends on the install
    imageio_ffmpeg = None

_DRONE = (230, 60, 230)
_HUMAN = (255, 140, 20)
_MINE = (228, 26, 28)
_DEFUSED = (34, 221, 34)


def _viridis() -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)


def frame(view: PlannerView, decisions: Optional[Mapping[str, Decision]] = None, *, scale: Optional[int] = None,
          caption: str = "") -> Image.Image:
    """One RGB frame of the view (and the decisions' paths)."""
    grid = view.world.grid
    h, w = grid.shape
    s = scale or max(1, 512 // max(h, w))
    p = np.where(grid.free, view.belief, 0.0)
    top = float(p.max()) or 1.0
    rgb = _viridis()[np.clip((p / top * 255).astype(int), 0, 255)]
    rgb[~grid.free] = (np.array(BELIEF_OBSTACLE_RGB) * 255).astype(np.uint8)
    img = Image.fromarray(rgb).resize((w * s, h * s), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    centre = lambda rc: (rc[1] * s + s / 2, rc[0] * s + s / 2)  # noqa: E731
    for name, d in (decisions or {}).items():
        if len(d.path) > 1:
            colour = _DRONE if d.group == "drones" else (255, 255, 255)
            draw.line([centre(rc) for rc in d.path.tolist()], fill=colour, width=max(1, s // 2))
    mine_cells = view.mine_cells
    for cell, done in zip(mine_cells[view.mine_confirmed].tolist(), view.mine_defused[view.mine_confirmed].tolist()):
        x, y = centre((cell // w, cell % w))
        r = max(3, int(1.2 * s))
        if done:
            draw.line([(x - r, y), (x + r, y)], fill=_DEFUSED, width=max(2, s))
            draw.line([(x, y - r), (x, y + r)], fill=_DEFUSED, width=max(2, s))
        else:
            draw.line([(x - r, y - r), (x + r, y + r)], fill=_MINE, width=max(2, s))
            draw.line([(x - r, y + r), (x + r, y - r)], fill=_MINE, width=max(2, s))
    for (row, col), group in zip(view.positions.tolist(), view.agent_groups):
        x, y = centre((row, col))
        r = max(3, int(1.2 * s))
        if group == "drones":
            draw.polygon([(x, y - r), (x - r, y + r), (x + r, y + r)], fill=_DRONE, outline=(0, 0, 0))
        else:
            draw.ellipse([x - r, y - r, x + r, y + r], fill=_HUMAN, outline=(0, 0, 0))
    if caption:
        draw.rectangle([0, 0, img.width, 12], fill=(0, 0, 0))
        draw.text((3, 0), caption, fill=(255, 255, 255))
    return img


def save_gif(frames: Sequence[Image.Image], path: str | Path, *, ms_per_frame: int = 120) -> Path:
    """Write frames as a looping GIF."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not frames:
        raise ValueError("no frames to write")
    frames[0].save(path, save_all=True, append_images=list(frames[1:]), duration=ms_per_frame, loop=0, optimize=True)
    return path


def ffmpeg_exe() -> Optional[str]:
    """The ffmpeg program: the ``imageio-ffmpeg`` wheel's own (``pip install hmars-rl[video]``),
    else one on PATH; None when there is neither."""
    if imageio_ffmpeg is not None:
        try:
            return imageio_ffmpeg.get_ffmpeg_exe()
        except RuntimeError:  # the wheel without a binary for this platform
            pass
    return shutil.which("ffmpeg")


def save_mp4(frames: Sequence[Image.Image], path: str | Path, *, fps: float = 8.0) -> Path:
    """Write frames as an H.264 MP4 through ffmpeg (:func:`ffmpeg_exe`).

    Frame sizes are padded to even numbers (H.264 needs them). Raises
    :class:`~hmars_rl.errors.HmarsError` when ffmpeg is missing or fails.
    """
    if not frames:
        raise ValueError("no frames to write")
    exe = ffmpeg_exe()
    if exe is None:
        raise HmarsError(f"{path}: writing MP4 needs ffmpeg: pip install imageio-ffmpeg, or ffmpeg on PATH "
                         "(GIFs need nothing)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = frames[0].size
    w2, h2 = w + w % 2, h + h % 2
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}",
           "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    for im in frames:
        canvas = Image.new("RGB", (w2, h2))
        canvas.paste(im.convert("RGB").resize((w, h)) if im.size != (w, h) else im.convert("RGB"), (0, 0))
        proc.stdin.write(canvas.tobytes())  # type: ignore[union-attr]
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise HmarsError(f"{path}: ffmpeg failed: {err.decode(errors='replace').strip()[:300]}")
    return path
