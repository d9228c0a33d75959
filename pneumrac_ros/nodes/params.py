"""ROS parameters of the nodes, from the schema of ``pneumrac_ros.core.params``.

:func:`declare_from_schema` turns a node's table into declared parameters with
descriptors and wires the three set-parameter callbacks: integer-for-double
conversion before validation, validation (the schema rule, cross-parameter
conditions, the node's own check), and an ``apply(changes)`` hook that runs only
after a change was accepted (:class:`PendingChanges` holds changes for the next
control step). Structural parameters accept their current value (so the file of
``ros2 param dump`` loads back) and refuse a change with the reason.

At start-up the node's sections of its params files are checked: a key the node
does not declare (a typo) and a timing ``mode`` set for one node only are errors,
named; a ``/**`` key that no pneumrac node declares is warned about.
"""

import difflib
import math
import re

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterNotDeclaredException)
from rclpy.parameter import Parameter

from ..core.errors import ParameterError
from ..core.params import NODE_PARAMS, SCHEMA, cross_check, raw_sections, sections_for

__all__ = ['descriptor', 'declare_from_schema', 'PendingChanges', 'LOOP_WIDE']

_ROS_TYPE = {
    'double': Parameter.Type.DOUBLE,
    'integer': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL,
    'string': Parameter.Type.STRING,
}

#: Parameters that must have one value across the whole loop: set under ``/**`` only.
LOOP_WIDE = ('mode',)

#: Parameters every rclpy node has (or may be given) besides the schema's.
_ROS_OWN = ('use_sim_time', 'start_type_description_service')


def descriptor(param):
    """The ``ParameterDescriptor`` of one schema ``Param``.

    The description carries the unit and the rule; a range is attached when both
    bounds exist (rclpy checks it, inclusively, before our callback runs). Open and
    one-sided bounds, choices and cross-parameter conditions are checked by the
    callback that :func:`declare_from_schema` installs. Structural parameters are not
    marked ``read_only`` for rclpy (which would refuse even their current value, and
    so the file ``ros2 param dump`` writes); the callback refuses a change instead.
    """
    unit = f' [{param.unit}]' if param.unit else ''
    structural = ' (structural: set at start-up)' if param.read_only else ''
    d = ParameterDescriptor(
        name=param.name,
        type=_ROS_TYPE[param.kind].value,
        description=f'{param.description}{unit}; {param.rule()}{structural}',
        additional_constraints=param.rule() + structural,
        read_only=False,
        dynamic_typing=False,
    )
    if param.lo is not None and param.hi is not None:
        if param.kind == 'double':
            d.floating_point_range = [FloatingPointRange(
                from_value=float(param.lo), to_value=float(param.hi), step=0.0)]
        elif param.kind == 'integer':
            d.integer_range = [IntegerRange(
                from_value=int(math.ceil(param.lo)), to_value=int(math.floor(param.hi)), step=1)]
    return d


# A number in exponent notation: what `ros2 param load` hands on as a string for a small
# or large double (rclpy's parameter_dict_from_yaml_file re-reads str(value), and YAML 1.1
# takes '5e-06' for a string; ros2/rclpy#1672, ros2/ros2cli#834), so that a dump of our
# parameters (dead volumes 5e-06 m^3, noise levels) loads back.
_EXPONENT_NUMBER = re.compile(r'[+-]?(?:\d+\.?\d*|\.\d+)[eE][+-]?\d+')


def _normalized(param, parameter):
    """``parameter`` with an integer turned into a double (or an integral double into
    an integer) when the schema says so, or, for a double, a number in exponent notation
    that came as a string; otherwise ``parameter`` itself."""
    kind, t = param.kind, parameter.type_
    if kind == 'double' and t == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if (kind == 'double' and t == Parameter.Type.STRING
            and _EXPONENT_NUMBER.fullmatch(parameter.value.strip())):
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if (kind == 'integer' and t == Parameter.Type.DOUBLE
            and math.isfinite(parameter.value) and float(parameter.value).is_integer()):
        return Parameter(parameter.name, Parameter.Type.INTEGER, int(parameter.value))
    return parameter


