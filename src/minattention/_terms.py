"""How the terms of η are named on one line (the summary's breakdown and the progress lines).

Every term of :class:`~minattention.cost.AttentionTerms` but ``total`` is printed, in the
dict's order, under a short label (a key without one is printed under its own name), so the
printed terms always add up to the total. The paper's three terms are always printed; any
other (``bounds``, ...) only where it is not zero, which changes no sum.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["TERM_LABELS", "PAPER_TERMS", "format_terms"]

#: AttentionTerms key -> its short label on a printed line.
TERM_LABELS = {"terminal": "terminal", "state_attention": "attn_x", "time_attention": "attn_t",
               "bounds": "bounds", "effort": "effort"}
#: The terms of the paper's η, printed even where they are zero.
PAPER_TERMS = ("terminal", "state_attention", "time_attention")


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)  # result.json stores a NaN as null


def format_terms(terms: Mapping[str, Any], fmt: str = ".4e", sep: str = ", ") -> str:
    """``"terminal 1.4326e+01, attn_x 2.8058e+01, attn_t 5.5085e+02, bounds ..."``: every term of
    ``terms`` (an ``AttentionTerms`` dict) but ``total``; a term other than the paper's three
    is left out where it is exactly 0."""
    parts = []
    for key, value in terms.items():
        if key == "total":
            continue
        x = _number(value)
        if key not in PAPER_TERMS and x == 0.0:
            continue
        parts.append(f"{TERM_LABELS.get(key, key)} {x:{fmt}}")
    return sep.join(parts)
