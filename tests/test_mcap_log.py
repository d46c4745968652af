"""The survey's MCAP log: read back with the same library's reader and its ROS 2 decoder, every
channel has its schema and the expected number of messages, and the values survive."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from palpate.io.mcap import TOPICS, joint_transforms, msgdef, write_survey_mcap
from palpate.systems.arm_ik import fk_X_WE
from palpate.systems.contact import Contact


def synthetic_logs(n_imu=50, n_arm=20, n_baro=10, truth=True):
    """A short survey's logs (names of survey_logs) at distinct rates, times in seconds."""
    t_imu = np.arange(n_imu) * 0.01
    t_arm = np.arange(n_arm) * 0.025
    t_baro = np.arange(n_baro) * 0.05
    rng = np.random.default_rng(3)
    q = np.column_stack([0.1 * np.sin(t_arm), -0.3 + 0 * t_arm, 0.5 + 0 * t_arm, 1.2 + t_arm])
    logs = {
        "imu_accel_S": (t_imu, np.column_stack([rng.normal(0, 0.1, n_imu), 0 * t_imu,
                                                np.full(n_imu, 9.81)])),
        "imu_gyro_S": (t_imu, rng.normal(0, 0.01, (n_imu, 3))),
        "imu_mag_S": (t_imu, np.tile([20.0, 0.0, -40.0], (n_imu, 1))),
        "pressure_kPa": (t_baro, np.full((n_baro, 1), 101.3)),
        "arm_position_measured": (t_arm, q),
        "arm_position_command": (t_arm, q + 0.001),
        "q_NS": (t_imu, np.tile([1.0, 0.0, 0.0, 0.0], (n_imu, 1))),
    }
    if truth:
        R = np.eye(3).reshape(1, 9).repeat(n_arm, axis=0)
        logs["sim_X_WS_true"] = (t_arm, np.column_stack([np.tile([0.15, 0, 0.05], (n_arm, 1)), R]))
    return logs


def read_back(path):
    """{topic: (schema name, schema encoding, [decoded messages], [log times ns])}."""
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            entry = out.setdefault(channel.topic, (schema.name, schema.encoding, [], []))
            entry[2].append(decoded)
            entry[3].append(message.log_time)
        stats = summary.statistics.channel_message_counts
        by_topic = {summary.channels[cid].topic: n for cid, n in stats.items()}
    return out, by_topic


def test_msgdefs_embed_their_dependencies():
    text = msgdef("visualization_msgs/Marker")
    for dep in ("MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                "MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
                "MSG: std_msgs/ColorRGBA", "MSG: visualization_msgs/MeshFile",
                "MSG: sensor_msgs/CompressedImage"):
        assert text.count(dep) == 1, dep
    assert "MSG: geometry_msgs/TransformStamped" in msgdef("tf2_msgs/TFMessage")


