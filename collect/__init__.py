"""foldcell collect stage: the cell (sim or real), primitives, perception, policies, episode logs.

- `collect.cell`: the cell's interface (`Cell`, `PrivilegedCell`), the MuJoCo `SimCell`, the garment,
  camera, perception and the paper's primitives.
- `collect.policies`: the policy interface and the baseline, ORACLE, human and folding policies.
- `collect.recording`: collection runs and their run directories, episodes, logs, locks and splits.
- `collect.interfaces`: the browser page, the live view and the Gymnasium envs.
- `collect.bench`: the wall-clock benchmarks.
- `collect.compose` and `collect.paths`: composing `conf/`, the registry of policies, building a cell.
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium

try:
    __version__ = version("foldcell")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

ENV_ID = "foldcell/FoldCell-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="collect.interfaces.env:FoldCellEnv", max_episode_steps=100)
# The env truncates at its own `max_actions` (default 100), so no TimeLimit is registered for it.
PICK_PLACE_ENV_ID = "foldcell/FoldCellPickPlace-v0"
if PICK_PLACE_ENV_ID not in gymnasium.registry:
    gymnasium.register(id=PICK_PLACE_ENV_ID, entry_point="collect.interfaces.env:FoldCellPickPlaceEnv")
