"""The launch files, run against stand-ins for the launch packages (which cannot be installed
here) and checked against the node table and against what ``bringup --processes`` runs."""

from __future__ import annotations

import ast
import importlib.util
import os
import sys
import types
from pathlib import Path

import pytest
import yaml

from scan_ros import graph, names
from scan_ros.nodes.process_bringup import node_command, resolve

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = ROOT / 'launch'
GRAPH_LAUNCHES = {'scan_bench.launch.py': 'hardware', 'scan_sim.launch.py': 'virtual_bench'}


# --- stand-ins that record what a launch file builds ---------------------------------------
class _Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class LaunchDescription(_Recorded):
    @property
    def entities(self) -> list:
        return list(self.args[0])


class DeclareLaunchArgument(_Recorded):
    @property
    def name(self) -> str:
        return self.args[0]


class Shutdown(_Recorded):
    pass


class LaunchConfiguration(_Recorded):
    pass


class PathJoinSubstitution(_Recorded):
    pass


class FindPackageShare(_Recorded):
    pass


class Node(_Recorded):
    pass


def _fake_launch_modules() -> dict[str, types.ModuleType]:
    modules = {}
    for name, members in {
            'launch': {'LaunchDescription': LaunchDescription},
            'launch.actions': {'DeclareLaunchArgument': DeclareLaunchArgument,
                               'Shutdown': Shutdown},
            'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration,
                                     'PathJoinSubstitution': PathJoinSubstitution},
            'launch_ros': {},
            'launch_ros.actions': {'Node': Node},
            'launch_ros.substitutions': {'FindPackageShare': FindPackageShare}}.items():
        module = types.ModuleType(name)
        module.__path__ = []
        module.__dict__.update(members)
        modules[name] = module
    return modules


def load_launch(name: str, monkeypatch) -> LaunchDescription:
    for module_name, module in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, module_name, module)
    monkeypatch.delitem(sys.modules, 'scan_ros.graph_launch', raising=False)
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'), LAUNCH / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    monkeypatch.delitem(sys.modules, 'scan_ros.graph_launch', raising=False)
    return description


class Resolver:
    """Evaluates the recorded substitutions like ros2 launch would (share = source tree)."""

    def __init__(self, description: LaunchDescription, **arguments: str) -> None:
        self.declared = {e.name: e for e in description.entities
                         if isinstance(e, DeclareLaunchArgument)}
        self.arguments = arguments

    def __call__(self, value):
        if isinstance(value, LaunchConfiguration):
            name = value.args[0]
            if name in self.arguments:
                return self.arguments[name]
            return self(self.declared[name].kwargs['default_value'])
        if isinstance(value, PathJoinSubstitution):
            return os.path.join(*(self(part) for part in value.args[0]))
        if isinstance(value, FindPackageShare):
            assert value.args[0] == graph.PACKAGE
            return str(ROOT)
        if isinstance(value, list):
            return [self(v) for v in value]
        if isinstance(value, dict):
            return {k: self(v) for k, v in value.items()}
        return value


