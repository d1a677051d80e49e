# ORACLE_AEP (sim only): ORACLE's pick with AEP's place, LP0AP1's teacher ceiling (a diagnostic; the paper has no such row).
# Parameters, defaults and accepted ranges: collect.policies.oracle.OracleAEPParams (registered as policy_defaults/oracle_aep).
defaults:
  - /policy_defaults@_here_: oracle_aep
  - _self_

_target_: collect.policies.oracle.OracleAEPPolicy.for_cell
