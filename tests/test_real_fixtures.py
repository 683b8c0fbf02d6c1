"""Readers on real recordings from other projects (``../shared/fixtures/real/``, see SOURCES.md)."""

from __future__ import annotations

import numpy as np
import pytest
from real_fixtures import real_fixture
from scipy.spatial.transform import Rotation
from tinybags import params_for

from stages import extract
from terrainrisk.core.errors import InputError
from terrainrisk.io.bags import open_bag
from terrainrisk.io.pcd import read_pcd
from terrainrisk.io.poses import (
    PoseInterpolator,
    clean_poses,
    poses_from_bag,
    read_kitti,
    read_lio_sam_pcd,
    read_tum,
    tf_chain_poses,
)
from terrainrisk.io.tf import tree_from_bag


def _all_messages(path):
    with open_bag(path) as bag:
        return [
            (c.topic, c.msgtype, t, bytes(raw))
            for c, t, raw in bag.raw_messages(bag.reader.connections)
        ]


def test_ros1_compressions_give_the_same_messages():
    plain = _all_messages(real_fixture("bags/example.bag"))
    assert len(plain) == 8647
    for name in ("example-bz2.bag", "example-lz4.bag"):
        assert _all_messages(real_fixture(f"bags/{name}")) == plain
    with open_bag(real_fixture("bags/example.bag")) as bag:
        # the old tf/tfMessage type on /tf is read like tf2_msgs/TFMessage
        tree = tree_from_bag(bag, "/tf_static", "/tf")
    assert ("turtle1", "carrot") in tree.static and len(
        tree.dynamic[("world", "turtle1")].stamps
    ) == 1344


def test_unsorted_chunks_come_out_in_time_order():
    with open_bag(real_fixture("bags/example-unsorted-chunks.bag")) as bag:
        msgs = list(bag.messages(bag.require_topic("foo", ["std_msgs/msg/String"])))
    assert [t for _, t, _ in msgs] == sorted(t for _, t, _ in msgs)
    assert [(t, m.data) for _, t, m in msgs] == [
        (1_000_000_000, "1"),
        (2_000_000_000, "2"),
        (3_000_000_000, "3"),
    ]


def test_tf_example_ros1_and_ros2_give_the_same_transforms():
    trees = []
    for rel in ("bags/tf_example.bag", "bags/tf_example_ros2"):
        with open_bag(real_fixture(rel)) as bag:
            trees.append(tree_from_bag(bag, "/tf_static", "/tf"))
    a, b = trees
    assert a.static.keys() == b.static.keys() == {("base_footprint", "base_link")}
    for k in a.static:
        np.testing.assert_array_equal(a.static[k], b.static[k])
    assert a.dynamic.keys() == b.dynamic.keys() == {("odom", "base_footprint")}
    for x, y in zip(
        a.dynamic[("odom", "base_footprint")].arrays(),
        b.dynamic[("odom", "base_footprint")].arrays(),
        strict=True,
    ):
        np.testing.assert_array_equal(x, y)
    assert len(a.dynamic[("odom", "base_footprint")].stamps) == 517


def test_split_ros2_bags_read_whole_in_sqlite3_and_mcap():
    out = {}
    for storage in ("sqlite3", "mcap"):
        with open_bag(real_fixture(f"bags/wbag_{storage}")) as bag:
            assert (
                bag.storage() == storage and len(bag.identity()["files"]) == 6
            )  # 5 parts + metadata
            topics = bag.topics()
            msgs = [(c.topic, t, m.data) for c, t, m in bag.messages(bag.reader.connections)]
        assert len(msgs) == 6074 and len(topics) == 8
        assert sum(n for _, n in topics.values()) == 6074
        out[storage] = (topics, sorted(msgs))
    assert out["sqlite3"] == out["mcap"]


