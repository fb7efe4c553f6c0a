"""callibench.eval: the evaluation core (splits, runner, results, checks, scale card)."""
