"""Reading bags into arrays: MCAP and SQLite3, alignment by stamp, and every way a bag can be bad.

The bags here are written with rosbags' Writer and the Jazzy typestore (the same serialisation as
rclpy on the wire), so these tests need no ROS graph; test_recorder.py covers bags recorded live.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from lpv_reduction_ros.core.bags import DOCUMENT_TOPICS, LOOP_TOPICS, PartialBagWarning, read_bag
from lpv_reduction_ros.core.loop_runs import load_loop_run, loop_run_from_trace
from lpv_reduction_ros.core.errors import BagError, LPVError

TS = 0.01


def synthetic_loop(*, n=300, tau=0.08, gain=1.0, t_step=0.5, offset=0.0):
    """A plausible closed-loop record: r steps at t_step, y a first-order lag, u a PI-like law."""
    t = np.arange(n) * TS
    r = np.where(t >= t_step - 1e-12, 1.0, 0.0)
    s = np.clip(t - t_step, 0.0, None)
    y = gain * np.where(t >= t_step - 1e-12, 1.0 - np.exp(-s / tau), 0.0) + offset
    u = 4.0 * (r - y) + 0.5 * np.cumsum(r - y) * TS
    rho = np.stack([0.5 + 0.4 * np.sin(2.0 * t), 1.0 + 0.1 * np.cos(3.0 * t)], axis=1)
    return {"t": t, "y": y, "u": u, "r": r, "rho": rho}


def write_loop_bag(path, run, *, storage="mcap", topics=None, skip=(), extra_strings=None, stamp_ns=None,
                   rho_names=("rho_1", "rho_2"), y_names=("y",), u_names=("F_u",), r_names=("r",)):
    """Write ``run`` (dict of arrays as from synthetic_loop) as a rosbag2 bag of the loop topics.

    Returns the bag path. ``skip`` names roles to leave out; the control is written at the same
    stamps as the measurement, interleaved as the nodes would publish them. ``y``, ``u``, ``r`` may be
    (N,) or (N, channels) arrays, with the joint names ``y_names``, ``u_names``, ``r_names``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    String = ts.types["std_msgs/msg/String"]
    topics = dict(LOOP_TOPICS, **(topics or {}))
    empty = np.zeros(0)

    def js(k, names, position=empty, velocity=empty, effort=empty):
        ns = int(round(run["t"][k] * 1e9)) if stamp_ns is None else int(stamp_ns[k])
        header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id="")
        msg = JointState(header=header, name=list(names), position=np.asarray(position, float),
                         velocity=np.asarray(velocity, float), effort=np.asarray(effort, float))
        return ts.serialize_cdr(msg, "sensor_msgs/msg/JointState")

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    path = Path(path)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {role: writer.add_connection(topic, "sensor_msgs/msg/JointState", typestore=ts)
                 for role, topic in topics.items() if role not in skip and role != "state"}
        doc_conns = {topic: writer.add_connection(topic, "std_msgs/msg/String", typestore=ts)
                     for topic in (extra_strings or {})}
        log = 1_000_000_000
        for topic, text in (extra_strings or {}).items():
            writer.write(doc_conns[topic], log, ts.serialize_cdr(String(data=text), "std_msgs/msg/String"))
            log += 1
        for k in range(run["t"].shape[0]):
            for role, data in (("reference", js(k, r_names, position=np.atleast_1d(run["r"][k]))),
                               ("scheduling", js(k, rho_names, position=run["rho"][k])),
                               ("measurement", js(k, y_names, position=np.atleast_1d(run["y"][k]))),
                               ("control", js(k, u_names, effort=np.atleast_1d(run["u"][k])))):
                if role in conns:
                    writer.write(conns[role], log, data)
                    log += 1000
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_read_loop_bag_round_trip(tmp_path, storage):
    run = synthetic_loop()
    bag = write_loop_bag(tmp_path / "bag", run, storage=storage,
                         extra_strings={"/lpv/controller": '{"kind": "controller"}'})
    contents = read_bag(bag)
    assert contents.info.storage == storage
    assert contents.info.message_counts["/lpv/measurement"] == 300
    assert contents.info.types["/lpv/control"] == "sensor_msgs/msg/JointState"
    assert contents.strings["/lpv/controller"] == ('{"kind": "controller"}',)
    meas = contents.joint_states["/lpv/measurement"]
    assert meas.names == ("y",) and len(meas) == 300
    assert meas.velocity.shape == (300, 0) and meas.effort.shape == (300, 0)
    np.testing.assert_array_equal(meas.column("position", "y"), run["y"])
    np.testing.assert_array_equal(meas.stamps_ns, np.round(run["t"] * 1e9).astype(np.int64))

    loop = load_loop_run(bag, label="A")
    assert loop.label == "A" and loop.source == str(bag)
    np.testing.assert_allclose(loop.t, run["t"], rtol=0, atol=1e-12)
    for name in ("y", "u", "r"):
        np.testing.assert_array_equal(getattr(loop, name), run[name])
    np.testing.assert_array_equal(loop.rho, run["rho"])
    assert loop.rho_names == ("rho_1", "rho_2")
    np.testing.assert_array_equal(loop.e, run["r"] - run["y"])


