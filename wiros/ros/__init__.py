"""ROS 2 (rclpy) helpers. Only node modules and ROS tests import this package; the core never does."""
