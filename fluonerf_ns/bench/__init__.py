"""``fluonerf-bench``: methods × generated scenes at fixed iteration budgets, error versus time."""
