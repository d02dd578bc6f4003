"""The planner's own error types: ValueErrors whose one-line message names the field, what was
found and what is expected: bad input never crashes elsewhere and never passes silently."""


class PlannerConfigError(ValueError):
    """A PlannerConfig field is out of range."""


class PlannerInputError(ValueError):
    """A PlanningInput field (or a planner call's argument) is malformed."""
