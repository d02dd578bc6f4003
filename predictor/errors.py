"""The predictor's own error types: bad input, named where it was found.

Every one is a `ValueError`, so callers that already catch ValueError keep working; the CLI
catches `PredictorInputError` to print the one-line message without a traceback. A message
names the file or field, what was found, what is expected, and (where there is one) the fix.
Nothing heavy is imported here: every module of `predictor` (and `sim`) may import it.
"""
from __future__ import annotations


class PredictorInputError(ValueError):
    """Input the predictor cannot use: a file, a sample or a setting that breaks its contract."""


class ConfigError(PredictorInputError):
    """A configuration field of the wrong type or out of its range (predictor/config.py)."""


class CheckpointError(PredictorInputError):
    """A checkpoint that cannot be used: unreadable, corrupted, or of another model."""


class ShardError(PredictorInputError):
    """A shard that cannot be read: truncated, corrupted, inconsistent, or another format version."""


class SampleError(PredictorInputError):
    """A sample that breaks the contract of predictor/sample.py."""


class ManifestError(PredictorInputError):
    """A dataset manifest (manifest.json) that is unreadable or does not follow its schema."""
