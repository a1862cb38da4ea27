"""The one home of "a light": its grammar and coefficients (``spec``), what a model or data set knows
about its lights (``context``), composing the primaries under it (``compose``), "same power as the
viewing light" (``power``), its names in outputs and files (``names``), float32-safe numbers
(``numbers``) and the one error of bad input (``errors``). Below the data set, the models, the viewer
and the renders, so each of them reads lights the same way without importing the others."""
