"""The topic contract of design.md section 4: topic names and field layouts.

Every message is a std_msgs/Float64MultiArray whose ``layout.dim[0].label`` is
the comma-separated field list below; element 0 is always the sample time ``t``.
This module has no ROS import so that core, bags and analysis can use it.
"""

STATE = '/pneumrac/state'
REFERENCE = '/pneumrac/reference'
FORCE_CMD = '/pneumrac/force_cmd'
VALVE_CMD = '/pneumrac/valve_cmd'
MRAC_STATE = '/pneumrac/mrac/state'
FORCE_STATE = '/pneumrac/force/state'
PLANT_TRUTH = '/pneumrac/plant/truth'

FIELDS = {
    STATE: ('t', 'x', 'xdot', 'xddot', 'pa', 'pb'),
    REFERENCE: ('t', 'r'),
    FORCE_CMD: ('t', 'fd', 'fd_dot'),
    VALVE_CMD: ('t', 'u', 'voltage'),
    MRAC_STATE: ('t', 'xm', 'xm_dot', 'xm_ddot', 'e', 'e_dot', 'e1',
                 'fv_hat', 'fcpos_hat', 'fcneg_hat'),
    FORCE_STATE: ('t', 'f_act', 'fd', 'e_f', 'u_eq', 'u'),
    PLANT_TRUTH: ('t', 'x', 'xdot', 'xddot', 'pa', 'pb', 'f_friction', 'spool'),
}

TOPICS = tuple(FIELDS)


def label(topic):
    """The ``layout.dim[0].label`` string of ``topic``."""
    return ','.join(FIELDS[topic])


def relative(topic):
    """Topic name without the leading slash, for use inside (remappable) nodes."""
    return topic.lstrip('/')
