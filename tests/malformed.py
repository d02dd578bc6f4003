"""The verdict rule of the malformed-input tests (tests/predictor/test_malformed_inputs.py,
tests/sim/cli/test_bad_input.py): damage either gets the project's own error, one line naming
the problem, or, where it does not matter, the undamaged input's result."""
from __future__ import annotations


def judge_outcome(what: str, error: Exception | None, names: tuple[str, ...], harmless: bool,
                  same: bool) -> str | None:
    """None when the outcome is right for the damage, else a line saying what went wrong.

    `error`: the project's error the damaged input raised (None: it was accepted); `names`: words
    of which the message must contain one; `harmless`: the damage must not matter; `same`: the
    accepted result equals the undamaged one."""
    if error is None:
        return None if same else f"{what}: accepted, with a different result than the undamaged input"
    message = str(error)
    if harmless:
        return f"{what}: harmless damage raised {type(error).__name__}: {message}"
    if "\n" in message:
        return f"{what}: message is not one line: {message!r}"
    if names and not any(n in message for n in names):
        return f"{what}: message does not name any of {names}: {message}"
    return None
