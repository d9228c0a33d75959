"""The paper's math: pure Python + numpy, no rclpy. See design.md section 2."""
