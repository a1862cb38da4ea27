"""Developer tools, not installed with the package: benchmarks and documentation screenshots.

Run from the repository root, e.g. ``python -m tools.render_benchmark --help``.
"""
