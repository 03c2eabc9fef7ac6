"""The joint trees of Human3.6M and CMU mocap: a fact of the datasets' expmap layout.

Parents, joint names, bone offsets (for forward kinematics), the joints where
each body part ends, and the dims the standard normalisation keeps.
``cha_tf.skeleton`` derives the CHA hierarchy (paper section 3.2) from these;
nothing here knows the model, so ``data_utils`` needs no import of ``cha_tf``.
"""

import dataclasses

import numpy as np

__all__ = ["Skeleton", "H36M", "CMU", "get_skeleton", "SKELETONS"]


@dataclasses.dataclass(frozen=True)
class Skeleton:
    """A joint tree in the expmap layout of the public releases.

    Joint ``j`` owns expmap columns ``3 + 3j .. 5 + 3j``; the root also owns the
    global position, columns 0..2.

    Attributes:
      name: ``"h36m"`` or ``"cmu"``.
      parents: parent index per joint, -1 for the root.
      joint_names: one name per joint.
      offsets: bone offsets (joint position in its parent's frame), ``[J, 3]``.
      part_ends: body part -> the joint where that part ends (its leaf).
      trunk: the part that owns bones shared by several parts' paths.
      merged_bones: joint -> joint: the bone ending at the key joint is folded
        into the node of the bone ending at the value joint.
      used_dims: the dims kept by the standard normalisation (std >= 1e-4 on the
        standard training split); a model may be built with other used dims.
    """
    name: str
    parents: tuple
    joint_names: tuple
    offsets: tuple
    part_ends: dict
    trunk: str
    merged_bones: dict
    used_dims: tuple

    @property
    def num_joints(self):
        return len(self.parents)

    @property
    def num_dims(self):
        return 3 + 3 * self.num_joints

    def joint_index(self, name):
        return self.joint_names.index(name)

    def joint_dims(self, j):
        """All raw columns of joint ``j``."""
        dims = list(range(3 + 3 * j, 6 + 3 * j))
        return ([0, 1, 2] + dims) if j == 0 else dims

    def offsets_array(self):
        return np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)

    def path_to_root(self, j):
        path = []
        while j != -1:
            path.append(j)
            j = self.parents[j]
        return path



_H36M_NAMES = (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeSite",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeSite",
    "Spine", "Spine1", "Neck", "Head", "HeadSite",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandThumb",
    "LeftThumbSite", "LeftWristEnd", "LeftWristSite",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandThumb",
    "RightThumbSite", "RightWristEnd", "RightWristSite")

# Bone offsets in millimetres, from the public H3.6M exp2xyz skeleton.
_H36M_OFFSETS = (
    0, 0, 0, -132.948591, 0, 0, 0, -442.894612, 0, 0, -454.206447, 0, 0, 0, 162.767078,
    0, 0, 74.999437, 132.948826, 0, 0, 0, -442.894413, 0, 0, -454.206590, 0, 0, 0,
    162.767426, 0, 0, 74.999948, 0, 0.1, 0, 0, 233.383263, 0, 0, 257.077681, 0, 0,
    121.134938, 0, 0, 115.002227, 0, 0, 257.077681, 0, 0, 151.034226, 0, 0, 278.882773,
    0, 0, 251.733451, 0, 0, 0, 0, 0, 0, 99.999627, 0, 100.000188, 0, 0, 0, 0, 0,
    257.077681, 0, 0, 151.031437, 0, 0, 278.892924, 0, 0, 251.728680, 0, 0, 0, 0, 0, 0,
    99.999888, 0, 137.499922, 0, 0, 0, 0)

