# HUMAN: a person at a browser page clicks each pick and place on the cell's live overhead image (collect/interfaces/web.py); one person, one page: collect runs it with one worker.
# e.g. policy.primitive=fold (fold demonstrations, from a flat start), policy.port=0 (a free port), policy.host=0.0.0.0 (remote; needs the printed token).
# Parameters, defaults and accepted ranges: collect.policies.human.HumanParams (registered as policy_defaults/human).
defaults:
  - /policy_defaults@_here_: human
  - _self_

_target_: collect.policies.human.HumanPolicy.for_cell
