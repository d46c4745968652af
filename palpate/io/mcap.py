"""A survey as an MCAP file with ROS 2 message schemas (``DIR/survey.mcap``).

Written by ``palpate simulate`` and ``palpate deploy`` beside the CSV streams, with the
``mcap`` / ``mcap-ros2-support`` writer (CDR encoding, ROS 2 profile, zstd chunks), so that
Foxglove opens it and ``ros2 bag play DIR/survey.mcap`` replays it without palpate. Every schema
is embedded (the ROS 2 Jazzy definitions). Times: the survey's clock from 0 (simulated time; on
the real arm the Simulator's paced time from the start of the run), as ``log_time`` and in every
``header.stamp``. Frames: ``base_link`` (W), ``link1`` .. ``link5``, ``end_effector`` (E),
``tactile_sensor`` (S, the pad's MARG frame), ``pad_face`` (F); simulation adds
``tactile_sensor_true``.

Topics (``TOPICS``):

- ``/imu`` ``sensor_msgs/msg/Imu`` (frame ``tactile_sensor``): gyroscope w_WS_S [rad/s] and
  accelerometer specific force in S [m/s^2] at the IMU's rate; ``orientation`` is the
  Madgwick estimate R_WS aligned to W (``R_WN R_NS``) from the alignment on (the end of the
  controller's CALIBRATE phase, :func:`alignment_time`); before it, and without an alignment,
  unknown (identity with ``orientation_covariance[0] = -1``, the ROS convention).
- ``/magnetic_field`` ``sensor_msgs/msg/MagneticField`` (``tactile_sensor``): field in S [T].
- ``/barometer`` ``sensor_msgs/msg/FluidPressure`` (``tactile_sensor``): pressure [Pa].
- ``/joint_states`` ``sensor_msgs/msg/JointState``: measured joint1..joint4 positions [rad];
  ``/joint_commands`` (same type): the goal positions sent.
- ``/tf`` ``tf2_msgs/msg/TFMessage``: per arm sample, the chain ``link1`` -> ``link2``,
  ``link2`` -> ``link3``, ``link3`` -> ``link4``, ``link4`` -> ``link5`` from the measured
  joints (ROBOTIS's joint origins and axes, ``palpate.models.arm``; with ``/tf_static``'s
  ``base_link`` -> ``link1`` the tree is rooted at ``base_link``) and
  ``end_effector`` -> ``tactile_sensor`` from the fused, aligned pad orientation (the pad's tilt
  as the module measures it; nominal before the alignment); in simulation also ``base_link``
  -> ``tactile_sensor_true`` (the simulation truth). ``/tf_static``: ``base_link`` -> ``link1``,
  ``link5`` -> ``end_effector``, ``tactile_sensor`` -> ``pad_face``.
- ``/contacts`` ``sensor_msgs/msg/PointCloud2`` (``base_link``): at each contact's record time,
  every contact so far: float32 ``x, y, z`` (the contact point p_W [m]), ``normal_x, normal_y,
  normal_z`` (n_W), uint32 ``line``, ``index``.
- ``/surface_estimate`` ``visualization_msgs/msg/Marker`` ``TRIANGLE_LIST`` (``base_link``): the
  estimate's mesh at the end of the survey, with per-vertex colours when given (in simulation the
  height error on the report's colour scale; on the real arm the GP std).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer

from palpate.fileio import atomic_write_bytes
from palpate.models import arm, tactile_module as tm
from palpate.systems.probe_state import Phase
from palpate.systems.quaternion import from_rotation_matrix, to_rotation_matrix

# ---- ROS 2 message definitions (Jazzy), as embedded in the file ---------------------------------
_DEFS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": ("std_msgs/Header header\nstring child_frame_id\n"
                                       "Transform transform\n"),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "sensor_msgs/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n"),
    "sensor_msgs/MagneticField": ("std_msgs/Header header\ngeometry_msgs/Vector3 magnetic_field\n"
                                  "float64[9] magnetic_field_covariance\n"),
    "sensor_msgs/FluidPressure": ("std_msgs/Header header\nfloat64 fluid_pressure\n"
                                  "float64 variance\n"),
    "sensor_msgs/JointState": ("std_msgs/Header header\nstring[] name\nfloat64[] position\n"
                               "float64[] velocity\nfloat64[] effort\n"),
    "sensor_msgs/PointField": ("uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
                               "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
                               "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"),
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v\n",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data\n",
    "visualization_msgs/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n"
        "int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n"
        "int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n"
        "int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
        "std_msgs/ColorRGBA[] colors\nstring texture_resource\n"
        "sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\n"
        "string mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n"),
}


def _deps(name: str) -> list[str]:
    """Message types ``name`` refers to, depth first, each once."""
    pkg = name.split("/")[0]
    out: list[str] = []
    for line in _DEFS[name].splitlines():
        ftype = line.split()[0].split("[")[0]
        if "=" in line or ftype not in {t.split("/")[1] for t in _DEFS} | set(_DEFS):
            continue
        full = ftype if "/" in ftype else f"{pkg}/{ftype}"
        for d in _deps(full) + [full]:
            if d not in out:
                out.append(d)
    return out


def msgdef(name: str) -> str:
    """The ROS 2 ``.msg`` text of ``pkg/Type`` with its dependencies appended (the
    ``ros2msg`` schema encoding of MCAP)."""
    text = _DEFS[name]
    for d in _deps(name):
        text += "=" * 80 + f"\nMSG: {d}\n" + _DEFS[d]
    return text


TOPICS = {
    "/imu": "sensor_msgs/msg/Imu",
    "/magnetic_field": "sensor_msgs/msg/MagneticField",
    "/barometer": "sensor_msgs/msg/FluidPressure",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/joint_commands": "sensor_msgs/msg/JointState",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/contacts": "sensor_msgs/msg/PointCloud2",
    "/surface_estimate": "visualization_msgs/msg/Marker",
}
"""Topic -> ROS 2 message type of every channel the file can hold."""


# ---- pure helpers -------------------------------------------------------------------------------
def _ns(t: float) -> int:
    """Seconds to integer nanoseconds (0 for a negative or unknown time)."""
    t = float(t)
    return int(round(t * 1e9)) if math.isfinite(t) and t > 0.0 else 0


def _stamp(t: float) -> dict:
    ns = _ns(t)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(t: float, frame: str) -> dict:
    return {"stamp": _stamp(t), "frame_id": frame}


def quat_xyzw(R: np.ndarray) -> dict:
    """A rotation matrix as a ROS quaternion dict (x, y, z, w), w >= 0."""
    w, x, y, z = (float(v) for v in from_rotation_matrix(np.asarray(R, float)))
    s = -1.0 if w < 0 else 1.0
    return {"x": s * x, "y": s * y, "z": s * z, "w": s * w}


def quats_xyzw(R: np.ndarray) -> list[dict]:
    """Rotation matrices (n, 3, 3) as ROS quaternion dicts (x, y, z, w), w >= 0."""
    q = from_rotation_matrix(np.asarray(R, float).reshape(-1, 3, 3))   # w, x, y, z
    return [{"x": x, "y": y, "z": z, "w": w} for w, x, y, z in q.tolist()]


def _rot_batch(axis, angles) -> np.ndarray:
    """Rotations (n, 3, 3) about the unit ``axis`` by ``angles`` (n,) [rad] (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], float)
    a = np.asarray(angles, float)[:, None, None]
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def _transform(parent: str, child: str, t: float, p, R) -> dict:
    return {"header": _header(t, parent), "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", (float(v) for v in p))),
                          "rotation": quat_xyzw(R)}}


