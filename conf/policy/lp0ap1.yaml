# LP0AP1 (learned pick, analytic place): needs --ckpt of a pick_fcn run (python -m train experiment=lp0ap1 ...).
# Parameters, defaults and accepted ranges: train.learned_policies.LP0AP1Params (registered as policy_defaults/lp0ap1).
# policy.pick_rule=paper_code: the pick rule of the paper's code (the heatmap on the garment only, its argmax when none
# of it passes the threshold, each pick moved policy.inset_px inside the outline); the default `sample` is its text's.
defaults:
  - /policy_defaults@_here_: lp0ap1
  - _self_

_target_: train.learned_policies.LP0AP1Policy.for_cell
