"""A node container: several cndsc nodes in one process, ROS 2 component-container style.

``python -m cndsc_runtime.container --node MODULE:CLASS [--ros-args ...] --node ...``
builds each node with its own arguments (``Node(cli_args=..., use_global_arguments=False)``:
its own params files, remaps, ``use_sim_time``), spins them all on one executor and stops
them as :func:`cndsc_runtime.process.run_nodes` does: SIGINT / SIGTERM end the spin
between callbacks, every node's readers acknowledge, the nodes close in the order given (a
recorder given last drains what the others published, then closes its bag). Topics and QoS
are the nodes' own; between nodes of one process Fast DDS delivers without a transport.
Every node reports its own ``CNDSC`` status lines, each carrying its role.

Exit codes as a single node's: 0 after a stop, 2 for bad arguments or a bad parameter (one
line), 1 for a fault; the line names the node's class and a 'failed' event its name.
"""

import importlib
import sys

__all__ = ['ContainerError', 'parse_nodes', 'load_class', 'main']

#: Starts each node's group on the command line.
NODE_FLAG = '--node'


class ContainerError(ValueError):
    """A bad container command line."""


def parse_nodes(argv):
    """Split ``--node SPEC ARGS... --node SPEC ARGS...`` into ``[(SPEC, [ARGS...]), ...]``.

    ARGS are the node's own ROS arguments (``--ros-args ...``), possibly none. Raises
    ContainerError for no node, arguments before the first ``--node``, or a missing
    ``MODULE:CLASS``.
    """
    if not argv:
        raise ContainerError(f'{NODE_FLAG}: give at least one node (MODULE:CLASS [--ros-args '
                             '...])')
    if argv[0] != NODE_FLAG:
        raise ContainerError(f'{argv[0]}: every node starts with {NODE_FLAG} MODULE:CLASS')
    groups = []
    for item in argv:
        if item == NODE_FLAG:
            groups.append([])
        else:
            groups[-1].append(item)
    nodes = []
    for group in groups:
        if not group or group[0].count(':') != 1 or group[0].startswith(('-', ':')) \
                or group[0].endswith(':'):
            raise ContainerError(f'{NODE_FLAG}: expected MODULE:CLASS, got '
                                 f'{group[0] if group else "nothing"!r}')
        nodes.append((group[0], group[1:]))
    return nodes


def load_class(spec):
    """The class of ``MODULE:CLASS`` (ContainerError if it cannot be imported)."""
    module_name, class_name = spec.split(':')
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ContainerError(f'{NODE_FLAG}: {spec}: {error}') from None
    node_class = getattr(module, class_name, None)
    if not isinstance(node_class, type):
        raise ContainerError(f'{NODE_FLAG}: {spec}: no class {class_name} in {module_name}')
    return node_class


def main(argv=None):
    """Entry point ``cndsc_container``: build, spin and stop the nodes (never returns once
    they are built; the process exits)."""
    try:
        nodes = [(load_class(spec), {'cli_args': args, 'use_global_arguments': False})
                 for spec, args in parse_nodes(sys.argv[1:] if argv is None else argv)]
    except ContainerError as error:
        print(f'cndsc_container: {error}', file=sys.stderr, flush=True)
        return 2
    from cndsc_runtime.process import run_nodes  # rclpy: only once the line is good
    return run_nodes(nodes, [sys.argv[0]])  # no process-wide --ros-args: each node's own


if __name__ == '__main__':
    raise SystemExit(main())
