import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.demos import check_limits
from armadapt.errors import DemoError

NAMES = ["a", "b", "c"]


def write_csv(path, t, q, names=NAMES):
    lines = ["time," + ",".join(names)] + [",".join(repr(float(v)) for v in (tt, *row)) for tt, row in zip(t, q)]
    path.write_text("\n".join(lines) + "\n")
    return path


def sample_data(n=20, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    return t, rng.uniform(-1, 1, (n, len(NAMES)))


def test_csv_reordered_to_requested_joints(tmp_path):
    t, q = sample_data()
    path = write_csv(tmp_path / "d.csv", t, q)
    (demo,) = aa.load_demos([path], joint_names=["c", "a"])
    assert demo.joint_names == ("c", "a")
    assert np.array_equal(demo.q, q[:, [2, 0]]) and np.array_equal(demo.t, t)
    assert demo.phase[0] == 0.0 and demo.phase[-1] == 1.0


def test_npz(tmp_path):
    t, q = sample_data()
    path = tmp_path / "d.npz"
    np.savez(path, t=t, q=q, joint_names=np.array(NAMES))
    (demo,) = aa.load_demos(path)
    assert demo.joint_names == tuple(NAMES) and np.array_equal(demo.q, q)
    np.savez(tmp_path / "bad.npz", t=t, q=q)
    with pytest.raises(DemoError, match="joint_names"):
        aa.load_demos(tmp_path / "bad.npz")


def _write_bag(path, t, q, ros1: bool, topics=("/joint_states",), shuffle=False):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header = store.types["std_msgs/msg/Header"]
    stamp_t = store.types["builtin_interfaces/msg/Time"]
    if ros1:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer
        writer = Writer(path, version=9)
    names = NAMES[::-1] if shuffle else NAMES
    with writer:
        for topic in topics:
            conn = writer.add_connection(topic, joint_state.__msgtype__, typestore=store)
            for i, (tt, row) in enumerate(zip(t, q)):
                sec = int(tt + 100)
                nsec = int(round((tt + 100 - sec) * 1e9))
                hdr = header(seq=i, stamp=stamp_t(sec=sec, nanosec=nsec), frame_id="") if ros1 else \
                    header(stamp=stamp_t(sec=sec, nanosec=nsec), frame_id="")
                values = row[::-1] if shuffle else row
                msg = joint_state(header=hdr, name=list(names), position=np.array(values, dtype=float),
                                  velocity=np.zeros(0), effort=np.zeros(0))
                raw = store.serialize_ros1(msg, msg.__msgtype__) if ros1 else store.serialize_cdr(msg, msg.__msgtype__)
                writer.write(conn, int((tt + 100) * 1e9), raw)
    return path


@pytest.mark.parametrize("ros1", [True, False])
def test_ros_bags(tmp_path, ros1):
    t, q = sample_data()
    path = _write_bag(tmp_path / ("d.bag" if ros1 else "d2"), t, q, ros1, shuffle=True)
    (demo,) = aa.load_demos([path], joint_names=NAMES)
    assert np.allclose(demo.q, q) and np.allclose(demo.t - demo.t[0], t, atol=1e-8)


def test_bag_with_two_topics_needs_a_choice(tmp_path):
    t, q = sample_data()
    path = _write_bag(tmp_path / "two.bag", t, q, True, topics=("/left/joint_states", "/right/joint_states"))
    with pytest.raises(DemoError, match="several JointState topics"):
        aa.load_demos(path)
    (demo,) = aa.load_demos(path, topic="/right/joint_states")
    assert len(demo.t) == len(t)
    with pytest.raises(DemoError, match="no sensor_msgs/JointState topic '/x'"):
        aa.load_demos(path, topic="/x")


class _Limits:
    joint_names = ("a", "b", "c")
    lower = np.array([-1.0, -1.0, -1.0])
    upper = np.array([1.0, 1.0, 0.5])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t, q: (t[[0, 2, 1, *range(3, len(t))]], q), "line 4: time .* strictly increasing"),
        (lambda t, q: (t, np.where(np.arange(q.size).reshape(q.shape) == 7, np.nan, q)), "line 4: joint 'b' is nan"),
        (lambda t, q: (t, np.where(np.arange(q.size).reshape(q.shape) == 11, np.inf, q)), "line 5: joint 'c' is inf"),
        (lambda t, q: (t[:1], q[:1]), "at least 2 samples"),
    ],
)
def test_csv_errors_name_file_line_and_joint(tmp_path, edit, message):
    t, q = sample_data()
    path = write_csv(tmp_path / "bad.csv", *edit(t, q))
    with pytest.raises(DemoError, match=message) as info:
        aa.load_demos([path])
    assert str(path) in str(info.value)