class _SchemaCallbacks:
    """The pre-set, on-set and post-set callbacks of one node's schema parameters."""

    def __init__(self, node, key, schema, values, apply, check):
        self.node = node
        self.key = key
        self.schema = schema
        self.values = values
        self.apply = apply
        self.check = check

    def pre_set(self, parameters):
        # `ros2 param set /mrac_controller kp 4000` sends an INTEGER; rclpy would refuse
        # the type change before any validation. Hand it on as the number it means.
        out = []
        for prm in parameters:
            param = self.schema.get(prm.name)
            out.append(_normalized(param, prm) if param is not None else prm)
        return out

    def changes(self, parameters):
        """``{name: coerced value}`` of the schema parameters in ``parameters``."""
        return {prm.name: self.schema[prm.name].coerce(prm.value)
                for prm in parameters if prm.name in self.schema}

    def on_set(self, parameters):
        try:
            changes = self.changes(parameters)
            for name, value in changes.items():
                if self.schema[name].read_only and value != self.values[name]:
                    raise ParameterError(name, f'structural, set at start-up: running with '
                                         f'{self.values[name]!r}, cannot change to {value!r} live')
            changes = self._effective(changes)
            if changes:
                proposed = dict(self.values)
                proposed.update(changes)
                cross_check(self.key, proposed)
                if self.check is not None:
                    self.check(proposed, changes)
        except ValueError as exc:       # ParameterError and the node's own checks
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _effective(self, changes):
        """``changes`` without structural parameters set to their current value (a no-op)."""
        return {k: v for k, v in changes.items()
                if not (self.schema[k].read_only and v == self.values[k])}

    def post_set(self, parameters):
        changes = self._effective(self.changes(parameters))
        if not changes:
            return
        self.values.update(changes)
        if self.apply is not None:
            try:
                self.apply(dict(changes))
            except ValueError as exc:
                self.node.get_logger().error(
                    f'accepted parameter change {changes} could not be applied: {exc}')


