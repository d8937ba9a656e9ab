"""Lossless mp4 video for camera frames, encoded and decoded with PyAV.

Codec choice, best first (the first one PyAV's bundled ffmpeg can encode wins):

1. ``libx264rgb`` with ``crf=0``, ``pix_fmt=rgb24``: H.264 High 4:4:4 Predictive
   on RGB planes. Mathematically lossless, so decoded pixels equal the input
   exactly (max error 0). ffmpeg decodes it as ``h264``/``gbrp``.
2. ``libx264`` with ``crf=0``, ``pix_fmt=yuv444p``: lossless in YUV, but the
   RGB->YUV->RGB conversion rounds, so pixels can be off by a few levels.

The whole episode is encoded in memory and handed back as bytes, so the
caller can write it atomically (see :mod:`simreal.data._fsio`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from simreal.data._errors import DatasetError, describe_exception


@dataclass(frozen=True)
class VideoCodec:
    """An encoder configuration for PyAV.

    ``max_pixel_error`` is the largest per-channel absolute difference (in
    uint8 levels) that a decode of this codec's output may show; 0 means
    bit-exact.
    """

    encoder: str
    pix_fmt: str
    options: dict[str, str] = field(default_factory=dict)
    max_pixel_error: int = 0
    encoder_threads: int = 1  # 64x64 frames are too small to gain from frame threads


# Ordered by preference. "ultrafast" keeps encoding cheap next to a 300 steps/s
# env; lossless output is identical for every preset, only the size changes.
CODEC_PREFERENCE = (
    VideoCodec("libx264rgb", "rgb24", {"crf": "0", "preset": "ultrafast"}, max_pixel_error=0),
    VideoCodec("libx264", "yuv444p", {"crf": "0", "preset": "ultrafast"}, max_pixel_error=4),
)


def encoder_available(name: str) -> bool:
    """True when PyAV's ffmpeg has an encoder called ``name``."""
    try:
        av.codec.Codec(name, "w")
    except av.codec.codec.UnknownCodecError:
        return False
    return True


def choose_codec() -> VideoCodec:
    """Return the most faithful codec in :data:`CODEC_PREFERENCE` this PyAV build can encode."""
    for codec in CODEC_PREFERENCE:
        if encoder_available(codec.encoder):
            return codec
    names = ", ".join(c.encoder for c in CODEC_PREFERENCE)
    raise RuntimeError(f"PyAV's ffmpeg has none of the video encoders simreal needs: expected one of {names}")


def encode_video(frames: np.ndarray, fps: int, codec: VideoCodec) -> bytes:
    """Encode uint8 frames ``(T, H, W, 3)`` as an mp4, frame i at pts i / fps seconds."""
    T, H, W, channels = frames.shape
    if channels != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames: expected uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
    buf = io.BytesIO()
    with av.open(buf, mode="w", format="mp4") as container:
        stream = container.add_stream(codec.encoder, rate=fps)
        stream.width, stream.height, stream.pix_fmt = W, H, codec.pix_fmt
        stream.options = dict(codec.options)
        stream.codec_context.thread_count = codec.encoder_threads
        time_base = Fraction(1, fps)
        for i in range(T):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[i]), format="rgb24")
            frame.pts, frame.time_base = i, time_base
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))  # flush delayed frames
    return buf.getvalue()


def probe_codec_info(codec: VideoCodec, fps: int, height: int, width: int) -> dict[str, object]:
    """The LeRobot ``features[...]["info"]`` block for videos made by ``codec``.

    Encodes one black frame and reads back what a decoder reports (codec name
    and stored pixel format), so the block describes the files, not our intent.
    """
    data = encode_video(np.zeros((1, height, width, 3), np.uint8), fps, codec)
    with av.open(io.BytesIO(data)) as container:
        ctx = container.streams.video[0].codec_context
        codec_name, pix_fmt = ctx.name, ctx.format.name
    return {
        "video.height": height,
        "video.width": width,
        "video.codec": codec_name,
        "video.pix_fmt": pix_fmt,
        "video.is_depth_map": False,
        "video.fps": fps,
        "video.channels": 3,
        "has_audio": False,
        "simreal.encoder": codec.encoder,
        "simreal.encoder_pix_fmt": codec.pix_fmt,
        "simreal.encoder_options": dict(codec.options),
        "simreal.max_pixel_error": codec.max_pixel_error,
    }


def decode_video(path: Path, *, expected_frames: int, image_shape: tuple[int, int, int]) -> np.ndarray:
    """Decode a whole mp4 at once into uint8 ``(T, H, W, 3)``.

    Raises :class:`DatasetError` naming ``path`` when the file is missing,
    unreadable, truncated (fewer frames than the index says) or has the wrong
    frame size.
    """
    if not path.is_file():
        raise DatasetError(path, "video file is missing")
    frames: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise DatasetError(path, "file has no video stream")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                frames.append(frame.to_ndarray(format="rgb24"))
    except DatasetError:
        raise
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise DatasetError(path, f"unreadable video ({describe_exception(exc)})") from None
    if len(frames) != expected_frames:
        raise DatasetError(path, f"video has {len(frames)} frames, the episode index expects {expected_frames} (truncated or corrupted file)")
    video = np.stack(frames) if frames else np.zeros((0, *image_shape), np.uint8)
    if video.shape[1:] != tuple(image_shape):
        raise DatasetError(path, f"video frames are {video.shape[1:]}, expected {tuple(image_shape)}")
    return video