def _rot(axis, angle: float) -> np.ndarray:
    """The rotation about the unit ``axis`` by ``angle`` [rad]: :func:`_rot_batch` of one."""
    return _rot_batch(axis, [float(angle)])[0]


def joint_transforms(q) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(parent, child, p, R) of link1 -> link2 .. link4 -> link5 at joint positions ``q`` [rad]
    (ROBOTIS's joint origins and axes, all rpy = 0: X = translate(origin) * rotate(axis, q))."""
    origins = (arm.P_BASE_JOINT1, arm.P_LINK2_JOINT2, arm.P_LINK3_JOINT3, arm.P_LINK4_JOINT4)
    return [(f"link{i + 1}", f"link{i + 2}", np.asarray(origins[i], float),
             _rot(arm.JOINT_AXES[i], float(q[i]))) for i in range(4)]


def pointcloud(t: float, p_W, n_W, lines, indices) -> dict:
    """A PointCloud2 dict of contacts (W): float32 x y z normal_x normal_y normal_z, uint32
    line index; one row, little-endian, dense."""
    p = np.asarray(p_W, np.float32).reshape(-1, 3)
    n = np.asarray(n_W, np.float32).reshape(-1, 3)
    rec = np.zeros(len(p), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("normal_x", "<f4"),
                                  ("normal_y", "<f4"), ("normal_z", "<f4"), ("line", "<u4"),
                                  ("index", "<u4")])
    for k, name in enumerate(("x", "y", "z")):
        rec[name] = p[:, k]
        rec[f"normal_{name}"] = n[:, k]
    rec["line"] = np.asarray(lines, np.uint32).reshape(-1)
    rec["index"] = np.asarray(indices, np.uint32).reshape(-1)
    fields = [{"name": name, "offset": int(rec.dtype.fields[name][1]),
               "datatype": 6 if name in ("line", "index") else 7, "count": 1}
              for name in rec.dtype.names]
    return {"header": _header(t, "base_link"), "height": 1, "width": len(p), "fields": fields,
            "is_bigendian": False, "point_step": rec.dtype.itemsize,
            "row_step": rec.dtype.itemsize * len(p), "data": rec.tobytes(), "is_dense": True}


