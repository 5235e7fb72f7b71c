"""What each pixel shows (floor, wall, object ...): a small U-Net, for depth by geometry.

perception/surface_geometry.py puts floor pixels on the floor plane and walls at
their floor contact's range; this network says which pixels those are. It is
trained on the simulator's surface maps (scripts/train_surface.py,
``make_dataset.py``'s ``surface/<split>``) and saved as one file
(``models/surface-unet-sim.pt``): the weights with the settings that rebuild
the network, so a file of another shape is one clear error, not a crash.

The input is the image at ``size`` (width, height) with one more channel, each
row's normalised image height: the floor lies below the horizon and the
ceiling above it, which the flat colours alone do not say.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..sim.dataset import SURFACES

FORMAT = "dronesem-surface-unet-1"
DEFAULT_SIZE = (160, 120)  # width, height: half the camera's 320 x 240
DEFAULT_WIDTHS = (16, 32, 64, 96, 128)  # the shipped network's five levels (models/README.md)


class SurfaceLoadError(ValueError):
    """A surface network file that cannot be used, with what to do about it."""


def build(widths=DEFAULT_WIDTHS, classes: int = len(SURFACES)):
    import torch
    from torch import nn

    def block(i, o):
        return nn.Sequential(nn.Conv2d(i, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True),
                             nn.Conv2d(o, o, 3, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True))

    class UNet(nn.Module):
        def __init__(self):
            super().__init__()
            w = list(widths)
            self.down = nn.ModuleList([block(4, w[0])] + [block(w[k - 1], w[k]) for k in range(1, len(w))])
            self.up = nn.ModuleList([block(w[k] + w[k - 1], w[k - 1]) for k in range(len(w) - 1, 0, -1)])
            self.head = nn.Conv2d(w[0], classes, 1)

        def forward(self, x):
            skips = []
            for k, d in enumerate(self.down):
                x = d(x if k == 0 else nn.functional.max_pool2d(x, 2))
                skips.append(x)
            for u, s in zip(self.up, reversed(skips[:-1])):
                x = nn.functional.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False)
                x = u(torch.cat([x, s], 1))
            return self.head(x)

    return UNet()


def to_input(bgr: np.ndarray, size=DEFAULT_SIZE) -> np.ndarray:
    """The network's input for one BGR image: 4 x H x W float32 (RGB in 0..1, row height)."""
    import cv2

    w, h = size
    img = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)[:, :, ::-1].astype(np.float32) / 255.0
    rows = np.broadcast_to(np.linspace(-1.0, 1.0, h, dtype=np.float32)[:, None, None], (h, w, 1))
    return np.ascontiguousarray(np.concatenate([img, rows], axis=2).transpose(2, 0, 1))


def save(net, path: str | Path, size=DEFAULT_SIZE, widths=DEFAULT_WIDTHS, extra: dict | None = None) -> None:
    import torch

    torch.save({"format": FORMAT, "size": list(size), "widths": list(widths), "classes": list(SURFACES),
                "state_dict": net.state_dict(), **(extra or {})}, str(path))


class SurfaceNet:
    """A trained surface network, loaded from its file, on the CPU."""

    def __init__(self, path: str | Path, threads: int = 0):
        import torch

        if threads > 0:
            torch.set_num_threads(threads)
        p = Path(path)
        if not p.is_file():
            raise SurfaceLoadError(f"{p}: no surface network file: train one with scripts/train_surface.py "
                                   f"or set depth.geometry: none")
        try:
            ck = torch.load(str(p), map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unreadable file is the same one-line error
            raise SurfaceLoadError(f"{p}: not a surface network file ({type(e).__name__}): "
                                   f"train one with scripts/train_surface.py") from e
        if not isinstance(ck, dict) or ck.get("format") != FORMAT:
            raise SurfaceLoadError(f"{p}: not a {FORMAT} file: train one with scripts/train_surface.py")
        if list(ck.get("classes", [])) != list(SURFACES):
            raise SurfaceLoadError(f"{p}: trained for classes {ck.get('classes')}, this version has "
                                   f"{list(SURFACES)}: train it again with scripts/train_surface.py")
        self.size = tuple(int(v) for v in ck["size"])
        self.widths = tuple(int(v) for v in ck["widths"])
        # scripts/train_surface.py's summary of its training, when it wrote the file
        self.summary = json.loads(ck["summary"]) if isinstance(ck.get("summary"), str) else None
        self.net = build(self.widths)
        try:
            self.net.load_state_dict(ck["state_dict"])
        except RuntimeError as e:
            raise SurfaceLoadError(f"{p}: weights do not fit the network it names: "
                                   f"train it again with scripts/train_surface.py") from e
        self.net.eval()
        self.path = str(p)

    def probabilities(self, bgr: np.ndarray) -> np.ndarray:
        """Classes x H x W softmax at the network's size."""
        import torch

        with torch.inference_mode():
            x = torch.from_numpy(to_input(bgr, self.size))[None]
            return torch.softmax(self.net(x), 1)[0].numpy()

    def __call__(self, bgr: np.ndarray, shape: tuple[int, int], min_prob: float = 0.0) -> np.ndarray:
        """The SURFACES index of each pixel of a map of ``shape`` (rows, cols); a pixel
        whose best class is below ``min_prob`` is ``none`` (left to the depth network)."""
        import cv2

        p = self.probabilities(bgr)
        best, label = p.max(0), p.argmax(0).astype(np.uint8)
        label[best < min_prob] = 0
        return mode_filter(cv2.resize(label, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST))


# A speck of a wrong label inside a wall cuts its run of pixels: the run above no
# longer stands on the floor and loses its contact. The most common label in a
# MODE_PX square (at the map's size) takes it out. 5 px: the generated val houses'
# MAE 16.7 -> 16.2 cm, the corridor ahead read too far 12.3 -> 11.6 % (README
# "Depth by geometry" under "Evaluation: perception").
MODE_PX = 5


def mode_filter(labels: np.ndarray, size: int = MODE_PX) -> np.ndarray:
    """Each pixel's most common SURFACES index in the ``size`` square around it (the
    lowest index on a tie)."""
    import cv2

    if size <= 1:
        return labels
    one_hot = (labels[..., None] == np.arange(len(SURFACES), dtype=np.uint8)).astype(np.uint8)
    counts = cv2.boxFilter(one_hot, -1, (size, size), normalize=False, borderType=cv2.BORDER_REPLICATE)
    return counts.argmax(2).astype(np.uint8)
