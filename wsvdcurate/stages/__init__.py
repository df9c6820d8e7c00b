"""One module per stage, named as in the recipe. A stage computes; only the runner does I/O."""