def _name_undeclared(node, schema):
    """Make a set of an undeclared name fail with the name in the reason (rclpy's own
    reason loses it: ``Invalid access to undeclared parameter(s): []``)."""
    set_atomically = node.set_parameters_atomically
    set_each = node.set_parameters

    def undeclared(parameters):
        names = [p.name for p in parameters if not node.has_parameter(p.name)]
        if names:
            hints = []
            for name in names:
                close = difflib.get_close_matches(name, list(schema), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ''
                hints.append(f'{name} (not a parameter of {node.get_fully_qualified_name()}{hint})')
            raise ParameterNotDeclaredException(hints)

    def atomically(parameter_list):
        undeclared(parameter_list)
        return set_atomically(parameter_list)

    def each(parameter_list):
        undeclared(parameter_list)
        return set_each(parameter_list)

    node.set_parameters_atomically = atomically
    node.set_parameters = each


def check_params_files(node, key, files, schema):
    """Errors (ParameterError) and warnings (strings) for ``node``'s sections of ``files``.

    An error: a key in a section that matches this node (its name, its fully qualified
    name, ``/**/name``) that the node does not declare, or a loop-wide parameter
    (``mode``) set in such a section. A warning: a ``/**`` key that no pneumrac node
    declares (it would be ignored by all of them).
    """
    known_anywhere = set().union(*(set(s) for s in SCHEMA.values()))
    warnings = []
    name, namespace = node.get_name(), node.get_namespace()
    for path in files:
        sections = raw_sections(path)
        if namespace != '/':
            for key, _ in sections:
                if key.strip('/') == name:
                    # rcl would drop it without a word: a plain key is the root namespace's
                    raise ParameterError(key, f'this section applies to /{name} only, not to '
                                         f'{node.get_fully_qualified_name()}: key it /**/{name} '
                                         f'(any namespace) or {node.get_fully_qualified_name()}', path)
        for section, values in sections_for(sections, name, namespace):
            for param in values:
                if param in _ROS_OWN or param.startswith('qos_overrides.'):
                    continue
                if section == '/**':
                    if param not in known_anywhere:
                        warnings.append(f"{path}: '/**.{param}' is not a parameter of any "
                                        'pneumrac node: ignored')
                    continue
                if param not in schema:
                    close = difflib.get_close_matches(param, list(schema), n=1)
                    hint = f" (did you mean '{close[0]}'?)" if close else ''
                    raise ParameterError(f'{section}.{param}', f'unknown parameter of {key}{hint}', path)
                if param in LOOP_WIDE:
                    raise ParameterError(f'{section}.{param}', 'the timing mode is one for the whole '
                                         'loop: set it under /** (the loop cannot run half lockstep '
                                         'and half realtime)', path)
    return warnings


def declare_from_schema(node, key, apply=None, *, check=None, params=None, files=None):
    """Declare every parameter of ``NODE_PARAMS[key]`` on ``node``; return their values.

    ``key`` names the node's table in ``pneumrac_ros.core.params`` (normally the
    default node name, whatever the node was renamed to); ``params`` replaces that
    table with another list of ``Param`` (for nodes the schema does not cover).
    ``files`` are the params files the process was given (default: those of
    ``--ros-args --params-file`` in the process arguments); the node's sections of
    them are checked first (:func:`check_params_files`).

    Values come from the params files and ``-p`` overrides of the command line (an
    integer given for a double is taken as that number) and are checked as a whole
    at start-up: a bad one raises ``ParameterError`` naming the parameter and rule.

    Live changes (the standard parameter services, ``ros2 param set``) are checked
    by each parameter's rule, then by ``cross_check`` of the node's whole set with
    the change applied, then by ``check(proposed, changes)`` when given (it raises
    ``ValueError`` to refuse); a refusal returns ``successful=False`` with a reason
    of the form ``'<name>: <rule>'`` (inclusive-range refusals come from rclpy and
    name the parameter too). Setting a structural parameter to its current value is
    accepted and changes nothing. After acceptance the returned dict is updated in
    place and ``apply(changes)`` is called with ``{name: value}`` of what changed; it
    is not called for the start-up values.
    """
    from .runtime import params_files
    table = list(NODE_PARAMS[key] if params is None else params)
    schema = {p.name: p for p in table}
    for warning in check_params_files(node, key, params_files() if files is None else files, schema):
        node.get_logger().warning(warning)

    # Integer-valued overrides of doubles (a YAML `kp: 4000`) would make the
    # declaration itself fail; rclpy offers no public way to adjust overrides.
    overrides = getattr(node, '_parameter_overrides', None)
    if isinstance(overrides, dict):
        for name, param in schema.items():
            if name in overrides:
                overrides[name] = _normalized(param, overrides[name])

    source = f'{node.get_fully_qualified_name()} start-up parameters'
    values = {}
    for param in table:
        try:
            declared = node.declare_parameter(param.name, param.default, descriptor(param))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            # Say it in the schema's words when the override alone explains it.
            override = overrides.get(param.name) if isinstance(overrides, dict) else None
            if override is not None:
                param.coerce(override.value, source)
            raise ParameterError(param.name, exc.args[0] if exc.args else str(exc), source) from None
        values[param.name] = param.coerce(declared.value, source)
    cross_check(key, values, source)
    if check is not None:
        check(dict(values), dict(values))

    callbacks = _SchemaCallbacks(node, key, schema, values, apply, check)
    node.add_pre_set_parameters_callback(callbacks.pre_set)
    node.add_on_set_parameters_callback(callbacks.on_set)
    node.add_post_set_parameters_callback(callbacks.post_set)
    _name_undeclared(node, schema)
    return values


class PendingChanges:
    """Accepted parameter changes, held until the next control step takes them."""

    def __init__(self):
        self.changes = {}

    def __call__(self, changes):        # the apply() hook of declare_from_schema
        self.changes.update(changes)

    def take(self):
        changes, self.changes = self.changes, {}
        return changes
