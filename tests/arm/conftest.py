"""Shared fixtures of the arm tests: the presets loaded once, and small URDFs written in the tests.

Each test module skips itself (with the reason printed) when the ``arm`` extra is missing:
``pytest.skip(arm_available(), allow_module_level=True)``; nothing here imports Pinocchio before
a fixture is used.
"""

from __future__ import annotations

import pytest

_TWO_LINK = """<robot name="two_link">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="arm"><collision><origin xyz="0 0 0.25"/><geometry><box size="0.05 0.05 0.5"/></geometry>
    </collision></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="10" {velocity}/></joint>
  <joint name="tip_joint" type="fixed"><parent link="arm"/><child link="tip"/><origin xyz="0 0 0.5"/></joint>
</robot>"""

_SIX_AXES = ("0 0 1", "0 1 0", "0 1 0", "0 0 1", "0 1 0", "0 0 1")
_SIX_LENGTHS = (0.1, 0.3, 0.25, 0.1, 0.1, 0.05)


@pytest.fixture(scope="session")
def two_link_urdf():
    """``two_link_urdf(velocity)``: a two-link arm, one revolute joint ``j1`` about y (limits +-1
    rad) between two boxes and a ``tip`` frame at the end; ``velocity`` is the text put in its
    ``<limit>`` (``'velocity="1"'``, ``'velocity="0"'`` or ``''``)."""
    return lambda velocity: _TWO_LINK.format(velocity=velocity)


@pytest.fixture(scope="session")
def six_r_urdf() -> str:
    """A 6R arm that is not a UR (no ``base``/``tool0`` frames, a spherical-ish wrist): box links,
    joint limits +-pi, velocity 2 rad/s, and a ``flange`` frame 5 cm past the last joint."""
    links = [('<link name="l0"><collision><origin xyz="0 0 0.05"/><geometry><box size="0.08 0.08 0.1"/>'
              '</geometry></collision></link>')]
    joints = []
    for i, (axis, length) in enumerate(zip(_SIX_AXES, _SIX_LENGTHS)):
        links.append(f'<link name="l{i + 1}"><collision><origin xyz="0 0 {length / 2}"/><geometry>'
                     f'<box size="0.04 0.04 {length}"/></geometry></collision></link>')
        offset = 0.1 if i == 0 else _SIX_LENGTHS[i - 1]
        joints.append(f'<joint name="j{i + 1}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
                      f'<origin xyz="0 0 {offset}"/><axis xyz="{axis}"/>'
                      '<limit lower="-3.14159" upper="3.14159" effort="10" velocity="2"/></joint>')
    links.append('<link name="flange"/>')
    joints.append('<joint name="flange_joint" type="fixed"><parent link="l6"/><child link="flange"/>'
                  '<origin xyz="0 0 0.05"/></joint>')
    return '<robot name="six_r">' + "".join(links) + "".join(joints) + "</robot>"


@pytest.fixture(scope="session")
def load_preset():
    """``load_preset(name)``: the preset's Robot, loaded once per session (read-only: do not
    mutate; a test that patches a robot loads its own)."""
    from tpvp.arm.robot import load_robot

    cache = {}

    def get(name: str):
        if name not in cache:
            cache[name] = load_robot(preset=name)
        return cache[name]

    return get
