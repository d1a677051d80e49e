# ORACLE (sim only): a supervisor on privileged state that stands in for the human demonstrator.
# lookahead 0: the rope model's best pull (20 of 20 seeded crumples flattened, README). lookahead K:
# the K best pulls by the rope model (plus one explored pull and the fallbacks) are tried on the
# simulator and undone, the one leaving the highest coverage runs: fewer actions, 7x the compute,
# 19 of 20.
_target_: collect.oracle.OraclePolicy.for_cell
lookahead: 0
