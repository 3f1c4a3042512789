"""Studies beyond one run: the paper's convergence figures (converge) and the prior-object
database build (database)."""
