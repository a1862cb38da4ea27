"""What every layer says about a light: the output names (``keys``) and what "same power as the
viewing light" means (``power``). Below the models, the viewer and the renders, so each of them can
use the same names and the same scaling without importing the others."""
