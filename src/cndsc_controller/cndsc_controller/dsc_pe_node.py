"""DSC-PE controller node: /plant/state + /reference -> /control + /controller/diagnostics."""

from cndsc_controller.controller_node import ControllerNode
from cndsc_runtime.node_support import run_node


class DscPeNode(ControllerNode):
    """The DSC-PE controller node (node name and frame_id ``dsc_pe``)."""

    kind = 'dsc_pe'


def main(args=None):
    """Entry point ``dsc_pe_node``."""
    return run_node(DscPeNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
