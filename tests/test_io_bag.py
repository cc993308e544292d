"""ROS 2 bags (remus_io.bag): a dataset written as a bag and read back, bags written here with
rosbags' own Writer (Imu, TwistStamped, Float64MultiArray, a custom type), and every error."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from remus_env.dataset import Dataset  # noqa: E402
from remus_env.manoeuvres import Manoeuvre, run_manoeuvres  # noqa: E402
from remus_env.signals import Constant, Step  # noqa: E402
from remus_io.api import import_log  # noqa: E402
from remus_io.bag import (  # noqa: E402
    BODY_FRAME,
    MAPPING_FILE,
    BagError,
    euler_from_quaternion,
    mapping_keys,
    quaternion_from_euler,
    read_bag,
    write_bag,
)
from remus_io.mapping import load_mapping  # noqa: E402


@pytest.fixture(scope="module")
def record() -> Dataset:
    """200 samples (0.5 s) of a turning dive with a propeller step: psi runs past -2 pi, theta to -0.38 rad."""
    m = Manoeuvre("dive_turn", "dive and turn", 100.0, Step(50.0, 1500.0, 1300.0), Constant(40.0), rudder="turn",
                  rudder_deg=13.6, turn_start=5.0)
    return run_manoeuvres([m], sample_time=0.5)[0]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_dataset_round_trips_through_a_bag(record: Dataset, tmp_path: Path, storage: str) -> None:
    assert record.states[:, 11].min() < -2 * math.pi  # the heading wraps: unwrapping is tested
    bag = tmp_path / "run"
    mapping = write_bag(record, bag, storage)
    assert load_mapping(bag / MAPPING_FILE).sources() == mapping_keys(mapping)
    assert sorted(p.name for p in bag.iterdir()) == sorted([MAPPING_FILE, "metadata.yaml",
                                                            f"run.{'mcap' if storage == 'mcap' else 'db3'}"])
    assert mapping["sample_time"] == 0.5 and mapping["name"] == "dive_turn"
    assert list(mapping["channels"]) == ["u", "v", "w", "p", "q", "r", "x", "y", "z", "phi", "theta", "psi",
                                         "rpm", "delta_r", "delta_s"]
    assert mapping["channels"]["u"] == {"from": "/odom:twist.twist.linear.x", "unit": "m/s", "role": "output"}
    assert mapping["channels"]["psi"] == {"from": "/odom:pose.pose.orientation.yaw", "unit": "rad_unwrapped",
                                          "role": "state"}
    assert mapping["channels"]["phi"]["unit"] == "rad"
    assert mapping["channels"]["delta_s"] == {"from": "/command:data[2]", "unit": "rad", "role": "input"}
    series = read_bag(bag, mapping_keys(mapping))
    columns = np.column_stack([record.states, record.commands])
    for j, ch in enumerate(mapping["channels"].values()):
        s = series[ch["from"]]
        np.testing.assert_allclose(s.t, record.t, rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.values, columns[:, j], rtol=0, atol=1e-9, err_msg=ch["from"])
    # the same stamps through the receive time
    again = read_bag(bag, ["/odom:twist.twist.linear.x"], stamp="receive")["/odom:twist.twist.linear.x"]
    np.testing.assert_allclose(again.t, record.t, rtol=0, atol=1e-9)


def test_import_log_reads_the_bag_back_with_its_mapping(record: Dataset, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_bag(record, bag, "sqlite3")
    ds = import_log(bag, bag / MAPPING_FILE)
    np.testing.assert_allclose(ds.t, record.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ds.states, record.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ds.commands, record.commands, rtol=0, atol=1e-9)
    # two segments (a 30 s jump between them) come back as two
    t = record.t + np.where(np.arange(len(record)) >= 120, 30.0, 0.0)
    gappy = Dataset(t, record.commands, record.states, {**record.meta, "segments": [[0, 120], [120, 200]]})
    write_bag(gappy, tmp_path / "gappy")
    ds = import_log(tmp_path / "gappy", tmp_path / "gappy" / MAPPING_FILE)
    assert ds.segment_bounds == [(0, 120), (120, 200)]
    np.testing.assert_allclose(ds.t, t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ds.states, record.states, rtol=0, atol=1e-9)


def test_the_odometry_is_what_ros_expects(record: Dataset, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_bag(record, bag)
    from rosbags.rosbag2 import Reader

    store = get_typestore(Stores.LATEST)
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/odom": "nav_msgs/msg/Odometry", "/command": "std_msgs/msg/Float64MultiArray"}
        conns = {c.topic: c for c in reader.connections}
        conn, ns, raw = next(iter(reader.messages(connections=[conns["/odom"]])))
        odom: Any = store.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
        conn, ns, raw = next(iter(reader.messages(connections=[conns["/command"]])))
        cmd: Any = store.deserialize_cdr(raw, "std_msgs/msg/Float64MultiArray")
    assert odom.child_frame_id == BODY_FRAME and odom.header.frame_id == "odom_ned"
    q = odom.pose.pose.orientation
    assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-12)
    assert odom.twist.twist.linear.x == record.states[0, 0]
    assert cmd.layout.dim[0].label == "rpm,delta_r,delta_s" and list(cmd.data) == list(record.commands[0])


def test_other_channels_are_written_as_float64_topics(record: Dataset, tmp_path: Path) -> None:
    n = 20
    states = np.column_stack([record.states[:n, 8], record.states[:n, 0] * 3.6])
    meta = {"name": "log", "sample_time": 0.5,
            "channels": {"states": {"names": ["depth", "speed.kmh"], "units": ["m", "km/h"], "roles": ["state", "output"]},
                         "commands": {"names": ["rpm"], "units": ["rpm"], "roles": ["input"]}}}
    ds = Dataset(record.t[:n] + 1000.0, record.commands[:n, :1], states, meta)
    mapping = write_bag(ds, tmp_path / "log", "sqlite3")
    assert mapping["channels"] == {"depth": {"from": "/depth:data", "unit": "m", "role": "state"},
                                   "speed.kmh": {"from": "/speed_kmh:data", "unit": "km/h", "role": "output"},
                                   "rpm": {"from": "/command:data[0]", "unit": "rpm", "role": "input"}}
    series = read_bag(tmp_path / "log", mapping_keys(mapping))
    np.testing.assert_array_equal(series["/speed_kmh:data"].values, states[:, 1])
    np.testing.assert_array_equal(series["/command:data[0]"].values, record.commands[:n, 0])
    np.testing.assert_allclose(series["/depth:data"].t, record.t[:n] + 1000.0, rtol=0, atol=1e-9)


def test_writing_is_atomic_and_refuses_to_overwrite(record: Dataset, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_bag(record.subset(0, 5, "a"), bag)
    with pytest.raises(FileExistsError, match="exists already"):
        write_bag(record, bag)
    write_bag(record.subset(0, 7, "b"), bag, "sqlite3", overwrite=True)
    assert len(read_bag(bag, ["/odom:pose.pose.position.z"])["/odom:pose.pose.position.z"]) == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary folder left
    bad = Dataset(record.t[:5] - 1.0, record.commands[:5], record.states[:5], dict(record.meta))
    with pytest.raises(ValueError, match="times must be >= 0"):
        write_bag(bad, tmp_path / "neg")
    nan = record.states[:5].copy()
    nan[2, 3] = np.nan
    with pytest.raises(ValueError, match="'states' has non-finite"):
        write_bag(Dataset(record.t[:5], record.commands[:5], nan, dict(record.meta)), tmp_path / "nan")
    with pytest.raises(ValueError, match="storage must be one of"):
        write_bag(record, tmp_path / "x", "bag")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_write_that_fails_leaves_the_old_bag(record: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bag = tmp_path / "run"
    write_bag(record.subset(0, 5, "a"), bag)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    calls = {"n": 0}
    original = Writer.write

    def failing(self: Writer, *args: Any) -> None:
        calls["n"] += 1
        if calls["n"] > 50:
            raise OSError("disk full")
        original(self, *args)

    monkeypatch.setattr(Writer, "write", failing)
    with pytest.raises(OSError, match="disk full"):
        write_bag(record, bag, overwrite=True)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_quaternions_and_zyx_euler_angles() -> None:
    rng = np.random.default_rng(0)
    att = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)])
    q = quaternion_from_euler(att[:, 0], att[:, 1], att[:, 2])
    np.testing.assert_allclose(euler_from_quaternion(q), att, atol=1e-12)
    np.testing.assert_allclose(euler_from_quaternion(-3.0 * q), att, atol=1e-12)  # sign and norm do not matter
    # a yaw of 90 degrees about z (NED down): q = (0, 0, sin 45, cos 45)
    np.testing.assert_allclose(quaternion_from_euler(np.zeros(1), np.zeros(1), np.full(1, math.pi / 2)),
                               [[0, 0, math.sqrt(0.5), math.sqrt(0.5)]], atol=1e-15)
    assert np.isnan(euler_from_quaternion(np.zeros((1, 4)))).all()


# ---------------------------------------------------------------------------------------------
# a bag recorded "by a vehicle": written with rosbags' Writer


CUSTOM = "float64 vx\nfloat64 vy\nfloat64 vz\nbool bottom_lock\nstring status\nfloat64[] beams\n"
CUSTOM_TYPE = "my_msgs/msg/Dvl"


def _stamp(store: Any, seconds: float) -> Any:
    ns = round(seconds * 1e9)
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)


def write_vehicle_bag(path: Path, storage: str = "mcap", *, custom_definition: bool = True,
                      zero_stamps: bool = False) -> dict[str, np.ndarray]:
    """Imu at 10 Hz, TwistStamped (DVL) at 5 Hz, Float64MultiArray commands at 2 Hz, a custom DVL
    type and an empty topic; header stamps lag the receive times by 0.05 s (Imu) and 0.2 s (DVL)."""
    store = get_typestore(Stores.LATEST)
    store.register(get_types_from_msg(CUSTOM, CUSTOM_TYPE))
    T = store.types
    Header, V3 = T["std_msgs/msg/Header"], T["geometry_msgs/msg/Vector3"]
    t0 = 1_700_000_000.0
    truth: dict[str, np.ndarray] = {}
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as w:
        imu = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=store)
        dvl = w.add_connection("/dvl", "geometry_msgs/msg/TwistStamped", typestore=store)
        cmd = w.add_connection("/cmd", "std_msgs/msg/Float64MultiArray", typestore=store)
        if custom_definition:
            raw = w.add_connection("/dvl_raw", CUSTOM_TYPE, typestore=store)
        else:  # a recorder that stored no definition
            raw = w.add_connection("/dvl_raw", CUSTOM_TYPE, msgdef="", rihs01="RIHS01_" + "0" * 64)
        w.add_connection("/empty", "std_msgs/msg/Float64", typestore=store)
        k = np.arange(20)
        t_imu = t0 + 0.1 * k
        yaw = np.linspace(3.0, 3.6, 20)  # crosses pi: .yaw unwraps, .yaw_wrapped does not
        q = quaternion_from_euler(np.full(20, 0.1), np.full(20, -0.2), yaw)
        rate = 0.01 * k
        for j in range(20):
            stamp = _stamp(store, 0.0 if zero_stamps else t_imu[j] - 0.05)
            msg = T["sensor_msgs/msg/Imu"](
                header=Header(stamp=stamp, frame_id="imu"),
                orientation=T["geometry_msgs/msg/Quaternion"](x=q[j, 0], y=q[j, 1], z=q[j, 2], w=q[j, 3]),
                orientation_covariance=np.zeros(9), angular_velocity=V3(x=0.0, y=0.0, z=rate[j]),
                angular_velocity_covariance=np.zeros(9), linear_acceleration=V3(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9))
            w.write(imu, round(t_imu[j] * 1e9), store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        truth.update(t_imu=t_imu, yaw=yaw, rate=rate)
        t_dvl = t0 + 0.2 * np.arange(10)
        vx = 1.0 + 0.1 * np.arange(10)
        for j in range(10):
            msg = T["geometry_msgs/msg/TwistStamped"](
                header=Header(stamp=_stamp(store, t_dvl[j] - 0.2), frame_id="dvl"),
                twist=T["geometry_msgs/msg/Twist"](linear=V3(x=vx[j], y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)))
            w.write(dvl, round(t_dvl[j] * 1e9), store.serialize_cdr(msg, "geometry_msgs/msg/TwistStamped"))
            custom = T[CUSTOM_TYPE](vx=vx[j], vy=-vx[j], vz=0.0, bottom_lock=j % 2 == 0, status="ok",
                                    beams=np.arange(4.0) + j if j != 7 else np.zeros(2))
            w.write(raw, round(t_dvl[j] * 1e9), store.serialize_cdr(custom, CUSTOM_TYPE))
        truth.update(t_dvl=t_dvl, vx=vx)
        t_cmd = t0 + 0.5 * np.arange(4)
        data = np.array([[1500.0, 0.1, -0.1], [1400.0, 0.0, 0.05], [1300.0, -0.1, 0.0], [1200.0, 0.2, 0.1]])
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        for j in range(4):
            msg = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=data[j])
            w.write(cmd, round(t_cmd[j] * 1e9), store.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))
        truth.update(t_cmd=t_cmd, cmd=data)
    return truth


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_vehicle_bag_reads_with_header_stamps(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "vehicle"
    truth = write_vehicle_bag(bag, storage)
    keys = ["/imu:angular_velocity.z", "/imu:orientation.yaw", "/imu:orientation.yaw_wrapped", "/imu:orientation.roll",
            "/imu:orientation.pitch", "/imu:header.stamp", "/dvl:twist.linear.x", "/cmd:data[0]", "/cmd:data[2]",
            "/dvl_raw:vx", "/dvl_raw:bottom_lock", "/dvl_raw:beams[1]"]
    s = read_bag(bag, keys)
    assert list(s) == keys
    np.testing.assert_allclose(s["/imu:angular_velocity.z"].t, truth["t_imu"] - 0.05, rtol=0, atol=1e-6)
    np.testing.assert_allclose(s["/imu:angular_velocity.z"].values, truth["rate"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(s["/imu:orientation.yaw"].values, truth["yaw"], rtol=0, atol=1e-12)
    wrapped = s["/imu:orientation.yaw_wrapped"].values
    assert wrapped.max() <= math.pi and wrapped.min() < -2.5
    np.testing.assert_allclose(s["/imu:orientation.roll"].values, 0.1, atol=1e-12)
    np.testing.assert_allclose(s["/imu:orientation.pitch"].values, -0.2, atol=1e-12)
    np.testing.assert_allclose(s["/imu:header.stamp"].values, s["/imu:header.stamp"].t, rtol=0, atol=0)
    np.testing.assert_allclose(s["/dvl:twist.linear.x"].t, truth["t_dvl"] - 0.2, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(s["/dvl:twist.linear.x"].values, truth["vx"])
    # no header: the receive time
    np.testing.assert_allclose(s["/cmd:data[0]"].t, truth["t_cmd"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(s["/cmd:data[2]"].values, truth["cmd"][:, 2])
    np.testing.assert_array_equal(s["/dvl_raw:vx"].values, truth["vx"])
    np.testing.assert_array_equal(s["/dvl_raw:bottom_lock"].values, [1, 0] * 5)
    np.testing.assert_array_equal(s["/dvl_raw:beams[1]"].values[:7], np.arange(7) + 1.0)
    # stamp="receive" everywhere
    r = read_bag(bag, ["/imu:angular_velocity.z"], stamp="receive")["/imu:angular_velocity.z"]
    np.testing.assert_allclose(r.t, truth["t_imu"], rtol=0, atol=1e-6)


def test_a_bare_storage_file_reads_without_metadata(tmp_path: Path) -> None:
    truth = write_vehicle_bag(tmp_path / "vehicle")
    bare = tmp_path / "copy.mcap"
    bare.write_bytes((tmp_path / "vehicle" / "vehicle.mcap").read_bytes())
    s = read_bag(bare, ["/dvl:twist.linear.x"])["/dvl:twist.linear.x"]
    np.testing.assert_array_equal(s.values, truth["vx"])
    (tmp_path / "vehicle" / "metadata.yaml").unlink()  # a recording killed before it wrote its metadata
    s = read_bag(tmp_path / "vehicle", ["/dvl:twist.linear.x"])["/dvl:twist.linear.x"]
    np.testing.assert_array_equal(s.values, truth["vx"])


def test_zero_header_stamps_fall_back_to_the_receive_time(tmp_path: Path) -> None:
    truth = write_vehicle_bag(tmp_path / "vehicle", zero_stamps=True)
    with pytest.warns(UserWarning, match="every header.stamp is zero"):
        s = read_bag(tmp_path / "vehicle", ["/imu:angular_velocity.z"])["/imu:angular_velocity.z"]
    np.testing.assert_allclose(s.t, truth["t_imu"], rtol=0, atol=1e-6)


def test_a_custom_type_without_definition_needs_its_msg_text(tmp_path: Path) -> None:
    bag = tmp_path / "vehicle"
    truth = write_vehicle_bag(bag, "sqlite3", custom_definition=False)
    with pytest.raises(BagError, match=r"no definition of my_msgs/msg/Dvl.*msg_definitions="):
        read_bag(bag, ["/dvl_raw:vx"])
    s = read_bag(bag, ["/dvl_raw:vy"], msg_definitions={CUSTOM_TYPE: CUSTOM})["/dvl_raw:vy"]
    np.testing.assert_array_equal(s.values, -truth["vx"])
    s = read_bag(bag, ["/dvl_raw:beams[0]"], msg_definitions={"my_msgs/Dvl": CUSTOM})["/dvl_raw:beams[0]"]
    np.testing.assert_array_equal(s.values, [0, 1, 2, 3, 4, 5, 6, 0, 8, 9])  # "pkg/Type" is "pkg/msg/Type"
    with pytest.raises(BagError, match=r"no definition of my_msgs/msg/Status \(used by"):
        read_bag(bag, ["/dvl_raw:vx"], msg_definitions={CUSTOM_TYPE: "Status status\n"})
    with pytest.raises(BagError, match=r"msg_definitions\['my_msgs/msg/Dvl'\] is not a .msg definition"):
        read_bag(bag, ["/dvl_raw:vx"], msg_definitions={CUSTOM_TYPE: "float64 = = 3"})
    with pytest.raises(ValueError, match="distro 'rolling-x' is not a rosbags ROS 2 type store"):
        read_bag(bag, ["/dvl:twist.linear.x"], distro="rolling-x")
    assert len(read_bag(bag, ["/dvl:twist.linear.x"], distro="humble")["/dvl:twist.linear.x"]) == 10


@pytest.mark.parametrize("key, message", [
    ("/odm:data", r"no topic '/odm'.*topics: /cmd \(std_msgs/msg/Float64MultiArray, 4 messages\), /dvl "
                  r"\(geometry_msgs/msg/TwistStamped"),
    ("/empty:data", r"topic '/empty' \(std_msgs/msg/Float64\) holds no messages"),
    ("/dvl:twist.linar.x", r"'twist' \(geometry_msgs/msg/Twist\) has no field 'linar'; its fields are linear, angular"),
    ("/imu:orientation.heading", r"has no field 'heading'.*computed fields are roll, pitch, yaw"),
    ("/dvl_raw:status", r"'status' is a string, not a number"),
    ("/dvl:twist.linear", r"'twist.linear' is a message \(geometry_msgs/msg/Vector3\), not a number; name one of its "
                          r"fields: x, y, z"),
    ("/cmd:data", r"'data' is an array \(float64\[\]\), not a number; index it, e.g. '/cmd:data\[0\]'"),
    ("/imu:orientation_covariance[9]", r"index 9 is out of range for 'orientation_covariance', a float64\[9\]"),
    ("/dvl:twist[0]", r"'twist' is a geometry_msgs/msg/Twist, not an array"),
    ("/cmd:data[3]", r"the message at t = 1700000000.000000000 s holds 3 elements in 'data', index 3 is out of range"),
    ("/dvl_raw:beams[3]", r"the message at t = 1700000001.400000095 s holds 2 elements"),
    ("/dvl:twist.linear.x.y", r"'twist.linear.x' is a float64, it has no field 'y'"),
    ("/dvl:twist..x", r"'' is not a field name"),
    ("dvl.twist", r"is not 'topic:field.path'"),
    ("/dvl:", r"names no field; e.g. '/dvl:data'"),
    ("a b:x", r"'a b' is not a ROS topic name"),
])
def test_bad_keys_are_named(tmp_path: Path, key: str, message: str) -> None:
    bag = tmp_path / "vehicle"
    write_vehicle_bag(bag)
    with pytest.raises(BagError, match=message) as err:
        read_bag(bag, [key])
    assert str(bag) in str(err.value)


def test_bad_paths_are_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such file or folder"):
        read_bag(tmp_path / "missing", ["/a:data"])
    (tmp_path / "folder").mkdir()
    with pytest.raises(BagError, match="holds metadata.yaml, this one does not, and it holds 0 .db3/.mcap files"):
        read_bag(tmp_path / "folder", ["/a:data"])
    (tmp_path / "old.bag").write_bytes(b"#ROSBAG V2.0\n")
    with pytest.raises(BagError, match="a ROS 1 bag; convert it"):
        read_bag(tmp_path / "old.bag", ["/a:data"])
    (tmp_path / "log.csv").write_text("t,x\n")
    with pytest.raises(BagError, match="not a ROS 2 bag"):
        read_bag(tmp_path / "log.csv", ["/a:data"])
    (tmp_path / "broken.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagError, match="broken.mcap: cannot open"):
        read_bag(tmp_path / "broken.mcap", ["/a:data"])
    write_vehicle_bag(tmp_path / "vehicle")
    with pytest.raises(ValueError, match="stamp must be one of"):
        read_bag(tmp_path / "vehicle", ["/dvl:twist.linear.x"], stamp="sent")
    with pytest.raises(BagError, match="no keys"):
        read_bag(tmp_path / "vehicle", [])
