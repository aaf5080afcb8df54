"""Library-wide JAX configuration.

minattention needs float64: the terminal weight γ = 1e6 and LQR gains of 10³–10⁵ make the
attention functional lose all digits of its gradient in float32. Importing minattention turns
on ``jax_enable_x64`` for the process (the same switch as ``JAX_ENABLE_X64=1``).
"""

import jax

jax.config.update("jax_enable_x64", True)
from . import _compilation_cache  # noqa: E402,F401  (persistent compilation cache; see that module)
