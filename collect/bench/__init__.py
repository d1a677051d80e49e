"""Benchmarks: wall-clock figures of the simulated cell (`python -m collect bench`) and of the env
(`python -m collect.bench.env`), and the logs' PNG settings (`python -m collect.bench.png`)."""
