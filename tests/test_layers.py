"""The package layout: imports point only down the layers, never across, and the cores are ROS-free.

Read from the source (``ast``), not by importing it, so a wrong import fails here even when no
other test reaches it.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure

ROOT = Path(__file__).resolve().parents[1]

# Lower layers first; a package may import its own modules and any package of a lower layer.
LAYERS: dict[str, int] = {
    'ehs_interfaces': 0,   # messages and services
    'ehs_device': 0,       # the I/O box's side of the protocol, C99 (no Python; ctypes loads it)
    'ehs_common': 1,       # parameter records, topics, reduced model, outcomes, ROS shell helpers
    'ehs_controller': 2,   # the control law and its node
    'ehs_observer': 2,     # the state sources and their node
    'ehs_rig': 2,          # supervisor, driver interface, UDP protocol, rig node base, bridge
    'ehs_plant_sim': 3,    # the simulated plant (a rig node with a simulator for a driver)
    'ehs_episodes': 4,     # graph bring-up, episode runner, recorder, bags, the twin
    'ehs_pso_tuner': 5,    # optimisers, sessions, evaluators
    'ehs_identification': 5,  # fitting the plant to recordings, excitations, stand-in rigs
    'ehs_app': 6,          # the CLI and the workflows: report, reproduce, replay, drills
}

# The modules that import no ROS package at their top level (the CLI's commands start ROS
# inside their functions): no rclpy, directly or through the ehs modules they import; and
# every one of them strict under mypy (mypy.ini, checked by tests/test_lint.py).
ROS_FREE = [
    'ehs_app',
    'ehs_app.cli',
    'ehs_app.cli.__main__',
    'ehs_app.cli.bag',
    'ehs_app.cli.commission',
    'ehs_app.cli.common',
    'ehs_app.cli.episode',
    'ehs_app.cli.excite',
    'ehs_app.cli.identify',
    'ehs_app.cli.params',
    'ehs_app.cli.reestimate',
    'ehs_app.cli.replay',
    'ehs_app.cli.report',
    'ehs_app.cli.reproduce',
    'ehs_app.cli.rig',
    'ehs_app.cli.ros',
    'ehs_app.cli.run',
    'ehs_app.cli.score',
    'ehs_app.cli.study',
    'ehs_app.cli.tune',
    'ehs_app.cli.up',
    'ehs_app.cli.view',
    'ehs_app.commission',
    'ehs_app.commission_report',
    'ehs_app.commission_settings',
    'ehs_app.compile_cache',
    'ehs_app.report',
    'ehs_app.reproduce',
    'ehs_app.study',
    'ehs_common',
    'ehs_common.compiled',
    'ehs_common.metrics',
    'ehs_common.model',
    'ehs_common.outcomes',
    'ehs_common.parameter_files',
    'ehs_common.parameters',
    'ehs_common.rt_os',
    'ehs_common.scheduling',
    'ehs_common.topics',
    'ehs_controller',
    'ehs_controller.backstepping',
    'ehs_controller.command_step',
    'ehs_controller.options',
    'ehs_controller.reference',
    'ehs_episodes',
    'ehs_episodes.bag_info',
    'ehs_episodes.bag_io',
    'ehs_episodes.dds_shm',
    'ehs_episodes.episode',
    'ehs_episodes.forked',
    'ehs_episodes.graph_options',
    'ehs_episodes.node_parameters',
    'ehs_episodes.plots',
    'ehs_episodes.rt_bridge',
    'ehs_episodes.rt_loop',
    'ehs_episodes.twin',
    'ehs_episodes.twin_bag',
    'ehs_episodes.twin_batch',
    'ehs_episodes.twin_checks',
    'ehs_identification',
    'ehs_identification.errors',
    'ehs_identification.excitation',
    'ehs_identification.fit',
    'ehs_identification.free_parameters',
    'ehs_identification.parameter_out',
    'ehs_identification.plots',
    'ehs_identification.recordings',
    'ehs_identification.run',
    'ehs_identification.stand_in',
    'ehs_observer',
    'ehs_observer.discretise',
    'ehs_observer.differentiator',
    'ehs_observer.eso',
    'ehs_observer.kalman',
    'ehs_observer.measured',
    'ehs_observer.options',
    'ehs_observer.sources',
    'ehs_observer.state_step',
    'ehs_plant_sim',
    'ehs_plant_sim.c_device',
    'ehs_plant_sim.device_main',
    'ehs_plant_sim.dynamics',
    'ehs_plant_sim.elementary',
    'ehs_plant_sim.options',
    'ehs_plant_sim.paced_device',
    'ehs_plant_sim.plant_file',
    'ehs_plant_sim.rig_effects',
    'ehs_plant_sim.sim_device',
    'ehs_plant_sim.simulator',
    'ehs_pso_tuner',
    'ehs_pso_tuner.distributed',
    'ehs_pso_tuner.optimizers',
    'ehs_pso_tuner.pso',
    'ehs_pso_tuner.robust',
    'ehs_pso_tuner.screening',
    'ehs_pso_tuner.session',
    'ehs_pso_tuner.session_bag',
    'ehs_pso_tuner.session_check',
    'ehs_pso_tuner.session_log',
    'ehs_pso_tuner.session_settings',
    'ehs_rig',
    'ehs_rig.options',
    'ehs_rig.rig_check',
    'ehs_rig.rig_driver',
    'ehs_rig.rig_file',
    'ehs_rig.rig_protocol',
    'ehs_rig.safety',
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.glob('ehs_*/ehs_*/**/*.py')):
        pkg_dir = path.relative_to(ROOT).parts[1]
        rel = path.relative_to(ROOT / path.relative_to(ROOT).parts[0]).with_suffix('')
        parts = list(rel.parts)
        if parts[-1] == '__init__':
            parts.pop()
        assert parts[0] == pkg_dir
        out['.'.join(parts)] = path
    return out


def _imports(module: str, path: Path, top_level_only: bool = False) -> set[str]:
    """Absolute names of the modules ``module`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                name = '.'.join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ''
            found.add(name)
            found.update(f'{name}.{a.name}' for a in node.names)
    return found


MODULES = _modules()


def test_every_package_has_a_layer() -> None:
    packages = {p.name for p in ROOT.glob('ehs_*') if (p / 'package.xml').exists()}
    assert packages == set(LAYERS), 'give every package a layer in LAYERS (and the README)'


@pytest.mark.parametrize('module', sorted(MODULES))
def test_imports_point_down_the_layers(module: str) -> None:
    own = module.split('.')[0]
    wrong = sorted({
        name for name in _imports(module, MODULES[module])
        if (pkg := name.split('.')[0]) in LAYERS and pkg != own
        and LAYERS[pkg] >= LAYERS[own]})
    assert not wrong, (f'{module} (layer {LAYERS[own]}) imports {wrong}: up or across the '
                       f'layers {LAYERS}')


@pytest.mark.parametrize('package', sorted(p for p in LAYERS if p != 'ehs_interfaces'))
def test_package_xml_declares_what_the_code_imports(package: str) -> None:
    xml = (ROOT / package / 'package.xml').read_text()
    declared = set(re.findall(r'<exec_depend>(ehs_\w+)</exec_depend>', xml))
    used = {name.split('.')[0] for module, path in MODULES.items()
            if module.split('.')[0] == package for name in _imports(module, path)}
    missing = sorted((used & set(LAYERS)) - declared - {package})
    assert not missing, f'{package}/package.xml lacks exec_depend on {missing}'


ROS_PACKAGES = ('rclpy', 'ehs_interfaces', 'rcl_interfaces', 'std_msgs', 'std_srvs',
                'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'ament_index_python')


def _ros_import(module: str) -> tuple[str, str] | None:
    """(our module, the ROS name it imports) of the first top-level import of a ROS package
    that ``module`` makes, itself or through the ehs modules it imports; None if it makes none."""
    seen, todo = set(), [module]
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        for name in _imports(current, MODULES[current], top_level_only=True):
            if name.split('.')[0] in ROS_PACKAGES:
                return current, name
            todo.extend(n for n in (name, name.rpartition('.')[0]) if n in MODULES)
    return None


@pytest.mark.parametrize('module', ROS_FREE)
def test_the_cores_import_no_rclpy(module: str) -> None:
    assert module in MODULES, f'{module} is gone: update ROS_FREE'
    found = _ros_import(module)
    assert found is None, f'{module} imports {found[1]} through {found[0]}'


def test_every_ros_free_module_is_listed() -> None:
    """ROS_FREE holds every module that is (so mypy.ini's strict list does too)."""
    unlisted = sorted(m for m in MODULES if m not in ROS_FREE and _ros_import(m) is None)
    assert not unlisted, f'add to ROS_FREE (and so to mypy strict): {unlisted}'


def test_the_layer_test_catches_an_upward_import(tmp_path: Path) -> None:
    """The checker itself: an import of the CLI from the controller is found."""
    bad = tmp_path / 'x.py'
    bad.write_text('from ehs_app.cli import main\nfrom .backstepping import Gains\n')
    names = _imports('ehs_controller.x', bad)
    assert 'ehs_app.cli' in names and 'ehs_controller.backstepping' in names


# Names from before the layout change: their aliases are gone (one name per executable).
OLD_EXECUTABLES = [
    ('ehs_plant_sim', 'rig_bridge'), ('ehs_pso_tuner', 'recorder'),
    ('ehs_pso_tuner', 'composed_graph'), ('ehs_pso_tuner', 'loop_graph'),
    ('ehs_pso_tuner', 'sim_loop'), ('ehs_pso_tuner', 'bridge_loop')]


def _documented_executables() -> set[tuple[str, str]]:
    text = '\n'.join(p.read_text() for p in [ROOT / 'README.md', *ROOT.glob('docs/*.md')])
    found = set(re.findall(r'ros2 run (ehs_\w+) (\w+)', text))
    found |= set(re.findall(r'\(`(ehs_\w+)/(\w+)`', text))  # the README's node table
    return found


def _declared_executables() -> set[tuple[str, str]]:
    """(package, executable) of every console script the packages' setup.py declare."""
    out = set()
    for setup_py in ROOT.glob('ehs_*/setup.py'):
        for name in re.findall(r"'(\w+) = [\w.]+:\w+'", setup_py.read_text()):
            out.add((setup_py.parent.name, name))
    return out


def test_every_documented_executable_is_installed_and_no_alias_is_declared() -> None:
    wanted = _documented_executables()
    assert len(wanted) >= 7  # the README node table and its ros2 run lines were found
    missing = sorted(f'{pkg}/{exe}' for pkg, exe in wanted
                     if not (ROOT / 'install' / pkg / 'lib' / pkg / exe).is_file())
    assert not missing, f'not installed (ros2 run would fail): {missing}'
    declared = _declared_executables()
    assert wanted <= declared, sorted(wanted - declared)
    aliases = sorted(set(OLD_EXECUTABLES) & declared)
    assert not aliases, f'old names still declared: {aliases}'
