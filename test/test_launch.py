"""The bench launch file, checked statically (the launch packages cannot be installed here)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAUNCH = ROOT / 'launch' / 'scan_bench.launch.py'


def _constants(tree: ast.Module) -> dict[str, object]:
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


def _console_scripts() -> dict[str, str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    entries = ast.literal_eval(value)
                    return dict(e.replace(' ', '').split('=', 1) for e in entries)
    raise AssertionError('setup.py has no console_scripts')


def test_launch_file_parses_and_defines_the_entry_point():
    tree = ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in funcs
    imported = {alias.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                for alias in n.names}
    assert {'LaunchDescription', 'DeclareLaunchArgument', 'Node'} <= imported


def test_every_executable_is_a_console_script_of_this_package():
    consts = _constants(ast.parse(LAUNCH.read_text()))
    assert consts['PACKAGE'] == 'scan_ros'
    scripts = _console_scripts()
    executables = consts['EXECUTABLES']
    assert set(executables) >= {'tension_node', 'servo_node', 'camera_node', 'model_node',
                                'experiment_node'}
    for exe in executables:
        assert exe in scripts, f'{exe} is not a console_script in setup.py'
        module, func = scripts[exe].split(':')
        path = ROOT / (module.replace('.', '/') + '.py')
        assert path.exists(), f'{exe}: {path} does not exist'
        tree = ast.parse(path.read_text())
        assert func in {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}


def test_every_parameter_file_exists_and_is_installed():
    consts = _constants(ast.parse(LAUNCH.read_text()))
    for name in consts['PARAMETER_FILES']:
        assert (ROOT / 'config' / name).is_file(), f'config/{name} missing'
    # setup.py installs config/*.yaml and launch/*.launch.py into share/scan_ros
    setup = (ROOT / 'setup.py').read_text()
    assert "glob('config/*.yaml')" in setup and "glob('launch/*.launch.py')" in setup
    assert LAUNCH.name.endswith('.launch.py')


def test_launch_arguments_namespace_and_params_file():
    tree = ast.parse(LAUNCH.read_text())
    declared = [n.args[0].value for n in ast.walk(tree)
                if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'DeclareLaunchArgument'
                and n.args and isinstance(n.args[0], ast.Constant)]
    assert {'namespace', 'params_file'} <= set(declared)
    # every Node gets the namespace and the parameter file
    nodes = [n for n in ast.walk(tree)
             if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'Node']
    assert nodes
    for call in nodes:
        keywords = {k.arg for k in call.keywords}
        assert {'package', 'executable', 'namespace', 'parameters'} <= keywords


def test_parameter_file_sections_load_for_each_node():
    """The bench file's experiment_node section is valid and selects the bench rig."""
    from scan_ros.experiments.settings import load_experiment_settings
    consts = _constants(ast.parse(LAUNCH.read_text()))
    path = ROOT / 'config' / consts['PARAMETER_FILES'][0]
    exp, proto, settle = load_experiment_settings(path)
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


@pytest.mark.parametrize('name', ['real_rig.yaml', 'sim_rig.yaml'])
def test_every_node_section_of_the_rig_files_is_valid(name):
    """Each node the launch file (or bringup) starts accepts its section of the rig file."""
    from scan_ros.config import load_section
    from scan_ros.experiments.settings import load_experiment_settings
    from scan_ros.hardware.loadcell.config import TensionNodeConfig
    from scan_ros.nodes.bringup import load_bringup_config
    from scan_ros.nodes.camera_node import CameraNodeConfig
    from scan_ros.nodes.model_node import ModelNodeConfig
    from scan_ros.nodes.servo_node import ServoNodeConfig
    from scan_ros.nodes.shape_controller_node import ShapeControllerNodeConfig
    path = ROOT / 'config' / name
    classes = {'tension_node': TensionNodeConfig, 'servo_node': ServoNodeConfig,
               'camera_node': CameraNodeConfig, 'model_node': ModelNodeConfig,
               'shape_controller_node': ShapeControllerNodeConfig}
    consts = _constants(ast.parse(LAUNCH.read_text()))
    for node in consts['EXECUTABLES']:
        if node == 'experiment_node':
            load_experiment_settings(path)
        else:
            load_section(classes[node], path, node)
    assert load_bringup_config(path).rig == ('hardware' if name == 'real_rig.yaml' else 'sim')
