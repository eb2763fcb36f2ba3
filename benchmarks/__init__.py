"""gavision benchmarks: harness, peer adapters, suites and reports (outside the package).

Run ``gavision bench`` or ``python -m benchmarks``; see ``benchmarks.runner`` for options.
Layout: ``harness`` (timer, threads, machine/versions, progress, metrics), ``peers/`` (one
adapter a library, converting its conventions to gavision's), ``suites/`` (core, rotation,
rigid, pnp, ransac, batch), ``report`` (tables, Markdown, plots, --compare), ``results/``
(the committed results of a full run).
"""