def test_bare_mcap_file_is_readable(tmp_path):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=20))
    run = load_loop_run(bag / "bag.mcap")
    assert run.t.shape == (20,)


def test_alignment_keeps_only_common_stamps(tmp_path):
    """Measurement from sample 0, control from sample 5 (as if the controller started late)."""
    run = synthetic_loop(n=50)
    bag = tmp_path / "bag"
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    write_loop_bag(tmp_path / "full", run)
    contents = read_bag(tmp_path / "full")
    # Rewrite with the first 5 control messages dropped.
    ts = get_typestore(Stores.ROS2_JAZZY)
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / "full"]) as reader, Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections}
        seen = 0
        for conn, log, raw in reader.messages():
            if conn.topic == "/lpv/control":
                seen += 1
                if seen <= 5:
                    continue
            w.write(conns[conn.topic], log, raw)
    assert contents.info.message_counts["/lpv/control"] == 50
    loop = load_loop_run(bag)
    np.testing.assert_allclose(loop.t, run["t"][5:], atol=1e-12)
    np.testing.assert_array_equal(loop.y, run["y"][5:])
    np.testing.assert_array_equal(loop.u, run["u"][5:])


def test_scheduling_is_optional(tmp_path):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=30), skip=("scheduling",))
    loop = load_loop_run(bag)
    assert loop.rho.shape == (30, 0) and loop.rho_names == ()


def test_duplicate_stamps(tmp_path):
    run = synthetic_loop(n=10)
    stamps = np.round(run["t"] * 1e9).astype(np.int64)
    same = stamps.copy()
    same[4] = same[3]
    run_same = dict(run)
    for key in ("y", "u", "r"):
        run_same[key] = run[key].copy()
        run_same[key][4] = run_same[key][3]
    run_same["rho"] = run["rho"].copy()
    run_same["rho"][4] = run_same["rho"][3]
    bag = write_loop_bag(tmp_path / "same", run_same, stamp_ns=same)
    assert load_loop_run(bag).t.shape == (9,)  # a repeated identical sample counts once
    run_diff = dict(run_same)
    run_diff["y"] = run_same["y"].copy()
    run_diff["y"][4] += 1.0
    bag = write_loop_bag(tmp_path / "diff", run_diff, stamp_ns=same)
    with pytest.raises(BagError, match="different values"):
        load_loop_run(bag)


def test_missing_bag_and_missing_topics(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        read_bag(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        read_bag(tmp_path / "empty")
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=10), skip=("control",))
    with pytest.raises(BagError, match=r"required topic\(s\) \['/lpv/control'\] missing") as info:
        load_loop_run(bag)
    assert isinstance(info.value, LPVError) and isinstance(info.value, ValueError)
    with pytest.raises(BagError, match="unknown role"):
        load_loop_run(bag, topics={"plant": "/x"})
    # The same bag with the control under another name is fine once the role is remapped.
    bag2 = write_loop_bag(tmp_path / "bag2", synthetic_loop(n=10), topics={"control": "/other/u"})
    assert load_loop_run(bag2, topics={"control": "/other/u"}).u.shape == (10,)


def test_wrong_joint_names(tmp_path):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=10))
    contents = read_bag(bag)
    sched = contents.joint_states["/lpv/scheduling"]
    with pytest.raises(BagError, match="no joint 'zz'"):
        sched.column("position", "zz")
    with pytest.raises(BagError, match="name the one to use"):
        sched.column("position")
    with pytest.raises(BagError, match="no velocity values"):
        sched.column("velocity", "rho_1")


@pytest.mark.parametrize("storage,cut", [("mcap", 0.5), ("sqlite3", 0.5), ("sqlite3", 0.97)])
def test_truncated_bag_gives_bag_error(tmp_path, storage, cut):
    # MCAP cut inside its only chunk: nothing complete is left; SQLite3 cut: a damaged database
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=2000), storage=storage)
    data_file = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    data = data_file.read_bytes()
    data_file.write_bytes(data[:int(len(data) * cut)])
    with pytest.raises(BagError, match=str(bag)) as info:
        load_loop_run(bag)
    assert "truncated" in str(info.value) or "corrupted" in str(info.value)


