# The paper's LP0AP1 recipe: 108 demonstration samples, then 3 DAgger rounds of on-policy
# states labelled by the supervisor: 524 samples in all (108 + 139 + 139 + 138).
# `train` (the train stage's fit function, issue 5) makes the checkpoint each round runs.
demonstrations: {policy: oracle, labeler: oracle, n: 108}
rounds:
  - {policy: lp0ap1, labeler: oracle, n: 139}
  - {policy: lp0ap1, labeler: oracle, n: 139}
  - {policy: lp0ap1, labeler: oracle, n: 138}
train: null
