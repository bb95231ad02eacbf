"""One camera's frames as one H.264 mp4 (PyAV), frame k at exactly k / fps seconds.

Frames are encoded without B-frames and with a short group of pictures (2, as lerobot encodes), so
that a reader seeking to an episode's ``from_timestamp`` decodes little, and presentation timestamps
are the frame indices in a ``1/fps`` time base (no reordering, no offset). x264's ``veryfast`` preset
halves the encoding time of the default one (measured: 3 cameras x 654 frames of 128 x 128 noise,
7 s -> 3.5 s on one core) for slightly larger files.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np

CODEC = "libx264"
PIX_FMT = "yuv420p"


def even_shape(height: int, width: int) -> tuple[int, int]:
    """yuv420p needs even sides: odd ones are padded by one pixel (the edge repeated)."""
    return height + height % 2, width + width % 2


class Mp4Writer:
    """Appends uint8 RGB frames (H, W, 3) to ``path`` at ``fps``; :meth:`close` finishes the file."""

    def __init__(self, path: Path, fps: int, height: int, width: int, crf: int = 23, gop: int = 2) -> None:
        self.path = path
        self.shape = (height, width)
        self.frames = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        options = {"crf": str(crf), "g": str(gop), "bf": "0", "preset": "veryfast"}
        self._stream = self._container.add_stream(CODEC, rate=fps, options=options)
        self._stream.height, self._stream.width = even_shape(height, width)
        self._stream.pix_fmt = PIX_FMT
        self._stream.codec_context.time_base = Fraction(1, fps)

    def add(self, rgb: np.ndarray) -> None:
        """Append frames: (H, W, 3) or (N, H, W, 3) uint8."""
        rgb = np.asarray(rgb, np.uint8)
        for image in rgb.reshape(-1, *rgb.shape[-3:]):
            if image.shape[:2] != self.shape:
                raise ValueError(f"{self.path}: frame of {image.shape[:2]}, the video is {self.shape}")
            pad_h, pad_w = self._stream.height - image.shape[0], self._stream.width - image.shape[1]
            if pad_h or pad_w:
                image = np.pad(image, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self._mux(frame)
            self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            self._mux(None)
            self._container.close()
            self._container = None

    def _mux(self, frame: av.VideoFrame | None) -> None:
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def video_info(height: int, width: int, fps: int) -> dict[str, object]:
    """The ``info`` entry lerobot keeps for a video feature in ``meta/info.json``."""
    h, w = even_shape(height, width)
    return {"video.height": h, "video.width": w, "video.codec": "h264", "video.pix_fmt": PIX_FMT,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}
