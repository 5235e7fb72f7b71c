"""The bytes parts of messages (a topic's ``blobs``), decoded: one place for
every process that reads them (depth, detector, VLM stand-in, GUI, ...).

- ``Frame.jpeg`` -> ``decode_jpeg``: H x W x 3 uint8 BGR (OpenCV's order);
- ``Depth.data`` -> ``depth_map``: H x W float32 metres (``kind: metric``) or
  the normalised map (``kind: relative``);
- ``SimFrame.rgb``, ``.depth``, ``.seg`` -> ``sim_rgb``, ``sim_depth``, ``sim_seg``.

Each raises ValueError when the bytes do not fit the header.
"""

from __future__ import annotations

import numpy as np

from .messages import Depth, Frame, SimFrame


def decode_jpeg(frame: Frame) -> np.ndarray:
    """Frame -> H x W x 3 uint8 BGR; ValueError when the bytes are no JPEG."""
    import cv2

    img = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR) if frame.jpeg else None
    if img is None:
        raise ValueError(f"frame {frame.frame_id}: {len(frame.jpeg)} bytes do not decode as JPEG")
    return img


def _array(data: bytes, dtype, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        dt = np.dtype(dtype)
    except TypeError as e:
        raise ValueError(f"{what}: dtype {dtype!r}: {e}") from None
    arr = np.frombuffer(data, dtype=dt)
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{what}: {arr.size} values for {'x'.join(str(n) for n in shape)}")
    return arr.reshape(shape)


def depth_map(msg: Depth) -> np.ndarray:
    """Depth message -> H x W float32 metres (or normalised, for kind "relative")."""
    arr = _array(msg.data, msg.dtype, (msg.height, msg.width), f"depth frame {msg.frame_id}")
    return arr.astype(np.float32) * np.float32(msg.scale)


def sim_rgb(msg: SimFrame) -> np.ndarray:
    """H x W x 3 uint8 RGB of a simulator render."""
    return _array(msg.rgb, np.uint8, (msg.height, msg.width, 3), f"sim frame {msg.frame_id} rgb")


def sim_depth(msg: SimFrame) -> np.ndarray:
    """H x W float32 metres along the optical axis of a simulator render."""
    return _array(msg.depth, np.float32, (msg.height, msg.width), f"sim frame {msg.frame_id} depth")


def sim_seg(msg: SimFrame) -> np.ndarray:
    """H x W int32 object uid per pixel (-1: none) of a simulator render."""
    return _array(msg.seg, np.int32, (msg.height, msg.width), f"sim frame {msg.frame_id} seg")
