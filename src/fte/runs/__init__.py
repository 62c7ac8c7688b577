"""Runs at scale: the output folder's lifecycle (lock, stale temporaries, manifest, publishing every
output together), shards of demo ranges with checksummed completion, their streaming merge into
the run's single files, and running shards on Ray (``fte[ray]``, imported only when asked for)."""
