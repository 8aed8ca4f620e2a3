"""Loading arms: good models load, bad ones are refused with one clear sentence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gflqr_cas.errors import ModelError
from gflqr_cas.robot import DEFAULT_URDF, load_arm

GOOD = DEFAULT_URDF.read_text()


def test_default_arm_has_paper_parameters() -> None:
    arm = load_arm()
    assert arm.joint_names == ("joint1", "joint2")
    np.testing.assert_allclose(arm.tau_max, [400.0, 150.0])
    masses = [arm.model.inertias[j].mass for j in (1, 2)]
    np.testing.assert_allclose(masses, [20.0, 10.0])
    assert len(arm.urdf_sha256) == 64


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "arm.urdf"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<robot name='a'><link name='x'>", "not well-formed XML"),
        ("<notarobot/>", "expected <robot>"),
        (GOOD.replace('type="revolute"', 'type="prismatic"', 1), "only revolute"),
        (GOOD.replace('type="revolute"', 'type="continuous"', 1), "only revolute"),
        (GOOD.replace('effort="400"', 'effort="0"'), "must be positive"),
        ("<robot name='a'><link name='base'/></robot>", "no movable joints"),
    ],
    ids=["broken-xml", "not-robot", "prismatic", "continuous", "no-effort", "no-joints"],
)
def test_bad_urdf_refused(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(ModelError, match=match):
        load_arm(_write(tmp_path, text))


def test_missing_file_refused(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="does not exist"):
        load_arm(tmp_path / "nope.urdf")


def test_wrong_joint_count_refused(tmp_path: Path) -> None:
    three = GOOD.replace(
        "</robot>",
        """  <link name="link3"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0"
         iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="joint3" type="revolute"><parent link="link2"/><child link="link3"/>
    <origin xyz="1 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
</robot>""",
    )
    with pytest.raises(ModelError, match="has 3 movable joints; this controller needs 2"):
        load_arm(_write(tmp_path, three))


def test_unknown_example_robot_refused() -> None:
    with pytest.raises(ModelError, match="no robot named 'nosuchbot'"):
        load_arm("erd:nosuchbot")


def test_example_robot_without_efforts_needs_limits() -> None:
    with pytest.raises(ModelError, match="must be positive"):
        load_arm("erd:double_pendulum")
    assert load_arm("erd:double_pendulum", tau_max=(5.0, 5.0)).nq == 2
