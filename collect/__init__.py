"""foldcell collect stage: the cell (sim or real), primitives, perception, policies, episode logs."""

from importlib.metadata import PackageNotFoundError, version

import gymnasium

from collect import perception  # noqa: F401  (collect.perception for users of the package)

try:
    __version__ = version("foldcell")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

ENV_ID = "foldcell/FoldCell-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="collect.env:FoldCellEnv", max_episode_steps=100)
# The env truncates at its own `max_actions` (default 100), so no TimeLimit is registered for it.
PICK_PLACE_ENV_ID = "foldcell/FoldCellPickPlace-v0"
if PICK_PLACE_ENV_ID not in gymnasium.registry:
    gymnasium.register(id=PICK_PLACE_ENV_ID, entry_point="collect.env:FoldCellPickPlaceEnv")
