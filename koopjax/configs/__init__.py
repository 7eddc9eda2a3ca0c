"""The configs shipped with koopjax, one module per experiment, each with ``get_config()``.

Load one by name (``koopjax.config.load_config("grasp")``, ``--config grasp`` on the command
line) or by path. To make your own, copy a module out of this package (in a checkout the
top-level ``configs/`` folder is this folder) and edit the copy; the copy imports shared
blocks as ``from koopjax.configs import sim``, so it runs from any directory (``sim`` and
``rig`` also provide blocks that other configs build on).
"""