def test_poses_from_nav2_odometry_mcap():
    with open_bag(real_fixture("bags/nav2_turtlebot.mcap")) as bag:
        st, pos, quat, info = poses_from_bag(bag, "/odom", "odometry")
        first = next(
            m for _, _, m in bag.messages(bag.require_topic("/odom", ["nav_msgs/msg/Odometry"]))
        )
    t = clean_poses(st, pos, quat, "odom")
    assert (
        len(t) == 2639 and t.time_range == (928_800_000_000, 1_025_496_000_000) and not t.warnings
    )
    assert info["frame_ids"] == ["odom"] and info["child_frame_ids"] == ["base_link"]
    p = first.pose.pose.position
    np.testing.assert_allclose(pos[0], [p.x, p.y, p.z])
    np.testing.assert_allclose(pos[0], [-2.80191663, 1.09779015, 0.0], atol=1e-8)
    with open_bag(real_fixture("bags/nav2_turtlebot.mcap")) as bag:
        st2, *_ = poses_from_bag(bag, "/amcl_pose", "pose")
    assert len(st2) == 135


def test_poses_from_ros_example_groundtruth():
    with open_bag(real_fixture("bags/ROS_example.bag")) as bag:
        st, pos, quat, info = poses_from_bag(bag, "groundtruth", "pose")
    t = clean_poses(st, pos, quat, "groundtruth")
    assert len(t) == 12765 and t.time_range == (1502792570283404827, 1502793459302349567)
    np.testing.assert_allclose(t.pos[0], [-0.00489994, -0.01775981, -0.01375532], atol=1e-8)
    ip = PoseInterpolator.from_table(t, max_gap_ns=1_000_000_000)
    mid = (t.stamp_ns[100] + t.stamp_ns[101]) // 2
    np.testing.assert_allclose(
        ip.interpolate([mid])[0, :3, 3], (t.pos[100] + t.pos[101]) / 2, atol=1e-6
    )


def test_poses_from_the_tf_chain_of_tf_example():
    with open_bag(real_fixture("bags/tf_example.bag")) as bag:
        tree = tree_from_bag(bag, "/tf_static", "/tf")
    st, pos, quat, info = tf_chain_poses(tree, "odom", "base_link")
    assert info["edges"] == ["odom->base_footprint", "base_footprint->base_link"]
    assert len(st) == 517 and (st[0], st[-1]) == (1714741164177519307, 1714741215784817334)
    np.testing.assert_allclose(pos[0], [1.16037969, -2.94242689, 0.0], atol=1e-7)
    # base_footprint -> base_link is the identity here: the chain equals the odom edge itself
    _, p_e, q_e = tree.dynamic[("odom", "base_footprint")].arrays()
    np.testing.assert_allclose(pos, p_e, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "count", "first"),
    [
        (
            "fr2_desk_groundtruth.txt",
            20956,
            (1311868163869700000, -0.1357, -1.4217, 1.4764, 0.6453, -0.5498, 0.3363, -0.4101),
        ),
        (
            "freiburg1_xyz-groundtruth.txt",
            3000,
            (1305031098665900000, 1.3563, 0.6305, 1.638, 0.6132, 0.5962, -0.3311, -0.3986),
        ),
    ],
)
def test_tum_files(name, count, first):
    st, pos, quat, info = read_tum(real_fixture(f"poses/{name}"))
    t = clean_poses(st, pos, quat, name)
    assert len(t) == count and t.stamp_ns[0] == first[0]
    np.testing.assert_allclose(pos[0], first[1:4])
    np.testing.assert_allclose(quat[0], first[4:])
    if name.startswith("fr2"):  # the file repeats one timestamp
        assert info["lines"] == 20957 and any("1 duplicate" in w for w in t.warnings)


