"""BVH files of the datasets' skeletons: expmap frames out to BVH and back.

A BVH written here has the skeleton's joints (names, parents, bone offsets in
millimetres) as its HIERARCHY, the root with position and rotation channels and
every other joint with three rotation channels (``ZXY`` unless told otherwise),
so Blender or MotionBuilder shows the pose ``data_utils.kinematics`` computes.
The hierarchy of a file read here is parsed by ``bvhio`` (a maintained BVH
library); its MOTION numbers are read in float64, and every rotation goes
through ``data_utils.rotations``.

The mapping (``data_utils.kinematics`` uses row vectors): joint ``j``'s local
BVH rotation is ``expmap_to_rotmat(r_j).T``, the root's position channels are
columns 0..2.
"""

import dataclasses
import math
import os

import numpy as np

from data_utils.files import atomic_write
from data_utils.rotations import (euler_to_rotmat, expmap_to_rotmat, rotmat_to_euler_order,
                                  rotmat_to_expmap)
from data_utils.skeletons import SKELETONS, get_skeleton

__all__ = ["BvhMotion", "write_bvh", "read_bvh", "bvh_text", "forward_kinematics",
           "DEFAULT_ORDER"]

DEFAULT_ORDER = "ZXY"
_POSITION = ("Xposition", "Yposition", "Zposition")
_ROTATION = ("Xrotation", "Yrotation", "Zrotation")
_DIRECTION_TOLERANCE_DEG = 5.0


@dataclasses.dataclass
class BvhMotion:
    """What ``read_bvh`` found: raw expmap ``frames`` ``[T, D]`` of ``skeleton``
    (a ``data_utils.skeletons.Skeleton``) at ``fps``, and ``notes`` (lines for
    the user, e.g. joints ignored or bone lengths that differ)."""
    frames: np.ndarray
    fps: float
    skeleton: object
    notes: list


def _children(skeleton):
    kids = [[] for _ in skeleton.parents]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _number(x):
    return f"{float(x) + 0.0:.10g}"  # + 0.0: no "-0"


def bvh_text(frames, skeleton, fps=25.0, order=DEFAULT_ORDER):
    """The BVH file (``str``) of raw expmap ``frames`` ``[T, D]`` of ``skeleton``."""
    skeleton = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    order = order.upper()
    frames = np.asarray(frames, np.float64)
    if frames.ndim != 2 or frames.shape[1] != skeleton.num_dims:
        raise ValueError(f"frames of shape {frames.shape}: the {skeleton.name} skeleton needs "
                         f"[frames, {skeleton.num_dims}]")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    # The angles first: an unknown order fails (data_utils.rotations) before any text is made.
    local = np.swapaxes(expmap_to_rotmat(frames[:, 3:].reshape(len(frames), -1, 3), exact=True),
                        -1, -2)
    angles = np.degrees(rotmat_to_euler_order(local, order))  # [T, J, 3]
    offsets, kids = skeleton.offsets_array(), _children(skeleton)
    rotation_channels = " ".join(f"{a}rotation" for a in order)
    lines = ["HIERARCHY"]

    def joint(j, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skeleton.joint_names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(_number(v) for v in offsets[j])}")
        channels = ("6 Xposition Yposition Zposition " if j == 0 else "3 ") + rotation_channels
        lines.append(f"{pad}  CHANNELS {channels}")
        for c in kids[j]:
            joint(c, depth + 1)
        if not kids[j]:  # a tip: a short end bone along its own bone, for the viewers
            tip = offsets[j] * 0.25 if np.linalg.norm(offsets[j]) > 1e-6 else np.array([0, 10.0, 0])
            lines.extend([f"{pad}  End Site", pad + "  {",
                          f"{pad}    OFFSET {' '.join(_number(v) for v in tip)}", pad + "  }"])
        lines.append(pad + "}")

    joint(0, 0)
    motion = np.concatenate([frames[:, None, 0:3], angles], axis=1).reshape(len(frames), -1) + 0.0
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1.0 / fps:.10g}"]
    lines += [" ".join(f"{v:.10g}" for v in row) for row in motion]
    return "\n".join(lines) + "\n"


def write_bvh(path, frames, skeleton, fps=25.0, order=DEFAULT_ORDER):
    """Write ``frames`` as a BVH file at ``path`` (atomically); returns ``path``."""
    atomic_write(path, bvh_text(frames, skeleton, fps, order))
    return path


