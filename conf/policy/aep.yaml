# AEP, the analytic edge pull, with the paper's recentering and random recovery; e.g. policy.recovery=false (an ablation).
# Parameters, defaults and accepted ranges: collect.policies.baselines.EdgePullParams (registered as policy_defaults/aep).
defaults:
  - /policy_defaults@_here_: aep
  - _self_

_target_: collect.policies.baselines.EdgePullPolicy.for_cell
