"""The robust losses the solver offers (:mod:`pixart_cli.solver.robust` implements them): the one list
of their names, light to import so the CLI and the job model can offer them as choices."""

LOSSES = ("linear", "huber", "cauchy")
