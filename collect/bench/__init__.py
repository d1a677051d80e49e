"""Wall-clock benchmarks of the simulated cell (`python -m collect bench`) and of the env
(`python -m collect.bench.env`)."""
