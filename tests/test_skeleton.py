import pytest

from cha_tf.skeleton import CMU, H36M, PART_ORDER, build_hierarchy


def _names(sk, h, part):
    """Child joint names of the bones of one H2 node."""
    nodes = h.h2_inputs[PART_ORDER.index(part)]
    return sorted(sk.joint_names[c] for n in nodes for _, c in h.h1_bones[n])


def test_h36m_counts_and_coverage():
    h = build_hierarchy(H36M)
    assert len(H36M.used_dims) == 54
    assert len(h.h1_inputs) == 20
    assert len(h.h2_inputs) == 5 and len(h.h3_inputs) == 2
    covered = sorted({d for g in h.h1_inputs for d in g})
    assert covered == list(range(54))
    # Every H1 node feeds exactly one body part.
    assert sorted(n for g in h.h2_inputs for n in g) == list(range(20))


def test_h36m_parts_follow_fig3():
    h = build_hierarchy(H36M)
    assert _names(H36M, h, "right_leg") == sorted(["RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"])
    assert _names(H36M, h, "left_leg") == sorted(["LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"])
    assert _names(H36M, h, "torso") == sorted(["Spine", "Spine1", "Neck", "Head"])
    assert _names(H36M, h, "left_arm") == sorted(["LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand"])
    assert _names(H36M, h, "right_arm") == sorted(["RightShoulder", "RightArm", "RightForeArm", "RightHand"])
    # H3: lower = legs + torso, upper = torso + arms.
    assert [[PART_ORDER[i] for i in g] for g in h.h3_inputs] == [
        ["right_leg", "left_leg", "torso"], ["torso", "left_arm", "right_arm"]]


def test_h36m_bone_inputs_are_both_joints_dims():
    h = build_hierarchy(H36M)
    pos = {d: i for i, d in enumerate(H36M.used_dims)}
    for inputs, bones in zip(h.h1_inputs, h.h1_bones):
        (p, c), = bones
        expected = [pos[d] for j in (p, c) for d in H36M.joint_dims(j) if d in pos]
        assert list(inputs) == expected


def test_cmu_22_nodes_with_merged_hands():
    h = build_hierarchy(CMU)
    assert len(CMU.used_dims) == 70
    assert len(h.h1_inputs) == 22
    assert sorted({d for g in h.h1_inputs for d in g}) == list(range(70))
    merged = [b for b in h.h1_bones if len(b) > 1]
    assert sorted(sorted(CMU.joint_names[c] for _, c in b) for b in merged) == [
        ["lfingers", "lhand", "lthumb"], ["rfingers", "rhand", "rthumb"]]
    assert _names(CMU, h, "torso") == sorted(
        ["lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"])
    # Without the merge the bone rule gives 26 nodes.
    import dataclasses
    assert len(build_hierarchy(dataclasses.replace(CMU, merged_bones={})).h1_inputs) == 26


def test_other_used_dims_change_the_groups():
    dims = [d for d in H36M.used_dims if d not in (84, 85, 86)]  # drop RightHand
    h = build_hierarchy(H36M, dims)
    assert len(h.h1_inputs) == 19
    assert sorted({d for g in h.h1_inputs for d in g}) == list(range(51))


def test_bad_merge_target_is_an_error():
    import dataclasses
    bad = dataclasses.replace(CMU, merged_bones={"lthumb": "ltoes_site"})
    with pytest.raises(ValueError, match="merge target"):
        build_hierarchy(bad)
