"""Pioformer trajectory predictor (paper Sec. 4): model, data reader, training, evaluation."""
from __future__ import annotations

from typing import Any


def load_pretrained(kind: str = "pioformer", **kwargs: Any):
    """The shipped predictor (`kind` = "pioformer" or "ctn"), imported lazily (torch is heavy)."""
    from predictor.inference import load_pretrained as _load

    return _load(kind, **kwargs)
