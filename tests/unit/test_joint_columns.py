"""protocol.baxter.joint_columns: the one lookup of an arm's joints in a message's names."""

from __future__ import annotations

import numpy as np

from protocol.baxter import arm_joint_names, joint_columns


def test_joint_columns_find_each_wanted_name_in_order() -> None:
    names = [*arm_joint_names("left"), *arm_joint_names("right")][::-1]
    cols = joint_columns(names, arm_joint_names("right"))
    assert cols is not None
    assert [names[i] for i in cols] == list(arm_joint_names("right"))


def test_joint_columns_none_when_a_name_is_missing_first_when_repeated() -> None:
    right = arm_joint_names("right")
    assert joint_columns(right[:6], right) is None
    cols = joint_columns(["x", "right_s0", "right_s0"], ["right_s0"])
    np.testing.assert_array_equal(cols, [1])
