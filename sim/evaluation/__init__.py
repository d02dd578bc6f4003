"""The evaluation layer: closed-loop metrics, aggregation, comparison, open-loop planning check, reports."""
