"""Camera models beyond plumb_bob (equidistant fisheye, rational_polynomial) from CameraInfo,
checked against OpenCV's own projections on random points; raw Image encodings to RGB."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from terrainrisk.core.camera import DISTORTION_MODELS, CameraModel
from terrainrisk.core.errors import InputError
from terrainrisk.io.bags import ros1_typestore
from terrainrisk.io.images import RAW_ENCODINGS, encode_raw, raw_to_array
from terrainrisk.terrain.clouds import camera_view_crop
from terrainrisk.terrain.labels import LabelOptions, label_frame

K = np.array([[320.0, 0, 400.5], [0, 318.0, 300.2], [0, 0, 1]])
FISHEYE_D = [0.08, -0.02, 0.004, -0.0005]
K_WIDE = np.array([[520.0, 0, 400.5], [0, 518.0, 300.2], [0, 0, 1]])
# k1..k3 close to k4..k6, as calibrations of wide lenses come out (invertible over the image)
RATIONAL_D = [2.0, 0.3, 0.0004, -0.0006, 0.002, 2.3, 0.6, 0.02]


def _camera_info(model: str, D, K=K):
    """A sensor_msgs/CameraInfo message as a driver publishes it."""
    store = ros1_typestore()
    T = store.types
    hdr = T["std_msgs/msg/Header"](
        seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam"
    )
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return T["sensor_msgs/msg/CameraInfo"](
        header=hdr, height=600, width=800, distortion_model=model, D=np.asarray(D, float),
        K=K.ravel(), R=np.eye(3).ravel(), P=np.zeros(12), binning_x=0, binning_y=0, roi=roi,
    )  # fmt: skip


def _points(n=500, seed=0, max_angle_deg=80.0):
    """Random points in front of the camera within max_angle of the axis, 0.5..50 m away."""
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0, max_angle_deg, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(0.5, 50, n)
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    return d * r[:, None]


def test_equidistant_from_camera_info_matches_cv2_fisheye():
    cam = CameraModel.from_camera_info(_camera_info("equidistant", FISHEYE_D))
    assert cam.distortion_model == "equidistant" and cam.frame_id == "cam"
    pts = _points(max_angle_deg=85.0)  # a fisheye sees far off its axis
    ref, _ = cv2.fisheye.projectPoints(
        pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.array(FISHEYE_D)
    )
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)
    # the fisheye is no pinhole: 60 deg off axis lands at f * theta (to first order), not f tan
    uv = cam.project(np.array([[np.sin(np.radians(60)), 0, np.cos(np.radians(60))]]))[0]
    assert uv[0] - K[0, 2] < 320 * np.tan(np.radians(60)) * 0.7


def test_rational_polynomial_from_camera_info_matches_cv2_project_points():
    cam = CameraModel.from_camera_info(_camera_info("rational_polynomial", RATIONAL_D, K_WIDE))
    pts = _points(max_angle_deg=60.0, seed=1)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_WIDE, np.array(RATIONAL_D))
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize(
    ("model", "D", "K"),
    [("equidistant", FISHEYE_D, K), ("rational_polynomial", RATIONAL_D, K_WIDE)],
)
def test_pixel_rays_invert_the_projection(model, D, K):
    cam = CameraModel(800, 600, K, D, model)
    rays = cam.pixel_rays(step=41).reshape(-1, 3)
    us, vs = np.meshgrid(np.arange(0, 800, 41), np.arange(0, 600, 41))
    np.testing.assert_allclose(cam.project(rays), np.stack([us.ravel(), vs.ravel()], 1), atol=1e-3)


def test_round_trip_through_camera_yaml(tmp_path):
    cam = CameraModel(800, 600, K, FISHEYE_D, "equidistant", "cam")
    cam.save(tmp_path / "camera.yaml")
    back = CameraModel.load(tmp_path / "camera.yaml")
    assert back.distortion_model == "equidistant"
    np.testing.assert_array_equal(back.D, cam.D)


def test_unknown_model_and_wrong_coefficient_counts_are_clear_errors():
    with pytest.raises(InputError) as exc:
        CameraModel.from_camera_info(_camera_info("kannala_brandt8", FISHEYE_D))
    msg = str(exc.value)
    assert "'kannala_brandt8' is not supported" in msg
    assert all(m in msg for m in DISTORTION_MODELS)
    with pytest.raises(InputError, match="'equidistant' takes 4 coefficients D; got 5"):
        CameraModel(800, 600, K, [0.1, 0, 0, 0, 0], "equidistant")
    with pytest.raises(InputError, match="'rational_polynomial' takes 8 coefficients D; got 5"):
        CameraModel(800, 600, K, [0.1, 0, 0, 0, 0], "rational_polynomial")
    assert len(CameraModel(800, 600, K, [], "equidistant").D) == 4  # empty D: undistorted


def test_fisheye_crop_keeps_what_the_wide_lens_sees():
    cam = CameraModel(800, 600, K, FISHEYE_D, "equidistant")
    half_h, _ = cam.half_fov()
    assert np.degrees(half_h) > 70  # a pinhole of the same K would see 51 deg
    pinhole = CameraModel(800, 600, K, [0, 0, 0, 0, 0])
    assert np.degrees(pinhole.half_fov()[0]) == pytest.approx(np.degrees(np.arctan2(400, 320)))
    p = np.array([[np.tan(np.radians(65)) * 10, 0, 10.0]])  # 65 deg off axis, in the image
    assert 0 <= cam.project(p)[0, 0] < 800
    assert camera_view_crop(np.eye(4), cam, 80.0, 0.0)(p).all()
    assert not camera_view_crop(np.eye(4), pinhole, 80.0, 0.0)(p).any()


def test_labels_on_a_fisheye_fill_the_trajectory():
    cam = CameraModel(800, 600, K, FISHEYE_D, "equidistant")
    # camera 1.5 m up looking ahead and down a little; a straight drive of 10 m
    from terrainrisk.core.geometry import from_xyz_rpy

    T_base_body = from_xyz_rpy([0.0, 0, 1.5], [0, 0.2, 0])
    T_body_opt = from_xyz_rpy([0, 0, 0], [-np.pi / 2, 0, -np.pi / 2])
    T_cam_base = np.linalg.inv(T_base_body @ T_body_opt)
    fut = np.tile(np.eye(4), (41, 1, 1))
    fut[:, 0, 3] = np.linspace(0, 10, 41)
    contacts = np.array([[[2.5, 0.6, 0], [2.5, 0.9, 0]], [[2.5, -0.6, 0], [2.5, -0.9, 0]]])
    lab = label_frame(cam, T_cam_base, fut[0], fut, contacts, None, None, LabelOptions())
    assert (lab.mask > 0).mean() > 0.01 and lab.in_view.all()


def _bayer(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """Mosaic an RGB image with a ROS Bayer pattern (its first two rows, e.g. rggb: R G / G B)."""
    h, w, _ = rgb.shape
    out = np.zeros((h, w), rgb.dtype)
    index = {"r": 0, "g": 1, "b": 2}
    for k, c in enumerate(pattern):
        dy, dx = divmod(k, 2)
        out[dy::2, dx::2] = rgb[dy::2, dx::2, index[c]]
    return out


@pytest.mark.parametrize("enc", ["bgr8", "rgb8", "mono8", "bayer_rggb8", "bayer_bggr8",
                                 "bayer_gbrg8", "bayer_grbg8", "bayer_rggb16"])  # fmt: skip
def test_raw_encodings_decode_to_rgb(enc):
    h, w = 16, 20
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[...] = (200, 100, 30)  # a flat colour: every demosaicing gives it back inside
    if enc == "rgb8":
        arr = rgb
    elif enc == "bgr8":
        arr = rgb[:, :, ::-1]
    elif enc == "mono8":
        arr = rgb[:, :, 1]
    elif enc.endswith("16"):
        arr = _bayer(rgb.astype(np.uint16) * 257, enc.split("_")[1][:4])
    else:
        arr = _bayer(rgb, enc.split("_")[1][:4])
    arr = np.ascontiguousarray(arr)
    msg = SimpleNamespace(encoding=enc, height=h, width=w, step=arr.strides[0], is_bigendian=0,
                          data=np.frombuffer(arr.tobytes(), np.uint8))  # fmt: skip
    assert enc in RAW_ENCODINGS
    out = encode_raw(msg, "/cam")
    png = cv2.imdecode(np.frombuffer(out.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if enc == "mono8":
        assert png.ndim == 2 and (png == 100).all()
        return
    got_rgb = png[..., ::-1]  # PNGs are read as BGR by OpenCV
    want = rgb.astype(png.dtype) * (257 if enc.endswith("16") else 1)
    np.testing.assert_array_equal(got_rgb[2:-2, 2:-2], want[2:-2, 2:-2])
    assert raw_to_array(msg, "/cam").shape == (h, w, 3)
