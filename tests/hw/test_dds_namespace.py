"""The namespace of PX4's uXRCE-DDS topics: PX4 SITL's rcS starts the client of instance
N > 0 with ``-n px4_N``, and ``generate_topic_name`` (PX4 main 02e73e3,
``src/modules/uxrce_dds_client/utilities.hpp``) then names every topic
``rt/<namespace>/<topic><_vN>``. No sockets: the names, the rule and the flags."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from qr01.hw.dds import px4_msgs as px
from qr01.hw.dds.link import check_namespace, sitl_namespace, topic_name
from qr01.sim.px4_dds import DdsSetup

token = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,11}", fullmatch=True)


def test_topic_names_under_a_namespace_are_px4s() -> None:
    # PX4's format, "rt/%s/%s%s" (namespace, topic without its leading '/', version), on the
    # topic and version of each message as dds_topics.yaml and the .msg files give them
    expected = {
        px.VehicleOdometry: "rt/px4_6/fmu/out/vehicle_odometry",
        px.VehicleStatus: "rt/px4_6/fmu/out/vehicle_status_v2",
        px.VehicleCommandAck: "rt/px4_6/fmu/out/vehicle_command_ack_v1",
        px.TrajectorySetpoint: "rt/px4_6/fmu/in/trajectory_setpoint",
    }
    for kind, name in expected.items():
        assert topic_name(px.TOPIC[kind], "px4_6") == name
    assert all(topic_name(t, "") == t for t in px.TOPIC.values())


def test_sitl_namespace_is_px4s_rcs_rule() -> None:
    assert sitl_namespace(0) == ""
    assert [sitl_namespace(n) for n in (1, 6, 9)] == ["px4_1", "px4_6", "px4_9"]
    with pytest.raises(ValueError, match="instance"):
        sitl_namespace(-1)


@pytest.mark.parametrize("bad", ["px4-6", "6px4", "a b", "a//b", "ns/", "ä"])
def test_a_namespace_that_is_no_ros_name_is_refused(bad: str) -> None:
    if bad == "ns/":  # a trailing '/' is stripped, as PX4's leading '/' of topics is
        assert check_namespace(bad) == "ns"
        return
    with pytest.raises(ValueError, match="ROS 2 name tokens"):
        check_namespace(bad)


@given(st.lists(token, min_size=1, max_size=3))
def test_a_namespaced_name_holds_the_namespace_and_the_whole_topic(tokens: list[str]) -> None:
    ns = check_namespace("/" + "/".join(tokens))
    assert ns == "/".join(tokens)
    for topic in px.TOPIC.values():
        name = topic_name(topic, ns)
        assert name.startswith(f"rt/{ns}/") and name.endswith(topic.removeprefix("rt/"))
        assert name.count("/") == topic.count("/") + ns.count("/") + 1


def test_the_session_sets_px4s_namespace_to_the_one_read() -> None:
    agent = Path("/bin/true")
    default = DdsSetup(agent, 36, 8896)
    assert default.px4_env(6)["PX4_UXRCE_DDS_NS"] == "px4_6" == default.namespace_of(6)
    assert default.px4_env(0)["PX4_UXRCE_DDS_NS"] == "" == default.namespace_of(0)
    chosen = DdsSetup(agent, 36, 8896, "uav_2")
    assert chosen.px4_env(6)["PX4_UXRCE_DDS_NS"] == "uav_2" == chosen.namespace_of(6)
    none = DdsSetup(agent, 36, 8896, "")
    assert none.px4_env(6)["PX4_UXRCE_DDS_NS"] == "" == none.namespace_of(6)
