"""The RealSense backend (services.robot_bridge.backends.realsense) on recordings played back
through pyrealsense2's own file playback: frames of a known scene (a textured table, a towel
on it, its depth) written through pyrealsense2's software device and recorder
(services.robot_bridge.simulated.realsense), read back as colour and aligned depth in metres,
the recorded intrinsics, the last frame held after the recording ends, and the coverage of the
top view through it; clear errors for a missing recording or device."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_bridge.cell_file import CameraSpec
from services.robot_bridge.devices import NotConnected
from tests.support.camera_frames import K, extrinsics, rect, render, render_depth

try:
    from services.robot_bridge.backends.realsense import import_realsense

    import_realsense()
    WHY = ""
except NotConnected as e:
    WHY = str(e)

pytestmark = [pytest.mark.integration, pytest.mark.skipif(bool(WHY), reason=WHY)]

TOWEL = rect(0.05, -0.1, 0.7, 0.5, 10.0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from services.robot_bridge.simulated.realsense import write_recording

    rng = np.random.default_rng(0)
    table = render_depth()
    frames = [(render([], rng), table)]
    for k in range(3):
        depth = table.copy()
        depth[100 + 10 * k : 140, 300:400] -= 0.01 * (k + 1)  # the towel's folds
        frames.append((render([TOWEL], rng), depth))
    path = write_recording(tmp_path_factory.mktemp("rs") / "top.db3", frames, K)
    return path, frames


def test_a_recording_plays_back_as_colour_and_depth_in_metres(recording) -> None:
    from services.robot_bridge.backends.realsense import RealSenseCamera

    path, frames = recording
    cam = RealSenseCamera("top", CameraSpec(kind="realsense", device=str(path)), timeout=3.0)
    try:
        assert cam.size == (1280, 800) and cam.intrinsics() == pytest.approx(list(K))
        assert not cam.aligns  # the recorded streams coincide: nothing to reproject
        got = [cam.frame() for _ in frames]
        for (rgb, depth), f in zip(frames, got, strict=True):
            assert np.array_equal(f.rgb, rgb)  # rgb8: lossless
            assert f.depth is not None and f.depth.shape == depth.shape
            assert np.abs(f.depth - depth).max() <= 0.0005 + 1e-6  # z16 in 1 mm steps
        held = cam.frame()  # the recording ended: a still scene
        assert np.array_equal(held.rgb, frames[-1][0]) and held.stamp > got[-1].stamp
    finally:
        cam.close()
    with pytest.raises(NotConnected, match="closed"):
        cam.frame()


def test_the_top_view_reads_coverage_through_a_realsense(recording) -> None:
    from services.robot_bridge.backends import open_camera
    from services.robot_bridge.vision import TopView

    path, _frames = recording
    spec = CameraSpec(kind="realsense", device=str(path), intrinsics=K,
                      extrinsics=tuple(tuple(r) for r in extrinsics()))  # fmt: skip
    cam = open_camera("top", spec, timeout=3.0)
    try:
        view = TopView(spec)
        view.set_background(cam.frame().rgb)
        obs = view.observe(cam.frame().rgb, 0.7 * 0.5)
        assert obs.coverage == pytest.approx(1.0, abs=0.02)
    finally:
        cam.close()


def test_a_missing_recording_or_device_is_named() -> None:
    from services.robot_bridge.backends.realsense import RealSenseCamera

    with pytest.raises(NotConnected, match="expected a RealSense recording"):
        RealSenseCamera("top", CameraSpec(kind="realsense", device="/nowhere/top.db3"))
    with pytest.raises(NotConnected, match=r"no RealSense with serial '123' \(connected: none\)"):
        RealSenseCamera("top", CameraSpec(kind="realsense", serial="123"))
