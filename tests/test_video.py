"""The four-type side-by-side video of one episode: MP4 through imageio-ffmpeg, GIF without ffmpeg."""

from __future__ import annotations

import imageio_ffmpeg
import pytest
from PIL import Image

from hmars_rl.envs.config import EnvConfig
from hmars_rl.guidance import video
from hmars_rl.guidance.config import GuidanceConfig
from hmars_rl.guidance.minimap import legend_strip, side_by_side, time_bar


def test_side_by_side_lays_the_panels_out_above_the_time_bar_and_legend():
    panels = [Image.new("RGB", (100, 120 + 10 * i), (i, 0, 0)) for i in range(4)]
    out = side_by_side(panels, 3, 12, 2.0, title="t")
    width = 4 * 100 + 5 * 6
    fs = max(12, min(18, width // 90))
    assert out.width == width
    assert out.height == (fs + 10) + 150 + 6 + time_bar(width, 3, 12, 2.0, fs).height + legend_strip(width, fs).height
    assert out.getpixel((6 + 3 * 106 + 50, fs + 10 + 5)) == (3, 0, 0)  # the fourth panel, in place
    with pytest.raises(ValueError, match="no panels"):
        side_by_side([], 0, 1, 1.0)


def test_the_episode_becomes_an_mp4_with_one_frame_per_drawn_step(tmp_path):
    res = video.four_types_video(EnvConfig(), GuidanceConfig(), tmp_path / "v", steps=5, frame_every=2, px=96)
    assert res["format"] == "mp4" and res["path"].endswith("v.mp4") and res["steps"] == 5
    assert res["frames"] == 3  # steps 0, 2, 4
    n, _ = imageio_ffmpeg.count_frames_and_secs(res["path"])
    assert n == 3
    assert res["frame_size"][0] > 4 * 96  # four panels in a row


def test_without_ffmpeg_the_video_is_a_gif(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "ffmpeg_exe", lambda: None)
    res = video.four_types_video(EnvConfig(), GuidanceConfig(), tmp_path / "v", steps=3, frame_every=1, px=80)
    assert res["format"] == "gif" and res["path"].endswith("v.gif")
    with Image.open(res["path"]) as im:
        assert im.n_frames == 3 and list(im.size) == res["frame_size"]
    with pytest.raises(ValueError, match="not one of the team's humans"):
        video.four_types_video(EnvConfig(), GuidanceConfig(), tmp_path / "w", steps=1, human="human_9")
