"""Rotation conventions, each written down once.

Frames:

- **NED**: north, east, down. DJI reports aircraft and gimbal attitude about it.
- **ENU**: east, north, up; the site frame (see ``geodesy``).
- **Gimbal/body FRD**: x forward, y right, z down. At yaw = pitch = roll = 0 it coincides with NED
  (forward = north).
- **OpenCV/COLMAP camera ("cv")**: x right, y down, z forward (optical axis). COLMAP stores
  ``cam_from_world``; we name matrices ``R_a_from_b`` so ``x_a = R_a_from_b @ x_b``.

DJI yaw/pitch/roll (degrees) are intrinsic Z-Y'-X'' (yaw about down, then pitch about the new right
axis, then roll about the new forward axis): ``R_ned_from_frd = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
Yaw is clockwise from north seen from above, pitch positive nose-up (the gimbal at -90 deg looks
straight down), roll positive right-wing-down. The XMP ``GimbalYawDegree/PitchDegree/RollDegree``
of Zenmuse payloads are absolute (relative to NED), not relative to the aircraft.

The camera looks along the gimbal's forward axis, with image right = gimbal right and image down =
gimbal down, so ``R_GIMBAL_FROM_CV`` maps cv (x right, y down, z forward) to FRD.
Hand-worked check: nadir (pitch -90) at yaw 0 puts image top toward north and image right toward east.
"""

from __future__ import annotations

import numpy as np

#: x_enu = R_ENU_FROM_NED @ x_ned (a symmetric permutation with a sign: its own inverse).
R_ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

#: x_frd = R_GIMBAL_FROM_CV @ x_cv: cv z (forward) -> FRD x, cv x (right) -> FRD y, cv y (down) -> FRD z.
R_GIMBAL_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def rotation_from_ypr(
    yaw_deg: np.ndarray | float, pitch_deg: np.ndarray | float, roll_deg: np.ndarray | float
) -> np.ndarray:
    """R_ned_from_frd for DJI yaw/pitch/roll in degrees.

    Args:
        yaw_deg, pitch_deg, roll_deg: scalars or arrays of shape (N,).

    Returns:
        (3, 3) or (N, 3, 3) rotation matrices.

    Raises:
        ValueError: if any angle is not finite (NaN attitude must be handled by the caller).
    """
    y, p, r = (np.radians(np.asarray(v, float)) for v in (yaw_deg, pitch_deg, roll_deg))
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise ValueError("yaw/pitch/roll must be finite (got NaN or inf)")
    return _rz(y) @ _ry(p) @ _rx(r)


def ypr_from_rotation(R_ned_from_frd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of ``rotation_from_ypr``: (…, 3, 3) -> yaw, pitch, roll in degrees (yaw in (-180, 180])."""
    R = np.asarray(R_ned_from_frd, float)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    return np.degrees(yaw), np.degrees(pitch), np.degrees(roll)


def R_enu_from_cv_dji(
    yaw_deg, pitch_deg, roll_deg, R_gimbal_from_cam: np.ndarray | None = None
) -> np.ndarray:
    """Camera-to-world rotation R_enu_from_cv for a camera on a DJI gimbal.

    Args:
        yaw_deg, pitch_deg, roll_deg: absolute gimbal angles (degrees), scalars or (N,).
        R_gimbal_from_cam: optional (3, 3) mounting of this camera relative to the gimbal frame
            expressed in cv axes (a boresight offset); identity if None.

    Returns:
        (3, 3) or (N, 3, 3).
    """
    R = R_ENU_FROM_NED @ rotation_from_ypr(yaw_deg, pitch_deg, roll_deg) @ R_GIMBAL_FROM_CV
    if R_gimbal_from_cam is not None:
        R = R @ np.asarray(R_gimbal_from_cam, float)
    return R


def R_cv_from_enu_dji(
    yaw_deg, pitch_deg, roll_deg, R_gimbal_from_cam: np.ndarray | None = None
) -> np.ndarray:
    """World-to-camera rotation (COLMAP's ``cam_from_world`` rotation); transpose of the above."""
    return np.swapaxes(R_enu_from_cv_dji(yaw_deg, pitch_deg, roll_deg, R_gimbal_from_cam), -1, -2)


def small_rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    """Rotation from a small axis-angle vector (degrees), Rodrigues' formula; used for boresight offsets."""
    w = np.radians([rx_deg, ry_deg, rz_deg])
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def rotation_vector_deg(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (degrees) of a rotation matrix: the inverse of ``small_rotation``.

    Its norm is the rotation's angle, e.g. between two mountings: ``rotation_vector_deg(A.T @ B)``.
    """
    R = np.asarray(R, float)
    th = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-12:
        return np.degrees(w / 2.0)
    return np.degrees(w * th / (2.0 * np.sin(th)))
