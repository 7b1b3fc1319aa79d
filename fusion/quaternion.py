"""Vectorised unit-quaternion helpers, public for the other packages (replay's sensor models).

Quaternions are arrays of shape (..., 4), scalar last (scipy's ``Rotation.as_quat`` order);
rotation vectors are (..., 3) in rad. Plain numpy, broadcasting over leading axes; use them
on hot paths where one :class:`scipy.spatial.transform.Rotation` call per block would cost
more than the work.

qmul(p, q)
    Hamilton product ``p ⊗ q``, (..., 4).
qconj(q)
    Conjugate (the inverse of a unit quaternion), (..., 4).
qexp(v)
    Unit quaternion of the rotation vector `v` (..., 3) → (..., 4).
qlog(q)
    Rotation vector (..., 3) of the unit quaternion `q`, the inverse of :func:`qexp`.
qapply(q, v), qapply_inv(q, v)
    Rotate vectors (..., 3) by `q`, or by its inverse.
qangle(q)
    Rotation angle (rad, in [0, π]) of `q`, shape (...).
from_euler_zyx(yaw, pitch, roll), euler_zyx(q)
    ``Rz(yaw) Ry(pitch) Rx(roll)`` from angles (M,) → (M, 4), and back → (M, 3).
"""

from ._quat import (
    euler_zyx,
    from_euler_zyx,
    qangle,
    qapply,
    qapply_inv,
    qconj,
    qexp,
    qlog,
    qmul,
)

__all__ = [
    "euler_zyx",
    "from_euler_zyx",
    "qangle",
    "qapply",
    "qapply_inv",
    "qconj",
    "qexp",
    "qlog",
    "qmul",
]
