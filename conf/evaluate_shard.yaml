# `python -m evaluate.running.shard --multirun dir=DIR shards=K shard=0,...,K-1`: one shard of an
# evaluation's trials (evaluate/running/shard.py). `python -m evaluate flatten|ablations|sweep|fold ...
# --shards K [hydra/launcher=submitit_slurm ...]` writes DIR/run.json, prepares DIR and runs this.
dir: ???        # the evaluation directory (its run.json says what to run)
shards: ???     # K
shard: ???      # this job's k: it runs the trials i with i % K == k
names: null     # the algorithms to run (null: all of run.json's)
workers: null   # processes per shard (null: the job's cores)

hydra:
  job:
    name: evaluate-shard
  run:
    dir: ${dir}/shards/run-${now:%Y%m%d-%H%M%S}
  sweep:
    dir: ${dir}/shards/${now:%Y%m%d-%H%M%S}
    subdir: shard-${shard}
