# AEP, the analytic edge pull (paper appendix), with the three ablation switches.
_target_: collect.policies.EdgePullPolicy.for_cell
k_far: 23.0
k_near: 14.0
shrink_at: 0.75
edge_band_px: 40
shrink: true
recenter: true
recovery: true
recovery_below: 0.75
recovery_min_actions: 5
