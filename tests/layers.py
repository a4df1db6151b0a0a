"""The project's packages as layers: the one table the structure tests read.

A package may import only packages of lower layers; packages of one layer are peers and import
none of each other. ``docs/architecture.md`` (Packages as layers) has the picture.
"""

from typing import Dict, Tuple

#: (layer, its packages), lowest first.
LAYERS: Tuple[Tuple[str, Tuple[str, ...]], ...] = (
    ('contract and node runtime', ('hoist_msgs_py',)),
    ('plant and observers', ('hoist_plant', 'hoist_observers')),
    ('controllers', ('hoist_control',)),
    ('recording, replay and the live view', ('hoist_bags',)),
    ('experiments', ('hoist_experiments',)),
)
#: Every package, in layer order.
PACKAGES: Tuple[str, ...] = tuple(p for _, pkgs in LAYERS for p in pkgs)
#: Package -> index of its layer.
RANK: Dict[str, int] = {p: i for i, (_, pkgs) in enumerate(LAYERS) for p in pkgs}
#: What a rig computer installs: the nodes of the README's by-hand commands and their runtime.
NODE_PACKAGES: Tuple[str, ...] = ('hoist_msgs_py', 'hoist_plant', 'hoist_observers',
                                  'hoist_control', 'hoist_bags')
