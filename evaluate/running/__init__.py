"""Running an evaluation: what it is (settings, the stop rule), running or resuming it, and its
trials in worker processes or as shard jobs."""
