"""The VLM stand-in (docs/architecture.md §9): a scene description built from the newest
detections and depth, e.g. "a sofa 1.2 m ahead on the left, a table 2.5 m
ahead". It says only what the perception stack measured, so the LLM gets the
same kind of text it would get from SmolVLM without inventing anything."""

from __future__ import annotations

import numpy as np

from ..blobs import depth_map
from ..decide.structured_input import bearing_deg, object_distance_m
from ..messages import Depth, DetectedObject, Detections


def where(obj: DetectedObject) -> str:
    b = bearing_deg(obj)
    if b is None:
        return "nearby"
    if abs(b) <= 15.0:
        return "ahead"
    side = "right" if b > 0 else "left"
    return f"ahead on the {side}" if abs(b) <= 45.0 else f"on the {side}"


def _article(name: str) -> str:
    return "an" if name[:1].lower() in "aeiou" else "a"


def describe_objects(objects: list[DetectedObject], max_objects: int = 4) -> str:
    items = sorted(objects, key=lambda o: (object_distance_m(o) is None, object_distance_m(o) or 0.0))
    parts = []
    for o in items[:max_objects]:
        name = o.class_name.replace("_", " ")
        d = object_distance_m(o)
        dist = f" {d:.1f} m" if d is not None else ""
        parts.append(f"{_article(name)} {name}{dist} {where(o)}")
    return ", ".join(parts)


def describe_depth(depth: Depth | None) -> str:
    """The free space ahead from a metric depth map: nearest surface per third."""
    if depth is None or depth.kind != "metric" or not depth.data:
        return ""
    try:
        a = depth_map(depth)
    except ValueError:
        return ""
    h, w = a.shape
    band = a[h // 3: max(h // 3 + 1, 2 * h // 3)]
    near = []
    for i, name in enumerate(("left", "centre", "right")):
        part = band[:, i * w // 3:(i + 1) * w // 3]
        good = part[np.isfinite(part) & (part > 0)]
        if good.size:
            near.append((float(np.percentile(good, 10)), name))
    if not near:
        return ""
    far = max(near)
    close = min(near)
    text = f"open space toward the {far[1]} ({far[0]:.1f} m)"
    if close[0] < 1.0:
        text += f", a surface {close[0]:.1f} m away toward the {close[1]}"
    return text


def describe(detections: Detections | None, depth: Depth | None, max_objects: int = 4) -> str:
    objs = describe_objects(list(detections.objects) if detections else [], max_objects)
    space = describe_depth(depth)
    if objs and space:
        return f"In view: {objs}; {space}."
    if objs:
        return f"In view: {objs}."
    if space:
        return f"No objects detected; {space}."
    return "No objects detected and no depth yet."
