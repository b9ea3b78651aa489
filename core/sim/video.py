"""One game as a video file: every frame drawn by ``core.sim.draw`` with a heads-up line (step, score, the units
placed), written as H.264 MP4 (imageio with the ffmpeg of the imageio-ffmpeg wheel) or as an animated GIF.

A game of N steps gives N + 1 video frames: the start state and the state after each step. The file appears only
when it is complete (written beside its target, then renamed), so a refused or failed export leaves nothing.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from core.errors import Refused
from core.sim.draw import draw_frame

VIDEO_SUFFIXES = (".mp4", ".gif")
DEFAULT_FPS = 10.0  # twice the 3D scene's "1x": a 400-step game takes 40 s
VIDEO_CELL_PX = 64
MP4_QUALITY = 8  # imageio's 1..10; 8 is crf 10 for libx264: flat colours stay clean
PAD_COLOUR = (35, 35, 40)


def video_suffix(path: str | os.PathLike[str]) -> str:
    """``.mp4`` or ``.gif`` from ``path``'s suffix; anything else is refused with the choices."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise Refused(f"a video must end in .mp4 or .gif, got {Path(path).name!r}")
    return suffix


def describe_placed(units: Sequence[Mapping[str, Any]]) -> str:
    """``onion at (1, 0), 2 onions in the pot at (3, 0)``, or ``nothing (the clean start)``."""
    parts = []
    for unit in units:
        if unit["kind"] == "pot_onions":
            count = unit.get("count", 1)
            parts.append(f"{count} onion{'s' if count > 1 else ''} in the pot at ({unit['x']}, {unit['y']})")
        else:
            parts.append(f"{unit['kind']} at ({unit['x']}, {unit['y']})")
    return ", ".join(parts) or "nothing (the clean start)"


def hud_line(frame: Mapping[str, Any], *, steps: int, units: Sequence[Mapping[str, Any]]) -> str:
    """The heads-up text of one video frame: step and score so far, then (on its own line) the units placed."""
    return (f"step {frame['timestep']}/{steps} · score {frame.get('score_so_far', 0)}\n"
            f"placed: {describe_placed(units)}")


def video_frame(frame: Mapping[str, Any], *, steps: int, units: Sequence[Mapping[str, Any]],
                cell_px: int = VIDEO_CELL_PX) -> Image.Image:
    """One video frame as drawn before padding: the kitchen with the placed cells marked and the heads-up line."""
    return draw_frame(frame, cell_px=cell_px, marked=[(u["x"], u["y"]) for u in units],
                      hud=hud_line(frame, steps=steps, units=units))


def _padded(image: Image.Image, size: tuple[int, int]) -> np.ndarray:
    """``image`` on a ``size`` canvas (top left), as H.264's 4:2:0 needs even sides and every frame one size."""
    if image.size != size:
        canvas = Image.new("RGB", size, PAD_COLOUR)
        canvas.paste(image.crop((0, 0, min(image.width, size[0]), min(image.height, size[1]))), (0, 0))
        image = canvas
    return np.asarray(image)


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so writers pick the same format); renamed onto ``path`` when
    the block ends normally, removed when it raises."""
    target = Path(path)
    if not target.parent.is_dir():
        raise Refused(f"the folder {str(target.parent)!r} does not exist")
    handle, temporary = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=target.suffix, dir=target.parent)
    os.close(handle)
    try:
        yield Path(temporary)
        os.replace(temporary, target)
    finally:
        if os.path.exists(temporary):
            os.remove(temporary)


def _write_mp4(path: Path, images: Iterator[np.ndarray], fps: float) -> None:
    import imageio.v2 as imageio

    writer = imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=MP4_QUALITY,
                                pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="error",
                                output_params=["-movflags", "+faststart"])
    try:
        for image in images:
            writer.append_data(image)
    finally:
        writer.close()


def _exact_palette(image: np.ndarray) -> Image.Image:
    """``image`` as a palette image with its own colours exactly when it has at most 256, else quantised."""
    picture = Image.fromarray(image)
    counted = picture.getcolors(256)
    if counted is None:
        return picture.quantize(256)
    palette = np.array(sorted(rgb for _, rgb in counted), dtype=np.uint32)
    keys = (palette[:, 0] << 16) | (palette[:, 1] << 8) | palette[:, 2]
    packed = (image[..., 0].astype(np.uint32) << 16) | (image[..., 1].astype(np.uint32) << 8) | image[..., 2]
    result = Image.fromarray(np.searchsorted(keys, packed).astype(np.uint8), mode="P")
    result.putpalette(palette.astype(np.uint8).ravel().tolist())
    return result


def _write_gif(path: Path, images: Iterator[np.ndarray], fps: float) -> None:
    frames = [_exact_palette(image) for image in images]
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0,
                   disposal=1)


def write_video(frames: Sequence[Mapping[str, Any]], path: str | os.PathLike[str], *, fps: float = DEFAULT_FPS,
                hud_units: Sequence[Mapping[str, Any]] = (), cell_px: int = VIDEO_CELL_PX,
                on_frame: Callable[[int], None] | None = None) -> Path:
    """Write the game ``frames`` (``frame_json`` dicts with ``score_so_far``, the start state first) to ``path``:
    MP4 or GIF by its suffix, one video frame per game frame, ``hud_units`` (the units placed, as JSON dicts)
    marked and named in the heads-up line. ``on_frame(i)`` is called as each frame is drawn (progress)."""
    suffix = video_suffix(path)
    if not frames:
        raise Refused("a video needs at least one frame")
    if not 0.5 <= fps <= 60:
        raise Refused(f"fps must be between 0.5 and 60, got {fps}")
    steps = len(frames) - 1
    first = video_frame(frames[0], steps=steps, units=hud_units, cell_px=cell_px)
    size = (first.width + first.width % 2, first.height + first.height % 2)

    def images() -> Iterator[np.ndarray]:
        for i, frame in enumerate(frames):
            image = first if i == 0 else video_frame(frame, steps=steps, units=hud_units, cell_px=cell_px)
            if on_frame is not None:
                on_frame(i)
            yield _padded(image, size)

    with atomic_path(path) as temporary:
        (_write_mp4 if suffix == ".mp4" else _write_gif)(temporary, images(), fps)
    return Path(path)
