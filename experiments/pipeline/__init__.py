"""The stages of a run (label, plan, selection, simulate), the chain that runs them into one
run folder (behind `dexsim label`, `simulate`, `plan` and `sweep`), and the sweep's config."""
