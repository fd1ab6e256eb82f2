"""Numbered PNG frames written atomically, then one video of them."""
import contextlib
import os
import re
import signal
import threading
from pathlib import Path

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import numpy as np

_FRAME = re.compile(r"frame_\d+\.png")
TEMP_PREFIX = ".partial-"  # temp files: same folder (so os.replace is atomic), hidden, easy to sweep


def _write_png(path, image):
    """Encode ``image`` as PNG into ``path`` (the seam tests replace to simulate a failing encoder)."""
    iio.imwrite(path, image, extension=".png")


@contextlib.contextmanager
def interrupts_deferred():
    """Hold a Ctrl+C (SIGINT) until the block ends, then raise it: a file write is never
    cut in the middle of a library's own bookkeeping (which can print stray tracebacks)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt


def _as_uint8_image(image):
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"an (H, W, 3) image expected, got shape {image.shape}")
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    return image[:, :, :3]


def _even(image):
    """Pad to even height and width by repeating the last row/column (libx264 with yuv420p needs even sizes)."""
    height, width = image.shape[:2]
    return np.pad(image, ((0, height % 2), (0, width % 2), (0, 0)), mode="edge")


class FrameWriter:
    """Writes frame_00000.png, frame_00001.png, ... into ``out_dir``; ``finish()`` assembles
    ``out_dir/<folder name>.mp4`` (or a GIF where no MP4 encoder works).

    A new writer clears its folder of a previous run's frames, video and temp files, so runs
    never mix (one writer per folder at a time). Each PNG is written under a temp name in the
    same folder and renamed into place, so an interrupted write leaves no partial frame.
    """

    def __init__(self, out_dir, video=True, fps=30):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.video = video
        self.fps = fps
        self.name = self.out_dir.resolve().name
        self.frame_paths = []
        self._finished = False
        self.video_path = None
        for entry in self.out_dir.iterdir():
            stale = (_FRAME.fullmatch(entry.name) or entry.name.startswith(TEMP_PREFIX)
                     or entry.name in (f"{self.name}.mp4", f"{self.name}.gif"))
            if stale and entry.is_file():
                entry.unlink()

    def write(self, image):
        """Write the next frame (an (H, W, 3) uint8 image, or floats in [0, 1]); returns its path."""
        image = _as_uint8_image(image)
        path = self.out_dir / f"frame_{len(self.frame_paths):05d}.png"
        temp = self.out_dir / f"{TEMP_PREFIX}{path.name}"
        with interrupts_deferred():
            try:
                _write_png(temp, image)
                os.replace(temp, path)
            except BaseException:  # never leave a partial file behind
                temp.unlink(missing_ok=True)
                raise
            self.frame_paths.append(path)
        return path

    def finish(self):
        """Assemble the frames written so far into a video; returns its path (None without
        frames or with video=False). Safe to call after an interrupted run, and more than once."""
        if self._finished or not self.video or not self.frame_paths:
            return self.video_path
        self._finished = True
        final = self.out_dir / f"{self.name}.mp4"
        temp = self.out_dir / f"{TEMP_PREFIX}{self.name}.mp4"
        try:
            writer = imageio_v2.get_writer(temp, format="FFMPEG", fps=self.fps, codec="libx264",
                                           pixelformat="yuv420p", macro_block_size=1, quality=8)
            try:
                for path in self.frame_paths:
                    writer.append_data(_even(iio.imread(path)[:, :, :3]))
            finally:
                writer.close()
            os.replace(temp, final)
        except Exception as error:  # no ffmpeg or no libx264: a GIF needs only Pillow
            temp.unlink(missing_ok=True)
            print(f"[render] MP4 encoding failed ({type(error).__name__}: {error}); writing a GIF instead")
            final = self.out_dir / f"{self.name}.gif"
            temp = self.out_dir / f"{TEMP_PREFIX}{self.name}.gif"
            try:
                iio.imwrite(temp, [iio.imread(path)[:, :, :3] for path in self.frame_paths],
                            extension=".gif", duration=1000.0 / self.fps, loop=0)
                os.replace(temp, final)
            except BaseException:
                temp.unlink(missing_ok=True)
                raise
        except BaseException:
            temp.unlink(missing_ok=True)
            raise
        self.video_path = final
        return final
