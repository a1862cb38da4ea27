"""Plan a capture: choose the primaries to photograph under, and how many frames each.

``fluonerf-plan`` (``fluonerf_ns.plan.cli``) and its function ``plan_capture`` read candidate
primaries, a camera, target lights and optionally materials, choose K primaries by optimising the
predicted response error of the target lights' fits (``objective``, ``search``), split N frames
among them from the camera's response to each (``frames``) and write the primary spectra, a capture
sheet for ``fluonerf-process lightstage``, a report and a plot (``outputs``, ``plot``).
"""