def _console_scripts() -> dict[str, str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = ast.literal_eval(value)
                    return dict(e.replace(' ', '').split('=', 1) for e in entries)
    raise AssertionError('setup.py has no console_scripts')


def _nodes(description: LaunchDescription) -> list[Node]:
    return [e for e in description.entities if isinstance(e, Node)]


# --- what each side runs, in one comparable form ---------------------------------------------
def _launched(description: LaunchDescription, **arguments: str) -> list[dict]:
    resolve_value = Resolver(description, **arguments)
    scripts = _console_scripts()
    out = []
    for node in _nodes(description):
        kw = node.kwargs
        files = [p for p in resolve_value(kw['parameters']) if isinstance(p, str)]
        extra = {}
        for p in resolve_value(kw['parameters']):
            if isinstance(p, dict):
                extra.update({k: str(v) for k, v in p.items()})
        out.append({'name': kw['name'], 'module': scripts[kw['executable']].split(':')[0],
                    'namespace': '/' + resolve_value(kw['namespace']), 'params_files': files,
                    'parameters': extra, 'remappings': list(kw.get('remappings', []))})
    return out


def _bringup(rig: str, params_file: str, namespace: str = 'scan') -> list[dict]:
    out = []
    for spec in graph.graph(rig):
        cmd = node_command(spec, params_file, namespace)
        assert cmd[:2] == [sys.executable, '-m']
        ros = cmd[cmd.index('--ros-args') + 1:]
        pairs = list(zip(ros[::2], ros[1::2], strict=True))
        remaps = [v for k, v in pairs if k == '-r']
        out.append({'name': spec.name, 'module': cmd[2],
                    'namespace': next(v.split(':=')[1] for v in remaps if v.startswith('__ns')),
                    'params_files': [v for k, v in pairs if k == '--params-file'],
                    'parameters': dict(v.split(':=', 1) for k, v in pairs if k == '-p'),
                    'remappings': [tuple(v.split(':=')) for v in remaps
                                   if not v.startswith('__')]})
    return out


# --- the tests --------------------------------------------------------------------------------
@pytest.mark.parametrize('launch_file,rig', GRAPH_LAUNCHES.items())
def test_launch_file_runs_the_same_graph_as_bringup_processes(launch_file, rig, monkeypatch):
    description = load_launch(launch_file, monkeypatch)
    default = str(ROOT / 'config' / graph.PARAMETER_FILES[rig])
    launched = _launched(description)
    assert launched == _bringup(rig, default)
    assert [n['name'] for n in launched] == [s.name for s in graph.GRAPHS[rig]]
    # with other arguments too
    other = _launched(description, namespace='scan2', params_file='/rigs/mine.yaml')
    assert other == _bringup(rig, '/rigs/mine.yaml', 'scan2')
    # bringup --processes reads the same default file for the virtual bench
    if rig == 'virtual_bench':
        path, specs = resolve(None)
        assert path == default and specs == graph.GRAPHS[rig]


@pytest.mark.parametrize('launch_file', GRAPH_LAUNCHES)
def test_every_node_logs_to_screen_and_ends_the_launch_when_it_exits(launch_file, monkeypatch):
    description = load_launch(launch_file, monkeypatch)
    declared = {e.name for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    assert declared == {'namespace', 'params_file', 'log_level'}
    for node in _nodes(description):
        assert node.kwargs['output'] == 'screen'
        assert isinstance(node.kwargs['on_exit'], Shutdown)
        assert Resolver(description)(node.kwargs['arguments']) == \
            ['--ros-args', '--log-level', 'info']


def test_every_table_executable_is_a_console_script_with_a_main():
    scripts = _console_scripts()
    for spec in {s for specs in graph.GRAPHS.values() for s in specs}:
        assert spec.package == graph.PACKAGE
        module, func = scripts[spec.executable].split(':')
        assert module == spec.module, spec
        source = (ROOT / (module.replace('.', '/') + '.py')).read_text()
        tree = ast.parse(source)
        assert func in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert "if __name__ == '__main__':" in source   # python -m runs it as bringup does


def test_view_launch_publishes_the_urdf_and_opens_rviz(monkeypatch):
    description = load_launch('scan_view.launch.py', monkeypatch)
    rsp, rviz = _nodes(description)
    assert (rsp.kwargs['package'], rsp.kwargs['executable']) == ('robot_state_publisher',) * 2
    assert rsp.kwargs['parameters'] == [
        {'robot_description': (ROOT / graph.URDF_FILE).read_text()}]
    assert rsp.kwargs['remappings'] == [('joint_states', names.MODEL_JOINT_STATES)]
    assert Resolver(description)(rsp.kwargs['namespace']) == names.DEFAULT_NAMESPACE
    assert rviz.kwargs['package'] == 'rviz2'
    flag, path = rviz.kwargs['arguments']
    assert flag == '-d' and Path(path) == ROOT / graph.RVIZ_FILE and Path(path).is_file()


def test_rviz_configuration_shows_the_model_over_the_tracked_shape():
    config = yaml.safe_load((ROOT / graph.RVIZ_FILE).read_text())
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == names.BASE_FRAME
    displays = {d['Name']: d for d in manager['Displays']}
    classes = {d['Class'] for d in displays.values()}
    assert {'rviz_default_plugins/RobotModel', 'rviz_default_plugins/TF',
            'rviz_default_plugins/Path', 'rviz_default_plugins/PointStamped'} <= classes
    ns = '/' + names.DEFAULT_NAMESPACE + '/'
    topics = {d['Topic']['Value']: d['Topic'] for d in displays.values() if 'Topic' in d}
    robot = next(d for d in displays.values() if d['Class'].endswith('RobotModel'))
    assert robot['Description Source'] == 'Topic'
    assert robot['Description Topic']['Value'] == ns + 'robot_description'
    assert robot['Description Topic']['Durability Policy'] == 'Transient Local'
    # sensor streams are best effort, the model's outputs reliable (docs/interfaces.md QoS)
    for topic, reliability in ((names.CAMERA_BACKBONE, 'Best Effort'),
                               (names.CAMERA_TIP, 'Best Effort'),
                               (names.MODEL_PATH, 'Reliable'), (names.MODEL_TIP, 'Reliable')):
        assert topics[ns + topic]['Reliability Policy'] == reliability, topic


def test_every_shared_file_exists_and_is_installed():
    setup = (ROOT / 'setup.py').read_text()
    for pattern in ("glob('config/*.yaml')", "glob('launch/*.launch.py')",
                    "glob('urdf/*.urdf')", "glob('rviz/*.rviz')"):
        assert pattern in setup, pattern
    for name in graph.PARAMETER_FILES.values():
        assert (ROOT / 'config' / name).is_file()
    for relative in (graph.URDF_FILE, graph.RVIZ_FILE):
        assert (ROOT / relative).is_file()
    for name in (*GRAPH_LAUNCHES, 'scan_view.launch.py'):
        assert (LAUNCH / name).is_file()


def test_stop_order_names_every_node_once_servo_first_devices_last():
    order = [n for stage in graph.STOP_ORDER for n in stage]
    assert sorted(order) == sorted(s.name for s in graph.GRAPHS['virtual_bench'])
    stages = graph.stop_stages(graph.GRAPHS['virtual_bench'])
    assert [s.name for s in stages[0]] == ['servo_node']
    assert [s.name for s in stages[-1]] == ['sim_rig_node']
    assert [s.name for s in graph.stop_stages(graph.GRAPHS['hardware'])[-1]] == \
        ['tension_node', 'camera_node', 'model_node', 'shape_controller_node']


def test_parameter_file_sections_load_for_each_node():
    """The bench file's experiment_node section is valid and selects the bench rig."""
    from scan_ros.experiments.settings import load_experiment_settings
    exp, proto, settle = load_experiment_settings(ROOT / 'config' / 'real_rig.yaml')
    assert exp.rig == 'bench'
    assert proto.protocol in ('free_bending', 'stiffness')
    assert settle.settle_timeout_s > settle.settle_window_s


def test_every_experiment_and_bringup_parameter_is_documented():
    from scan_ros.config import field_info
    from scan_ros.experiments.protocols import ProtocolConfig
    from scan_ros.experiments.runner import SettleConfig
    from scan_ros.experiments.settings import ExperimentConfig
    from scan_ros.nodes.bringup import BringupConfig
    docs = (ROOT / 'docs' / 'interfaces.md').read_text()
    section = docs[docs.index('### experiment_node'):]
    for cls in (ExperimentConfig, ProtocolConfig, SettleConfig, BringupConfig):
        for f, _ in field_info(cls):
            assert f'| `{f.name}` |' in section, f'{cls.__name__}.{f.name} not in docs'


@pytest.mark.parametrize('name,rig', [('real_rig.yaml', 'hardware'), ('sim_rig.yaml', 'sim'),
                                      ('virtual_bench.yaml', 'virtual_bench')])
def test_every_node_section_of_the_rig_files_is_valid(name, rig):
    """Each node the launch files (or bringup) start accepts its section of the rig file."""
    from scan_ros.config import load_section
    from scan_ros.experiments.settings import load_experiment_settings
    from scan_ros.hardware.loadcell.config import TensionNodeConfig
    from scan_ros.hardware.sim.config import load_sim_config
    from scan_ros.hardware.sim.virtual_bench import VirtualBenchConfig
    from scan_ros.nodes.bringup import load_bringup_config
    from scan_ros.nodes.camera_node import CameraNodeConfig
    from scan_ros.nodes.model_node import ModelNodeConfig
    from scan_ros.nodes.servo_node import ServoNodeConfig
    from scan_ros.nodes.shape_controller_node import ShapeControllerNodeConfig
    from scan_ros.nodes.sim_rig_node import SimRigNodeConfig
    path = ROOT / 'config' / name
    classes = {'tension_node': TensionNodeConfig, 'servo_node': ServoNodeConfig,
               'camera_node': CameraNodeConfig, 'model_node': ModelNodeConfig,
               'shape_controller_node': ShapeControllerNodeConfig,
               'sim_rig_node': SimRigNodeConfig}
    for node in graph.NODE_NAMES + ('sim_rig_node',):
        if node == 'experiment_node':
            load_experiment_settings(path)
        else:
            load_section(classes[node], path, node)
    assert load_bringup_config(path).rig == rig
    if rig == 'virtual_bench':
        load_sim_config(path)
        bench = load_section(VirtualBenchConfig, path, 'virtual_bench')
        servo = load_section(ServoNodeConfig, path, 'servo_node')
        tension = load_section(TensionNodeConfig, path, 'tension_node')
        camera = load_section(CameraNodeConfig, path, 'camera_node')
        # the drivers open the bench's links, camera_node reads the bench's calibration
        assert servo.backend == 'dynamixel' and tension.backend == 'serial'
        assert servo.port == f'{bench.link_dir}/servo_bus'
        assert tension.ports == [f'{bench.link_dir}/{c}' for c in names.CABLE_NAMES]
        assert camera.source == 'topic'
        assert camera.calibration_file == f'{bench.link_dir}/camera_calibration.yaml'
        assert (camera.width, camera.height) == (bench.camera_width, bench.camera_height)
        assert camera.marker_color == bench.camera_marker_color
        assert not os.path.isabs(bench.link_dir)      # no machine's path in the repository
        assert load_section(SimRigNodeConfig, path, 'sim_rig_node').virtual_bench


def test_the_virtual_bench_simulates_the_same_world_as_the_in_process_rig():
    def world(name: str) -> dict:
        return yaml.safe_load((ROOT / 'config' / name).read_text())['sim']
    assert world('virtual_bench.yaml') == world('sim_rig.yaml')
