"""Tier 1: the one registry of command-source kinds (belt_core.kinds) and what derives from it."""

import math

from belt_bringup import launch_plan
from belt_core import controllers
from belt_core import kinds
from belt_core import topics
from belt_core.controller import ControlResult
from belt_core.params import PAPER_PLANT
import numpy as np
import pytest


@pytest.mark.parametrize('kind', kinds.ALL)
def test_every_kind_builds_from_its_core_and_computes(kind):
    """Core module, class and presets table of each entry: a recipe builds a controller."""
    preset = controllers.presets(kind)[0]
    params = controllers.make_params(kind, preset, PAPER_PLANT)
    ctrl = controllers.Recipe(kind, preset, PAPER_PLANT, params.as_dict(), 0.0,
                              params.ts).build()
    ctrl.reset(0.0)
    res = ctrl.compute(3.0, np.array([0.1, 0.0]), 0.0)
    assert isinstance(res, ControlResult) and math.isfinite(res.u)
    assert abs(res.u) <= PAPER_PLANT.u_max


def test_the_lists_derive_from_the_registry():
    assert kinds.ALL == ('mpc', 'smc', 'excite')
    assert controllers.CONTROLLER_KINDS == topics.CONTROLLERS == kinds.FEEDBACK == ('mpc', 'smc')
    assert topics.COMMAND_SOURCES == kinds.ALL and topics.EXCITATION in kinds.KINDS
    assert (topics.MPC_NODE, topics.SMC_NODE, topics.EXCITE_NODE) == tuple(
        k.node for k in kinds.KINDS.values())
    assert kinds.DEFAULT_HOSTED == kinds.FEEDBACK
    # the dotted names stay strings here: resolving one is node_class()'s job (tier 2)
    assert all(':' in k.node_class and k.node_class.split('.')[0] == k.package
               for k in kinds.KINDS.values())
    with pytest.raises(ValueError, match='must be one of'):
        kinds.get('pid')


def test_parse_sources():
    assert kinds.parse_sources('') == ('mpc', 'smc')
    assert kinds.parse_sources('excite, mpc') == ('mpc', 'excite')  # registry order
    with pytest.raises(ValueError, match="'pid'.*mpc, smc, excite"):
        kinds.parse_sources('mpc,pid')


def _values(**given):
    out = {name: '' for name in launch_plan.ARGUMENT_NAMES}
    out.update(params_file='p.yaml', record='false', live='false', log_level='info')
    out.update(given)
    return out


def test_launch_plan_takes_its_kinds_from_the_registry():
    names = launch_plan.ARGUMENT_NAMES
    assert [n for n in names if n.endswith('_preset')] == ['mpc_preset', 'smc_preset']
    plan = launch_plan.processes(_values())
    assert [(p.package, p.executable, p.name, p.arguments) for p in plan] == [
        ('belt_plant_node', 'belt_plant', 'belt_plant', ()),
        ('belt_mpc_node', 'belt_mpc', 'belt_mpc', ()),
        ('belt_smc_node', 'belt_smc', 'belt_smc', ())]
    plan = launch_plan.processes(_values(sources='mpc,smc,excite',
                                         active_controller='excite'))
    assert plan[-1] == launch_plan.Process('belt_excitation_node', 'belt_excitation',
                                           'belt_excitation', (), ('p.yaml',))
    for arrangement, exe in (('composed', 'belt_composed'), ('control', 'belt_control')):
        (proc,) = launch_plan.processes(_values(arrangement=arrangement, sources='excite,mpc'))
        assert proc.executable == exe and proc.arguments == ('--sources', 'mpc,excite')
        (proc,) = launch_plan.processes(_values(arrangement=arrangement))
        assert proc.arguments == ()
    with pytest.raises(launch_plan.LaunchArgumentError, match='not among the sources'):
        launch_plan.processes(_values(active_controller='excite'))
    with pytest.raises(launch_plan.LaunchArgumentError, match='sources'):
        launch_plan.processes(_values(sources='mpc,pid'))
    doc = launch_plan.overrides(_values(mpc_preset='recommended', smc_preset='tuned'))
    assert doc == {'belt_mpc': {'preset': 'recommended'}, 'belt_smc': {'preset': 'tuned'}}


def _repo(*parts):
    import os
    return os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__)))), *parts)


# The packages that host or start every kind: the one-process arrangements, the harness, the
# launch files and the demo.
HOSTS = ('belt_control', 'belt_verify', 'belt_bringup')


@pytest.mark.parametrize('kind', kinds.ALL)
def test_every_kind_is_a_package_with_its_executable_wired_in(kind):
    """What 'Adding a controller kind' (docs/architecture.md) lists besides the core module
    and the entry: the node package exists with the registry's executable as a console script
    pointing at belt_core.entry, the entry table runs the node class's module, and the
    packages that host or start every kind declare the node package in their package.xml."""
    import os
    import re
    from belt_core import entry
    k = kinds.get(kind)
    with open(_repo('src', k.package, 'setup.py'), encoding='utf-8') as f:
        scripts = dict(re.findall(r"'(\w+) = belt_core\.entry:(\w+)'", f.read()))
    assert scripts.get(k.executable) == k.executable, scripts
    module = k.node_class.partition(':')[0]
    assert entry.TARGETS[k.executable] == module + ':main'
    assert os.path.isfile(_repo('src', k.package, *module.split('.')[:-1],
                                module.split('.')[-1] + '.py'))
    for host in HOSTS:
        with open(_repo('src', host, 'package.xml'), encoding='utf-8') as f:
            assert f'<exec_depend>{k.package}</exec_depend>' in f.read(), host
