"""Node parameters declared from the schema (:mod:`cndsc_core.schema`) with descriptors,
checked at start-up, and the node's effective values reported to the orchestrator."""

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from cndsc_core import protocol, schema
from cndsc_core.checks import ParameterError, declared_value
from cndsc_core.schema import EVERY_NODE
from cndsc_runtime.handshake import status

__all__ = ['declare', 'declare_table', 'declare_roles', 'finish_parameters', 'short_error']

#: Parameters every rclpy node declares by itself.
IMPLICIT_PARAMETERS = set(schema.IMPLICIT_PARAMETERS)


def declare(node, name, default, description, low=None, high=None, choices=None,
            above=None):
    """Declare a read-only parameter with a descriptor (description, range) and return its
    value.

    ``low`` and ``high`` are inclusive bounds; ``above`` (instead of ``low``) is an exclusive
    one: every value must be > above. The value given (YAML or ``-p``) is checked here, every
    element of an array, so that a bad one names the parameter; integers are accepted where
    the default is a float (``k: [20, 20, 20]``). Then the parameter is declared for good with
    its range (``ros2 param describe`` shows it; rclpy's ranges are inclusive, so ``above``
    is their from_value and only the check here excludes it) and ``read_only``: every
    parameter is read once, at start-up, so a live ``ros2 param set`` is refused with that
    reason instead of being silently ignored.
    """
    if low is not None and above is not None:
        raise ValueError(f'{name}: give low or above, not both')
    descriptor = ParameterDescriptor(description=description, read_only=True)
    if choices:
        descriptor.additional_constraints = f'one of: {", ".join(map(str, choices))}'
    scalar = default[0] if isinstance(default, list) and default else default
    lower = above if low is None else low
    if lower is not None and high is not None and isinstance(scalar, (int, float)) \
            and not isinstance(scalar, bool):
        if isinstance(scalar, int) and isinstance(lower, int) and isinstance(high, int):
            descriptor.integer_range = [IntegerRange(from_value=lower, to_value=high, step=1)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(lower), to_value=float(high), step=0.0)]
    try:  # first as given, of any type: the checks below name what is wrong
        given = node.declare_parameter(name, default, ParameterDescriptor(
            description=description, dynamic_typing=True)).value
    except Exception as error:  # rclpy's own errors carry long texts
        raise ParameterError(f'{name}: {short_error(error)}') from None
    value = declared_value(name, given, default, low, high, above, choices)
    node.undeclare_parameter(name)
    node.declare_parameter(name, value, descriptor, ignore_override=True)
    return value


def declare_table(node, parameters, **defaults):
    """:func:`declare` each parameter of ``parameters`` (name ->
    :class:`cndsc_core.schema.Parameter`), in order, with the ``defaults`` given here by name
    instead of the table's; returns name -> value."""
    return {name: declare(node, name, defaults.get(name, p.default), p.description, p.low,
                          p.high, None if p.choices is None else list(p.choices), p.above)
            for name, p in parameters.items()}


def declare_roles(node):
    """The ``graph_roles`` parameter: which roles the run has (sets the matches to wait for)."""
    return declare_table(node, {'graph_roles': EVERY_NODE['graph_roles']})['graph_roles']


def short_error(error):
    """The last line of an error's text (rclpy's own errors carry long texts)."""
    text = str(error).strip().splitlines()
    return text[-1] if text else type(error).__name__


def finish_parameters(node, unused=()):
    """Declare the executor choice, reject parameter overrides (YAML or --ros-args -p) that
    no declaration used (but those of ``/**`` sections, ``wildcard_parameters``, meant for
    other nodes), and report the node's effective parameters to the orchestrator (all it
    declared but ``unused``: those its configuration ignores, e.g. another reference kind's)."""
    wildcards = declare_table(node, {name: p for name, p in EVERY_NODE.items()
                                     if name != 'graph_roles'})['wildcard_parameters']
    declared = set(node._parameters)  # rclpy keeps no public list of unused overrides
    unknown = sorted(set(node._parameter_overrides) - declared - set(wildcards))
    if unknown:
        raise ParameterError(
            f'{unknown[0]}: unknown parameter of node {node.get_name()}; known: '
            f'{", ".join(sorted(declared - IMPLICIT_PARAMETERS))}')
    status(protocol.Parameters(
        node=node.get_name(), rmw=rclpy.get_rmw_implementation_identifier(),
        values={name: node.get_parameter(name).value for name in sorted(declared)
                if name not in IMPLICIT_PARAMETERS | {'wildcard_parameters', *unused}}))