def test_every_channel_read_back_with_count_schema_and_values(tmp_path):
    logs = synthetic_logs()
    contacts = [Contact(line=0, index=k, p_W=np.array([0.12 + 0.01 * k, 0.0, 0.03]),
                        n_W=np.array([0.0, math.sin(0.1), math.cos(0.1)]), t=0.1 + 0.1 * k)
                for k in range(3)]
    verts = np.array([[0.1, -0.01, 0.03], [0.2, -0.01, 0.03], [0.2, 0.01, 0.031],
                      [0.1, 0.01, 0.03]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    rgb = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.5, 0.5, 0.5]])
    R_WN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    path = tmp_path / "survey.mcap"
    counts = write_survey_mcap(path, logs, contacts, mesh=(verts, tris), mesh_rgb=rgb,
                               R_WN=R_WN)
    expected = {"/imu": 50, "/magnetic_field": 50, "/barometer": 10, "/joint_states": 20,
                "/joint_commands": 20, "/tf": 20, "/tf_static": 1, "/contacts": 3,
                "/surface_estimate": 1}
    assert counts == expected
    got, stats = read_back(path)
    assert stats == expected
    assert {k: len(v[2]) for k, v in got.items()} == expected
    for topic, (schema, encoding, _, _) in got.items():
        assert schema == TOPICS[topic] and encoding == "ros2msg", topic

    imu = got["/imu"][2]
    np.testing.assert_allclose([imu[5].linear_acceleration.z, imu[5].angular_velocity.x],
                               [9.81, logs["imu_gyro_S"][1][5, 0]], rtol=1e-12)
    # q_NS = identity, so the aligned orientation is R_WN: 90 deg about z.
    o = imu[0].orientation
    np.testing.assert_allclose([o.w, o.x, o.y, o.z], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)],
                               atol=1e-12)
    assert imu[0].header.frame_id == "tactile_sensor"
    assert got["/imu"][3][7] == 70_000_000                   # 0.07 s in ns
    assert got["/magnetic_field"][2][0].magnetic_field.z == pytest.approx(-40e-6)
    assert got["/barometer"][2][0].fluid_pressure == pytest.approx(101300.0)
    js = got["/joint_states"][2][4]
    assert list(js.name) == ["joint1", "joint2", "joint3", "joint4"]
    np.testing.assert_allclose(js.position, logs["arm_position_measured"][1][4], rtol=1e-15)

    # TF: composing the four joint transforms and link5 -> end_effector gives FK.
    tf = got["/tf"][2][4]
    chain = {t.child_frame_id: t for t in tf.transforms}
    assert set(chain) == {"link2", "link3", "link4", "link5", "tactile_sensor",
                          "tactile_sensor_true"}
    static = {t.child_frame_id: t for t in got["/tf_static"][2][0].transforms}
    X = np.eye(4)
    for child in ("link2", "link3", "link4", "link5"):
        X = X @ to_matrix(chain[child].transform)
    X = X @ to_matrix(static["end_effector"].transform)
    np.testing.assert_allclose(X, fk_X_WE(logs["arm_position_measured"][1][4]), atol=1e-12)

    cloud = got["/contacts"][2][-1]
    assert cloud.width == 3 and cloud.header.frame_id == "base_link"
    rows = np.frombuffer(bytes(cloud.data), dtype=[(f.name, "<f4" if f.datatype == 7 else "<u4")
                                                   for f in cloud.fields])
    np.testing.assert_allclose(rows["x"], [0.12, 0.13, 0.14], rtol=1e-6)
    np.testing.assert_allclose(rows["normal_y"], math.sin(0.1), rtol=1e-6)
    assert list(rows["index"]) == [0, 1, 2]
    assert [c.width for c in got["/contacts"][2]] == [1, 2, 3]

    marker = got["/surface_estimate"][2][0]
    assert marker.type == 11 and len(marker.points) == 6 and len(marker.colors) == 6
    assert marker.points[4].x == pytest.approx(0.2) and marker.colors[4].b == pytest.approx(1.0)


def test_without_truth_alignment_or_estimate(tmp_path):
    """The real arm: no truth, no estimate yet, alignment not taken: orientation unknown."""
    logs = synthetic_logs(truth=False)
    counts = write_survey_mcap(tmp_path / "d.mcap", logs, [], mesh=None, R_WN=None)
    assert "/surface_estimate" not in counts and "/contacts" not in counts
    got, _ = read_back(tmp_path / "d.mcap")
    assert got["/imu"][2][0].orientation_covariance[0] == -1.0
    tf = got["/tf"][2][0]
    assert "tactile_sensor_true" not in {t.child_frame_id for t in tf.transforms}


def test_joint_transforms_known_answer():
    (_, _, p1, R1), (_, _, p2, R2), *_ = joint_transforms([math.pi / 2, 0.3, 0.0, 0.0])
    np.testing.assert_allclose(p1, (0.012, 0.0, 0.017))
    np.testing.assert_allclose(R1 @ [1, 0, 0], [0, 1, 0], atol=1e-15)     # about z
    np.testing.assert_allclose(R2 @ [0, 0, 1], [math.sin(0.3), 0, math.cos(0.3)], atol=1e-15)


def to_matrix(tf) -> np.ndarray:
    from palpate.systems.quaternion import to_rotation_matrix

    r = tf.rotation
    X = np.eye(4)
    X[:3, :3] = to_rotation_matrix(np.array([r.w, r.x, r.y, r.z]))
    X[:3, 3] = [tf.translation.x, tf.translation.y, tf.translation.z]
    return X


