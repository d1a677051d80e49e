# ASM (analytic shape matching): one demonstration's folds moved onto the shirt by the best rotation of its template; a real cell needs policy.demo=PATH.npz.
# Parameters, defaults and accepted ranges: collect.policies.folding.ASMParams (registered as policy_defaults/asm).
defaults:
  - /policy_defaults@_here_: asm
  - _self_

_target_: collect.policies.folding.ASMPolicy.for_cell
