"""foldcell evaluate stage: the paper's experiments on the cell.

`python -m evaluate flatten --policies rand,aep,oracle --trials 10` (evaluate/running/run.py) runs
trial i of every policy from the same seeded crumple, as collection-stage episode logs under
DIR/logs/<policy>/, and writes results.csv/.parquet, table.md and table.csv (the paper's Table 1
beside ours, a paired comparison with a reference row), coverage_vs_time.png/.svg (evaluate/reporting/plot.py),
filmstrip-<policy>.png (evaluate/reporting/filmstrip.py) and summary.json (evaluate/reporting/summary.py);
`python -m evaluate report DIR` rebuilds them from the logs (docs/evaluate.md).
Folding metrics: evaluate/reporting/fold_metrics.py; DROP's Q-iteration: evaluate/experiments/drop.py. `ablations`
(evaluate/experiments/ablations.py: Table 3) and `sweep` (evaluate/experiments/sweep.py: every checkpoint of a training
sweep) run variants of a policy (evaluate/running/settings.py) the same way; `--video` films each trial
from its log (evaluate/reporting/video.py); `--shards K` runs the trials as Hydra launcher jobs, e.g. on
SLURM (evaluate/running/shard.py).
"""