# ------------------------------------------------------------------- reading
def _flatten(bvh_joint, parent=None, out=None):
    out = [] if out is None else out
    out.append((bvh_joint, parent))
    for child in bvh_joint.Children:
        _flatten(child, bvh_joint.Name, out)
    return out


def _rotation_order(path, joint):
    names = [c for c in joint.Channels if c in _ROTATION]
    unknown = [c for c in joint.Channels if c not in _ROTATION + _POSITION]
    if unknown or len(names) not in (0, 3) or len(set(names)) != len(names):
        raise ValueError(f"{path}: joint {joint.Name} has channels {' '.join(joint.Channels)}; "
                         "expected three rotation channels (X/Y/Zrotation, any order) and "
                         "optionally X/Y/Zposition")
    return "".join(c[0] for c in names)


def _joint_motions(path, flat, rows):
    """Per joint of ``flat`` (file order): ``(joint, parent, position, local)``, its
    position channels as ``{axis: [T] values}`` and its local rotation ``[T, 3, 3]``
    from its rotation channels in the joint's own order (None without any)."""
    column = 0
    for joint, parent in flat:
        values = rows[:, column:column + len(joint.Channels)]
        column += len(joint.Channels)
        order = _rotation_order(path, joint)
        position = {_POSITION.index(c): values[:, i] for i, c in enumerate(joint.Channels)
                    if c in _POSITION}
        local = None
        if order:
            angles = np.stack([values[:, joint.Channels.index(a + "rotation")] for a in order], -1)
            local = euler_to_rotmat(np.radians(angles), order)
        yield joint, parent, position, local


def _motion_rows(path, width):
    """The MOTION numbers ``[T, width]`` (float64), with the line of any fault."""
    with open(path) as f:
        lines = f.read().splitlines()
    start = next((i for i, l in enumerate(lines) if l.strip().startswith("Frame Time")), None)
    if start is None:
        raise ValueError(f"{path}: no 'Frame Time:' line (not a BVH file?)")
    rows = []
    for number, line in enumerate(lines[start + 1:], start + 2):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise ValueError(f"{path}, line {number}: a motion value is not a number") from None
        if len(values) != width:
            raise ValueError(f"{path}, line {number}: {len(values)} values; the hierarchy's "
                             f"channels need {width}")
        rows.append(values)
    rows = np.asarray(rows, np.float64).reshape(-1, width)
    if not np.isfinite(rows).all():
        bad = int(np.argwhere(~np.isfinite(rows))[0, 0])
        raise ValueError(f"{path}, line {start + 2 + bad}: a motion value is NaN or infinite")
    return rows


def _pick_skeleton(path, names, skeleton):
    if skeleton is not None:
        return get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    best = max(("h36m", "cmu"), key=lambda n: len(set(SKELETONS[n].joint_names) & set(names)))
    return SKELETONS[best]


def _check_hierarchy(path, skeleton, joints):
    """Joints missing or under another parent are errors; other bone lengths are notes,
    other bone directions errors (the rotations would then mean another pose)."""
    missing = [n for n in skeleton.joint_names if n not in joints]
    if missing:
        raise ValueError(f"{path}: not the {skeleton.name} skeleton: it lacks {len(missing)} of its "
                         f"{skeleton.num_joints} joints: {', '.join(missing)}")
    notes, offsets = [], skeleton.offsets_array()
    for j, name in enumerate(skeleton.joint_names):
        parent = skeleton.parents[j]
        found = joints[name][1]
        want = skeleton.joint_names[parent] if parent >= 0 else None
        if found != want:
            raise ValueError(f"{path}: joint {name} hangs under {found or 'nothing (a root)'}; in the "
                             f"{skeleton.name} skeleton its parent is {want or 'none (the root)'}")
        have = np.asarray(joints[name][0].Offset, np.float64)
        a, b = np.linalg.norm(have), np.linalg.norm(offsets[j])
        if j == 0 or (a < 1e-6 and b < 1e-6):
            continue
        if min(a, b) < 1e-6 or math.degrees(math.acos(np.clip(have @ offsets[j] / (a * b), -1, 1))) \
                > _DIRECTION_TOLERANCE_DEG:
            raise ValueError(f"{path}: the bone of {name} points elsewhere than in the {skeleton.name} "
                             f"skeleton (OFFSET {have.round(3).tolist()}, expected "
                             f"{offsets[j].round(3).tolist()}): another rest pose")
        if abs(a - b) > 1e-3 * max(b, 1.0):
            notes.append(name)
    extra = [n for n in joints if n not in skeleton.joint_names]
    out = []
    if notes:
        out.append(f"{len(notes)} bone length(s) differ from the {skeleton.name} skeleton "
                   f"(e.g. {notes[0]}); rotations are read as they are")
    if extra:
        out.append(f"ignored {len(extra)} joint(s) the {skeleton.name} skeleton lacks: "
                   + ", ".join(extra[:6]) + (" ..." if len(extra) > 6 else ""))
    return out


