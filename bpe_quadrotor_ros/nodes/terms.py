"""The per-tick control terms message (``/vehicle{k}/control/terms``, std_msgs/Float64MultiArray).

The layout is :data:`TERMS_FIELDS` followed by three entries per neighbour (bearing g_ij, NED), in the order of the
agent's neighbour list; ``layout.dim[0].label`` carries the comma-separated field names, so a reader (the flight
report, PlotJuggler) never depends on positions. :class:`TermsBuilder` fills values by name from that one table:
the positions are generated from it, never kept in step by hand.
"""

from __future__ import annotations

import array
import math
import struct
import sys
from collections.abc import Iterable, Sequence

from std_msgs.msg import Float64MultiArray, MultiArrayDimension

# NED [m, m/s, m/s^2], FRD [rad/s], N, s. Flags are 0.0/1.0; unknown values are NaN.
TERMS_FIELDS: tuple[str, ...] = (
    "t",  # node clock [s]
    "t_formation",  # t - t0 [s], NaN before the start
    "phase",  # mission.PHASE_CODES
    "stream",  # 0 none, 1 hover, 2 law
    "u_b_x", "u_b_y", "u_b_z",  # bearing (leader: PD) term incl. u* [m/s^2, NED]
    "u_c_x", "u_c_y", "u_c_z",  # collision term [m/s^2, NED]
    "u_x", "u_y", "u_z",  # virtual acceleration used, after saturation [m/s^2, NED]
    "omega_x", "omega_y", "omega_z",  # body-rate setpoint sent [rad/s, FRD]
    "thrust",  # collective thrust setpoint sent [N]
    "thrust_clipped",  # the thrust curve clipped the request
    "accel_saturated", "tilt_saturated", "inside_safety_radius",
    "min_distance",  # smallest neighbour distance [m] (inf: unknown / none)
    "e_p_x", "e_p_y", "e_p_z",  # p - p* from motion capture [m, NED] (followers: analysis only, not the law's)
    "e_v_x", "e_v_y", "e_v_z",  # v - v* [m/s, NED]
    "tick_lateness_s",  # tick start minus its due time [s, steady clock]
    "late",  # tick started more than half a period late
    "late_ticks",  # late ticks so far
    "tick_period_s",  # time since the previous tick [s] (jitter)
    "newest_pose_age_s",  # age of the newest neighbour pose when the setpoint left [s] (own pose for the leader)
    "oldest_pose_age_s",  # age of the oldest neighbour pose used [s]
)
AXES = ("x", "y", "z")


def terms_labels(neighbours: Sequence[int]) -> tuple[str, ...]:
    """Field names of one agent's terms message: :data:`TERMS_FIELDS`, then ``g_<j>_x/y/z`` per neighbour j."""
    return TERMS_FIELDS + tuple(f"g_{j}_{a}" for j in neighbours for a in AXES)


class TermsBuilder:
    """Values by field name -> one Float64MultiArray per tick. Unset fields are NaN.

    Args:
        neighbours: the agent's neighbour ids, in the order of its neighbour list.
    """

    def __init__(self, neighbours: Sequence[int]) -> None:
        self.labels = terms_labels(neighbours)
        self._index = {name: k for k, name in enumerate(self.labels)}
        self._nan = array.array("d", [math.nan]) * len(self.labels)
        self.values = array.array("d", self._nan)
        self._dim = MultiArrayDimension(label=",".join(self.labels), size=len(self.labels), stride=len(self.labels))
        self._cdr_head = _cdr_head(self._dim.label, len(self.labels))

    def reset(self) -> None:
        """Every field back to NaN (start of a tick)."""
        self.values[:] = self._nan

    def set(self, name: str, value: float) -> None:
        """One field (KeyError for a name not in the layout)."""
        self.values[self._index[name]] = value

    def set3(self, prefix: str, vec: Iterable[float]) -> None:
        """``prefix_x``, ``prefix_y``, ``prefix_z`` from a 3-vector."""
        k = self._index[prefix + "_x"]
        x, y, z = vec
        self.values[k], self.values[k + 1], self.values[k + 2] = x, y, z

    def message(self) -> Float64MultiArray:
        """The message of the current values (array('d') is taken as is by rclpy; a list is checked per item)."""
        msg = Float64MultiArray()
        msg.layout.dim = [self._dim]
        msg.data = array.array("d", self.values)
        return msg

    def serialized(self) -> bytes:
        """:meth:`message` serialised (CDR, for ``Publisher.publish(bytes)``): the layout's bytes are built once,
        the values appended as they are in memory, so a tick converts no message (rclpy's Python -> C conversion
        of this message cost as much as the law)."""
        return self._cdr_head + self.values.tobytes()


def _cdr_head(label: str, n: int) -> bytes:
    """Everything of a serialised Float64MultiArray with one dimension (``label``, size = stride = ``n``) and ``n``
    values up to the values (XCDR1 in this machine's byte order: encapsulation, dim count, label length with the
    NUL, label, padding to 4, size, stride, data_offset 0, data count, padding to 8 from the payload start)."""
    order = "<" if sys.byteorder == "little" else ">"
    text = label.encode() + b"\x00"
    head = struct.pack(order + "I", 1) + struct.pack(order + "I", len(text)) + text
    head += b"\x00" * (-len(head) % 4)
    head += struct.pack(order + "IIII", n, n, 0, n)
    head += b"\x00" * (-len(head) % 8)
    return (b"\x00\x01\x00\x00" if order == "<" else b"\x00\x00\x00\x00") + head
