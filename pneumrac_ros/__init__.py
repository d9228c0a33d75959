"""pneumrac_ros: MRAC friction/payload compensation over a sliding-mode force loop
for a servo-pneumatic axis, as ROS 2 Jazzy nodes (see README.md)."""

__version__ = '0.1.0'