def read_bvh(path, skeleton=None):
    """A BVH file of the H3.6M or CMU skeleton (``skeleton``: its name, or found from
    the joint names) as a ``BvhMotion`` of raw expmap frames; clear ``ValueError``s
    for another hierarchy, an unknown channel order or bad numbers."""
    try:
        import bvhio
    except ImportError:  # pragma: no cover - the [bvh] extra
        raise ImportError("reading BVH files needs bvhio: pip install -e '.[bvh]'") from None
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file")
    try:
        container = bvhio.readAsBvh(path, loadKeyFrames=False)
    except (SyntaxError, IndexError, ValueError) as e:
        where = e.args[1][1] if isinstance(e, SyntaxError) and len(e.args) > 1 else None
        raise ValueError(f"{path}" + (f", line {where}" if where else "")
                         + f": not a readable BVH hierarchy ({e.args[0] if e.args else e})") from None
    flat = _flatten(container.Root)
    joints = {j.Name: (j, parent) for j, parent in flat}
    skeleton = _pick_skeleton(path, list(joints), skeleton)
    notes = _check_hierarchy(path, skeleton, joints)
    rows = _motion_rows(path, sum(len(j.Channels) for j, _ in flat))
    if container.FrameCount != len(rows):
        notes.append(f"the header says {container.FrameCount} frames; {len(rows)} are there")
    if not container.FrameTime > 0:
        raise ValueError(f"{path}: Frame Time {container.FrameTime} is not a positive number")
    frames = np.zeros((len(rows), skeleton.num_dims))
    for j, _, position, local in _joint_motions(path, flat, rows):
        if j.Name not in skeleton.joint_names:
            continue
        k = skeleton.joint_index(j.Name)
        if k == 0 and len(position) == 3:
            frames[:, 0:3] = np.stack([position[a] for a in range(3)], -1)
        elif position and k != 0:
            offset = np.asarray(j.Offset, np.float64)
            moved = max(np.abs(v - offset[a]).max() for a, v in position.items())
            if moved > 1e-3 * max(np.linalg.norm(offset), 1.0):
                raise ValueError(f"{path}: joint {j.Name} moves along its position channels; the "
                                 f"{skeleton.name} skeleton has fixed bones")
        if local is not None:
            frames[:, 3 + 3 * k:6 + 3 * k] = rotmat_to_expmap(np.swapaxes(local, -1, -2))
    return BvhMotion(frames=frames, fps=1.0 / container.FrameTime, skeleton=skeleton, notes=notes)


def forward_kinematics(path):
    """Joint positions ``[T, joints, 3]`` (file units) of a BVH file, by the BVH rules
    alone (``world = world_parent @ R_local``, ``x = x_parent + world_parent @ offset``),
    with the joint names in file order; an independent check of ``write_bvh``."""
    import bvhio
    container = bvhio.readAsBvh(path, loadKeyFrames=False)
    flat = _flatten(container.Root)
    rows = _motion_rows(path, sum(len(j.Channels) for j, _ in flat))
    world, pos, names = {}, {}, []
    for j, parent, position, local in _joint_motions(path, flat, rows):
        offset = np.asarray(j.Offset, np.float64)
        if local is None:
            local = np.broadcast_to(np.eye(3), (len(rows), 3, 3))
        if parent is None:
            pos[j.Name] = (np.stack([position[a] for a in range(3)], -1) if len(position) == 3
                           else np.broadcast_to(offset, (len(rows), 3)))
            world[j.Name] = local
        else:
            pos[j.Name] = pos[parent] + np.einsum("tij,j->ti", world[parent], offset)
            world[j.Name] = world[parent] @ local
        names.append(j.Name)
    return np.stack([pos[n] for n in names], 1), names