H36M = Skeleton(
    name="h36m",
    parents=(-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12, 16, 17, 18, 19,
             20, 19, 22, 12, 24, 25, 26, 27, 28, 27, 30),
    joint_names=_H36M_NAMES,
    offsets=_H36M_OFFSETS,
    part_ends={"right_leg": "RightToeBase", "left_leg": "LeftToeBase", "torso": "Head",
               "left_arm": "LeftHand", "right_arm": "RightHand"},
    trunk="torso",
    merged_bones={},
    used_dims=(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 13, 14, 15, 21, 22, 23, 24, 27, 28, 29,
               30, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 51, 52, 53, 54, 55,
               56, 57, 60, 61, 62, 75, 76, 77, 78, 79, 80, 81, 84, 85, 86),
)

_CMU_NAMES = (
    "root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "ltoes_site",
    "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes", "rtoes_site",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "head_site",
    "lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lfingers_site",
    "lthumb", "lthumb_site",
    "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rfingers_site",
    "rthumb", "rthumb_site")

# Bone offsets of the CMU skeleton of Li et al. 2018, scaled by 70 as there.
_CMU_OFFSETS = tuple(70.0 * v for v in (
    0, 0, 0, 0, 0, 0, 1.65674, -1.80282, 0.62477, 2.5972, -7.13576, 0, 2.49236, -6.8477,
    0, 0.19704, -0.54136, 2.14581, 0, 0, 1.11249, 0, 0, 0, -1.6107, -1.80282, 0.62476,
    -2.59502, -7.12977, 0, -2.4678, -6.78024, 0, -0.23024, -0.63258, 2.13368, 0, 0,
    1.11569, 0, 0, 0, 0.01961, 2.0545, -0.14112, 0.01021, 2.06436, -0.05921, 0, 0, 0,
    0.00713, 1.56711, 0.14968, 0.03429, 1.56041, -0.10006, 0.01305, 1.6256, -0.05265,
    0, 0, 0, 3.54205, 0.90436, -0.17364, 4.86513, 0, 0, 3.35554, 0, 0, 0, 0, 0,
    0.66117, 0, 0, 0.53306, 0, 0, 0, 0, 0, 0.5412, 0, 0.5412, 0, 0, 0, -3.49802,
    0.75994, -0.32616, -5.02649, 0, 0, -3.36431, 0, 0, 0, 0, 0, -0.73041, 0, 0,
    -0.58887, 0, 0, 0, 0, 0, -0.59786, 0, 0.59786))

CMU = Skeleton(
    name="cmu",
    parents=(-1, 0, 1, 2, 3, 4, 5, 0, 7, 8, 9, 10, 11, 0, 13, 14, 15, 16, 17, 18, 15,
             20, 21, 22, 23, 24, 25, 23, 27, 15, 29, 30, 31, 32, 33, 34, 32, 36),
    joint_names=_CMU_NAMES,
    offsets=_CMU_OFFSETS,
    part_ends={"right_leg": "rtoes", "left_leg": "ltoes", "torso": "head",
               "left_arm": "lhand", "right_arm": "rhand"},
    trunk="torso",
    # The paper's 22 H1 nodes: each hand's finger and thumb bones join the hand
    # bone (wrist -> hand), one node for the whole hand.
    merged_bones={"lfingers": "lhand", "lthumb": "lhand",
                  "rfingers": "rhand", "rthumb": "rhand"},
    used_dims=(0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13, 15, 16, 17, 18, 19, 27, 28, 29, 30,
               31, 33, 34, 35, 36, 37, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52, 53,
               54, 55, 56, 57, 58, 59, 66, 67, 68, 70, 71, 72, 75, 76, 77, 80, 84, 85,
               86, 93, 94, 95, 97, 98, 99, 102, 103, 104, 107, 111, 112, 113),
)

SKELETONS = {"h36m": H36M, "synthetic": H36M, "cmu": CMU}


def get_skeleton(name):
    """The skeleton of a dataset name (``h36m``, ``cmu``, ``synthetic``)."""
    try:
        return SKELETONS[name]
    except KeyError:
        raise ValueError(
            f"unknown skeleton {name!r}; expected one of {sorted(SKELETONS)}") from None
