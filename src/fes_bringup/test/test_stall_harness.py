"""The stall harness (fes_bringup.stall.Stall) leaves its probe as it found it."""

from fes_common import topics
from fes_common.testing import private_ros_domain
import rclpy

from fes_bringup.stall import Stall


def test_a_stall_takes_its_gait_subscription_away_when_joined():
    """A probe reused for the next stall must not feed this stall's subscription first."""
    with private_ros_domain():
        probe = rclpy.create_node('stall_harness_probe')
        try:
            for _ in range(3):
                stall = Stall(run=None, probe=probe, stall_s=0.3, at_s=0.22)
                assert probe.count_subscribers(topics.GAIT_REFERENCE) == 1
                stall.join()   # no thread started: the trial never began
                assert probe.count_subscribers(topics.GAIT_REFERENCE) == 0
        finally:
            probe.destroy_node()
