"""Stage `poses`, the pose sources and the interpolator."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation, Slerp
from tinybags import NS, T0, DriveSpec, T_base, params_for, truth_pose, write_drive

from stages import extract, poses
from terrainrisk.core.errors import ConfigError, InputError
from terrainrisk.core.geometry import from_pos_quat, to_pos_quat
from terrainrisk.io import pose_import
from terrainrisk.io.pcd import write_lio_sam_transformations
from terrainrisk.io.poses import (
    PoseInterpolator,
    clean_poses,
    load_poses,
    read_kitti,
    read_lio_sam_pcd,
    read_tum,
    seconds_to_ns,
)

# --- interpolator ------------------------------------------------------------------------------


def _track(n=6, step=NS // 10):
    st = T0 + np.arange(n, dtype=np.int64) * step
    pos = np.stack([np.arange(n) * 1.0, np.arange(n) ** 2 * 0.1, np.zeros(n)], 1)
    rot = Rotation.from_euler(
        "zyx", np.stack([np.arange(n) * 0.3, np.arange(n) * 0.05, np.zeros(n)], 1)
    )
    return st, pos, rot.as_quat()


def test_interpolator_hits_samples_and_slerps_between():
    st, pos, quat = _track()
    ip = PoseInterpolator(st, pos, quat, max_gap_ns=NS)
    assert ip.time_range == (int(st[0]), int(st[-1]))
    T = ip.interpolate(st)
    np.testing.assert_allclose(T, from_pos_quat(pos, quat), atol=1e-12)
    q = st[:-1] + np.array([10, 25, 50, 75, 99]) * NS // 1000  # inside each interval
    T = ip.interpolate(q)
    a = ((q - st[:-1]) / (st[1:] - st[:-1]))[:, None]
    np.testing.assert_allclose(T[:, :3, 3], pos[:-1] + a * (pos[1:] - pos[:-1]), atol=1e-12)
    ref = Slerp((st - st[0]).astype(float), Rotation.from_quat(quat))((q - st[0]).astype(float))
    np.testing.assert_allclose(T[:, :3, :3], ref.as_matrix(), atol=1e-12)
    # any query shape; exact ends are inside
    T2 = ip.interpolate(np.stack([q, q]))
    assert T2.shape == (2, 5, 4, 4)
    assert np.isfinite(ip.interpolate(np.array([st[0], st[-1]]))).all()


def test_interpolator_refuses_outside_and_across_gaps():
    st, pos, quat = _track()
    st = st.copy()
    st[4:] += 2 * NS  # a 2.1 s gap between samples 3 and 4
    ip = PoseInterpolator(st, pos, quat, max_gap_ns=NS // 2)
    with pytest.raises(InputError, match=r"poses cover \[.*\] ns .*are not covered") as e:
        ip.interpolate(np.array([st[0] - 1, st[1]]))
    assert str(st[0] - 1) in str(e.value) and str(st[-1]) in str(e.value)
    with pytest.raises(InputError, match="gaps longer than max_gap 0.500 s"):
        ip.interpolate(np.array([st[3] + NS]))
    q = np.array([st[0] - 5, st[1] + 7, st[3] + NS, st[4], st[-1] + 1])
    T, ok = ip.interpolate(q, return_valid=True)
    assert ok.tolist() == [False, True, False, True, False]
    assert np.isnan(T[~ok]).all() and np.isfinite(T[ok]).all()
    # sample times at either end of a long gap are still valid
    assert ip.valid(np.array([st[3], st[4]])).all()
    assert PoseInterpolator(st, pos, quat).valid(np.array([st[3] + NS])).all()  # no limit


def test_interpolator_input_checks(tmp_path):
    st, pos, quat = _track()
    with pytest.raises(InputError, match="increase strictly"):
        PoseInterpolator(st[::-1], pos, quat)
    one = PoseInterpolator(st[:1], pos[:1], quat[:1])
    assert one.valid(np.array([st[0], st[0] + 1])).tolist() == [True, False]
    clean_poses(st, pos, quat, "t").save(tmp_path / "p.parquet")
    ip = PoseInterpolator.from_parquet(tmp_path / "p.parquet", max_gap_ns=NS)
    np.testing.assert_allclose(
        ip.interpolate(st[2:3])[0], from_pos_quat(pos[2], quat[2]), atol=1e-12
    )


def test_clean_poses_sorts_dedups_normalises_and_rejects():
    st, pos, quat = _track()
    st2 = np.concatenate([st[3:], st[:3], st[1:2]])
    idx = np.concatenate([np.arange(3, 6), np.arange(3), [1]])
    q2 = quat[idx] * 2.0
    t = clean_poses(st2, pos[idx], q2, "src")
    assert (t.stamp_ns == st).all()
    np.testing.assert_allclose(t.quat, quat, atol=1e-12)
    assert any("out of order" in w for w in t.warnings)
    assert any("1 duplicate" in w for w in t.warnings)
    assert any("non-unit quaternion(s) normalised" in w for w in t.warnings)
    bad = quat.copy()
    bad[2] = 0
    with pytest.raises(InputError, match=f"zero or NaN quaternion, first at stamp {st[2]}"):
        clean_poses(st, pos, bad, "src")
    bad[2] = np.nan
    with pytest.raises(InputError, match="zero or NaN quaternion"):
        clean_poses(st, pos, bad, "src")
    p = pos.copy()
    p[1, 0] = np.nan
    with pytest.raises(InputError, match="NaN/inf positions"):
        clean_poses(st, p, quat, "src")
    with pytest.raises(InputError, match="no poses"):
        clean_poses([], [], [], "src")


# --- file sources ------------------------------------------------------------------------------


def test_tum_kitti_and_lio_sam_files(tmp_path):
    st, pos, quat = _track()
    tum = tmp_path / "t.txt"
    lines = ["# timestamp tx ty tz qx qy qz qw"] + [
        f"{s // NS}.{s % NS:09d} " + " ".join(f"{v:.12f}" for v in (*p, *q))
        for s, p, q in zip(st, pos, quat, strict=True)
    ]
    tum.write_text("\n".join(lines) + "\n")
    s2, p2, q2, _ = read_tum(tum)
    assert (s2 == st).all()
    np.testing.assert_allclose(p2, pos, atol=1e-9)
    # KITTI: 3x4 row-major + times in seconds (relative)
    T = from_pos_quat(pos, quat)
    (tmp_path / "k.txt").write_text(
        "\n".join(" ".join(f"{v:.9e}" for v in M[:3].ravel()) for M in T) + "\n"
    )
    (tmp_path / "kt.txt").write_text("\n".join(f"{(s - st[0]) / NS:.6e}" for s in st) + "\n")
    s3, p3, q3, _ = read_kitti(tmp_path / "k.txt", tmp_path / "kt.txt", int(st[0]))
    assert (s3 == st).all()
    np.testing.assert_allclose(from_pos_quat(p3, q3), T, atol=1e-8)
    # LIO-SAM save_map: rpy composing as Rz Ry Rx
    rpy = Rotation.from_quat(quat).as_euler("xyz")
    write_lio_sam_transformations(tmp_path / "tr.pcd", pos, rpy, st)
    s4, p4, q4, info = read_lio_sam_pcd(tmp_path / "tr.pcd")
    assert info["key_frames"] == 6 and np.abs(s4 - st).max() < 1000  # float64 seconds
    np.testing.assert_allclose(
        Rotation.from_quat(q4).as_matrix(), Rotation.from_quat(quat).as_matrix(), atol=1e-6
    )


def test_malformed_pose_lines_name_file_and_line(tmp_path):
    f = tmp_path / "bad.txt"
    f.write_text("# c\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match=rf"{f}:3: TUM pose line has 7 values, expected 8"):
        read_tum(f)
    f.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 x 0 0 0 1\n")
    with pytest.raises(InputError, match=rf"{f}:2: TUM pose line has a value that is not a number"):
        read_tum(f)
    (tmp_path / "k.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    (tmp_path / "kt.txt").write_text("0\n1\n")
    with pytest.raises(InputError, match="has 1 poses but .* has 2 times"):
        read_kitti(tmp_path / "k.txt", tmp_path / "kt.txt")
    assert seconds_to_ns("1502792570.283404827") == 1502792570283404827
    assert seconds_to_ns("1.037359e-01") == 103735900


# --- the stage -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pdrive")
    bag = write_drive(tmp / "tiny.bag", DriveSpec(points=8))
    params = params_for(str(bag), tmp)
    extract.main(["--params", str(params), "--bag-id", "tiny", "--out", str(tmp / "ext")])
    return tmp, bag, params


def run_poses(tmp, params, *overrides, out="poses"):
    poses.main(
        [
            "--params",
            str(params),
            "--bag-id",
            "tiny",
            "--extracted",
            str(tmp / "ext"),
            "--out",
            str(tmp / out),
            "poses.smooth_s=0",  # the import itself, to the bit (test_pose_smoothing.py: the rest)
            *overrides,
        ]
    )
    return tmp / out


def test_lio_sam_odometry_becomes_base_link_truth(drive):
    tmp, _, params = drive
    out = run_poses(tmp, params)
    df = pd.read_parquet(out / "poses.parquet")
    assert list(df.columns) == ["stamp_ns", "px", "py", "pz", "qx", "qy", "qz", "qw"]
    assert df.stamp_ns.dtype == np.int64 and len(df) == 41 and df.stamp_ns.is_monotonic_increasing
    table = load_poses(out)
    # the odometry gives velodyne_front; with its extrinsic removed we get the truth of base_link
    np.testing.assert_allclose(table.matrices(), truth_pose(table.stamp_ns), atol=1e-9)
    rep = json.loads((out / "report.json").read_text())
    assert rep["count"] == 41 and rep["rate_hz"] == pytest.approx(20.0)
    assert rep["time_range_ns"] == [T0, T0 + 2 * NS] and rep["gap_count"] == 0
    assert rep["source"]["pose_frame"] == "velodyne_front" and rep["frames_covered"] is True
    np.testing.assert_allclose(rep["T_base_pose_frame"], T_base("velodyne_front"))
    # interpolated at the camera frames: within 1 cm / 0.1 deg of the truth between 20 Hz samples
    frames = pd.read_parquet(tmp / "ext" / "frames.parquet")
    T = PoseInterpolator.from_table(table, NS).interpolate(frames.stamp_ns.to_numpy() + 25_000_000)
    truth = truth_pose(frames.stamp_ns.to_numpy() + 25_000_000)
    assert np.abs(T[:, :3, 3] - truth[:, :3, 3]).max() < 0.01


def test_coverage_error_gives_both_ranges(drive):
    tmp, _, params = drive
    with pytest.raises(InputError) as e:
        run_poses(tmp, params, "poses.source.time_offset_s=1.0", out="p2")
    msg = str(e.value)
    assert (
        f"cover [{T0 + NS}, {T0 + 3 * NS}] ns" in msg
        and f"span [{T0}, {T0 + 1_800_000_000}] ns" in msg
    )
    assert not (tmp / "p2").exists()
    rep = run_poses(
        tmp, params, "poses.source.time_offset_s=1.0", "poses.require_coverage=false", out="p3"
    )
    assert json.loads((rep / "report.json").read_text())["frames_covered"] is False


def test_file_sources_through_the_stage(drive):
    tmp, _, params = drive
    st = T0 + np.arange(0, 21, dtype=np.int64) * NS // 10
    T = truth_pose(st)
    p, q = to_pos_quat(T)
    f = tmp / "gt.txt"
    f.write_text(
        "".join(
            f"{s // NS}.{s % NS:09d} " + " ".join(f"{v:.12f}" for v in (*a, *b)) + "\n"
            for s, a, b in zip(st, p, q, strict=True)
        )
    )
    out = run_poses(
        tmp,
        params,
        "poses.source.kind=tum",
        f"poses.source.file={f}",
        "poses.source.pose_frame=base_link",
        out="tum",
    )
    np.testing.assert_allclose(load_poses(out).matrices(), T, atol=1e-9)
    with pytest.raises(ConfigError, match="poses.source.file"):
        run_poses(tmp, params, "poses.source.kind=kitti", out="k")
    with pytest.raises(InputError, match="pose frame 'imu'; frames: base_link, camera_front"):
        run_poses(
            tmp,
            params,
            "poses.source.kind=tum",
            f"poses.source.file={f}",
            "poses.source.pose_frame=imu",
            out="imu",
        )


def _ros2_pose_bag(path):
    """A ROS2 bag with PoseStamped, PoseWithCovarianceStamped, Path and /tf odom->base_link."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore
    from tinybags import _header, _tf_message

    store = get_typestore(Stores.ROS2_HUMBLE)
    G = store.types
    st = T0 + np.arange(0, 21, dtype=np.int64) * NS // 10
    p, q = to_pos_quat(truth_pose(st))

    def pose(i):
        return G["geometry_msgs/msg/Pose"](
            position=G["geometry_msgs/msg/Point"](x=p[i, 0], y=p[i, 1], z=p[i, 2]),
            orientation=G["geometry_msgs/msg/Quaternion"](
                x=q[i, 0], y=q[i, 1], z=q[i, 2], w=q[i, 3]
            ),
        )

    with Writer(path, version=9) as w:
        c = {
            "ps": w.add_connection("/ps", "geometry_msgs/msg/PoseStamped", typestore=store),
            "pc": w.add_connection(
                "/pc", "geometry_msgs/msg/PoseWithCovarianceStamped", typestore=store
            ),
            "path": w.add_connection("/path", "nav_msgs/msg/Path", typestore=store),
            "tf": w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store),
        }
        for i, s in enumerate(st):
            h = _header(store, int(s), "odom", True)
            w.write(
                c["ps"],
                int(s),
                store.serialize_cdr(
                    G["geometry_msgs/msg/PoseStamped"](header=h, pose=pose(i)),
                    "geometry_msgs/msg/PoseStamped",
                ),
            )
            m = G["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=h,
                pose=G["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose(i), covariance=np.zeros(36)
                ),
            )
            w.write(
                c["pc"],
                int(s),
                store.serialize_cdr(m, "geometry_msgs/msg/PoseWithCovarianceStamped"),
            )
            # odom -> base_footprint (dynamic) -> base_link (constant, sent on /tf too)
            lift = np.eye(4)
            lift[2, 3] = 0.5
            tf = _tf_message(
                store,
                int(s),
                [
                    ("odom", "base_footprint", truth_pose(s) @ np.linalg.inv(lift)),
                    ("base_footprint", "base_link", lift),
                ],
                True,
            )
            w.write(c["tf"], int(s), store.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
        path_msg = G["nav_msgs/msg/Path"](
            header=_header(store, int(st[-1]), "odom", True),
            poses=[
                G["geometry_msgs/msg/PoseStamped"](
                    header=_header(store, int(s), "odom", True), pose=pose(i)
                )
                for i, s in enumerate(st)
            ],
        )
        w.write(c["path"], int(st[-1]), store.serialize_cdr(path_msg, "nav_msgs/msg/Path"))
    return st


@pytest.mark.parametrize(
    "overrides",
    [
        ["poses.source.kind=pose", "poses.source.topic=/ps"],
        ["poses.source.kind=pose", "poses.source.topic=/pc"],
        ["poses.source.kind=path", "poses.source.topic=/path"],
        ["poses.source.kind=tf"],
    ],
)
def test_bag_sources_of_base_link(drive, overrides, tmp_path):
    tmp, _, params = drive
    bag2 = tmp_path / "p2"
    st = _ros2_pose_bag(bag2)
    out = pose_import.import_poses(
        *pose_import.load_config(_with_bag(params, bag2, overrides), "tiny"),
        tmp / "ext",
        tmp_path / "out",
        "tiny",
    )
    table = load_poses(tmp_path / "out")
    assert out["count"] == 21 and (table.stamp_ns == st).all()
    np.testing.assert_allclose(table.matrices(), truth_pose(st), atol=1e-9)


def _with_bag(params, bag, overrides):
    from terrainrisk.core.config import apply_overrides, read_params

    cfg = apply_overrides(
        read_params(params), [*overrides, "poses.source.pose_frame=base_link", "poses.smooth_s=0"]
    )
    cfg.dataset.bags.tiny.path = str(bag)
    return cfg


def test_wrong_pose_topic_type(drive):
    tmp, _, params = drive
    with pytest.raises(
        InputError,
        match="has type sensor_msgs/msg/CameraInfo; expected geometry_msgs/msg/PoseStamped or",
    ):
        run_poses(
            tmp,
            params,
            "poses.source.kind=pose",
            "poses.source.topic=/camera/front/camera_info",
            out="x",
        )