@pytest.mark.parametrize("cut", [0.7, 0.999])
def test_truncated_mcap_is_read_up_to_its_last_complete_chunk(tmp_path, cut):
    """Issue 13, defect 8: a bag whose file ends early is read with a warning, not refused."""
    run = synthetic_loop(n=7000)
    full = load_loop_run(write_loop_bag(tmp_path / "full", run))
    bag = write_loop_bag(tmp_path / "bag", run)
    data_file = bag / "bag.mcap"
    data = data_file.read_bytes()
    data_file.write_bytes(data[:int(len(data) * cut)])
    with pytest.warns(PartialBagWarning, match="partial bag .*the MCAP file is truncated"):
        part = load_loop_run(bag)
    assert 0 < len(part.t) <= len(full.t)
    if cut < 0.9:
        assert len(part.t) < len(full.t)  # the last chunk was cut off
    n = len(part.t)
    assert np.array_equal(part.t, full.t[:n]) and np.array_equal(part.y, full.y[:n]) and np.array_equal(part.u, full.u[:n])
    with pytest.warns(PartialBagWarning):
        assert "truncated" in read_bag(bag).info.partial


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_corrupted_bag_gives_bag_error(tmp_path, storage):
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=2000), storage=storage)
    data_file = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    data = bytearray(data_file.read_bytes())
    start = len(data) // 3
    data[start:start + 256] = bytes(b ^ 0x5A for b in data[start:start + 256])
    data_file.write_bytes(bytes(data))
    with pytest.raises(BagError, match=str(bag)):
        load_loop_run(bag)


def test_bag_without_metadata_is_read_with_a_warning(tmp_path):
    # issue 13, defect 8: "metadata.yaml is missing" refused a bag whose recorder was killed
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=10))
    (bag / "metadata.yaml").unlink()
    with pytest.warns(PartialBagWarning, match="metadata.yaml is missing: the bag was never closed"):
        contents = read_bag(bag)
    assert contents.info.partial and contents.info.message_counts["/lpv/measurement"] == 10
    sqlite_bag = write_loop_bag(tmp_path / "sq", synthetic_loop(n=10), storage="sqlite3")
    (sqlite_bag / "metadata.yaml").unlink()
    with pytest.warns(PartialBagWarning, match="committed transactions"):
        assert len(load_loop_run(sqlite_bag).t) == 10


def test_garbage_file_gives_bag_error(tmp_path):
    bag = tmp_path / "junk"
    shutil.copytree(write_loop_bag(tmp_path / "bag", synthetic_loop(n=10)), bag)
    (bag / "bag.mcap").write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(BagError):
        read_bag(bag)
    with pytest.raises(BagError, match="empty|magic|unreadable|truncated"):
        read_bag(bag / "bag.mcap")


def test_document_topics_are_read_as_text(tmp_path):
    docs = {topic: f'{{"n": {i}}}' for i, topic in enumerate(DOCUMENT_TOPICS)}
    bag = write_loop_bag(tmp_path / "bag", synthetic_loop(n=5), extra_strings=docs)
    contents = read_bag(bag, topics=list(DOCUMENT_TOPICS))
    assert contents.strings == {k: (v,) for k, v in docs.items()}
    assert contents.joint_states == {}


def test_loop_run_from_trace():
    run = synthetic_loop(n=40)
    data = {"t": run["t"].tolist(), "y": run["y"][:, None].tolist(), "u": run["u"][:, None].tolist(),
            "r": run["r"].tolist(), "rho": run["rho"].tolist(), "e": (run["r"] - run["y"]).tolist(),
            "x": np.zeros((40, 3)).tolist()}
    loop = loop_run_from_trace(data, label="sim", source="sim.json")
    np.testing.assert_array_equal(loop.y, run["y"])
    assert loop.rho_names == ("rho_1", "rho_2")
    loop2 = loop_run_from_trace({"trace": {**data, "parameter_names": ["a", "b"]}}, label="s", source="s")
    assert loop2.rho_names == ("a", "b")
    with pytest.raises(BagError, match="no 'u'"):
        loop_run_from_trace({k: v for k, v in data.items() if k != "u"}, label="s", source="sim.json")
    with pytest.raises(BagError, match="non-finite"):
        loop_run_from_trace({**data, "y": [float("nan")] * 40}, label="s", source="sim.json")
    with pytest.raises(BagError, match="expected \\(40,\\)"):
        loop_run_from_trace({**data, "r": [0.0] * 39}, label="s", source="sim.json")
    with pytest.raises(BagError, match="JSON object"):
        loop_run_from_trace([1, 2], label="s", source="sim.json")
