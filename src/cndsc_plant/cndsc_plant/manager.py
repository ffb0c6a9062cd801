"""The controller manager of a run with several controllers, ros2_control-shaped.

A node named ``controller_manager`` in the plant's process, which owns the decision (the
plant's :class:`~cndsc_core.switching.Selector`): its services answer any client.

* ``~/list_controllers`` (cndsc_interfaces/srv/ListControllers): each controller's name,
  spec, state (active while fed, inactive, failed) and role now
  (:func:`cndsc_core.switching.roster_states`).
* ``~/switch_controller`` (cndsc_interfaces/srv/SwitchController): activate one controller,
  at ``at_step`` (≥ 0) or, with ``activate_asap`` or ``at_step`` −1, at the next step
  published. ``deactivate`` may name the controller in command; with STRICT every name must
  be right, with BEST_EFFORT names that do not apply are ignored. The answer says whether
  the switch is scheduled (``ok``), why not (``reason``) and the step it lands on; a refused
  switch changes nothing and the run goes on.

Services run in the plant's executor, between its steps: a switch accepted for step k lands
exactly on k, in lockstep and in real time alike (in real time a step is a tick).
"""

from rclpy.node import Node

from cndsc_core.switching import Selector, roster_states
from cndsc_interfaces.srv import ListControllers, SwitchController

__all__ = ['ControllerManager']


class ControllerManager(Node):
    """The manager's services over ``selector`` (see the module docstring).

    Parameters
    ----------
    selector : Selector
        The plant's.
    """

    def __init__(self, selector: Selector, **node_options):
        super().__init__('controller_manager', **node_options)
        self.selector = selector
        self.create_service(ListControllers, '~/list_controllers', self.on_list)
        self.create_service(SwitchController, '~/switch_controller', self.on_switch)

    def on_list(self, request, response):
        rows = roster_states(self.selector)
        response.names, response.specs, response.states, response.roles = (
            [list(column) for column in zip(*rows)] if rows else ([], [], [], []))
        return response

    def on_switch(self, request, response):
        response.ok, response.reason, response.step = self.switch(request)
        if not response.ok:
            self.get_logger().warning(f'switch_controller refused: {response.reason}')
        return response

    def switch(self, request):
        """(ok, reason, step) of a switch request."""
        strict = request.strictness == SwitchController.Request.STRICT
        activate = list(request.activate)
        if len(activate) != 1:
            return False, (f'activate names one controller, the one to put in command (got '
                           f'{len(activate)})'), -1
        wrong = [name for name in request.deactivate if name != self.selector.current]
        if wrong and strict:
            return False, (f'deactivate: {wrong[0]} is not in command '
                           f'({self.selector.current} is)'), -1
        at_step = None if request.activate_asap or request.at_step < 0 else request.at_step
        ok, reason, step = self.selector.schedule(activate[0], at_step)
        if ok:
            self.get_logger().info(f'switch to {activate[0]} scheduled at step {step}')
        return ok, reason, step
