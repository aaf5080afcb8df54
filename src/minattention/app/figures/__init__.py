"""Figures of a run from its saved files: :mod:`.base` (what all share), :mod:`.general` (any
system), :mod:`.plots` (the paper's figure set and the choice between the sets), :mod:`.helper`
(a second process that draws half of them), :mod:`.redraw` (redrawing a run folder atomically).

This ``__init__`` imports nothing: the figure helper process imports :mod:`.plots` without jax.
"""
