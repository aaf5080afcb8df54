"""Studies over any configuration: :mod:`.goals` (``minattention sweep CONFIG --goals N``, and
parameter sweeps), :mod:`.attention` (attention-weight sweeps), and the backends that run the
cases (:mod:`.backends`: sequential and batched; :mod:`.ray_backend`: Ray). A backend receives
the case function; it never imports its caller.
"""