def test_deploy_log_carries_the_estimate_coloured_by_its_std(tmp_path):
    """On the real arm: the Marker holds the GP fitted to every contact in contacts.csv, its
    colours on the std scale (lightest where the std is largest, between the probes)."""
    from palpate.app import error_maps
    from palpate.app.deploy_session import write_deploy_mcap

    def z(x, y):                                   # a bowl-shaped cap, 1-2 mm of relief
        return 0.03 - 5.0 * ((x - 0.15) ** 2 + y ** 2)

    rows = ["line,index,x,y,z,nx,ny,nz,t"]
    for line, y in enumerate((-0.02, 0.0, 0.02)):
        for index, x in enumerate((0.13, 0.15, 0.17)):
            n = np.array([10.0 * (x - 0.15), 10.0 * y, 1.0])
            n /= np.linalg.norm(n)
            rows.append(f"{line},{index},{x},{y},{z(x, y)},{n[0]},{n[1]},{n[2]},"
                        f"{line * 3 + index}")
    (tmp_path / "contacts.csv").write_text("\n".join(rows) + "\n")
    counts = write_deploy_mcap(tmp_path, synthetic_logs(truth=False), [], R_WN=np.eye(3))
    assert counts["/surface_estimate"] == 1
    got, _ = read_back(tmp_path / "survey.mcap")
    marker = got["/surface_estimate"][2][0]
    pts = np.array([[p.x, p.y, p.z] for p in marker.points])
    rgb = np.array([[c.r, c.g, c.b] for c in marker.colors])
    assert len(pts) == len(rgb) > 0 and len(pts) % 3 == 0
    np.testing.assert_allclose(pts[:, 2], z(pts[:, 0], pts[:, 1]), atol=5e-4)
    # The colours are the GP's std on the scale of std_map.png (magma: dark small, light large).
    from palpate.io.contacts import read_contacts
    from palpate.systems.surface_estimator import estimate_from_arrays

    p, n, lines, idx, _ = read_contacts(tmp_path / "contacts.csv")
    gp = estimate_from_arrays(p, n, lines, idx, method="gp")
    std = gp.std(pts[:, 0], pts[:, 1])
    assert np.ptp(std) > 0.2 * std.max()              # a map with something to show
    region = (*p[:, :2].min(axis=0), *p[:, :2].max(axis=0))
    scale = error_maps.map_scales(error_maps.error_fields(gp, region))["std_m"]
    np.testing.assert_allclose(rgb, error_maps.colors_for(std, scale), atol=1e-6)
    assert scale[0] == "magma"
    order = np.argsort(std)
    assert rgb[order[-1]].sum() > rgb[order[0]].sum() + 0.5


def test_orientation_unknown_until_the_alignment(tmp_path):
    """The alignment R_WN exists from the end of the CALIBRATE phase (the phase log): /imu has
    covariance[0] = -1 and identity before it, the aligned R_WS after; /tf's pad is nominal
    before it."""
    from palpate.io.mcap import alignment_time
    from palpate.models import tactile_module as tm
    from palpate.systems.probe_state import Phase

    logs = synthetic_logs()
    t_arm = logs["arm_position_measured"][0]
    code = np.where(t_arm < 0.2, Phase.CALIBRATE.code, Phase.MOVE.code)  # aligned at 0.2 s
    logs["phase"] = (t_arm, code.reshape(-1, 1))
    assert alignment_time(logs) == pytest.approx(0.2)
    R_WN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    write_survey_mcap(tmp_path / "a.mcap", logs, [], R_WN=R_WN)
    got, _ = read_back(tmp_path / "a.mcap")
    imu = got["/imu"][2]
    t_imu = logs["imu_gyro_S"][0]
    before, after = np.flatnonzero(t_imu < 0.2 - 1e-9), np.flatnonzero(t_imu >= 0.2 - 1e-9)
    assert len(before) and len(after)
    for k in before:
        assert imu[k].orientation_covariance[0] == -1.0 and imu[k].orientation.w == 1.0
    for k in after:
        assert imu[k].orientation_covariance[0] == 0.0
        assert imu[k].orientation.z == pytest.approx(math.sqrt(0.5), abs=1e-12)
    pads = [{t.child_frame_id: t for t in m.transforms}["tactile_sensor"] for m in got["/tf"][2]]
    nominal = to_matrix(pads[0].transform)[:3, :3]
    np.testing.assert_allclose(nominal, tm.R_ES, atol=1e-12)
    # With no CALIBRATE phase in the log the alignment holds throughout; without a phase log too.
    assert alignment_time({"phase": (t_arm, np.full((len(t_arm), 1), Phase.MOVE.code))}) \
        == -math.inf
    assert alignment_time({}) == -math.inf
