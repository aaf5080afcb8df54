"""Checkpoint files of a solve: one ``.npz`` written atomically (temporary file, then rename)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write
from ..errors import InputValueError

__all__ = ["write_checkpoint", "read_checkpoint"]


def write_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` (arrays and a JSON ``meta``) atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in payload.items() if k != "meta"}
    arrays["meta"] = np.frombuffer(json.dumps(payload["meta"]).encode(), dtype=np.uint8)
    atomic_write(path, lambda fh: np.savez(fh, **arrays))


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The payload of a checkpoint, or one clear :class:`InputValueError` naming the file."""
    try:
        with np.load(Path(path)) as data:
            out = {k: data[k] for k in data.files}
        out["meta"] = json.loads(bytes(out["meta"]).decode())
    except FileNotFoundError:
        raise InputValueError(f"checkpoint {str(path)!r} does not exist; solve without resume first") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise InputValueError(
            f"checkpoint {str(path)!r} is unreadable or truncated ({type(exc).__name__}: {exc}); "
            "delete it and solve without resume"
        ) from None
    for key in ("z", "scale"):
        if key not in out:
            raise InputValueError(f"checkpoint {str(path)!r} lacks {key!r}; delete it and solve without resume")
    return out
