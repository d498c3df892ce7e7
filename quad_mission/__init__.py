"""quad-flight: scenarios, the nodes of a run, their processes, the start gate and the
command itself (cli.py), or all nodes in one process (composed.py)."""
