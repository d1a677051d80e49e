# ORACLE (sim only): a supervisor on privileged state that stands in for the human demonstrator.
_target_: collect.oracle.OraclePolicy.for_cell
