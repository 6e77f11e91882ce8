"""Video files of a run: H.264 MP4 through imageio-ffmpeg's ffmpeg, or a GIF, and PNG stills."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

VIDEO_NAME, GIF_NAME = "landing.mp4", "landing.gif"


class _Mp4Writer:
    """H.264 MP4 through the ffmpeg binary that the imageio-ffmpeg wheel ships."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        import imageio_ffmpeg

        self.path = path
        self._gen = imageio_ffmpeg.write_frames(
            str(path),
            size,
            fps=fps,
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=8,
            output_params=["-crf", "24", "-preset", "veryfast", "-movflags", "+faststart"],
            ffmpeg_log_level="error",
        )
        self._gen.send(None)

    def add(self, rgb: NDArray[np.uint8]) -> None:
        self._gen.send(np.ascontiguousarray(rgb).tobytes())

    def close(self) -> None:
        self._gen.close()


class _GifWriter:
    """Animated GIF through Pillow: half size, a third of the frames (no encoder needed)."""

    EVERY = 3

    def __init__(self, path: Path, size: tuple[int, int], fps: float):
        self.path, self._size = path, (size[0] // 2, size[1] // 2)
        self._ms = round(1000.0 * self.EVERY / fps)
        self._frames: list[Any] = []
        self._n = 0

    def add(self, rgb: NDArray[np.uint8]) -> None:
        from PIL import Image

        if self._n % self.EVERY == 0:
            img = Image.fromarray(rgb).resize(self._size, Image.Resampling.BILINEAR)
            self._frames.append(img.quantize(colors=128, method=Image.Quantize.MEDIANCUT))
        self._n += 1

    def close(self) -> None:
        if self._frames:
            first, *rest = self._frames
            first.save(self.path, save_all=True, append_images=rest, duration=self._ms, loop=0)


def video_writer(out: Path, size: tuple[int, int], fps: float, fmt: str = "auto"):
    """An MP4 writer when imageio-ffmpeg is installed (or ``fmt="mp4"``), a GIF writer else."""
    if fmt in ("auto", "mp4"):
        try:
            return _Mp4Writer(out / VIDEO_NAME, size, fps)
        except ImportError:
            if fmt == "mp4":
                raise
    return _GifWriter(out / GIF_NAME, size, fps)


def save_png(rgb: NDArray[np.uint8], path: Path) -> Path:
    """Write an RGB array as PNG."""
    from PIL import Image

    Image.fromarray(rgb).save(path, optimize=True)
    return path


# ------------------------------------------------------------------ the observer
