"""Strict JSON output: what the CLI prints with ``--json`` and the reports' summary files hold."""

from __future__ import annotations

import math

import numpy as np


def strict_json(value):
    """``value`` with every non-finite float replaced by None: strict JSON has no NaN or
    Infinity (an average cost rate is inf when every rollout diverged). Arrays become (nested)
    lists, numpy scalars Python numbers; dicts, lists and tuples are converted recursively."""
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value