def test_kitti_file_with_times():
    st, pos, quat, _ = read_kitti(
        real_fixture("poses/KITTI_00_gt.txt"), real_fixture("poses/KITTI_00_gt_times.txt")
    )
    assert len(st) == 4541 and st[0] == 0 and st[-1] == 470_581_600_000
    np.testing.assert_allclose(pos[-1], [-5.583931, -3.562758, 96.96153])
    R_last = np.array([[9.989093e-01, -9.331753e-03, -4.575093e-02], [8.633629e-03, 9.998436e-01, -1.543319e-02],
                       [4.588779e-02, 1.502136e-02, 9.988336e-01]])  # fmt: skip
    np.testing.assert_allclose(Rotation.from_quat(quat[-1]).as_matrix(), R_last, atol=1e-6)


def test_lio_sam_transformations_pcd():
    path = real_fixture("poses/lio_sam_transformations.pcd")
    st, pos, quat, info = read_lio_sam_pcd(path)
    raw = read_pcd(path)
    assert info["key_frames"] == 92 and (raw["intensity"] == np.arange(92)).all()
    assert (np.diff(st) > 0).all() and st[0] == round(raw["time"][0] * 1e9)
    assert abs(st[0] - 1721965337690002688) < 1000 and abs(st[-1] - 1721965587991056640) < 1000
    R = Rotation.from_euler(
        "ZYX", np.stack([raw["yaw"], raw["pitch"], raw["roll"]], 1).astype(float)
    )  # Rz Ry Rx
    np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), R.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(pos[-1], [-0.13278414, -2.7890954, -0.0647889], atol=1e-6)
    # trajectory.pcd holds the same key positions
    traj = read_pcd(real_fixture("poses/lio_sam_trajectory.pcd"))
    np.testing.assert_array_equal(traj["x"], raw["x"])


@pytest.mark.parametrize(
    ("name", "needle"),
    [
        ("no-messages.bag", "holds no messages"),
        ("empty-file.bag", "is empty (0 bytes)"),
        ("not-a-bag.bag", "cannot be read as a ROS bag (File magic is invalid.)"),
    ],
)
def test_bad_bags_are_clear_errors(tmp_path, name, needle):
    path = real_fixture(f"bags/{name}")
    params = params_for(str(path), tmp_path)
    with pytest.raises(InputError, match=needle.replace("(", r"\(").replace(")", r"\)")) as e:
        extract.main(["--params", str(params), "--bag-id", "tiny", "--out", str(tmp_path / "o")])
    assert name in str(e.value) and not (tmp_path / "o").exists()


def test_no_messages_bag_topic_error_says_so():
    with (
        open_bag(real_fixture("bags/no-messages.bag")) as bag,
        pytest.raises(InputError, match=r"'/odom' not found; the bag has \(none"),
    ):
        poses_from_bag(bag, "/odom", "odometry")


def test_fixture_rule_skip_when_absent_fail_when_configured(tmp_path, monkeypatch):
    import real_fixtures

    monkeypatch.delenv(real_fixtures.ENV, raising=False)
    monkeypatch.setattr(real_fixtures, "DEFAULT", tmp_path / "absent")
    with pytest.raises(pytest.skip.Exception, match="is absent"):
        real_fixtures.real_fixture("bags/example.bag")
    monkeypatch.setenv(real_fixtures.ENV, str(tmp_path))
    with pytest.raises(pytest.fail.Exception, match="is missing"):
        real_fixtures.real_fixture("bags/example.bag")


def test_ros2_bag_without_definitions_uses_the_default_typestore():
    path = real_fixture("bags/wbag_sqlite3")
    with open_bag(path, "ros2_humble") as bag:
        assert bag.typestore_used() == "default:ros2_humble"
        assert next(bag.messages(bag.reader.connections))[2].data  # std_msgs/String deserialised
    with pytest.raises(InputError, match="carries no message definitions; set default_typestore"):
        open_bag(path, None).__enter__()
    with open_bag(real_fixture("bags/wbag_mcap"), None) as bag:  # mcap embeds its definitions
        assert bag.typestore_used() == "embedded"