def test_missing_joint_and_limits(tmp_path):
    t, q = sample_data()
    path = write_csv(tmp_path / "d.csv", t, q)
    with pytest.raises(DemoError, match="joint 'z' is missing"):
        aa.load_demos([path], joint_names=["a", "z"])
    with pytest.raises(DemoError, match=r"joint 'c' = .* outside its limits \[-1, 0.5\]"):
        aa.load_demos([path], robot=_Limits())
    with pytest.raises(DemoError, match="file not found"):
        aa.load_demos([tmp_path / "nope.csv"])
    with pytest.raises(DemoError, match="unknown demonstration format"):
        (tmp_path / "x.txt").write_text("hi")
        aa.load_demos([tmp_path / "x.txt"])


def test_csv_header_and_value_errors(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("t,a\n0,1\n1,2\n")
    with pytest.raises(DemoError, match="line 1: the first column must be 'time'"):
        aa.load_demos(p)
    p.write_text("time,a\n0,1\n1,x\n")
    with pytest.raises(DemoError, match="line 3: joint 'a': 'x' is not a number"):
        aa.load_demos(p)
    p.write_text("time,a\n0,1\n1\n")
    with pytest.raises(DemoError, match="line 3: 1 values, the header has 2"):
        aa.load_demos(p)
    p.write_text("")
    with pytest.raises(DemoError, match="empty file"):
        aa.load_demos(p)


_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "abc", "1e", "--1", "nan", "inf", " 1 "]),
    st.integers(-5, 5).map(str),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.lists(_cell, min_size=1, max_size=5), min_size=0, max_size=6),
       header=st.sampled_from(["time,a,b,c", "time,a,a", "time,", "a,b", "time,a,b,c,d"]))
def test_broken_csvs_give_demo_errors_or_valid_demos(tmp_path, rows, header):
    path = tmp_path / "fuzz.csv"
    path.write_text(header + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    try:
        (demo,) = aa.load_demos([path])
    except DemoError as exc:
        assert str(path) in str(exc)
    else:
        assert np.all(np.diff(demo.t) > 0) and np.all(np.isfinite(demo.q)) and len(demo.t) >= 2


def test_a_csv_with_a_byte_order_mark_reads_like_one_without(tmp_path):
    t, q = sample_data()
    plain = write_csv(tmp_path / "plain.csv", t, q)
    marked = tmp_path / "marked.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())  # what Excel writes as "CSV UTF-8"
    a, b = aa.load_demos([plain])[0], aa.load_demos([marked])[0]
    assert a.joint_names == b.joint_names and np.array_equal(a.q, b.q) and np.array_equal(a.t, b.t)


def test_digit_separators_are_not_numbers_in_a_csv(tmp_path):
    path = tmp_path / "sep.csv"
    path.write_text("time,a,b,c\n0.0,0.1,0.2,0.3\n0.1,1_0,0.2,0.3\n")
    with pytest.raises(DemoError, match=r"line 3: joint 'a': '1_0' is not a number"):
        aa.load_demos([path])


def test_a_limit_error_names_the_line_of_the_file(tmp_path):
    """The README promises file lines: a CSV sample outside the limits is named by its
    line (blank lines and the header counted), other sources by their sample index."""
    t, q = sample_data()
    q[:, 2] = np.clip(q[:, 2], -1.0, 0.4)
    q[7, 2] = 0.9  # sample 7; with a blank line after the header it is on line 10
    path = write_csv(tmp_path / "d.csv", t, q)
    text = path.read_text().split("\n")
    path.write_text("\n".join([text[0], ""] + text[1:]))
    with pytest.raises(DemoError, match=r"d\.csv: line 10 \(time .* joint 'c' = 0\.9 is outside"):
        aa.load_demos([path], robot=_Limits())
    demo = aa.Demo(t, q, ("a", "b", "c"))
    with pytest.raises(DemoError, match=r"sample 7 \(time"):
        check_limits(demo, _Limits())
    with pytest.raises(DemoError, match="3 sample labels for 20 samples"):
        aa.Demo(t, q, ("a", "b", "c"), labels=("x", "y", "z"))