def triangle_marker(t: float, vertices, triangles, rgb=None) -> dict:
    """A TRIANGLE_LIST Marker dict of a mesh in ``base_link`` [m]; ``rgb`` (V, 3) per-vertex
    colours in [0, 1] or None (orange)."""
    v = np.asarray(vertices, float).reshape(-1, 3)
    tri = np.asarray(triangles, int).reshape(-1)
    points = [{"x": float(a), "y": float(b), "z": float(c)} for a, b, c in v[tri]]
    colors = []
    if rgb is not None:
        c = np.clip(np.asarray(rgb, float).reshape(-1, 3), 0.0, 1.0)[tri]
        colors = [{"r": float(r), "g": float(g), "b": float(b), "a": 1.0} for r, g, b in c]
    return {"header": _header(t, "base_link"), "ns": "palpate", "id": 0, "type": 11,
            "action": 0,
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "scale": {"x": 1.0, "y": 1.0, "z": 1.0},
            "color": {"r": 0.95, "g": 0.6, "b": 0.2, "a": 1.0},
            "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False, "points": points,
            "colors": colors, "texture_resource": "",
            "texture": {"header": _header(t, ""), "format": "", "data": b""},
            "uv_coordinates": [], "text": "", "mesh_resource": "",
            "mesh_file": {"filename": "", "data": b""}, "mesh_use_embedded_materials": False}


# ---- the writer ---------------------------------------------------------------------------------
def alignment_time(logs: dict) -> float:
    """When the filter's alignment R_WN came to exist [s]: the end of the controller's
    CALIBRATE phase in the ``phase`` log (thesis 3.3.4: aligned after the calibration dwell);
    -inf (aligned throughout) when the log has no CALIBRATE phase, e.g. a resumed run given its
    alignment, or no phase log."""
    if "phase" not in logs or not len(logs["phase"][0]):
        return -math.inf
    t, code = logs["phase"]
    code = np.asarray(code).reshape(-1).astype(int)
    cal = Phase.CALIBRATE.code
    ends = np.flatnonzero((code[:-1] == cal) & (code[1:] != cal)) + 1
    if len(ends):
        return float(np.asarray(t, float)[ends[0]])
    return math.inf if np.any(code == cal) else -math.inf


