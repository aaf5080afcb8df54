"""The application layer: what the command line, the studies, the examples and the benchmarks
share. Its modules import only downward (checked by import-linter, ``.importlinter``):

* :mod:`.files` — the run folder's layout and file names, atomic JSON/npz writes and readers,
  the folder lock;
* :mod:`.metrics` — what a run measures (terminal errors, the paper's claims) and reports;
* :mod:`.figures` — shared figure helpers, the general figures, the paper's figures, the figure
  helper process and redrawing;
* :mod:`.run` — one configuration end to end (:func:`~.run.run_experiment`);
* :mod:`.evaluate` — a saved law out of sample;
* :mod:`.studies` — goal, parameter and attention-weight studies and their backends;
* :mod:`.cli` — the ``minattention`` command, on top.

``import minattention`` does not import this package (start-up stays fast); import its modules
by name, e.g. ``from minattention.app.run import run_experiment``.
"""
