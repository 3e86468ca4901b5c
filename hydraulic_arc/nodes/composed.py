"""actuator_sim_node and controller_node composed in one process, spun by one executor.

``python -m hydraulic_arc demo --compose`` runs this instead of two processes. The nodes are
the same classes, each with its own arguments (``cli_args``: node-local parameters and
remappings), and they still talk over DDS topics: Fast DDS delivers between the two nodes
of one context inside the process, so a lock-step step needs no wake-up of another
process (only ``controller_state`` leaves the process, to whoever records it).

Usage::

    python -m hydraulic_arc.nodes.composed \\
        --sim-args '--ros-args --params-file config/actuator_sim.yaml -p mode:=lockstep' \\
        --controller-args '--ros-args --params-file config/controller.yaml'

Ctrl-C and SIGTERM publish the controller's 0 V, as in its own process.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from hydraulic_arc.nodes.actuator_sim_node import ActuatorSimNode
from hydraulic_arc.nodes.common import run_nodes
from hydraulic_arc.nodes.controller_node import ControllerNode, publish_zero_on_exit


def _node_args(text: str) -> list[str]:
    args = shlex.split(text)
    if args and args[0] != '--ros-args':
        args.insert(0, '--ros-args')
    return args


def main(argv: list[str] | None = None) -> int:
    """Run both nodes in one executor until Ctrl-C or SIGTERM."""
    parser = argparse.ArgumentParser(prog='composed', description=__doc__.split('\n\n')[0])
    parser.add_argument('--sim-args', default='', metavar='ARGS',
                        help="actuator_sim_node's ROS arguments, one shell-quoted string")
    parser.add_argument('--controller-args', default='', metavar='ARGS',
                        help="controller_node's ROS arguments, one shell-quoted string")
    options, rest = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    sim_args = _node_args(options.sim_args)
    controller_args = _node_args(options.controller_args)
    return run_nodes([(lambda: ActuatorSimNode(cli_args=sim_args), None),
                      (lambda: ControllerNode(cli_args=controller_args), publish_zero_on_exit)],
                     [sys.argv[0]] + rest)


if __name__ == '__main__':
    raise SystemExit(main())
