"""Episode recordings: MP4 videos of a presentation camera, and rerun ``.rrd`` timelines.

Both are optional extras (``pip install -e '.[video]'`` / ``'.[rerun]'``) and imported only
when asked for. A recording never changes a result: frames are rendered from the
simulation state after each step, which rendering does not touch.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from .suites import Episode

BAR_HEIGHT = 14  # pixels of each labelled bar, at least; 1/24 of a taller frame's height
REWARD_COLOUR = (40, 200, 60)
TIME_COLOUR = (120, 130, 140)


def bar_height(frame_height: int) -> int:
    return max(BAR_HEIGHT, round(frame_height / 24))


@cache
def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)  # Pillow's own scalable font (FreeType)
    except (TypeError, OSError, ImportError):  # an old Pillow, or one without FreeType
        return ImageFont.load_default()


def overlay_bars(frame: np.ndarray, reward: float, max_reward: float, step: int,
                 horizon: int) -> np.ndarray:
    """Two labelled bars over the top of ``frame``: the step's reward against the task's
    maximum (green, "reward 3/5") and the steps played against the horizon (grey,
    "step 120/1000"). The rest of the frame is untouched."""
    from PIL import Image, ImageDraw

    frame = np.array(frame[..., :3], dtype=np.uint8)  # a copy: the caller's frame stays
    height = bar_height(frame.shape[0])
    band = frame[:2 * height]  # drawn apart, so no glyph reaches below the bars
    image = Image.fromarray(band)
    draw = ImageDraw.Draw(image, "RGBA")
    width = image.width
    bars = ((reward / max_reward if max_reward else 0.0, REWARD_COLOUR,
             f"reward {reward:g}/{max_reward:g}"),
            (step / horizon if horizon else 0.0, TIME_COLOUR, f"step {step}/{horizon}"))
    for index, (fraction, colour, label) in enumerate(bars):
        top, bottom = index * height, (index + 1) * height - 1
        draw.rectangle((0, top, width - 1, bottom), fill=(0, 0, 0, 160))
        filled = int(width * min(max(fraction, 0.0), 1.0))
        if filled:
            draw.rectangle((0, top, filled - 1, bottom), fill=(*colour, 255))
        draw.text((3, top + 1), label, fill=(255, 255, 255), font=_font(height - 3),
                  stroke_width=1, stroke_fill=(0, 0, 0))
    frame[:2 * height] = np.asarray(image)[:band.shape[0]]
    return frame


class VideoRecorder:
    """An MP4 of ``env.render()`` at the control rate, with labelled reward and time bars."""

    def __init__(self, env: Any, path: Path, horizon: int | None = None):
        import imageio.v2 as imageio

        self.env = env
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        fps = env.metadata.get("render_fps", 30)
        self.writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7,
                                         macro_block_size=1, ffmpeg_log_level="error")
        raw = env.unwrapped
        self.max_reward = float(getattr(getattr(raw, "task", None), "max_reward", 1.0)) or 1.0
        self.horizon = horizon or (env.spec.max_episode_steps if env.spec else None) or 1

    def on_reset(self, obs: dict, info: dict) -> None:
        self.writer.append_data(overlay_bars(self.env.render(), 0.0, self.max_reward, 0,
                                             self.horizon))

    def on_infer(self, step: int, latency_s: float) -> None:
        pass

    def on_step(self, step: int, obs: dict, action: np.ndarray, reward: float,
                info: dict) -> None:
        frame = self.env.render()
        self.writer.append_data(overlay_bars(frame, reward, self.max_reward, step,
                                             self.horizon))

    def close(self) -> None:
        self.writer.close()


class RerunRecorder:
    """A rerun timeline per episode: every camera, joint states, actions, reward terms, and
    each inference call's latency, on the ``step`` sequence timeline."""

    def __init__(self, path: Path, recording_id: str, instruction: str):
        import rerun as rr

        self.rr = rr
        path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream("reactvla-bench", recording_id=recording_id)
        self.stream.save(str(path))
        self.stream.log("instruction", rr.TextDocument(instruction), static=True)

    def _log_obs(self, obs: dict) -> None:
        for camera, image in obs.get("images", {}).items():
            self.stream.log(f"cameras/{camera}", self.rr.Image(image))
        if "state" in obs:
            self.stream.log("robot/state", self.rr.Scalars(np.asarray(obs["state"], float)))

    def on_reset(self, obs: dict, info: dict) -> None:
        self.stream.set_time("step", sequence=0)
        self._log_obs(obs)

    def on_infer(self, step: int, latency_s: float) -> None:
        self.stream.set_time("step", sequence=step)
        self.stream.log("policy/latency_ms", self.rr.Scalars([latency_s * 1000.0]))

    def on_step(self, step: int, obs: dict, action: np.ndarray, reward: float,
                info: dict) -> None:
        self.stream.set_time("step", sequence=step)
        self._log_obs(obs)
        self.stream.log("robot/action", self.rr.Scalars(np.asarray(action, float)))
        self.stream.log("reward/step", self.rr.Scalars([reward]))
        for term, value in info.get("reward_terms", {}).items():
            self.stream.log(f"reward/{term}", self.rr.Scalars([float(value)]))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


class Recorders:
    """Several recorders behind one."""

    def __init__(self, recorders: list):
        self.recorders = recorders

    def on_reset(self, obs: dict, info: dict) -> None:
        for recorder in self.recorders:
            recorder.on_reset(obs, info)

    def on_infer(self, step: int, latency_s: float) -> None:
        for recorder in self.recorders:
            recorder.on_infer(step, latency_s)

    def on_step(self, step: int, obs: dict, action: np.ndarray, reward: float,
                info: dict) -> None:
        for recorder in self.recorders:
            recorder.on_step(step, obs, action, reward, info)

    def close(self) -> None:
        for recorder in self.recorders:
            recorder.close()


def recorder_for(config: Any, env: Any, episode: Episode) -> Recorders | None:
    """The recorders a run's ``config`` asks for in ``episode``, or None."""
    if config.record_episodes is not None and episode.index >= config.record_episodes:
        return None
    recorders: list = []
    stem = episode.stem(config.env_id, config.policy)
    if config.video_dir:
        recorders.append(VideoRecorder(env, Path(config.video_dir) / f"{stem}.mp4",
                                       episode.step_limit))
    if config.rerun_dir:
        instruction = getattr(env.unwrapped, "instruction", "")
        recorders.append(RerunRecorder(Path(config.rerun_dir) / f"{stem}.rrd", stem,
                                       instruction))
    return Recorders(recorders) if recorders else None
