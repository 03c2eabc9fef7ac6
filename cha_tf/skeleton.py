"""The CHA hierarchy derived from the datasets' skeletons.

Paper section 3.2 and Fig. 2/3: H1 has one node per bone, H2 one node per body
part (right leg, left leg, torso, left arm, right arm), H3 one node per half
(lower = legs + torso, upper = torso + arms). Everything here is computed from
the parent array, the part end joints and the dims that survive normalisation;
nothing is a hand-typed index list, so a new skeleton needs only its parents,
joint names, part end joints (and, optionally, bones to merge). The skeletons
themselves are facts of the data and live in ``data_utils.skeletons``
(re-exported here).
"""

import dataclasses

from data_utils.skeletons import CMU, H36M, Skeleton, get_skeleton

__all__ = ["Skeleton", "Hierarchy", "H36M", "CMU", "get_skeleton", "build_hierarchy"]

PART_ORDER = ("right_leg", "left_leg", "torso", "left_arm", "right_arm")
HALVES = {"lower": ("right_leg", "left_leg", "torso"),
          "upper": ("torso", "left_arm", "right_arm")}


@dataclasses.dataclass(frozen=True)
class Hierarchy:
    """The node groupings of H1/H2/H3 for one skeleton and set of used dims.

    Attributes:
      h1_inputs: per H1 node, positions (into the used-dim vector) of its inputs.
      h1_bones: per H1 node, the (parent, child) joint pairs it covers.
      h2_inputs: per H2 node (``PART_ORDER``), the H1 node indices it reads.
      h3_inputs: per H3 node (lower, upper), the H2 node indices it reads.
    """
    h1_inputs: tuple
    h1_bones: tuple
    h2_inputs: tuple
    h3_inputs: tuple
    part_names: tuple = PART_ORDER
    half_names: tuple = tuple(HALVES)


def build_hierarchy(skeleton, used_dims=None):
    """Derive the H1/H2/H3 groupings from the tree and the used dims (Sec. 3.2):
    H1 one node per bone (its two joints' dims), H2 one per body part, H3 the
    two halves."""
    used_dims = list(skeleton.used_dims if used_dims is None else used_dims)
    used_joint_dims = _used_joint_dims(skeleton, used_dims)
    nodes = _bone_nodes(skeleton, used_joint_dims)
    node_keys = list(nodes)
    h1_inputs, h1_bones = [], []
    for key in node_keys:
        joints = []
        for p, c in nodes[key]:
            for j in (p, c):
                if j not in joints:
                    joints.append(j)
        h1_inputs.append(tuple(d for j in joints for d in used_joint_dims[j]))
        h1_bones.append(tuple(nodes[key]))
    h2_inputs = _part_nodes(skeleton, node_keys)
    h3_inputs = tuple(tuple(PART_ORDER.index(p) for p in parts) for parts in HALVES.values())
    return Hierarchy(tuple(h1_inputs), tuple(h1_bones), h2_inputs, h3_inputs)


def _used_joint_dims(skeleton, used_dims):
    """``{joint: positions in used_dims of its dims}`` for joints keeping any."""
    pos = {d: i for i, d in enumerate(used_dims)}
    used_joint_dims = {}
    for j in range(skeleton.num_joints):
        dims = [pos[d] for d in skeleton.joint_dims(j) if d in pos]
        if dims:
            used_joint_dims[j] = dims
    if 0 not in used_joint_dims:
        raise ValueError(f"{skeleton.name}: the root keeps no used dim")
    return used_joint_dims


def _bone_nodes(skeleton, used_joint_dims):
    """``{child joint of a node's own bone: [(parent, child) bones]}``: each bone
    between used joints, merged bones (e.g. CMU fingers and thumb) folded into
    their target's node."""
    def nearest_used_ancestor(j):
        p = skeleton.parents[j]
        while p != -1 and p not in used_joint_dims:
            p = skeleton.parents[p]
        return p

    bones = [(nearest_used_ancestor(j), j) for j in sorted(used_joint_dims) if j != 0]
    if any(p == -1 for p, _ in bones):
        raise ValueError(f"{skeleton.name}: a used joint has no used ancestor")
    merge = {skeleton.joint_index(a): skeleton.joint_index(b)
             for a, b in skeleton.merged_bones.items()}
    nodes = {c: [(p, c)] for p, c in bones if c not in merge}
    for p, c in bones:
        if c in merge:
            target = merge[c]
            if target not in nodes:
                raise ValueError(
                    f"{skeleton.name}: merge target {skeleton.joint_names[target]} "
                    "is not a used bone")
            nodes[target].append((p, c))
    return nodes


def _part_nodes(skeleton, node_keys):
    """H2's inputs: per body part (``PART_ORDER``), the H1 nodes in it.

    Each bone belongs to the parts whose root-to-end path contains its child
    joint (or, for a bone past every end such as a finger, the nearest
    ancestor on a path); a bone on several paths belongs to the trunk."""
    part_paths = {part: set(skeleton.path_to_root(skeleton.joint_index(end)))
                  for part, end in skeleton.part_ends.items()}
    on_a_path = set().union(*part_paths.values())
    h2 = {part: [] for part in PART_ORDER}
    for n, key in enumerate(node_keys):
        j = key
        while j not in on_a_path and j != -1:
            j = skeleton.parents[j]
        owners = [part for part in PART_ORDER if j in part_paths[part]]
        if not owners:
            raise ValueError(
                f"{skeleton.name}: bone to {skeleton.joint_names[key]} lies in no body part")
        h2[skeleton.trunk if len(owners) > 1 else owners[0]].append(n)
    return tuple(tuple(h2[part]) for part in PART_ORDER)
