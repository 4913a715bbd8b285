"""The node graphs the launch files and ``bringup --processes`` start: one table.

Pure Python (no launch, no rclpy), so the launch files (launch/*.launch.py) and bringup
(:mod:`scan_ros.nodes.process_bringup`) read the same rows and a test can check that what
bringup runs is what a launch file runs.

* ``hardware`` (config/real_rig.yaml, launch/scan_bench.launch.py): the six bench nodes,
  each opening its real device.
* ``virtual_bench`` (config/virtual_bench.yaml, launch/scan_sim.launch.py): the same six
  nodes against the virtual bench, which sim_rig_node (``virtual_bench: true``) runs in its
  own process: the emulated servo bus and load-cell displays on ptys, the simulated camera
  on camera/image_raw, the XYZ stage on sim/tip_wrench.
* ``view`` (launch/scan_view.launch.py, bench only): robot_state_publisher turning
  model/joint_states into TF with the URDF, and RViz.

Safe-stop order (``bringup --processes`` on Ctrl-C/SIGTERM, :data:`STOP_ORDER`): servo_node
first, so torque goes off straight on the bus before anything else happens; then
experiment_node (aborts a run: setpoints 0, recording closed; servo_node is gone by then,
so it only logs that the release was not confirmed); then the other nodes; the virtual
bench last, so the emulated devices outlive every driver. Each stage waits for the one
before. ``ros2 launch`` signals every process at once; there servo_node's own shutdown
turns torque off and the virtual bench keeps its devices up until it has.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from scan_ros import names
from scan_ros.config import share_dir

PACKAGE = 'scan_ros'


@dataclass(frozen=True)
class NodeSpec:
    """One process of a graph."""

    name: str                      # node name, and its section in the parameter file
    executable: str                # console_script (lib/<package>/<executable>)
    package: str = PACKAGE
    module: str = ''               # its ``python -m`` module (scan_ros nodes, for bringup)
    params_file_parameter: str = ''   # a parameter set to the parameter file's own path
    remappings: tuple[tuple[str, str], ...] = ()


def _node(name: str, **kwargs) -> NodeSpec:
    return NodeSpec(name, name, module=f'scan_ros.nodes.{name}', **kwargs)


TENSION_NODE = _node('tension_node')
SERVO_NODE = _node('servo_node')
CAMERA_NODE = _node('camera_node')
MODEL_NODE = _node('model_node')
SHAPE_CONTROLLER_NODE = _node('shape_controller_node')
EXPERIMENT_NODE = _node('experiment_node')
# the virtual bench: sim_rig_node reads the sim and virtual_bench sections of its own file
VIRTUAL_BENCH_NODE = _node('sim_rig_node', params_file_parameter='config_file')

BENCH_NODES = (TENSION_NODE, SERVO_NODE, CAMERA_NODE, MODEL_NODE, SHAPE_CONTROLLER_NODE,
               EXPERIMENT_NODE)
NODE_NAMES = tuple(spec.name for spec in BENCH_NODES)

ROBOT_STATE_PUBLISHER = NodeSpec('robot_state_publisher', 'robot_state_publisher',
                                 package='robot_state_publisher',
                                 remappings=(('joint_states', names.MODEL_JOINT_STATES),))
RVIZ = NodeSpec('rviz2', 'rviz2', package='rviz2')
VIEW_NODES = (ROBOT_STATE_PUBLISHER, RVIZ)

GRAPHS = {
    'hardware': BENCH_NODES,
    'virtual_bench': (VIRTUAL_BENCH_NODE, *BENCH_NODES),   # the devices first
}
PARAMETER_FILES = {'hardware': 'real_rig.yaml', 'virtual_bench': 'virtual_bench.yaml'}

STOP_ORDER = (('servo_node',), ('experiment_node',),
              ('tension_node', 'camera_node', 'model_node', 'shape_controller_node'),
              ('sim_rig_node',))
STOP_TIMEOUT_S = {'experiment_node': 25.0}    # its safe stop and the recording's close
DEFAULT_STOP_TIMEOUT_S = 10.0

URDF_FILE = 'urdf/scan_manipulator.urdf'      # in share/scan_ros (or the source tree)
RVIZ_FILE = 'rviz/scan_view.rviz'


def graph(rig: str, nodes: Sequence[str] | None = None) -> tuple[NodeSpec, ...]:
    """The processes of ``rig`` in start order; ``nodes`` keeps only those bench nodes
    (bringup's ``nodes`` setting; the virtual bench always runs)."""
    if rig not in GRAPHS:
        raise ValueError(f'no process graph for rig {rig!r} ({", ".join(GRAPHS)})')
    keep = set(NODE_NAMES if nodes is None else nodes)
    return tuple(s for s in GRAPHS[rig] if s.name in keep or s.name not in NODE_NAMES)


def stop_stages(specs: Sequence[NodeSpec]) -> list[list[NodeSpec]]:
    """``specs`` grouped by :data:`STOP_ORDER`; nodes it does not name stop last."""
    by_name = {s.name: s for s in specs}
    stages = [[by_name[n] for n in stage if n in by_name] for stage in STOP_ORDER]
    named = {n for stage in STOP_ORDER for n in stage}
    stages.append([s for s in specs if s.name not in named])
    return [stage for stage in stages if stage]


def share_file(relative: str) -> Path:
    """A file shipped in share/scan_ros (the source tree when not installed)."""
    return share_dir() / relative
