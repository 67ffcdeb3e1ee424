"""Step views: a run_episode Step turned into the StepView message (and back into arrays).

Usage::

    payload = encode_step(headers.next(), step, episode=3, index=0, weights_version=12)
    view = decode_view(payload)                      # shared.schema.messages, validated
    rgb, values = view_arrays(view)                  # (H, W, 3) uint8, (h, w) float32 or None

Images travel compressed: the camera as JPEG (quality 90, ~15 KB at 256 px), a learned
choice's value map as 8-bit PNG between its minimum and maximum (a heatmap needs no more).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from shared.envs.contract import Grasp, PickPlace
from shared.envs.episode import Step
from shared.schema import dextairity_pb2 as pb
from shared.schema.messages import encode_view

JPEG_QUALITY = 90


def jpeg(rgb: npt.NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"could not JPEG-encode an image of shape {rgb.shape}")
    return buf.tobytes()


def quantised_png(values: npt.NDArray[np.floating]) -> tuple[bytes, float, float]:
    """(PNG bytes, lo, hi): an 8-bit map of ``values`` between their extremes."""
    v = np.asarray(values, np.float32)
    lo, hi = float(v.min()), float(v.max())
    q = np.zeros(v.shape, np.uint8) if hi <= lo else np.round((v - lo) / (hi - lo) * 255)
    ok, buf = cv2.imencode(".png", q.astype(np.uint8))
    if not ok:
        raise ValueError(f"could not PNG-encode a value map of shape {v.shape}")
    return buf.tobytes(), lo, hi


def encode_step(
    header: pb.Header, step: Step, episode: int, index: int, weights_version: int = 0
) -> bytes:
    d, info = step.decision, step.decision.info or {}
    fields: dict = {
        "episode": episode,
        "index": index,
        "step": step.step,
        "blow": step.blow,
        "kind": step.kind,
        "coverage_before": step.obs.coverage,
        "coverage_after": step.coverage,
        "predicted": float(info.get("predicted", math.nan)),
        "policy": info.get("policy", "heuristic"),
        "weights_version": weights_version,
    }
    value_png = None
    if "values" in info:
        value_png, fields["value_lo"], fields["value_hi"] = quantised_png(info["values"])
    a = d.action
    side_jpeg = None
    if step.kind in ("bag-blow", "shake"):
        fields["areas"] = [float(x) for x in step.areas or ()]
        fields["threshold"] = float(step.threshold or 0.0)
        if step.kind == "bag-blow":
            fields["blow_action"] = [float(x) for x in step.blow_action or ()]
            if "scores" in info:
                fields["scores"] = [float(x) for x in info["scores"]]
        if step.side is not None:
            side_jpeg = jpeg(step.side)
    elif step.kind == "blow":
        if step.blow_action is None:
            raise ValueError("a blow step view needs its normalised action (Step.blow_action)")
        fields["blow_action"] = [float(x) for x in step.blow_action]
        if "scores" in info:
            fields["scores"] = [float(x) for x in info["scores"]]
    elif isinstance(a, PickPlace):
        (u0, v0), (u1, v1) = a.pick, a.place
        fields["pixel"] = [float(u0), float(v0)]
        fields["angle"] = math.atan2(v1 - v0, u1 - u0)
    else:
        g: Grasp = a  # a grasp or a fling: a pixel and an angle
        fields["pixel"] = [float(x) for x in g.pixel]
        fields["angle"] = float(g.angle)
    if step.points is not None:
        fields["points"] = [float(x) for x in np.asarray(step.points).ravel()]
    if step.blower is not None:
        fields["blower"] = [float(x) for x in np.asarray(step.blower).ravel()]
    return encode_view(
        header,
        image_jpeg=jpeg(step.obs.rgb),
        value_png=value_png,
        candidates=info.get("candidates", ()) if "scores" in info else (),
        side_jpeg=side_jpeg,
        **fields,
    )


def view_arrays(view: pb.StepView) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32] | None]:
    """The camera image (RGB) and the value map (in value units), decoded."""
    bgr = cv2.imdecode(np.frombuffer(view.image.data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("step view image does not decode as JPEG")
    values = None
    if view.value_map.data:
        q = cv2.imdecode(np.frombuffer(view.value_map.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if q is None:
            raise ValueError("step view value_map does not decode as PNG")
        values = view.value_lo + q.astype(np.float32) / 255.0 * (view.value_hi - view.value_lo)
    return np.ascontiguousarray(bgr[..., ::-1]), values
