"""The benchmarks that run nodes over DDS (rclpy): each module is the ROS half of the
``tendon-arm bench`` section of its name (``bench/<section>.py`` holds the pure half)."""
