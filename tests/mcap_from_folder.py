#!/usr/bin/env python3
"""Write a Boreas / Boreas-RT drive folder as a ROS 2 MCAP bag with the
official `mcap` and `mcap-ros2-support` packages (an independent writer for
radlab's MCAP ingest tests; nothing here is shared with radlab's Rust code).

    python3 tests/mcap_from_folder.py DRIVE_DIR OUT.mcap [--compression zstd|lz4|none]
        [--radar png|navtech]

Layout (docs/design/interfaces.md, "MCAP ingest"): radar/<t>.png as CompressedImage on
/radar/b_scan_png, lidar/<t>.bin as PointCloud2 on /lidar/points (a layout of
its own: x y z float32, t float64 at offset 12, intensity float32 at 20,
ring uint16 at 24, point_step 26), applanix/<sensor>_poses.csv as
nav_msgs/Odometry on /applanix/<sensor>_odom (pose in ENU, twist in the body
frame), calib/*.txt as /tf_static, calib/misc_calibrations.yaml as the
`misc_calibrations` metadata record.

With --radar navtech the radar goes out as Navtech's ROS 2 driver publishes
it (its `messages` package, RadarFftDataMessage.msg and
RadarConfigurationMessage.msg, read in the fork norlab-ulaval/iasdk_navtech_radar
of Navtech's iasdk at commit 0f208fddb75b1fb945d8c162816d1384ca0a2dd0): one
message per azimuth on /radar_data/fft_data whose numbers are uint8[] in
network byte order, and a configuration message on
/radar_data/configuration_data every 4 rotations. The PNG rows are read with
Pillow (pip install pillow). Boreas facts: docs/design/boreas-format.md (pose
rotation C_enu_sensor = Cx(roll) Cy(pitch) Cz(heading), passive elementary
rotations; CSV columns t,x,y,z,vx,vy,vz,roll,pitch,heading,wz,wy,wx).
"""

import argparse
import array
import math
import os
import struct
import sys

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
TIME = "int32 sec\nuint32 nanosec\n"
SEP = "=" * 80 + "\n"


def msgdef(main, deps):
    return main + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


