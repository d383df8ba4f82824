"""Declaring node parameters with descriptors (type, range, description), as ros2/demos does, and
applying them when they are set.

Every parameter a node declares is one of two kinds: read-only (``declare(..., read_only=True)``:
``ros2 param set`` is refused, "parameter ... cannot be set because it is read-only"), or applied
when set by a handler given to :func:`apply_when_set`, which refuses a value it cannot apply with
the reason. :func:`apply_when_set` checks that no declared parameter is left out, so a set can
never be "successful" and change nothing.
"""

from __future__ import annotations

from typing import Callable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult

# what a handler answers: a reason (str: the value is refused) or what applies it (called once every
# parameter of the set has been accepted)
Handler = Callable[[object], "str | Callable[[], None]"]


def declare(node, name: str, default, description: str, low=None, high=None, read_only: bool = False):
    """Declare ``name`` with a descriptor (and a range for numbers) and return its value.

    ROS enforces the range on every later set, so a bad override is refused with the range named;
    ``read_only``: set only at start-up (a parameters file or ``-p``), refused afterwards.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if low is not None and high is not None:
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"parameter {name}: a range needs a numeric default, got {default!r}")
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return node.declare_parameter(name, default, descriptor).value


def set_attribute(target, attribute: str) -> Handler:
    """A handler that sets ``target.<attribute>`` to the new value (read by the node where it is used)."""
    return lambda value: (lambda: setattr(target, attribute, value))


def apply_when_set(node, handlers: dict[str, Handler]) -> None:
    """Register ``handlers`` (parameter name -> Handler) as the node's on-set callback. A set is
    accepted only when every parameter in it is; then each is applied, in order. Raises ValueError
    naming a declared parameter that is neither read-only nor handled (``use_sim_time`` is rclpy's)."""
    for name in node.list_parameters([], 0).names:
        if name != "use_sim_time" and not node.describe_parameter(name).read_only and name not in handlers:
            raise ValueError(f"{node.get_name()}: parameter {name} is neither read-only nor applied when set")

    def on_set(parameters) -> SetParametersResult:
        applies = []
        for parameter in parameters:
            handler = handlers.get(parameter.name)
            if handler is None:  # use_sim_time (rclpy applies it); read-only ones are refused before this
                continue
            answer = handler(parameter.value)
            if isinstance(answer, str):
                return SetParametersResult(successful=False, reason=f"{parameter.name}: {answer}")
            applies.append((parameter.name, answer))
        for name, apply in applies:
            apply()
            node.get_logger().info(f"parameter {name} applied")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
