"""Interactive relighting in nerfstudio's web viewer: a panel of light controls and fast recomposition.

See ``docs/viewer.md``. ``panel.RelightingPanel`` is the GUI, ``relight`` the light/view logic
and the primary-image cache, ``benchmark`` times a light change against a full re-render.
"""
