# The LP0AP1 recipe's shape with AEP standing in for the learned policy (no training between
# rounds): exercises the whole DAgger data path on the sim before a trained model exists.
demonstrations: {policy: oracle, labeler: oracle, n: 108}
rounds:
  - {policy: aep, labeler: oracle, n: 139}
  - {policy: aep, labeler: oracle, n: 139}
  - {policy: aep, labeler: oracle, n: 138}
train: null
