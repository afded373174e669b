"""Fixtures of the system tests."""

import pytest
import rclpy


@pytest.fixture
def ros_node():
    """Yield a fresh rclpy node (default context); shut rclpy down afterwards."""
    rclpy.init()
    node = rclpy.create_node('system_test_probe')
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
