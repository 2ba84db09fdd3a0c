"""Running agents: the gymnasium environment, the evaluator, the isolated child, the runner that
turns a run's settings into results, the agent checker and ``reproduce``.
"""
