"""foldcell collect stage: the cell (sim or real), primitives, perception, policies, episode logs."""

import gymnasium

from collect import perception  # noqa: F401  (collect.perception for users of the package)

ENV_ID = "foldcell/FoldCell-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="collect.env:FoldCellEnv", max_episode_steps=100)
