"""The Dockerfile stays true: what it copies exists, and its pins are the lock the suite ran
on for Python 3.12 + numpy 1.26 (platform py312-np1).

No container engine runs on the CI machines, so the image cannot be built here; these checks
keep the file consistent with the repository it builds.
"""

import configparser
import json
import os
import re
import shlex

import harness

DOCKERFILE = os.path.join(harness.REPO, 'Dockerfile')


def instructions():
    """(keyword, argument) pairs of the Dockerfile, continuation lines joined."""
    text = open(DOCKERFILE).read().replace('\\\n', ' ')
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith('#'):
            key, _, arg = line.partition(' ')
            out.append((key.upper(), arg.strip()))
    return out


# The image is Ubuntu 24.04's Python 3.12 with numpy 1.26: the py312-np1 test platform.
IMAGE_PLATFORM = 'py312-np1'


def test_base_image_is_official_ros_jazzy():
    froms = [arg for key, arg in instructions() if key == 'FROM']
    assert len(froms) == 1
    assert re.fullmatch(r'ros:jazzy(-[a-z-]+)?', froms[0]), froms[0]


def test_every_copy_source_exists():
    copies = [arg for key, arg in instructions() if key == 'COPY']
    assert copies, 'the Dockerfile copies nothing'
    for arg in copies:
        *sources, _dest = shlex.split(arg)
        for src in sources:
            assert os.path.exists(os.path.join(harness.REPO, src)), f'COPY source {src} missing'


def test_pip_installs_are_constrained_by_the_tested_lock():
    py, lock_path, _ = harness.platform(IMAGE_PLATFORM)
    assert py == '3.12'  # ros:jazzy is Ubuntu 24.04, whose Python is 3.12
    lock = os.path.basename(lock_path)
    copies = [shlex.split(arg) for key, arg in instructions() if key == 'COPY']
    assert any(lock in c[:-1] and c[-1] == '/ws/' for c in copies), f'{lock} is not copied'
    runs = [arg for key, arg in instructions() if key == 'RUN']
    pip_runs = [r for r in runs if 'pip3 install' in r or 'pip install' in r]
    assert pip_runs, 'no pip install in the Dockerfile'
    for run in pip_runs:
        for call in re.findall(r'pip3? install[^&;]*', run):
            # The lock itself, unedited, is the constraints file.
            assert re.search(rf'-c /ws/{re.escape(lock)}(\s|$)', call), (
                f'pip call not constrained by {lock}: {call}')
        # Ubuntu's numpy (apt) must be the numpy that the lock pins and the tests ran with.
        assert (f"sed -n 's/^numpy==//p' /ws/{lock}" in run
                and 'print(numpy.__version__)' in run), run
    assert 'python3-numpy' in ' '.join(runs)
    pins = dict(harness.requirements(lock_path))
    assert pins['numpy'].startswith('1.26.'), pins['numpy']  # Ubuntu 24.04's python3-numpy
    wanted = [ln.strip() for ln in open(os.path.join(harness.REPO, 'requirements.docker.in'))
              if ln.strip() and not ln.startswith('#')]
    assert wanted and 'numpy' not in wanted
    for name in wanted:
        assert re.fullmatch(r'[A-Za-z0-9_.-]+', name), f'{name}: versions belong in the lock'
        assert harness.normalised(name) in pins, f'{name} is not pinned in {lock}'


def test_default_command_is_a_real_ros2_run():
    cmd = [arg for key, arg in instructions() if key == 'CMD'][-1]
    argv = json.loads(cmd)  # exec (JSON-array) form
    assert argv[:2] == ['ros2', 'run']
    package, executable = argv[2], argv[3]
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(harness.REPO, 'src', package, 'setup.cfg'))
    assert cfg['install']['install_scripts'] == f'$base/lib/{package}'
    setup_py = open(os.path.join(harness.REPO, 'src', package, 'setup.py')).read()
    assert f"'{executable} = " in setup_py, f'{executable} is not a console script of {package}'
    if '--params-file' in argv:
        path = argv[argv.index('--params-file') + 1]
        assert path.startswith('/ws/')
        assert os.path.isfile(os.path.join(harness.REPO, path[len('/ws/'):])), path
