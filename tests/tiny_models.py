"""Tiny, randomly initialised models in the real on-disk formats, built once
per test session: a YOLO from ultralytics' own yolo11n.yaml saved as a .pt
(``YOLO(path)`` loads it as any downloaded weights), and a small Depth
Anything V2 saved with ``save_pretrained`` beside its image processor.
"""

from __future__ import annotations

import os
from pathlib import Path

NAMES = ["chair", "table", "bed", "potted plant", "person", "sofa"]

_cache: dict[str, Path] = {}


def _offline(root: Path) -> None:
    os.environ.setdefault("YOLO_CONFIG_DIR", str(root / "ultralytics"))
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "0"
    os.environ["HF_HUB_OFFLINE"] = "1"


def yolo(root: Path, confident: bool = False) -> Path:
    """yolo11n.yaml with random weights. ``confident``: the class-0 bias of the
    coarsest detection level is raised, so random weights still give a few
    boxes of class 0 above conf 0.25 (the tracker then has something to track)."""
    key = f"yolo-{confident}"
    if key in _cache:
        return _cache[key]
    _offline(root)
    import torch
    from ultralytics import YOLO

    torch.manual_seed(0)
    model = YOLO("yolo11n.yaml")
    names = NAMES + [f"class{i}" for i in range(len(NAMES), 80)]
    model.model.names = {i: n for i, n in enumerate(names)}
    if confident:
        head = model.model.model[-1]
        with torch.no_grad():
            for level, seq in enumerate(head.cv3):
                seq[-1].bias.fill_(-12.0)
                if level == len(head.cv3) - 1:
                    seq[-1].bias[0] = 6.0
    path = root / f"tiny-yolo11n{'-confident' if confident else ''}.pt"
    model.save(str(path))
    _cache[key] = path
    return path


def depth_anything(root: Path) -> Path:
    if "depth" in _cache:
        return _cache["depth"]
    _offline(root)
    import torch
    from transformers import (
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        DPTImageProcessor,
    )

    torch.manual_seed(0)
    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=518,
        out_features=["stage1", "stage2", "stage3", "stage4"],
        reshape_hidden_states=False,
        initializer_range=0.2,
    )
    cfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[8, 16, 32, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        patch_size=14,
        depth_estimation_type="relative",
        # The default 0.02 leaves a random map flat to 1e-7; 0.2 gives it a range, as a
        # trained model's has, so normalisation and the ToF fit see real structure.
        initializer_range=0.2,
    )
    model = DepthAnythingForDepthEstimation(cfg).eval()
    # The preprocessing of depth-anything/Depth-Anything-V2-Small-hf.
    proc = DPTImageProcessor(
        do_resize=True,
        size={"height": 518, "width": 518},
        keep_aspect_ratio=True,
        ensure_multiple_of=14,
        resample=3,
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
        do_pad=False,
    )
    path = root / "tiny-depth-anything"
    model.save_pretrained(str(path))
    proc.save_pretrained(str(path))
    _cache["depth"] = path
    return path