POINTCLOUD2 = msgdef(
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    [
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("sensor_msgs/PointField",
         "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
         "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
         "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"),
    ],
)
COMPRESSED_IMAGE = msgdef(
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
VEC3 = "float64 x\nfloat64 y\nfloat64 z\n"
QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
ODOMETRY = msgdef(
    "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
    [
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
        ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
        ("geometry_msgs/Point", VEC3),
        ("geometry_msgs/Quaternion", QUAT),
        ("geometry_msgs/TwistWithCovariance", "Twist twist\nfloat64[36] covariance\n"),
        ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
        ("geometry_msgs/Vector3", VEC3),
    ],
)
TFMESSAGE = msgdef(
    "geometry_msgs/TransformStamped[] transforms\n",
    [
        ("geometry_msgs/TransformStamped",
         "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"),
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
        ("geometry_msgs/Vector3", VEC3),
        ("geometry_msgs/Quaternion", QUAT),
    ],
)


NAVTECH_FFT = msgdef(
    "std_msgs/Header header\nuint8[] angle\nuint8[] azimuth\nuint8[] sweep_counter\n"
    "uint8[] ntp_seconds\nuint8[] ntp_split_seconds\nuint8[] data\nuint8[] data_length\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
NAVTECH_CONFIG = msgdef(
    "std_msgs/Header header\nuint8[] azimuth_samples\nuint8[] encoder_size\nuint8[] bin_size\n"
    "uint8[] range_in_bins\nuint8[] expected_rotation_rate\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
# Boreas polar PNG rows: i64 LE timestamp (us), u16 LE encoder (5600 per
# revolution), one chirp/valid byte, then the range bins (docs/design/boreas-format.md).
# Range resolution 0.0596 m up to 2021-09-21 00:00 UTC, 0.04381 m after.
RES_UPGRADE_US = 1_632_182_400_000_000


def png_rows(path):
    from PIL import Image
    im = Image.open(path)
    w, h = im.size
    raw = im.tobytes()
    return [raw[r * w:(r + 1) * w] for r in range(h)]


def stamp(t_us):
    return {"sec": t_us // 1_000_000, "nanosec": (t_us % 1_000_000) * 1000}


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def rot_rpy(roll, pitch, heading):
    """C_enu_sensor = Cx(roll) Cy(pitch) Cz(heading), passive elementary."""
    def cx(a):
        s, c = math.sin(a), math.cos(a)
        return [[1, 0, 0], [0, c, s], [0, -s, c]]

    def cy(a):
        s, c = math.sin(a), math.cos(a)
        return [[c, 0, -s], [0, 1, 0], [s, 0, c]]

    def cz(a):
        s, c = math.sin(a), math.cos(a)
        return [[c, s, 0], [-s, c, 0], [0, 0, 1]]

    return matmul(matmul(cx(roll), cy(pitch)), cz(heading))


def quat_from_matrix(m):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2][1] - m[1][2]) / s
        y, z = (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        w, x = (m[2][1] - m[1][2]) / s, 0.25 * s
        y, z = (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        w, x = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s
        y, z = 0.25 * s, (m[1][2] + m[2][1]) / s
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
        w, x = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s
        y, z = (m[1][2] + m[2][1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (x / n, y / n, z / n, w / n)


def read_transform(path):
    rows = [[float(v) for v in line.split()] for line in open(path) if line.strip()]
    m = [r[:3] for r in rows[:3]]
    t = [rows[0][3], rows[1][3], rows[2][3]]
    return m, t


def read_poses(path):
    out = []
    with open(path) as f:
        next(f)
        for line in f:
            if not line.strip():
                continue
            c = line.strip().split(",")
            t_us = int(c[0])
            v = [float(x) for x in c[1:13]]
            out.append((t_us, v))
    return out


def listed(folder, ext):
    if not os.path.isdir(folder):
        return []
    names = [n for n in os.listdir(folder) if n.endswith(ext)]
    return sorted((int(n[: -len(ext)]), os.path.join(folder, n)) for n in names)


FIELDS = [
    {"name": "x", "offset": 0, "datatype": 7, "count": 1},
    {"name": "y", "offset": 4, "datatype": 7, "count": 1},
    {"name": "z", "offset": 8, "datatype": 7, "count": 1},
    {"name": "t", "offset": 12, "datatype": 8, "count": 1},
    {"name": "intensity", "offset": 20, "datatype": 7, "count": 1},
    {"name": "ring", "offset": 24, "datatype": 4, "count": 1},
]
POINT = struct.Struct("<fffdfH")  # 26 bytes, no padding with "<"


def cloud_data(bin_path):
    a = array.array("f")
    with open(bin_path, "rb") as f:
        a.frombytes(f.read())
    if sys.byteorder != "little":
        a.byteswap()
    n = len(a) // 6
    out = bytearray(n * POINT.size)
    for i in range(n):
        x, y, z, inten, ring, t = a[6 * i: 6 * i + 6]
        POINT.pack_into(out, i * POINT.size, x, y, z, t, inten, int(ring))
    return n, bytes(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("drive")
    ap.add_argument("out")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    ap.add_argument("--radar", default="png", choices=["png", "navtech"])
    args = ap.parse_args()
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[args.compression]
    d = args.drive
    items = []
    poses = {}
    for sensor in ("lidar", "radar"):
        p = os.path.join(d, "applanix", f"{sensor}_poses.csv")
        poses[sensor] = read_poses(p) if os.path.isfile(p) else []
        items += [(t, 0 if sensor == "lidar" else 1, sensor, i) for i, (t, _) in enumerate(poses[sensor])]
    radar = listed(os.path.join(d, "radar"), ".png")
    lidar = listed(os.path.join(d, "lidar"), ".bin")
    items += [(t, 2, "radar_scan", i) for i, (t, _) in enumerate(radar)]
    items += [(t, 3, "lidar_scan", i) for i, (t, _) in enumerate(lidar)]
    items.sort()
    first = items[0][0]

    misc = {}
    mp = os.path.join(d, "calib", "misc_calibrations.yaml")
    if os.path.isfile(mp):
        for line in open(mp):
            line = line.split("#")[0].strip()
            if ":" in line:
                k, v = line.split(":", 1)
                misc[k.strip()] = v.strip()

    with open(args.out, "wb") as f:
        w = Writer(f, compression=comp)
        s_pc = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINTCLOUD2)
        s_img = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE)
        s_odom = w.register_msgdef("nav_msgs/msg/Odometry", ODOMETRY)
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TFMESSAGE)
        if args.radar == "navtech":
            s_fft = w.register_msgdef("messages/msg/RadarFftDataMessage", NAVTECH_FFT)
            s_cfg = w.register_msgdef("messages/msg/RadarConfigurationMessage", NAVTECH_CONFIG)
        w.add_metadata("misc_calibrations", {k: misc[k] for k in
                       ("radar_offset", "radar_doppler_beta", "wheel_radius") if k in misc})
        tfs = []
        for parent, child, name in (("applanix", "lidar", "T_applanix_lidar.txt"),
                                    ("radar", "lidar", "T_radar_lidar.txt")):
            m, t = read_transform(os.path.join(d, "calib", name))
            x, y, z, qw = quat_from_matrix(m)
            tfs.append({
                "header": {"stamp": stamp(first), "frame_id": parent},
                "child_frame_id": child,
                "transform": {"translation": {"x": t[0], "y": t[1], "z": t[2]},
                              "rotation": {"x": x, "y": y, "z": z, "w": qw}},
            })
        w.write_message("/tf_static", s_tf, {"transforms": tfs}, log_time=first * 1000)
        for t_us, _, kind, i in items:
            ns = t_us * 1000
            if kind in ("lidar", "radar"):
                _, c = poses[kind][i]
                px, py, pz, vx, vy, vz, roll, pitch, heading, wz, wy, wx = c
                m = rot_rpy(roll, pitch, heading)
                qx, qy, qz, qw = quat_from_matrix(m)
                # v_body = C_enu_sensor^T v_enu
                vb = [m[0][k] * vx + m[1][k] * vy + m[2][k] * vz for k in range(3)]
                msg = {
                    "header": {"stamp": stamp(t_us), "frame_id": "enu"},
                    "child_frame_id": kind,
                    "pose": {"pose": {"position": {"x": px, "y": py, "z": pz},
                                      "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                             "covariance": [0.0] * 36},
                    "twist": {"twist": {"linear": {"x": vb[0], "y": vb[1], "z": vb[2]},
                                        "angular": {"x": wx, "y": wy, "z": wz}},
                              "covariance": [0.0] * 36},
                }
                w.write_message(f"/applanix/{kind}_odom", s_odom, msg, log_time=ns)
            elif kind == "radar_scan" and args.radar == "navtech":
                rows = png_rows(radar[i][1])
                if i % 4 == 0:
                    t0 = struct.unpack("<q", rows[0][:8])[0]
                    res = 0.0596 if t_us <= RES_UPGRADE_US else 0.04381
                    cfg = {"header": {"stamp": stamp(t0), "frame_id": "radar"},
                           "azimuth_samples": struct.pack(">H", len(rows)),
                           "encoder_size": struct.pack(">H", 5600),
                           "bin_size": struct.pack(">d", res),
                           "range_in_bins": struct.pack(">H", len(rows[0]) - 11),
                           "expected_rotation_rate": struct.pack(">H", 4)}
                    w.write_message("/radar_data/configuration_data", s_cfg, cfg,
                                    log_time=t0 * 1000)
                for row in rows:
                    tr, enc = struct.unpack("<qH", row[:10])
                    bins = row[11:]
                    msg = {"header": {"stamp": stamp(tr), "frame_id": "radar"},
                           "angle": struct.pack(">d", enc * 360.0 / 5600),
                           "azimuth": struct.pack(">H", enc),
                           "sweep_counter": struct.pack(">H", i % 65536),
                           "ntp_seconds": struct.pack(">I", tr // 1_000_000),
                           "ntp_split_seconds": struct.pack(">I", (tr % 1_000_000) * 1000),
                           "data": bins,
                           "data_length": struct.pack(">H", len(bins))}
                    w.write_message("/radar_data/fft_data", s_fft, msg, log_time=tr * 1000)
            elif kind == "radar_scan":
                data = open(radar[i][1], "rb").read()
                msg = {"header": {"stamp": stamp(t_us), "frame_id": "radar"},
                       "format": "png", "data": data}
                w.write_message("/radar/b_scan_png", s_img, msg, log_time=ns)
            else:
                n, data = cloud_data(lidar[i][1])
                msg = {"header": {"stamp": stamp(t_us), "frame_id": "lidar"},
                       "height": 1, "width": n, "fields": FIELDS, "is_bigendian": False,
                       "point_step": POINT.size, "row_step": POINT.size * n,
                       "data": data, "is_dense": True}
                w.write_message("/lidar/points", s_pc, msg, log_time=ns)
        w.finish()
    print(args.out)


if __name__ == "__main__":
    main()
