"""The package is a standard ament_python package: package.xml, and a colcon build
whose install tree is what `ros2 run` and `ros2 launch` look for."""

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

import pneumrac_ros

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'pneumrac_ros'
EXECUTABLES = ('pneumrac', 'plant_sim', 'force_controller', 'mrac_controller',
               'reference_generator', 'bag_recorder', 'bag_player', 'hardware_bridge')
EXEC_DEPENDS = ('rclpy', 'std_msgs', 'std_srvs', 'rcl_interfaces', 'rosgraph_msgs',
                'builtin_interfaces', 'diagnostic_msgs', 'python3-numpy', 'python3-yaml',
                'python3-matplotlib')
COLCON_TIMEOUT_S = 110      # the whole test stays under 2 minutes


def _package_xml():
    return ET.parse(os.path.join(REPO, 'package.xml')).getroot()


def _setup_py_console_scripts():
    """Console script names of setup.py, read without running it."""
    tree = ast.parse(open(os.path.join(REPO, 'setup.py'), encoding='utf-8').read())
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 \
                and isinstance(node.targets[0], ast.Name) and node.targets[0].id == 'NODES':
            names['nodes'] = ast.literal_eval(node.value)
    return names['nodes']


def test_package_xml_is_format_3_with_the_required_dependencies():
    root = _package_xml()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('version') == pneumrac_ros.__version__ == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('description').strip()
    maintainer = root.find('maintainer')
    assert maintainer is not None and maintainer.get('email') and maintainer.text.strip()
    exec_depends = {e.text for e in root.findall('exec_depend')}
    assert set(EXEC_DEPENDS) <= exec_depends, set(EXEC_DEPENDS) - exec_depends
    assert 'python3-pytest' in {e.text for e in root.findall('test_depend')}
    assert root.findtext('export/build_type') == 'ament_python'


def test_package_xml_parses_with_catkin_pkg():
    catkin_pkg = pytest.importorskip('catkin_pkg.package', reason='catkin_pkg comes with colcon')
    pkg = catkin_pkg.parse_package(os.path.join(REPO, 'package.xml'))
    pkg.validate()
    assert pkg.package_format == 3 and pkg.name == PACKAGE
    assert pkg.get_build_type() == 'ament_python'


def test_setup_py_declares_every_node_executable():
    assert ('pneumrac', *_setup_py_console_scripts()) == EXECUTABLES


def _copy_repo(dest):
    ignore = shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', '__pycache__',
                                    '*.egg-info', '.pytest_cache', '*.pyc', '*.bag', '*.mcap')
    shutil.copytree(REPO, dest, ignore=ignore, symlinks=True)
    # Files other people write; stand-ins in this copy only, until they exist.
    placeholders = {
        'config/paper.yaml': '# placeholder\n',
        'launch/sim.launch.py': '# placeholder\n',
    }
    for rel, text in placeholders.items():
        path = os.path.join(dest, rel)
        if not os.path.exists(path):
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, 'w', encoding='utf-8') as f:
                f.write(text)


@pytest.mark.slow
def test_colcon_build_installs_an_ament_python_package(tmp_path):
    pytest.importorskip('colcon_core', reason='scripts/setup-venv installs colcon-common-extensions')
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    if not os.access(colcon, os.X_OK):
        colcon = shutil.which('colcon')
    assert colcon, 'colcon_core is importable but the colcon command is missing'

    src = tmp_path / 'src' / PACKAGE
    _copy_repo(src)
    install = tmp_path / 'install'
    env = dict(os.environ, COLCON_HOME=str(tmp_path / 'colcon_home'), PYTHONDONTWRITEBYTECODE='1')
    env.pop('COLCON_PREFIX_PATH', None)
    cmd = [colcon, '--log-base', str(tmp_path / 'log'), 'build',
           '--base-paths', str(tmp_path / 'src'),
           '--build-base', str(tmp_path / 'build'),
           '--install-base', str(install),
           '--event-handlers', 'console_cohesion+', 'status-', 'summary+']
    proc = subprocess.run(cmd, cwd=str(tmp_path), env=env, capture_output=True, text=True,
                          timeout=COLCON_TIMEOUT_S)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output
    assert 'Finished <<< pneumrac_ros' in output, output

    prefix = install / PACKAGE      # colcon's default isolated layout
    assert (prefix / 'share/ament_index/resource_index/packages' / PACKAGE).is_file()
    share = prefix / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    assert (share / 'config/paper.yaml').is_file()
    assert (share / 'launch/sim.launch.py').is_file()
    for exe in EXECUTABLES:
        path = prefix / 'lib' / PACKAGE / exe
        assert path.is_file() and os.access(path, os.X_OK), f'{path} missing'
    for pattern in ('config/*.yaml', 'config/scenarios/*.yaml', 'launch/*.launch.py'):
        for path in src.glob(pattern):
            rel = path.relative_to(src)
            assert (share / rel).is_file(), f'{rel} not installed'

    site = list(prefix.glob('lib/python3*/site-packages'))
    assert len(site) == 1, site
    assert (site[0] / PACKAGE / 'nodes' / 'common.py').is_file()
    assert (site[0] / PACKAGE / 'core' / 'params.py').is_file()
    assert not (site[0] / 'test').exists(), 'the tests must not be installed as a package'
