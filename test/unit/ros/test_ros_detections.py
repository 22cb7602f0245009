"""``detections`` PointCloud2 conversion: round trip, frame convention, malformed input."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField

from viewplan_ros.core import stereo
from viewplan_ros.perception.detector import Detection
from viewplan_ros.ros import detections as ros_detections


def _detection(lid: int, cx: float, cy: float, seed: int) -> Detection:
    rig = stereo.StereoRig(400.0, 0.15)
    image = stereo.project_camera(np.array([cx, cy]), rig)
    cov = stereo.triangulation_covariance(image, rig, 1.0)
    rng = np.random.default_rng(seed)
    cov = cov + np.diag(rng.uniform(0.0, 1e-3, 2))
    return Detection(lid, np.array([cx, cy]), cov, float(image[0]), float(image[1]), 10, 90, 1, 1)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-1, 10_000),
            st.floats(-3.0, 3.0),
            st.floats(0.5, 12.0),
            st.integers(0, 1000),
        ),
        max_size=12,
        unique_by=lambda t: t[0] if t[0] >= 0 else object(),  # one report per landmark
    ),
    st.integers(0, 2**31 - 1),
    st.integers(0, 999_999_999),
)
def test_round_trip(items: list[tuple[int, float, float, int]], sec: int, nsec: int) -> None:
    """Every field survives to_pointcloud2 -> from_pointcloud2, in the ROS camera frame."""
    dets = [_detection(*it) for it in items]
    msg = ros_detections.to_pointcloud2(Time(sec=sec, nanosec=nsec), dets)
    assert msg.header.frame_id == 'stereo_camera'
    assert msg.header.stamp.sec == sec and msg.header.stamp.nanosec == nsec
    assert msg.width == len(dets) and msg.height == 1
    stamp, rows = ros_detections.from_pointcloud2(msg)
    assert stamp == pytest.approx(sec + 1e-9 * nsec, abs=1e-9)
    assert len(rows) == len(dets)
    for d, r in zip(dets, rows, strict=True):
        assert r.landmark_id == d.landmark_id
        # ROS x forward = c_y, y left = -c_x (docs/interfaces.md, "Frames")
        assert r.x == d.o[1] and r.y == -d.o[0]
        assert np.allclose(stereo.covariance_ros_to_camera(r.cov), d.cov, rtol=0, atol=0)
        assert r.xl == d.xl and r.xr == d.xr


def test_fields_and_types() -> None:
    """The field list is the documented one, float64 values and an int32 landmark id."""
    msg = ros_detections.to_pointcloud2(1.5, [_detection(3, 0.2, 2.0, 0)])
    kinds = {f.name: f.datatype for f in msg.fields}
    assert kinds.pop('landmark_id') == PointField.INT32
    assert set(kinds) == {'x', 'y', 'z', 'cxx', 'cxy', 'cyy', 'xl', 'xr'}
    assert set(kinds.values()) == {PointField.FLOAT64}
    assert msg.point_step * msg.width == len(msg.data) == msg.row_step


def test_reads_float32_and_reordered_fields() -> None:
    """A producer with float32 fields in another order is read by name."""
    dtype = np.dtype(
        [('landmark_id', '<i4'), ('xr', '<f4'), ('xl', '<f4'), ('cyy', '<f4'), ('cxy', '<f4')]
        + [('cxx', '<f4'), ('y', '<f4'), ('x', '<f4')]
    )
    data = np.array([(7, -20.0, 20.0, 0.04, 0.001, 0.01, -0.5, 3.0)], dtype=dtype)
    fields = [
        PointField(
            name=n,
            offset=dtype.fields[n][1],
            datatype=PointField.INT32 if n == 'landmark_id' else PointField.FLOAT32,
            count=1,
        )
        for n in dtype.names
    ]
    msg = PointCloud2(height=1, width=1, fields=fields, point_step=dtype.itemsize)
    msg.data = data.tobytes()
    _, rows = ros_detections.from_pointcloud2(msg)
    (r,) = rows
    assert r.landmark_id == 7 and r.x == pytest.approx(3.0) and r.y == pytest.approx(-0.5)
    assert r.cov[0, 1] == pytest.approx(0.001) and r.cov[1, 1] == pytest.approx(0.04)


@pytest.mark.parametrize(
    'break_it, match',
    [
        (lambda m: setattr(m, 'fields', m.fields[:-1]), 'lacks fields'),
        (lambda m: setattr(m, 'data', bytes(m.data)[:-5]), 'data bytes'),
        (lambda m: setattr(m.fields[0], 'datatype', 99), 'unknown datatype'),
        (lambda m: setattr(m.fields[0], 'offset', 1000), 'overruns'),
        (lambda m: setattr(m, 'data', bytes(m.data) + b'\0'), 'data bytes'),  # step mismatch
        (lambda m: setattr(m, 'point_step', 0), 'point_step 0'),
        (lambda m: (setattr(m, 'height', 2), setattr(m, 'width', 1)), 'data bytes'),
    ],
)
def test_malformed_raises_value_error(break_it, match: str) -> None:
    """Malformed messages raise ValueError with the reason, never anything else."""
    msg = ros_detections.to_pointcloud2(2.0, [_detection(1, 0.0, 3.0, 1)])
    break_it(msg)
    with pytest.raises(ValueError, match=match):
        ros_detections.from_pointcloud2(msg)


def test_non_finite_point_is_refused() -> None:
    """A NaN position is malformed."""
    d = _detection(1, 0.0, 3.0, 1)
    bad = Detection(1, np.array([np.nan, 3.0]), d.cov, d.xl, d.xr, 0, 1, 1, 1)
    msg = ros_detections.to_pointcloud2(2.0, [bad])
    with pytest.raises(ValueError, match='non-finite'):
        ros_detections.from_pointcloud2(msg)


def test_bad_covariance_and_repeated_landmark_are_refused() -> None:
    """A covariance that is not positive semi-definite, and one landmark reported twice, are
    malformed."""
    d = _detection(1, 0.0, 3.0, 1)
    bad = Detection(1, d.o, np.array([[1e-4, 1e-3], [1e-3, 1e-4]]), d.xl, d.xr, 0, 1, 1, 1)
    with pytest.raises(ValueError, match='positive semi-definite'):
        ros_detections.from_pointcloud2(ros_detections.to_pointcloud2(2.0, [bad]))
    with pytest.raises(ValueError, match='reported twice'):
        ros_detections.from_pointcloud2(ros_detections.to_pointcloud2(2.0, [d, d]))
    unassociated = Detection(-1, d.o, d.cov, d.xl, d.xr, 0, 1, 1, 1)
    _, rows = ros_detections.from_pointcloud2(
        ros_detections.to_pointcloud2(2.0, [unassociated, unassociated])
    )
    assert len(rows) == 2  # unassociated segments may repeat


def test_empty_cloud() -> None:
    """No detections is a valid, empty message."""
    stamp, rows = ros_detections.from_pointcloud2(ros_detections.to_pointcloud2(4.25, []))
    assert stamp == 4.25 and rows == []
