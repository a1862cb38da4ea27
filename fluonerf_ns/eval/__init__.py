"""Evaluation of relit novel views: metrics (``relighting_metrics``), the one per-light evaluator
(``evaluate``), the pipeline every method uses so ``ns-eval`` writes per-light metrics (``pipeline``),
and the oracle ceiling (``oracle``)."""
