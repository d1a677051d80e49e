# ORACLE (sim only): a supervisor on privileged state that stands in for the human demonstrator.
# lookahead: the 4 best pulls by its rope model (plus one explored pull and the fallbacks) are tried
# on the simulator and undone; the one leaving the highest coverage runs (0: the rope model alone).
_target_: collect.oracle.OraclePolicy.for_cell
lookahead: 4
