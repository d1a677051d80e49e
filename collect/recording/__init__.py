"""Collection runs: the collector, the episode loop, episode logs, run directories, locks and splits."""
