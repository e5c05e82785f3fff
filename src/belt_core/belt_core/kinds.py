"""The one registry of command-source kinds: everything the graph knows about ``mpc``, ``smc``
and ``excite``, in one table (docs/architecture.md, "Adding a controller kind").

A kind is what the plant's ``active_controller`` names: something that answers each state
sample with a torque on ``belt/<kind>/torque_cmd``. Its entry says

- its core: the module, the controller class (``reset`` / ``compute``, belt_core.controller)
  and the presets table (name -> fn(plant) -> params) that ``belt_core.controllers`` builds
  it from (a ``Recipe``, which belt_control's loop process builds too);
- its node: name, package and executable of the node shell, and the node class as a dotted
  name (``package.module:Class``), resolved only by ``node_class()``, so this package never
  imports the packages above it (tests/core/test_layering.py);
- whether it is a feedback controller (a lifecycle node with a status topic, tuned by
  presets, hosted by every arrangement by default) or another command source (the excitation:
  a plain node, hosted only where it is asked for);
- its launch arguments (``<kind>_preset`` for a kind with presets).

Everything else derives its lists from here: ``belt_core.controllers`` (the factory),
``belt_core.topics`` (names), the plant's ``active_controller`` choices, belt_control's hosted
nodes, belt_composed, the launch plan, the reports, the harness and the tests. Adding a kind is
a core module, a node shell and one entry of ``KINDS``.
"""

from dataclasses import dataclass
import importlib


@dataclass(frozen=True)
class Kind:
    """One command-source kind (see the module text)."""

    name: str  # the active_controller value and the topic segment: belt/<name>/torque_cmd
    title: str  # what it is, for messages and help ('excitation source')
    module: str  # core module of the controller
    controller: str  # controller class in ``module``: Class(plant, params)
    presets: str  # presets table in ``module``: {name: fn(plant) -> params}
    node: str  # node name (and the name of its parameter node inside belt_control)
    package: str  # the node shell's workspace package
    executable: str  # its console script
    node_class: str  # 'package.module:Class', resolved lazily by node_class()
    feedback: bool = True  # a feedback controller (lifecycle node, status topic, default host)
    launch_preset: bool = True  # launch argument <name>_preset
    # The preset tuned for the paper set (faster than the paper's own): what the verification
    # harness runs the kind with.
    tuned_preset: str = 'default'

    @property
    def lifecycle(self):
        """Its node is a lifecycle node (configure/activate; belt_ros.controller_node)."""
        return self.feedback

    @property
    def hosted_by_default(self):
        """Hosted by belt_composed and belt_control unless their ``--sources`` say otherwise."""
        return self.feedback

    def load(self):
        """(presets table, controller class) from the core module (imported on first use)."""
        mod = importlib.import_module(self.module)
        return getattr(mod, self.presets), getattr(mod, self.controller)


KINDS = {k.name: k for k in (
    Kind('mpc', 'MPC controller', 'belt_core.mpc', 'MpcController', 'MPC_PRESETS',
         'belt_mpc', 'belt_mpc_node', 'belt_mpc', 'belt_mpc_node.mpc_node:MpcNode',
         tuned_preset='recommended'),
    Kind('smc', 'SMC controller', 'belt_core.smc', 'SmcController', 'SMC_PRESETS',
         'belt_smc', 'belt_smc_node', 'belt_smc', 'belt_smc_node.smc_node:SmcNode',
         tuned_preset='tuned'),
    Kind('excite', 'excitation source', 'belt_core.excitation', 'ExcitationController',
         'EXCITATION_PRESETS', 'belt_excitation', 'belt_excitation_node', 'belt_excitation',
         'belt_excitation_node.excitation_node:ExcitationNode', feedback=False,
         launch_preset=False),
)}

ALL = tuple(KINDS)  # every command source, in table order
FEEDBACK = tuple(k for k, v in KINDS.items() if v.feedback)  # the feedback controllers
DEFAULT_HOSTED = tuple(k for k, v in KINDS.items() if v.hosted_by_default)


def get(name):
    """The ``Kind`` named ``name``; ValueError naming the valid ones."""
    if name not in KINDS:
        raise ValueError(f'kind={name!r} is invalid: must be one of {ALL}')
    return KINDS[name]


def node_of(name):
    """Node name of kind ``name`` (belt_mpc, belt_smc, belt_excitation)."""
    return get(name).node


def node_class(name):
    """The node class of kind ``name``, imported now (from a package above belt_core)."""
    module, _, cls = get(name).node_class.partition(':')
    return getattr(importlib.import_module(module), cls)


def parse_sources(text):
    """'mpc,smc,excite' -> ('mpc', 'smc', 'excite') in table order, checked (ValueError naming
    the bad item and the valid ones); empty: ``DEFAULT_HOSTED``."""
    items = [s.strip() for s in text.split(',') if s.strip()]
    if not items:
        return DEFAULT_HOSTED
    bad = [s for s in items if s not in KINDS]
    if bad:
        raise ValueError(f'source {bad[0]!r} is invalid: must be one of {", ".join(ALL)}')
    return tuple(k for k in ALL if k in items)
