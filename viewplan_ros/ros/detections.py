"""``detections`` as ``sensor_msgs/PointCloud2``, both ways (the node boundary: imports messages).

One point per triangulated segment pair, in the ROS ``stereo_camera`` frame (x forward = the
paper's ``c_y``, y left = ``-c_x``); the conversion from the paper's camera axes happens here, once
(:func:`viewplan_ros.core.stereo.camera_to_ros`). Fields, all little-endian:

========== ======= ======================================================================
name       type    meaning
========== ======= ======================================================================
x, y       FLOAT64 position on the ground plane [m]
z          FLOAT64 always 0 (so RViz's XYZ transformer can draw the cloud)
cxx..cyy   FLOAT64 covariance of (x, y) [m^2]: ``cxx``, ``cxy``, ``cyy`` (Eq. 8, rotated)
xl, xr     FLOAT64 horizontal image offsets from the principal points [px] (Eq. 5's input)
landmark_id INT32  associated map landmark, -1 if none
========== ======= ======================================================================

Float64 throughout: a covariance of a few mm^2 next to a position of metres loses nothing, and
8 bytes per value are nothing at a handful of points per cycle. ``height = 1``, ``width`` = the
number of points, ``is_dense = True``; the header stamp is the images' capture stamp.
:func:`from_pointcloud2` reads fields by name (FLOAT32 or FLOAT64, either byte order), so a
producer may reorder or add fields.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from numpy.typing import NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from viewplan_ros.core import stereo
from viewplan_ros.ros.convert import psd_problem

if TYPE_CHECKING:  # the detector's module (shapely, the segment code): not for the localizer
    from viewplan_ros.perception.detector import Detection

CAMERA_FRAME = 'stereo_camera'
FLOAT_FIELDS = ('x', 'y', 'z', 'cxx', 'cxy', 'cyy', 'xl', 'xr')
_DTYPE = np.dtype([(name, '<f8') for name in FLOAT_FIELDS] + [('landmark_id', '<i4')])
_NUMPY_OF = {
    PointField.INT8: 'i1',
    PointField.UINT8: 'u1',
    PointField.INT16: 'i2',
    PointField.UINT16: 'u2',
    PointField.INT32: 'i4',
    PointField.UINT32: 'u4',
    PointField.FLOAT32: 'f4',
    PointField.FLOAT64: 'f8',
}


class DetectionRow(NamedTuple):
    """One point of ``detections``, in the ROS camera frame."""

    landmark_id: int
    x: float  # forward [m]
    y: float  # left [m]
    cov: NDArray[np.float64]  # 2x2 covariance of (x, y) [m^2]
    xl: float  # [px]
    xr: float  # [px]


def _stamp(stamp: Time | float) -> Time:
    if isinstance(stamp, Time):
        return Time(sec=stamp.sec, nanosec=stamp.nanosec)
    ns = int(round(float(stamp) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def to_pointcloud2(
    stamp: Time | float, detections: Sequence[Detection], frame_id: str = CAMERA_FRAME
) -> PointCloud2:
    """The ``detections`` message for detections in the paper's camera axes."""
    data = np.zeros(len(detections), dtype=_DTYPE)
    for i, d in enumerate(detections):
        p = stereo.camera_to_ros(np.asarray(d.o, dtype=float))
        c = stereo.covariance_camera_to_ros(np.asarray(d.cov, dtype=float))
        data[i] = (p[0], p[1], 0.0, c[0, 0], c[0, 1], c[1, 1], d.xl, d.xr, int(d.landmark_id))
    fields = [
        PointField(name=name, offset=int(_DTYPE.fields[name][1]), datatype=dt, count=1)
        for name, dt in [(n, PointField.FLOAT64) for n in FLOAT_FIELDS]
        + [('landmark_id', PointField.INT32)]
    ]
    msg = PointCloud2(
        header=Header(stamp=_stamp(stamp), frame_id=frame_id),
        height=1,
        width=len(detections),
        fields=fields,
        is_bigendian=False,
        point_step=_DTYPE.itemsize,
        row_step=_DTYPE.itemsize * len(detections),
        is_dense=True,
    )
    msg.data = data.tobytes()
    return msg


def from_pointcloud2(msg: PointCloud2) -> tuple[float, list[DetectionRow]]:
    """``(stamp [s], rows)`` from a ``detections`` message; ValueError says what is wrong."""
    needed = (*[f for f in FLOAT_FIELDS if f != 'z'], 'landmark_id')
    by_name = {f.name: f for f in msg.fields}
    missing = [n for n in needed if n not in by_name]
    if missing:
        raise ValueError(f'PointCloud2 lacks fields {missing} (has {sorted(by_name)})')
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    raw = bytes(msg.data)
    if n and step <= 0:
        raise ValueError(f'point_step {step} for {n} points')
    if len(raw) != n * step:
        raise ValueError(f'{len(raw)} data bytes for {n} points of {step} bytes')
    if int(msg.height) > 1 and int(msg.row_step) != int(msg.width) * step:
        raise ValueError(f'row_step {msg.row_step} is not width {msg.width} x point_step {step}')
    order = '>' if msg.is_bigendian else '<'
    columns: dict[str, NDArray[np.generic]] = {}
    for name in needed:
        f = by_name[name]
        kind = _NUMPY_OF.get(int(f.datatype))
        if kind is None:
            raise ValueError(f'field {name} has unknown datatype {f.datatype}')
        size = np.dtype(kind).itemsize
        if int(f.offset) + size > step:
            raise ValueError(f'field {name} at offset {f.offset} overruns point_step {step}')
        dt = np.dtype({'names': [name], 'formats': [order + kind], 'offsets': [int(f.offset)],
                       'itemsize': step})  # fmt: skip
        columns[name] = np.frombuffer(raw, dtype=dt, count=n)[name]
    if name_kind := [k for k in ('landmark_id',) if columns[k].dtype.kind == 'f']:
        raise ValueError(f'field {name_kind[0]} must be an integer type')
    rows = []
    for i in range(n):
        vals = [float(columns[k][i]) for k in needed[:-1]]
        if not all(np.isfinite(vals)):
            raise ValueError(f'point {i} has a non-finite value {vals}')
        x, y, cxx, cxy, cyy, xl, xr = vals
        cov = np.array([[cxx, cxy], [cxy, cyy]])
        if problem := psd_problem(cov):
            raise ValueError(f'point {i}: covariance {problem}')
        lid = int(columns['landmark_id'][i])
        if lid >= 0 and any(r.landmark_id == lid for r in rows):
            raise ValueError(f'point {i}: landmark {lid} reported twice')
        rows.append(DetectionRow(lid, x, y, cov, xl, xr))
    stamp = float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)
    return stamp, rows
