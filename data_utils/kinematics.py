"""Forward kinematics to 3D joint positions (millimetres) and MPJPE.

Same conventions as the public H3.6M exp2xyz code: row-vector transforms,
``R_world(j) = R(j) @ R_world(parent)``, ``x(j) = offset(j) @ R_world(parent) +
x(parent)``, root position from columns 0..2. Vectorised over frames.
"""

import numpy as np

from data_utils.skeletons import get_skeleton
from data_utils.rotations import expmap_to_rotmat

__all__ = ["forward_kinematics", "mpjpe", "bone_lengths"]


def forward_kinematics(frames, skeleton, zero_global=True):
    """``[..., D]`` raw expmap frames -> ``[..., J, 3]`` joint positions (mm).

    Args:
      frames: raw frames (99 dims H3.6M, 117 CMU).
      skeleton: a ``data_utils.skeletons.Skeleton`` or its name.
      zero_global: drop the global translation and rotation (columns 0..5), as
        the metric does, so poses are compared in the body frame.
    """
    if isinstance(skeleton, str):
        skeleton = get_skeleton(skeleton)
    frames = np.asarray(frames, dtype=np.float64)
    if frames.shape[-1] != skeleton.num_dims:
        raise ValueError(
            f"frames have {frames.shape[-1]} dims; the {skeleton.name} skeleton needs "
            f"{skeleton.num_dims}")
    if zero_global:
        frames = frames.copy()
        frames[..., :6] = 0.0
    lead = frames.shape[:-1]
    J = skeleton.num_joints
    rot = expmap_to_rotmat(frames[..., 3:].reshape(lead + (J, 3)))
    offsets = skeleton.offsets_array()
    world_rot = [None] * J
    pos = np.zeros(lead + (J, 3))
    for j, p in enumerate(skeleton.parents):
        if p == -1:
            world_rot[j] = rot[..., j, :, :]
            pos[..., j, :] = offsets[j] + frames[..., 0:3]
        else:
            pos[..., j, :] = np.einsum("...i,...ij->...j", offsets[j], world_rot[p]) + pos[..., p, :]
            world_rot[j] = rot[..., j, :, :] @ world_rot[p]
    return pos


def bone_lengths(positions, skeleton):
    """``[..., J]`` distance of each joint to its parent (0 for the root)."""
    if isinstance(skeleton, str):
        skeleton = get_skeleton(skeleton)
    parents = np.array([max(p, 0) for p in skeleton.parents])
    return np.linalg.norm(positions - positions[..., parents, :], axis=-1)


def mpjpe(pred_frames, true_frames, skeleton):
    """Mean per-joint position error in mm, ``[...]`` (averaged over joints)."""
    a = forward_kinematics(pred_frames, skeleton)
    b = forward_kinematics(true_frames, skeleton)
    return np.linalg.norm(a - b, axis=-1).mean(axis=-1)
