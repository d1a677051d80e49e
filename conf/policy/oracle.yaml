# ORACLE (sim only): a supervisor on privileged state that stands in for the human demonstrator.
# Parameters, defaults and accepted ranges: collect.policies.oracle.OracleParams (registered as policy_defaults/oracle).
defaults:
  - /policy_defaults@_here_: oracle
  - _self_

_target_: collect.policies.oracle.OraclePolicy.for_cell
