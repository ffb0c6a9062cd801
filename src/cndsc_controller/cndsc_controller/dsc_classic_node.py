"""DSC-CLASSIC controller node: /plant/state + /reference -> /control + /controller/diagnostics."""

from cndsc_controller.controller_node import ControllerNode
from cndsc_runtime.node_support import run_node


class DscClassicNode(ControllerNode):
    """The DSC-CLASSIC controller node (node name and frame_id ``dsc_classic``)."""

    kind = 'dsc_classic'


def main(args=None):
    """Entry point ``dsc_classic_node``."""
    return run_node(DscClassicNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
