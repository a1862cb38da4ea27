"""What every layer says about a light's outputs: the output names (``keys``). Below the models,
the viewer and the renders, so each of them can name the same outputs without importing the others."""