def write_survey_mcap(path, logs: dict, contacts, *, mesh=None, mesh_rgb=None,
                      R_WN=None) -> dict:
    """Write ``path`` (atomically) from a survey's logs (``{name: (t [s], rows)}``, the names of
    ``palpate.diagrams.survey.survey_logs``), its contacts (``Contact`` records, W), the
    estimate's mesh ``(vertices (V, 3) [m], triangles (T, 3))`` with optional per-vertex
    colours, and the alignment ``R_WN`` (3x3, or None). Returns ``{topic: message count}``."""


    buf = io.BytesIO()
    counts = {topic: 0 for topic in TOPICS}
    writer = Writer(buf)
    schemas = {}

    def put(topic, t, msg):
        name = TOPICS[topic]
        if name not in schemas:
            pkg, _, typ = name.split("/")
            schemas[name] = writer.register_msgdef(name, msgdef(f"{pkg}/{typ}"))
        ns = _ns(t)
        writer.write_message(topic, schemas[name], msg, log_time=ns, publish_time=ns,
                             sequence=counts[topic])
        counts[topic] += 1

    zero9 = [0.0] * 9
    unknown9 = [-1.0] + [0.0] * 8
    identity = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    R_WN = None if R_WN is None else np.asarray(R_WN, float)
    t_q, q_NS = logs.get("q_NS", (np.zeros(0), np.zeros((0, 4))))
    p_ES = np.asarray(tm.P_ES, float)

    t_align = alignment_time(logs)

    def R_WS_fused(t):
        """R_WS = R_WN R_NS at times t (the last filter sample at or before), or None; and the
        mask of the times at or after the alignment (before it R_WN did not exist yet)."""
        if R_WN is None or len(t_q) == 0 or len(t) == 0:
            return None, np.zeros(len(t), bool)
        k = np.clip(np.searchsorted(t_q, t, side="right") - 1, 0, len(t_q) - 1)
        return R_WN @ to_rotation_matrix(np.asarray(q_NS, float)[k]), np.asarray(t) >= t_align

    def xyz(rows, scale=1.0):
        return [{"x": a, "y": b, "z": c} for a, b, c in (np.asarray(rows, float) * scale).tolist()]

    t0 = min([float(v[0][0]) for v in logs.values() if len(v[0])] or [0.0])
    put("/tf_static", t0, {"transforms": [
        _transform("base_link", "link1", t0, (0, 0, 0), np.eye(3)),
        _transform("link5", "end_effector", t0, arm.P_LINK5_E, np.eye(3)),
        _transform("tactile_sensor", "pad_face", t0, (0.0, 0.0, -tm.H_FACE), np.eye(3))]})

    if "imu_gyro_S" in logs:
        t, g = logs["imu_gyro_S"]
        _, a = logs["imu_accel_S"]
        n = min(len(t), len(a))
        R, known = R_WS_fused(t[:n])
        quats = quats_xyzw(R) if R is not None else [identity] * n
        for k, (tk, gk, ak) in enumerate(zip(t[:n].tolist(), xyz(g[:n]), xyz(a[:n]))):
            # Before the alignment: orientation unknown (ROS: covariance[0] = -1).
            put("/imu", tk, {"header": _header(tk, "tactile_sensor"),
                             "orientation": quats[k] if known[k] else identity,
                             "orientation_covariance": zero9 if known[k] else unknown9,
                             "angular_velocity": gk,
                             "angular_velocity_covariance": zero9, "linear_acceleration": ak,
                             "linear_acceleration_covariance": zero9})
    if "imu_mag_S" in logs:
        t, m = logs["imu_mag_S"]
        for tk, mk in zip(t.tolist(), xyz(m, 1e-6)):
            put("/magnetic_field", tk, {"header": _header(tk, "tactile_sensor"),
                                        "magnetic_field": mk, "magnetic_field_covariance": zero9})
    if "pressure_kPa" in logs:
        t, pk = logs["pressure_kPa"]
        for tk, pa in zip(t.tolist(), (np.asarray(pk, float)[:, 0] * 1e3).tolist()):
            put("/barometer", tk, {"header": _header(tk, "tactile_sensor"),
                                   "fluid_pressure": pa, "variance": 0.0})
    names = ["joint1", "joint2", "joint3", "joint4"]
    for log, topic in (("arm_position_measured", "/joint_states"),
                       ("arm_position_command", "/joint_commands")):
        if log in logs:
            t, q = logs[log]
            for tk, qk in zip(t.tolist(), np.asarray(q, float)[:, :4].tolist()):
                put(topic, tk, {"header": _header(tk, ""), "name": names, "position": qk,
                                "velocity": [], "effort": []})
    if "arm_position_measured" in logs:
        t, q = logs["arm_position_measured"]
        q = np.asarray(q, float)[:, :4]
        origins = (arm.P_BASE_JOINT1, arm.P_LINK2_JOINT2, arm.P_LINK3_JOINT3,
                   arm.P_LINK4_JOINT4)
        joints = []
        for i in range(4):      # rotation about a unit axis: (axis sin(q/2), cos(q/2))
            ax = np.asarray(arm.JOINT_AXES[i], float)
            h = 0.5 * q[:, i]
            quat = np.column_stack([np.outer(np.sin(h), ax), np.cos(h)]).tolist()
            trans = dict(zip("xyz", (float(v) for v in origins[i])))
            joints.append((f"link{i + 1}", f"link{i + 2}", trans,
                           [dict(zip("xyzw", v)) for v in quat]))
        R_WS, known = R_WS_fused(t)
        nominal = quat_xyzw(tm.R_ES)
        if R_WS is not None:    # R_WE = Rz(q1) Ry(q2 + q3 + q4) (axes z, y, y, y)
            R_WE = np.einsum("nij,njk->nik", _rot_batch((0, 0, 1), q[:, 0]),
                             _rot_batch((0, 1, 0), q[:, 1:].sum(axis=1)))
            pad = [v if ok else nominal for v, ok in zip(
                quats_xyzw(np.einsum("nji,njk->nik", R_WE, R_WS)), known)]
        else:
            pad = [nominal] * len(t)
        pad_p = dict(zip("xyz", (float(v) for v in p_ES)))
        true = None
        if "sim_X_WS_true" in logs and len(logs["sim_X_WS_true"][0]):
            tt, S = logs["sim_X_WS_true"]
            k = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
            S = np.asarray(S, float)[k]
            true = list(zip(xyz(S[:, :3]), quats_xyzw(S[:, 3:12].reshape(-1, 3, 3))))
        for k, tk in enumerate(t.tolist()):
            head = _header(tk, "")
            tfs = [{"header": {**head, "frame_id": a}, "child_frame_id": b,
                    "transform": {"translation": tr, "rotation": rot[k]}}
                   for a, b, tr, rot in joints]
            tfs.append({"header": {**head, "frame_id": "end_effector"},
                        "child_frame_id": "tactile_sensor",
                        "transform": {"translation": pad_p, "rotation": pad[k]}})
            if true is not None:
                tfs.append({"header": {**head, "frame_id": "base_link"},
                            "child_frame_id": "tactile_sensor_true",
                            "transform": {"translation": true[k][0], "rotation": true[k][1]}})
            put("/tf", tk, {"transforms": tfs})
    cs = sorted(contacts, key=lambda c: c.t)
    for k, c in enumerate(cs):
        done = cs[:k + 1]
        put("/contacts", c.t, pointcloud(c.t, [d.p_W for d in done], [d.n_W for d in done],
                                         [d.line for d in done], [d.index for d in done]))
    if mesh is not None and len(mesh[1]):
        t_end = max([float(v[0][-1]) for v in logs.values() if len(v[0])] or [0.0])
        put("/surface_estimate", t_end, triangle_marker(t_end, mesh[0], mesh[1], mesh_rgb))
    writer.finish()
    atomic_write_bytes(Path(path), buf.getvalue())
    return {k: v for k, v in counts.items() if v}
