"""Browser-playable MP4s (H.264, yuv420p) of RGB frames, through PyAV (lerobot's own video library)."""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Sequence

import numpy as np


def write_mp4(path: str | os.PathLike[str], frames: Sequence[np.ndarray], fps: float, scale: int = 1) -> None:
    """Write RGB uint8 frames ``[H, W, 3]`` as an H.264 MP4, each pixel a ``scale`` × ``scale`` block
    (nearest), atomically (a temp file renamed). yuv420p needs even sizes: an odd edge gets one
    more row or column of its last pixels."""
    import av

    if not frames:
        raise ValueError(f"{path}: no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    h, w = frames[0].shape[0] * scale, frames[0].shape[1] * scale
    pad_h, pad_w = h % 2, w % 2
    try:
        with av.open(str(tmp), mode="w", format="mp4") as box:
            stream = box.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
            stream.width, stream.height, stream.pix_fmt = w + pad_w, h + pad_h, "yuv420p"
            stream.options = {"crf": "18", "preset": "veryfast"}
            for f in frames:
                big = np.ascontiguousarray(np.repeat(np.repeat(np.asarray(f, np.uint8), scale, 0), scale, 1))
                if pad_h or pad_w:
                    big = np.pad(big, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
                for packet in stream.encode(av.VideoFrame.from_ndarray(big, format="rgb24")):
                    box.mux(packet)
            for packet in stream.encode():
                box.mux(packet)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
