"""Analysis of recorded runs: the paper's metrics (and, later, its figures).

Pure numpy: no rclpy, no rosbags (bags are read with :mod:`pneumrac_ros.bags`).
"""

from .metrics import METRIC_KEYS, MetricsError, MetricsNote, compute_metrics

__all__ = ['METRIC_KEYS', 'MetricsError', 'MetricsNote', 'compute_metrics']
